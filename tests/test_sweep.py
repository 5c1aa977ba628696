"""Sweeps: the grid, the parallel runners (local pool, MAVLink loops, Dask), failures per point, replay.

Every failure a point can have is provoked for real: a controller that diverges, an override that fails
validation, a worker process that exits under its point, a point that never returns, a run longer than its
timeout. Two of them need a point function that misbehaves (``_exit_on_seed_1``, ``_hang_on_seed_1``);
they are top-level here so that the spawned workers can import them (pytest puts ``tests/`` on
``sys.path``, which ``spawn`` hands to its children).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sitl.errors import ScenarioError
from aismc_sitl.sweep import (
    LOSS_RATE_PATH,
    SweepSpec,
    csv_columns,
    expand,
    load_sweep,
    point_overrides,
    replay_argv,
    run_point,
    run_sweep,
)
from aismc_sitl.sweep_cli import SweepProgress, parse_axis

REPO = Path(__file__).resolve().parents[1]
QUICK = REPO / "scenarios" / "examples" / "quick.yaml"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
NOISE = "sensor_noise.angle_std_rad"
DIST = "disturbance.all_axes.constant_nm"


def _grid(**changes) -> SweepSpec:
    """2 x 2 axes x 2 controllers, 1.5 s each; pid completes, the printed AISMC law diverges (t ~ 1.3 s)."""
    fields = dict(
        scenario=str(QUICK),
        axes=((DIST, (0.0, 0.002)), (NOISE, (0.0, 0.001))),
        controllers=("pid", "aismc:printed"),
        transport="inprocess",
        duration_s=1.5,
    )
    fields.update(changes)
    return SweepSpec(**fields)


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "aismc_sitl.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


def _exit_on_seed_1(point):
    """A point function whose seed-1 points kill their worker process (as a segfault would)."""
    if point.seed == 1:
        os._exit(7)
    return run_point(point)


def _hang_on_seed_1(point):
    """A point function whose seed-1 points never return and never check the time."""
    if point.seed == 1:
        time.sleep(600)
    return run_point(point)


# ----------------------------------------------------------------------------------------------
# The grid, without running it


def test_expand_is_the_cartesian_product_in_a_fixed_order():
    spec = _grid(seeds=(3, 4))
    points = expand(spec, "/tmp/x")
    assert len(points) == 2 * 2 * 2 * 2
    assert [p.id for p in points[:3]] == ["p0000", "p0001", "p0002"]
    # controller outermost, then the axes in order, seeds innermost
    first = [(p.controller, dict(p.axis_values)[DIST], dict(p.axis_values)[NOISE], p.seed) for p in points[:5]]
    assert first == [("pid", 0.0, 0.0, 3), ("pid", 0.0, 0.0, 4), ("pid", 0.0, 0.001, 3),
                     ("pid", 0.0, 0.001, 4), ("pid", 0.002, 0.0, 3)]
    assert dict(points[3].overrides) == {"duration_s": 1.5, DIST: 0.0, NOISE: 0.001}
    assert points[0].out_dir == "/tmp/x/points/p0000"
    assert len({p.id for p in points}) == len(points)


def test_scenario_defaults_keep_the_scenarios_controller_and_seed():
    (point,) = expand(SweepSpec(scenario=str(QUICK), transport="inprocess"))
    assert point.controller is None and point.seed is None
    assert point.controller_label == "aismc"
    assert point.timeout_s == 120.0  # max(120, 20 x 5 s)
    assert "--controller" not in replay_argv(point) and "--seed" not in replay_argv(point)


def test_loss_rate_above_zero_also_sets_the_loss_kind():
    ov = point_overrides({"duration_s": 2.0}, [("link.both.latency_s", 0.01), (LOSS_RATE_PATH, 0.05)])
    assert ov == {"duration_s": 2.0, "link.both.latency_s": 0.01, LOSS_RATE_PATH: 0.05,
                  "link.both.loss.kind": "bernoulli"}
    assert point_overrides({}, [(LOSS_RATE_PATH, 0.0)]) == {LOSS_RATE_PATH: 0.0}
    # an explicit kind wins
    assert point_overrides({"link.up.loss.kind": "gilbert_elliott"}, [("link.up.loss.rate", 0.1)]) == {
        "link.up.loss.kind": "gilbert_elliott", "link.up.loss.rate": 0.1}


def test_cli_shorthands_and_axes_parse_into_the_spec(tmp_path):
    from aismc_sitl.cli import build_parser
    from aismc_sitl.sweep_cli import spec_from_args

    args = build_parser().parse_args([
        "sweep", str(QUICK), "--latency-ms", "0", "10", "80", "--loss", "0", "0.2", "--axis",
        "controller.gains.K=[1, 2],[3, 4]", "--axis", "seed=1,2", "--controllers", "aismc", "pid",
        "--seeds", "0", "5", "--transport", "inprocess", "--duration", "2", "--set", "sensor_noise.angle_std_rad=1e-3",
    ])
    spec = spec_from_args(args)
    assert spec.axes == (("link.both.latency_s", (0.0, 0.01, 0.08)), (LOSS_RATE_PATH, (0.0, 0.2)),
                         ("controller.gains.K", ([1, 2], [3, 4])), ("seed", (1, 2)))
    assert spec.controllers == ("aismc", "pid") and spec.seeds == (0, 5)
    assert spec.duration_s == 2.0 and spec.overrides == (("sensor_noise.angle_std_rad", 0.001),)
    assert spec.transport == "inprocess"
    # an axis named like a fixed column gets its own column name
    assert "axis.seed" in csv_columns(spec) and csv_columns(spec).count("seed") == 1
    with pytest.raises(ScenarioError, match="expected PATH=V1,V2"):
        parse_axis("sensor_noise.angle_std_rad")


def test_sweep_file_loads_and_options_replace_its_values(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text(f"scenario: {os.path.relpath(QUICK, tmp_path)}\nlatency_ms: [0, 20]\n"
                 f"axes:\n  {NOISE}: [0.0, 0.001]\ncontrollers: [pid, smc]\nseeds: [1, 2]\n"
                 "transport: inprocess\nworkers: 3\nduration_s: 1.0\nset: {divergence_limit_rad: 1.2}\n")
    spec = load_sweep(f)
    assert Path(spec.scenario).resolve() == QUICK
    assert spec.axes == (("link.both.latency_s", (0.0, 0.02)), (NOISE, (0.0, 0.001)))
    assert spec.controllers == ("pid", "smc") and spec.seeds == (1, 2) and spec.workers == 3
    assert spec.overrides == (("divergence_limit_rad", 1.2),)
    assert load_sweep(f, transport="mavlink", workers=None).transport == "mavlink"
    f.write_text("scenario: x.yaml\ncontroller: [pid]\n")
    with pytest.raises(ScenarioError, match=r"s\.yaml: controller: unknown sweep key"):
        load_sweep(f)
    f.write_text(f"scenario: {QUICK}\nseeds: [1, -2]\n")
    with pytest.raises(ScenarioError, match=r"s\.yaml: seeds\[1\]: expected an integer >= 0"):
        load_sweep(f)


def test_replay_command_round_trips_every_override_value():
    from sitl.scenario import parse_override

    values = {"a.x": 1e-5, "a.y": 1e16, "a.z": 0.1 + 0.2, "a.w": "bernoulli", "a.v": [1, 2.5], "a.u": True,
              "a.t": 3, "a.s": "0.5", "a.r": None}
    point = dataclasses.replace(expand(SweepSpec(scenario=str(QUICK)))[0], overrides=tuple(values.items()))
    argv = shlex.split(shlex.join(replay_argv(point, "/tmp/r")))
    sets = [argv[i + 1] for i, a in enumerate(argv) if a == "--set"]
    assert dict(parse_override(s) for s in sets) == dict(point.overrides)
    assert [type(parse_override(s)[1]) for s in sets] == [type(v) for _, v in point.overrides]


def test_progress_is_one_line_in_place_on_a_terminal_and_sparse_otherwise():
    now = [0.0]

    class Tty(io.StringIO):
        def isatty(self):
            return True

    plain = io.StringIO()
    p = SweepProgress(plain, clock=lambda: now[0])
    for t, done in ((0.0, 0), (1.0, 1), (2.0, 2), (6.5, 3), (7.0, 4)):
        now[0] = t
        p({"completed": done, "diverged": 0, "crashed": 0, "timeout": 0}, 4)
    lines = plain.getvalue().splitlines()
    assert len(lines) == 3 and lines[-1].startswith("sweep [") and "4/4 points" in lines[-1]
    assert "1/4 points" in lines[0] and "3/4 points" in lines[1]  # t = 1 and t = 6.5 (>= 5 s later)
    tty = Tty()
    now[0] = 0.0
    p = SweepProgress(tty, clock=lambda: now[0])
    now[0] = 10.0
    p({"completed": 1, "diverged": 1, "crashed": 1, "timeout": 0}, 6)
    assert tty.getvalue().startswith("\r") and "3/6 points, 1 diverged, 1 failed" in tty.getvalue()
    assert "~10 s left" in tty.getvalue() and "\n" not in tty.getvalue()


# ----------------------------------------------------------------------------------------------
# Running it


@pytest.fixture(scope="module")
def inprocess_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep-inprocess")
    seen = []
    # engine scalar: every point its own run with its run folder (the batched path: tests/test_sweep_batch.py)
    result = run_sweep(_grid(engine="scalar"), out, workers=2,
                       progress=lambda counts, total: seen.append((dict(counts), total)))
    return result, seen


def test_inprocess_grid_writes_every_point(inprocess_sweep):
    result, seen = inprocess_sweep
    rows = _read_csv(result.csv_path)
    assert [r["id"] for r in rows] == [f"p{i:04d}" for i in range(8)]
    assert list(rows[0]) == csv_columns(result.spec)
    by_ctrl = {c: [r for r in rows if r["controller"] == c] for c in ("pid", "aismc:printed")}
    assert all(r["status"] == "completed" and r["reason"] == "" for r in by_ctrl["pid"])
    assert all(r["verdict"] in ("passed", "failed") and r["verdict_reason"] for r in by_ctrl["pid"])
    for r in by_ctrl["pid"]:
        assert 0 < float(r["mean_rms_error"]) < 0.05 and r["diverged"] == "False"
        for axis in ("roll", "pitch", "yaw"):
            assert float(r[f"rms_u_{axis}"]) > 0 and float(r[f"max_abs_error_{axis}"]) >= float(r[f"rms_error_{axis}"])
            assert float(r[f"chatter_rms_hf_{axis}"]) >= 0
        assert (Path(r["out_dir"]) / "timeseries.csv").exists()
        assert json.loads(r["overrides"])[DIST] == float(r[DIST])
    # grid values are in their columns
    assert {(r[DIST], r[NOISE]) for r in by_ctrl["pid"]} == {("0.0", "0.0"), ("0.0", "0.001"), ("0.002", "0.0"),
                                                            ("0.002", "0.001")}
    assert seen[0] == ({"completed": 0, "diverged": 0, "crashed": 0, "timeout": 0}, 8)
    assert seen[-1] == ({"completed": 4, "diverged": 4, "crashed": 0, "timeout": 0}, 8)
    doc = json.loads(result.json_path.read_text())
    assert doc["spec"]["axes"] == {DIST: [0.0, 0.002], NOISE: [0.0, 0.001]} and len(doc["rows"]) == 8


def test_diverging_point_is_recorded_with_its_reason_and_the_sweep_goes_on(inprocess_sweep):
    result, _ = inprocess_sweep
    diverged = [r for r in result.rows if r["controller"] == "aismc:printed"]
    assert len(diverged) == 4
    for r in diverged:
        assert r["status"] == "diverged" and r["diverged"] is True
        assert r["verdict"] == "failed" and "more failed" in r["verdict_reason"]  # the first break, and others
        assert r["reason"].startswith("diverged at t=") and "roll=" in r["reason"]


def test_heatmaps_are_valid_pngs_per_controller(inprocess_sweep):
    pytest.importorskip("matplotlib")
    import matplotlib.image

    result, _ = inprocess_sweep
    names = sorted(p.name for p in result.plots)
    assert names == ["heatmap_diverged_aismc-printed.png", "heatmap_diverged_pid.png",
                     "heatmap_error_aismc-printed.png", "heatmap_error_pid.png"]
    for p in result.plots:
        assert p.read_bytes()[:8] == PNG_SIGNATURE
        h, w, _ = matplotlib.image.imread(p).shape
        assert h > 100 and w > 100


def test_replay_command_reproduces_the_points_time_series_bit_for_bit(inprocess_sweep):
    result, _ = inprocess_sweep
    row = result.row("p0003")  # pid, disturbance 0.002 N m, noise 0.001 rad: every override in use
    argv = shlex.split(row["replay"])
    assert argv[:2] == ["aismc-sitl", "run"] and "--set" in argv
    proc = subprocess.run([sys.executable, "-m", "aismc_sitl.cli", *argv[1:]], capture_output=True, text=True,
                          timeout=60, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    replay = Path(argv[argv.index("--out") + 1]) / "timeseries.csv"
    assert replay.read_bytes() == (Path(row["out_dir"]) / "timeseries.csv").read_bytes()


@pytest.mark.slow
def test_mavlink_grid_with_two_workers_completes_and_replays_bit_for_bit(tmp_path):
    spec = _grid(controllers=("pid", "smc"), transport="mavlink", duration_s=1.0)
    result = run_sweep(spec, tmp_path, workers=2, plots=False)
    assert [r["status"] for r in result.rows] == ["completed"] * 8, [r["reason"] for r in result.rows]
    for r in result.rows:
        assert (Path(r["out_dir"]) / "telemetry.tlog").exists()
        summary = json.loads((Path(r["out_dir"]) / "summary.json").read_text())
        assert summary["transport"] == "mavlink" and summary["pinned"] is True
    row = result.row("p0007")
    argv = shlex.split(row["replay"])
    assert argv[argv.index("--transport") + 1] == "mavlink"
    proc = subprocess.run([sys.executable, "-m", "aismc_sitl.cli", *argv[1:]], capture_output=True, text=True,
                          timeout=120, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    replay = Path(argv[argv.index("--out") + 1]) / "timeseries.csv"
    assert replay.read_bytes() == (Path(row["out_dir"]) / "timeseries.csv").read_bytes()


def test_invalid_override_is_a_crashed_point_with_the_message(tmp_path):
    spec = _grid(axes=((NOISE, (0.0, -1.0)),), controllers=("pid",))
    result = run_sweep(spec, tmp_path, workers=2, plots=False)
    ok, bad = result.rows
    assert ok["status"] == "completed"
    assert bad["status"] == "crashed" and bad["reason"].startswith("bad input: ")
    assert "sensor_noise.angle_std_rad" in bad["reason"] and "set by override" in bad["reason"]
    assert bad["mean_rms_error"] is None and bad["diverged"] is None


def test_invalid_scenario_stops_the_sweep_before_any_point(tmp_path):
    with pytest.raises(ScenarioError, match="duration_s"):
        run_sweep(_grid(duration_s=None, overrides={"duration_s": -1.0}), tmp_path)


@pytest.mark.slow
def test_worker_killed_under_its_point_is_recorded_crashed_and_the_others_complete(tmp_path):
    spec = _grid(axes=(), controllers=("pid",), seeds=(0, 1, 2, 3))
    result = run_sweep(spec, tmp_path, workers=2, plots=False, point_fn=_exit_on_seed_1)
    status = {r["seed"]: r["status"] for r in result.rows}
    assert status == {0: "completed", 1: "crashed", 2: "completed", 3: "completed"}
    reason = result.row("p0001")["reason"]
    assert "worker process died while running this point" in reason and "exit status 7" in reason


@pytest.mark.slow
def test_point_over_its_timeout_is_recorded_timeout(tmp_path):
    # In-process, the run notices its own timeout: a 1 h scenario with 0.5 s allowed.
    spec = _grid(axes=(("duration_s", (1.0, 3600.0)),), controllers=("pid",), duration_s=None,
                 point_timeout_s=0.5)
    t0 = time.monotonic()
    result = run_sweep(spec, tmp_path, workers=2, plots=False)
    assert [r["status"] for r in result.rows] == ["completed", "timeout"]
    assert result.rows[1]["reason"].startswith("no result within 0.5 s of wall time")
    assert time.monotonic() - t0 < 20


@pytest.mark.slow
def test_hung_point_is_stopped_from_outside_and_the_others_complete(tmp_path):
    spec = _grid(axes=(), controllers=("pid",), seeds=(0, 1, 2), point_timeout_s=0.5)
    result = run_sweep(spec, tmp_path, workers=2, plots=False, point_fn=_hang_on_seed_1)
    status = {r["seed"]: r["status"] for r in result.rows}
    assert status == {0: "completed", 1: "timeout", 2: "completed"}
    assert "the worker running it was stopped" in result.row("p0001")["reason"]


@pytest.mark.slow
def test_dask_scheduler_runs_the_sweep(tmp_path):
    distributed = pytest.importorskip("distributed", reason="the cluster extra (distributed) is not installed")
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None) as cluster:
        out = tmp_path / "dask"
        proc = cli("sweep", str(QUICK), "--axis", f"{NOISE}=0,0.001", "--controllers", "pid", "smc",
                   "--transport", "inprocess", "--duration", "1", "--scheduler", cluster.scheduler_address,
                   "--out", str(out), "--no-plots")
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert f"on {cluster.scheduler_address}" in proc.stdout
    rows = _read_csv(out / "sweep.csv")
    assert len(rows) == 4 and all(r["status"] == "completed" for r in rows)
    hosts_pids = {json.loads((Path(r["out_dir"]) / "point.json").read_text())["pid"] for r in rows}
    assert os.getpid() not in hosts_pids


def test_cli_runs_a_sweep_file_with_options_over_it(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text(f"scenario: {QUICK}\naxes:\n  {NOISE}: [0.0, 0.001]\ncontrollers: [pid]\n"
                 "transport: mavlink\nduration_s: 1.0\n")
    proc = cli("sweep", "--sweep", str(f), "--transport", "inprocess", "--seeds", "4", "--out", str(tmp_path / "o"),
               "--no-plots")
    assert proc.returncode == 0, proc.stderr
    rows = _read_csv(tmp_path / "o" / "sweep.csv")
    assert [(r[NOISE], r["seed"], r["transport"], r["status"]) for r in rows] == [
        ("0.0", "4", "inprocess", "completed"), ("0.001", "4", "inprocess", "completed")]


def test_missing_cluster_extra_is_named(tmp_path):
    code = ("import sys; sys.modules['distributed'] = None; from aismc_sitl.cli import main; "
            f"sys.exit(main(['sweep', {str(QUICK)!r}, '--transport', 'inprocess', '--scheduler', 'tcp://127.0.0.1:1', "
            f"'--out', {str(tmp_path)!r}, '--quiet']))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert proc.returncode == 2
    assert "needs the cluster extra: pip install 'aismc-sitl[cluster]'" in proc.stderr


def test_cli_exit_codes(tmp_path):
    proc = cli("sweep", str(QUICK), "--axis", f"{NOISE}=0,-1", "--controllers", "pid", "--transport", "inprocess",
               "--duration", "1", "--workers", "1", "--out", str(tmp_path / "a"), "--no-plots")
    assert proc.returncode == 1, proc.stderr  # one point crashed (bad input)
    assert "1 completed, 0 diverged, 1 crashed" in proc.stdout
    proc = cli("sweep", str(QUICK), "--seeds", "-1", "--out", str(tmp_path / "b"))
    assert proc.returncode == 2 and "seeds[0]: expected an integer >= 0" in proc.stderr
