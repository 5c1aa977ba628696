"""Monte Carlo studies: distributions, sample purity, chunking (in process, local workers, a Dask
LocalCluster), the Wilson interval, the command line and its files, and replay with the scalar engine."""

from __future__ import annotations

import csv
import json
import shlex
from pathlib import Path

import numpy as np
import pytest
import yaml

from aismc_sitl.cli import main
from sitl.montecarlo import (
    Distribution,
    StudySpec,
    distribution_from_mapping,
    montecarlo,
    parse_distribution,
    sample_values,
    study_from_mapping,
    wilson_interval,
)

ROOT = Path(__file__).resolve().parents[1]
S2 = ROOT / "scenarios" / "paper" / "scenario2-disturbance-uncertainty.yaml"
LAT = ROOT / "scenarios" / "link" / "latency-20ms.yaml"
RADIO = ROOT / "scenarios" / "link" / "preset-telemetry-radio-57600.yaml"
LOSS = ROOT / "scenarios" / "link" / "loss-10pct.yaml"


def _study(n: int = 12, scenario: Path = S2, **vary: str) -> StudySpec:
    vary = vary or {"uncertainty.inertia_scale": "uniform:0.7:1.3", "disturbance.all_axes.constant_nm": "normal:0.06:0.02"}
    return StudySpec(scenario=scenario, controllers=("aismc:robust", "pid"), n=n, seed=4,
                     vary={k.replace("__", "."): parse_distribution(v) for k, v in vary.items()},
                     fixed={"duration_s": 2.0})


def test_distributions_draw_what_they_say() -> None:
    study = StudySpec(scenario=S2, controllers=("pid",), n=1, seed=9, vary={
        "a": parse_distribution("uniform:2:3"), "b": parse_distribution("loguniform:0.001:0.1"),
        "c": parse_distribution("choice:x,y,z"), "d": parse_distribution("list:1,2,3"),
        "e": parse_distribution("normal:5:0.5")})
    v = sample_values(study, np.arange(4000))
    assert 2 <= min(v["a"]) and max(v["a"]) < 3
    assert 0.001 <= min(v["b"]) and max(v["b"]) <= 0.1 and np.median(np.log10(v["b"])) == pytest.approx(-2, abs=0.1)
    assert set(v["c"]) == {"x", "y", "z"}
    assert v["d"][:6] == [1, 2, 3, 1, 2, 3]
    assert np.mean(v["e"]) == pytest.approx(5, abs=0.05) and np.std(v["e"]) == pytest.approx(0.5, rel=0.05)
    # a sample's values depend on (seed, sample) only
    part = sample_values(study, np.arange(100, 110))
    assert part["a"] == v["a"][100:110] and part["e"] == v["e"][100:110]


@pytest.mark.parametrize("text,message", [("uniform:1", "two finite numbers"), ("gauss:0:1", "expected one of"),
                                          ("uniform:3:1", "lo <= hi"), ("loguniform:0:1", "lo > 0"), ("uniform", "KIND:ARGS")])
def test_a_bad_distribution_is_a_one_line_error(text: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_distribution(text)


def test_a_study_file_maps_onto_the_study(tmp_path: Path) -> None:
    data = {"scenario": str(S2), "controllers": ["pid"], "n": 5, "seed": 2,
            "vary": {"uncertainty.inertia_scale": {"uniform": [0.8, 1.2]}}, "set": {"duration_s": 1.0}}
    study = study_from_mapping(data, str(tmp_path / "study.yaml"))
    assert study.vary["uncertainty.inertia_scale"] == Distribution("uniform", (0.8, 1.2))
    assert study.n == 5 and study.fixed == {"duration_s": 1.0}
    with pytest.raises(ValueError, match="vary.x"):
        distribution_from_mapping({"uniform": [1, 2], "normal": [0, 1]}, "vary.x")


def test_wilson_interval_matches_known_values() -> None:
    assert wilson_interval(5, 100) == pytest.approx((0.02154, 0.11175), abs=1e-5)
    assert wilson_interval(0, 30) == pytest.approx((0.0, 0.11351), abs=1e-5)
    lo, hi = wilson_interval(50, 100)
    assert lo == pytest.approx(1 - hi)


def test_rows_do_not_depend_on_the_chunking_or_the_workers() -> None:
    study = _study(n=10, scenario=LAT, link__both__latency_s="uniform:0.0:0.05")
    one = montecarlo(study, chunk_size=10)
    for kwargs in ({"chunk_size": 3}, {"chunk_size": 4, "workers": 2}):
        other = montecarlo(study, **kwargs)
        for controller in study.controllers:
            for key, col in one.rows[controller].items():
                assert np.array_equal(col, other.rows[controller][key], equal_nan=col.dtype.kind == "f"), (kwargs, key)


def test_a_dask_local_cluster_gives_the_same_rows() -> None:
    distributed = pytest.importorskip("distributed")
    study = _study(n=6)
    local = montecarlo(study, chunk_size=6)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cluster:
        remote = montecarlo(study, chunk_size=2, scheduler=cluster.scheduler_address)
    for controller in study.controllers:
        for key, col in local.rows[controller].items():
            assert np.array_equal(col, remote.rows[controller][key], equal_nan=col.dtype.kind == "f"), key


def test_the_summary_has_percentiles_failure_intervals_and_exemplars() -> None:
    # 6 s: a 3 s run fails holds-at-end (its last 3 s hold the start's transient), as a single run does
    study = StudySpec(scenario=S2, controllers=("aismc:robust", "aismc:printed"), n=8, seed=1, fixed={"duration_s": 6.0},
                      vary={"uncertainty.inertia_scale": parse_distribution("uniform:0.8:1.2")})
    result = montecarlo(study, chunk_size=8)
    printed, robust = result.summary["aismc:printed"], result.summary["aismc:robust"]
    assert printed["failures"] == 8 and printed["failure_ci95"][0] > 0.6  # the printed law diverges
    assert sum(printed["failed_first_by"].values()) == 8  # each failure names the criterion that broke first
    assert all(result.rows["aismc:printed"]["verdict_criterion"]) and robust["failed_first_by"] == {}
    assert robust["failures"] == 0 and robust["failure_ci95"] == [0.0, pytest.approx(wilson_interval(0, 8)[1])]
    p = robust["percentiles"]["rms_error_roll"]
    assert p["p1"] <= p["p50"] <= p["p99"]
    assert set(robust["exemplars"]) == {"best", "median", "worst"}


def test_replayed_rows_reproduce_their_metrics_with_the_scalar_engine(tmp_path: Path, capsys) -> None:
    """A study without a link or noise: the replay command's in-process run has the row's metrics."""
    out = tmp_path / "mc"
    code = main(["montecarlo", str(S2), "--controller", "aismc:robust", "--controller", "smc", "-n", "4",
                 "--seed", "3", "--vary", "uncertainty.inertia_scale=uniform:0.7:1.3",
                 "--vary", "faults[0].loss=uniform:0:0.3", "--set", "duration_s=3", "--set",
                 "faults=[{type: loss_of_effectiveness, rotor: 2, t_s: 1.0, loss: 0.1}]",
                 "--out", str(out), "--no-plots", "--quiet"])
    assert code == 0
    rows = list(csv.DictReader((out / "samples.csv").open()))
    assert len(rows) == 8
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["results"]) == {"aismc:robust", "smc"}
    assert (out / "exemplars" / "smc" / "worst.csv").exists()
    capsys.readouterr()
    for row in rows[:2] + rows[-1:]:
        argv = shlex.split(row["replay"])[1:] + ["--out", str(tmp_path / "replay"), "--json", "--quiet"]
        assert main(argv) in (0, 1)  # 1: the scalar run's (default) verdict failed; the metrics are compared
        scalar = json.loads(capsys.readouterr().out)
        for axis in ("roll", "pitch", "yaw"):
            assert float(row[f"rms_error_{axis}"]) == pytest.approx(scalar["axes"][axis]["rms_error"], rel=1e-6, abs=1e-12)
            assert float(row[f"max_abs_error_{axis}"]) == pytest.approx(scalar["axes"][axis]["max_abs_error"], rel=1e-6, abs=1e-12)


def test_the_command_line_refuses_a_link_the_batch_cannot_model(tmp_path: Path, capsys) -> None:
    code = main(["montecarlo", str(RADIO), "-n", "2", "--set", "duration_s=1", "--out", str(tmp_path), "--quiet"])
    assert code == 2
    err = capsys.readouterr().err
    assert "link.down.baud" in err and "scalar engine" in err and len(err.strip().splitlines()) == 1


def test_the_command_line_names_a_bad_vary_option(tmp_path: Path, capsys) -> None:
    assert main(["montecarlo", str(S2), "--vary", "uncertainty.inertia_scale=uniform:2", "--quiet"]) == 2
    assert "uncertainty.inertia_scale" in capsys.readouterr().err


def test_replayed_rows_with_a_link_reproduce_their_metrics(tmp_path: Path, capsys) -> None:
    """A latency study (a link without random draws): the replay runs the in-process loop with the link."""
    out = tmp_path / "mc"
    assert main(["montecarlo", str(LAT), "--controller", "aismc:robust", "-n", "3", "--seed", "8",
                 "--vary", "link.both.latency_s=uniform:0.0:0.06", "--set", "duration_s=4",
                 "--out", str(out), "--no-plots", "--quiet"]) == 0
    rows = list(csv.DictReader((out / "samples.csv").open()))
    capsys.readouterr()
    for row in rows:
        argv = shlex.split(row["replay"])[1:] + ["--out", str(tmp_path / "replay"), "--json", "--quiet"]
        assert main(argv) in (0, 1)  # 1: the scalar run's (default) verdict failed; the metrics are compared
        scalar = json.loads(capsys.readouterr().out)
        for axis in ("roll", "pitch", "yaw"):
            assert float(row[f"rms_error_{axis}"]) == pytest.approx(scalar["axes"][axis]["rms_error"], rel=1e-9)
            assert float(row[f"rms_u_{axis}"]) == pytest.approx(scalar["axes"][axis]["rms_u"], rel=1e-9)


def test_the_committed_robustness_study_runs(tmp_path: Path) -> None:
    """docs/robustness-study.yaml (the study of docs/robustness.md) is valid, here with 2 short samples."""
    assert main(["montecarlo", "--study", str(ROOT / "docs" / "robustness-study.yaml"), "-n", "2",
                 "--set", "duration_s=0.5", "--out", str(tmp_path), "--no-plots", "--quiet"]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    study = yaml.safe_load((ROOT / "docs" / "robustness-study.yaml").read_text())
    assert list(summary["results"]) == study["controllers"] and summary["n"] == 2


def test_the_summary_names_the_verdict_rules(tmp_path: Path) -> None:
    assert main(["montecarlo", str(S2), "-n", "1", "--set", "duration_s=0.5", "--out", str(tmp_path), "--no-plots",
                 "--quiet"]) == 0
    rules = json.loads((tmp_path / "summary.json").read_text())["verdict_rules"]
    assert "sitl.verdict.judge" in rules and "not applied" not in rules


def test_replayed_rows_with_noise_and_a_lossy_jittery_link_reproduce_their_metrics(tmp_path: Path, capsys) -> None:
    """Sensor noise, Bernoulli loss and uniform jitter each way: the replay draws the numbers the batch drew
    (the counter generator, one layout), so its metrics equal the row's, not merely in distribution."""
    out = tmp_path / "mc"
    assert main(["montecarlo", str(LOSS), "--controller", "aismc:robust", "-n", "3", "--seed", "5",
                 "--vary", "link.both.latency_s=uniform:0.005:0.04", "--vary", "link.both.loss.rate=uniform:0.05:0.3",
                 "--set", "link.both.jitter={kind: uniform, width_s: 0.015}",
                 "--set", "sensor_noise.angle_std_rad=0.004", "--set", "sensor_noise.rate_std_rad_s=0.02",
                 "--set", "duration_s=4", "--out", str(out), "--no-plots", "--quiet"]) == 0
    rows = list(csv.DictReader((out / "samples.csv").open()))
    assert len(rows) == 3
    capsys.readouterr()
    for row in rows:
        argv = shlex.split(row["replay"])[1:] + ["--out", str(tmp_path / "replay"), "--json", "--quiet"]
        assert main(argv) in (0, 1)  # 1: the scalar run's (default) verdict failed; the metrics are compared
        scalar = json.loads(capsys.readouterr().out)
        assert scalar["link"]["down"]["observed"]["lost"] > 0  # the link did drop samples
        for axis in ("roll", "pitch", "yaw"):
            for metric in ("rms_error", "max_abs_error", "rms_u"):
                assert float(row[f"{metric}_{axis}"]) == pytest.approx(scalar["axes"][axis][metric], rel=1e-9, abs=1e-12)
