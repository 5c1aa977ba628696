"""In-process sweeps on the batched engine (:mod:`aismc_sitl.sweep_batch`) against the scalar in-process sweep.

The same grid (latency x loss x controllers x seeds, with a controller that diverges) is swept twice, with
``engine: scalar`` (each point its own :func:`sitl.runner.run_inprocess`) and ``engine: auto`` (the points
flown as batches): every row must have the same status, reason and verdict, and for the smooth laws the
same metrics to 1e-9. Points the batch refuses run on the scalar engine, and the rows, ``sweep.json`` and
the command line say so.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from aismc_sitl.cli import main
from aismc_sitl.sweep import SweepSpec, run_sweep
from aismc_sitl.sweep_spec import _metrics

REPO = Path(__file__).resolve().parents[1]
QUICK = REPO / "scenarios" / "examples" / "quick.yaml"
SMOOTH = ("aismc:robust", "pid")  # metrics to 1e-9; smc switches sign: verdicts only
METRICS = [k for k in _metrics(None) if k not in ("diverged", "passed", "verdict", "verdict_reason")]
SAME = ("status", "reason", "diverged", "passed", "verdict", "verdict_reason", "seed")


def _grid(**changes) -> SweepSpec:
    fields = dict(scenario=str(QUICK), axes=(("link.both.latency_s", (0.0, 0.02, 0.06)),
                                             ("link.both.loss.rate", (0.0, 0.15))),
                  controllers=("aismc:robust", "pid", "smc", "aismc:printed"), seeds=(0, 3),
                  transport="inprocess", duration_s=3.0, overrides={"sensor_noise.angle_std_rad": 0.001})
    fields.update(changes)
    return SweepSpec(**fields)


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    scalar = run_sweep(_grid(engine="scalar"), tmp_path_factory.mktemp("scalar"), workers=2, plots=False)
    batched = run_sweep(_grid(), tmp_path_factory.mktemp("batched"), workers=2, plots=False)
    return scalar, batched


@pytest.mark.slow
def test_a_batched_sweep_gives_the_scalar_sweeps_rows(both) -> None:
    scalar, batched = both
    assert len(scalar.rows) == len(batched.rows) == 48
    assert {r["engine"] for r in scalar.rows} == {"scalar"} and {r["engine"] for r in batched.rows} == {"batch"}
    for a, b in zip(scalar.rows, batched.rows):
        what = (a["id"], a["controller"], a["link.both.latency_s"], a["link.both.loss.rate"], a["seed"])
        for key in SAME:
            assert b[key] == a[key], (what, key)
        if a["controller"] in SMOOTH:
            for key in METRICS:
                assert b[key] == pytest.approx(a[key], rel=1e-9, abs=1e-12), (what, key)
        assert b["replay"].split(" --out ")[0] == a["replay"].split(" --out ")[0]
    verdicts = {r["verdict"] for r in scalar.rows}
    assert verdicts == {"passed", "failed"}  # passing and failing points are compared
    assert any(r["status"] == "diverged" for r in scalar.rows)


def test_the_summary_says_which_engine_flew_the_points(both) -> None:
    scalar, batched = both
    doc = json.loads(batched.json_path.read_text())
    assert doc["engine"] == {"batch": 48, "scalar": 0, "scalar_because": []}
    assert doc["spec"]["engine"] == "auto"
    assert json.loads(scalar.json_path.read_text())["engine"]["scalar_because"] == [
        {"reason": "engine: scalar", "points": [r["id"] for r in scalar.rows]}]
    assert all(r["out_dir"] == "" for r in batched.rows)  # no run folder: the replay command writes one


def test_points_the_batch_refuses_fly_on_the_scalar_engine_and_it_is_said(tmp_path: Path, capsys) -> None:
    spec = _grid(axes=(("link.both.duplicate_p", (0.0, 0.2)),), controllers=("pid",), seeds=(0,),
                 overrides={"link.both.latency_s": 0.02})
    result = run_sweep(spec, tmp_path / "api", workers=1, plots=False)
    kept, refused = result.rows
    assert (kept["engine"], refused["engine"]) == ("batch", "scalar")
    assert kept["status"] == refused["status"] == "completed"
    (why,) = result.engine["scalar_because"]
    assert why["points"] == [refused["id"]] and "duplicate_p" in why["reason"]
    code = main(["sweep", str(QUICK), "--transport", "inprocess", "--duration", "3", "--controllers", "pid",
                 "--axis", "link.both.duplicate_p=0,0.2", "--set", "link.both.latency_s=0.02", "--workers", "1",
                 "--no-plots", "--quiet", "--out", str(tmp_path / "cli")])
    out = capsys.readouterr().out
    assert code == 0
    assert "engine: 1 points on the batched engine, 1 on the scalar engine (1 because the batched engine refuses" in out
    assert "duplicate_p" in out


def test_a_bad_engine_is_an_error_naming_the_field() -> None:
    with pytest.raises(Exception, match="engine"):
        _grid(engine="fast")
