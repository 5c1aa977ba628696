"""The MAVLink SITL loop end to end: two real processes talking MAVLink 2 over UDP loopback.

Equivalence bound (derived; asserted below). Over the wire the controller sees each measured value
rounded to float32 and the flight model applies each rotor command rounded to float32. Rounding to
nearest float32 moves a value x by at most 2^-24 |x| (half an ulp, relative), so per sample the
controller's input carries an error e_m <= 2^-24 max|x| (angles <= 0.5 rad, rates <= 1 rad/s here: at most
6e-8) and the rotor command one of 2^-25 of full scale (8000 rpm: 2.4e-4 rpm, i.e. < 3e-7 N m of torque).
That is measurement and actuator noise; a stable loop with continuous control passes it to the state
with a gain of order one (its complementary sensitivity), while the torque noise, integrated over one
period, moves the angle by < 3e-7 * dt^2 / (2 J) = 2e-11 rad per step. We allow 20 x 2^-24 x max|x|:
a sensitivity peak of 20 over the whole run. The corrected law with pure sign switching (preset
``paper``) is excluded from this bound: a relay amplifies any perturbation to its own limit-cycle
amplitude, so the paper preset is checked for bit-exact equality with the in-process loop run through the
same float32 rounding (``wire_rounding=True``), which every controller must also meet.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from aismc_sitl import ExitStatus, run_scenario
from sitl.runner import read_timeseries, resolve_spec, run_inprocess

# slow: starts processes or runs long simulations; `pytest -m "not slow"` is the quick development run
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
QUICK = REPO / "scenarios" / "examples" / "quick.yaml"
S2 = REPO / "scenarios" / "paper" / "scenario2-disturbance-uncertainty.yaml"
F32_HALF_ULP = 2.0**-24


@pytest.fixture(scope="module")
def s2_specs():
    return {c: resolve_spec(S2, c, None, {"duration_s": 6.0}) for c in ("aismc", "aismc:robust", "pid", "smc")}


@pytest.mark.parametrize("controller", ["aismc", "aismc:robust", "pid", "smc"])
def test_lockstep_equals_inprocess_through_the_same_rounding(tmp_path, s2_specs, controller):
    spec = s2_specs[controller]
    mav = run_scenario(spec, transport="mavlink", out_dir=tmp_path)
    ref = run_inprocess(spec, wire_rounding=True)
    assert mav.status is ExitStatus.COMPLETED, mav.summary.get("failure")
    for col in ref.columns:
        np.testing.assert_array_equal(mav.data[col], ref.data[col], err_msg=col)
    assert np.all(mav.data["cmd_age_s"] == 0.0)


@pytest.mark.parametrize("controller", ["aismc:robust", "pid", "smc"])
def test_lockstep_trajectory_within_float32_bound_of_inprocess(tmp_path, s2_specs, controller):
    spec = s2_specs[controller]
    mav = run_scenario(spec, transport="mavlink", out_dir=tmp_path)
    plain = run_inprocess(spec)
    for axis, rate in (("roll", "p"), ("pitch", "q"), ("yaw", "r")):
        scale = max(np.max(np.abs(plain.data[axis])), np.max(np.abs(plain.data[rate])), 1.0)
        bound = 20 * F32_HALF_ULP * scale
        diff = np.max(np.abs(mav.data[axis] - plain.data[axis]))
        assert diff <= bound, (axis, diff, bound)


def test_two_lockstep_runs_write_identical_timeseries(tmp_path):
    noisy = REPO / "scenarios" / "examples" / "noisy-hover-300s.yaml"
    for name in ("a", "b"):
        run_scenario(noisy, overrides={"duration_s": 3.0}, transport="mavlink", out_dir=tmp_path / name)
    a = (tmp_path / "a" / "timeseries.csv").read_bytes()
    b = (tmp_path / "b" / "timeseries.csv").read_bytes()
    assert a == b


def test_outputs_and_tlog_readable_by_mavlogdump(tmp_path):
    result = run_scenario(QUICK, transport="mavlink", out_dir=tmp_path, overrides={"duration_s": 2.0})
    steps = len(result.data["t"])
    assert steps == 200
    header = (tmp_path / "timeseries.csv").read_text().splitlines()[0].split(",")
    for col in ("t", "roll", "u_roll", "w1", "cmd_age_s", "theta0_roll"):
        assert col in header
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["transport"] == "mavlink" and summary["status"] == "completed"
    dump = subprocess.run(
        [sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types", "ATTITUDE", str(tmp_path / "telemetry.tlog")],
        capture_output=True, text=True, timeout=60,
    )
    assert dump.returncode == 0, dump.stderr
    attitude_lines = [line for line in dump.stdout.splitlines() if "ATTITUDE" in line]
    assert len(attitude_lines) == steps


def test_cli_run_through_mavlink(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "aismc_sitl.cli", "run", str(QUICK), "--transport", "mavlink", "--out", str(tmp_path),
         "--set", "duration_s=1.0", "--quiet"],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert len(read_timeseries(tmp_path / "timeseries.csv")["t"]) == 100


def test_killed_companion_is_reported_and_logs_kept(tmp_path):
    """Kill the companion mid-run: the flight model falls back to its stale policy and finishes, the launcher
    reports the death (which child, its exit status) with a non-zero exit, and the logs are readable."""
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "aismc_sitl.cli", "run", str(QUICK), "--transport", "mavlink", "--clock", "realtime",
         "--out", str(out), "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    # Wait until the loop is under way (the companion has flushed answered samples), then kill it.
    deadline = time.monotonic() + 30
    rows = 0
    while rows < 20 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.1)
        csv = out / "companion.csv"
        rows = len(csv.read_text().splitlines()) if csv.exists() else 0
    assert rows >= 20, "the loop never got going"
    pids = {c["name"]: c["pid"] for c in json.loads((out / "processes.json").read_text())["children"]}
    os.kill(pids["companion"], signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 1, (stdout, stderr)
    assert "companion" in stderr and "signal 9" in stderr
    data = read_timeseries(out / "timeseries.csv")
    assert len(data["t"]) == 500
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    assert any(e["event"] == "stale" for e in events)
    assert np.isfinite(data["roll"]).all()
    killed_at = data["t"][data["stale_state"] == 0][-1]  # the last step the flight model called fresh
    assert 0.1 < killed_at < 4.9
    assert np.all(data["stale_state"][data["t"] > killed_at + 0.2] != 0)


def _children_of(out: Path) -> list[int]:
    """The launcher's children (``processes.json``) that still exist."""
    alive = []
    for child in json.loads((out / "processes.json").read_text())["children"]:
        try:
            os.kill(child["pid"], 0)
        except ProcessLookupError:
            continue
        alive.append(child["pid"])
    return alive


def _default_sigint() -> None:
    """SIGINT at its default in the launcher-to-be, as in a terminal's foreground job: a test run started in
    the background by a shell without job control inherits SIGINT ignored, which the launcher leaves so."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_stops_both_children_and_keeps_the_logs(tmp_path):
    """Ctrl-C at a terminal sends SIGINT to the whole foreground process group: launcher and children."""
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "aismc_sitl.cli", "run", str(QUICK), "--transport", "mavlink", "--clock", "realtime",
         "--out", str(out), "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        preexec_fn=_default_sigint,
    )
    deadline = time.monotonic() + 30
    rows = 0
    while rows < 60 and time.monotonic() < deadline:  # the loop is under way and has flushed
        time.sleep(0.1)
        csv = out / "vehicle.csv"
        rows = len(csv.read_text().splitlines()) if csv.exists() else 0
    os.killpg(proc.pid, signal.SIGINT)
    _, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 130, stderr
    assert "interrupted" in stderr
    assert json.loads((out / "summary.json").read_text())["status"] == "stopped"
    assert _children_of(out) == []
    data = read_timeseries(out / "timeseries.csv")
    assert 50 < len(data["t"]) < 500
    assert np.isfinite(data["roll"]).all()


def test_unreachable_endpoint_is_a_clear_error_in_bounded_time(tmp_path):
    from aismc_sitl.launcher import free_udp_port

    port = free_udp_port()  # nothing listens on this TCP port either (checked below)
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "aismc_sitl.cli", "companion", "--connect", f"tcp:127.0.0.1:{port}", "--heartbeat-timeout", "2"],
        capture_output=True, text=True, timeout=60,
    )
    elapsed = time.monotonic() - t0
    assert proc.returncode == 2, proc.stderr
    assert f"tcp:127.0.0.1:{port}" in proc.stderr and "Traceback" not in proc.stderr
    assert elapsed < 15.0


def test_an_uncommanded_flight_model_makes_a_run_that_never_passes(tmp_path):
    """Issue 13: the flight model's ``uncommanded`` (no command accepted) is the launcher's status too, and
    the summary says ``passed: false`` whatever the criteria's numbers are (a hover near the reference can
    meet them)."""
    import socket

    from aismc_sitl.launcher import merge_logs
    from aismc_sitl.flight_model import ServerOptions, serve

    spec = resolve_spec(QUICK, None, None, {"duration_s": 1})
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:
        sink.bind(("127.0.0.1", 0))
        serve(spec, ServerOptions(f"udpout:127.0.0.1:{sink.getsockname()[1]}", clock="freerun", wait_peer_s=0.0,
                                  out_dir=tmp_path))
    result = merge_logs(spec, tmp_path)
    assert result.status is ExitStatus.UNCOMMANDED and result.diverged
    assert result.summary["status"] == "uncommanded" and result.summary["passed"] is False
    assert "none of the 0 rotor commands" in result.message
