"""Faults survived, nothing lost: the realtime MAVLink loop under process faults, with real processes and sockets.

Each fault is injected from outside, as an operator or the kernel would: signals to the launcher's children by
the pids of ``processes.json`` (or ``on_started``), signals to the launcher itself, and a flood of ATTITUDE
datagrams from a rogue socket of this test process aimed at the companion's real socket. Nothing is mocked.

What every fault run is held to:

* the flight model's stale-command policy engages within its timeout: at most ``stale_timeout_s`` + one step
  of sim time after the step at which the last command arrived, and (mapped to wall time through the
  flight model's own telemetry.tlog) that soon after the fault;
* the loop recovers when the peer returns (the frozen companion): ``stale_state`` back to 0 at the first
  sample after SIGCONT, the tracking error back under ``RECOVERED_ERROR_RAD`` (4 x the largest error of a
  clean realtime run of the same scenario, 0.008 rad) within a second;
* the launcher names what died and how (the child's name and its signal, in the error and in the summary's
  ``failure``) and exits non-zero (the command line's 1, or ``ChildFailed`` from the API);
* no process is left behind (every pid of ``processes.json`` gone; a zombie counts as gone);
* nothing is lost: every log of a killed process is whole up to its last newline, reaches at least
  ``FLUSH_GAP_S`` before the kill (logs are flushed about once a wall second), and every tlog parses to its
  last complete frame with pymavlink; a killed launcher's run is merged afterwards by ``aismc-sitl merge``;
* SIGINT and SIGTERM to the launcher, before the children are ready, early or late in the run, stop it
  cleanly: exit 128 + signal, every child stopped within its grace, logs closed and valid, ``stopped`` and why.

A command answering an old sample (a companion back from a long freeze) is refused as too old, never
applied as fresh (``--max-command-age``).

Times here are wall seconds unless named sim time; realtime runs take their duration in wall time, so the
scenarios are short (quick.yaml, 100 Hz, cut to a few seconds). The bounds allow for a machine shared with
other work: a child descheduled for 100+ ms now and then (seen while a soak test and benchmarks ran on the
same two cores) shows as a short stale episode of its own; the assertions tell such a stall from a fault's
effect instead of requiring a quiet machine.
"""

from __future__ import annotations

import inspect
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")  # the loop speaks MAVLink 2: pymavlink picks its dialect from this at import
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as ml  # noqa: E402

from aismc_sitl import run_scenario  # noqa: E402
from aismc_sitl.children import Child  # noqa: E402
from aismc_sitl.launcher import ChildFailed, _read_optional  # noqa: E402
from sitl.runner import read_timeseries  # noqa: E402

# slow: starts processes or runs long simulations; `pytest -m "not slow"` is the quick development run
pytestmark = [pytest.mark.slow, pytest.mark.skipif(not sys.platform.startswith("linux"), reason="signals, /proc and PR_SET_PDEATHSIG: Linux")]

REPO = Path(__file__).resolve().parents[1]
QUICK = REPO / "scenarios" / "examples" / "quick.yaml"
PERIOD_S = 0.01  # quick.yaml: 100 Hz
STALE_TIMEOUT_S = 0.1  # the launcher's default
STALE_BOUND_S = STALE_TIMEOUT_S + PERIOD_S  # the policy engages at most this long after the last command arrived
WALL_SLACK_S = 0.25  # sim time mapped to wall time through the tlog: pacing, scheduling on 2 loaded cores
_SIGTERM_GRACE_S = inspect.signature(Child.stop).parameters["grace_s"].default  # then a child is SIGKILLed
FLUSH_GAP_S = 1.0 + 0.3  # flushed about once a wall second; 0.3 s of slack for a loaded machine
CLEAN_ERROR_RAD = 0.008  # the largest tracking error of a clean realtime run of quick.yaml (measured: 0.0079)
RECOVERED_ERROR_RAD = 0.03  # back under this after a fault: 4 x a clean run, a sixth of the 2 s freeze's peak
STALE = 1, 2, 3  # stale_state codes hold, hover, cut (4 is waiting: no command yet)


# ------------------------------------------------------------------------------------------------ helpers


def _launch(out: Path, duration_s: float, *sets: str) -> subprocess.Popen:
    """``aismc-sitl run`` of quick.yaml through the realtime MAVLink loop, in a session of its own."""
    argv = [sys.executable, "-m", "aismc_sitl.cli", "run", str(QUICK), "--transport", "mavlink", "--clock", "realtime",
            "--out", str(out), "--quiet", "--set", f"duration_s={duration_s}"]
    for s in sets:
        argv += ["--set", s]
    return subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=_default_sigint)


def _default_sigint() -> None:
    """In the launcher-to-be: SIGINT at its default, as at a terminal. A test run started in the background by
    a shell without job control inherits SIGINT ignored, and an ignored SIGINT is rightly left ignored."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _wait_for(what, proc: subprocess.Popen | None, timeout_s: float = 30.0, poll_s: float = 0.02) -> None:
    deadline = time.monotonic() + timeout_s
    while not what():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the launcher ended (rc {proc.returncode}) first: {proc.stderr.read()[-2000:]}")
        if time.monotonic() > deadline:
            raise AssertionError("timed out waiting for the run")
        time.sleep(poll_s)


def _lines(path: Path) -> int:
    try:
        return path.read_bytes().count(b"\n")
    except FileNotFoundError:
        return 0


def _wait_rows(out: Path, name: str, rows: int, proc: subprocess.Popen | None) -> None:
    """Until ``name`` has ``rows`` data rows flushed (the loop is under way)."""
    _wait_for(lambda: _lines(out / name) > rows, proc)


def _wait_first_flush(out: Path, proc: subprocess.Popen) -> None:
    """Until both children have flushed their CSV once: about 1 s of sim time into the run."""
    _wait_rows(out, "vehicle.csv", 50, proc)
    _wait_rows(out, "companion.csv", 50, proc)


def _pids(out: Path) -> dict[str, int]:
    return {c["name"]: c["pid"] for c in json.loads((out / "processes.json").read_text())["children"]}


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie still answers kill(0): it has ended for our purpose
        return Path(f"/proc/{pid}/stat").read_text().rsplit(") ", 1)[1][0] != "Z"
    except (OSError, IndexError):
        return False


def _assert_none_left(out: Path, timeout_s: float = 0.5) -> None:
    """Every child of ``processes.json`` has ended: at once once the launcher has returned (it waits for each
    child it stops); within ``timeout_s`` of a killed launcher (its children are stopping on their SIGTERM)."""
    pids = _pids(out)
    deadline = time.monotonic() + timeout_s
    while any(_alive(p) for p in pids.values()) and time.monotonic() < deadline:
        time.sleep(0.05)
    left = {n: p for n, p in pids.items() if _alive(p)}
    assert not left, f"left behind: {left}"


def _whole_csv(path: Path) -> tuple[list[str], np.ndarray, bool]:
    """A CSV log read strictly up to its last newline: (header, rows, whether the file ends on a newline).

    Every whole line must parse, with the header's number of fields: only the text after the last newline
    (what a kill can cut) may be incomplete."""
    text = path.read_text(encoding="ascii")
    whole = text.split("\n")[:-1]
    assert whole, f"{path.name}: not even a whole header line"
    header = whole[0].split(",")
    rows = []
    for i, line in enumerate(whole[1:], start=2):
        fields = line.split(",")
        assert len(fields) == len(header), f"{path.name} line {i}: {len(fields)} fields, header has {len(header)}"
        rows.append([float(v) for v in fields])  # ValueError: a broken whole line
    return header, np.array(rows, dtype=float).reshape(len(rows), len(header)), text.endswith("\n")


def _column(path: Path, name: str) -> np.ndarray:
    header, rows, _ = _whole_csv(path)
    return rows[:, header.index(name)]


def _tlog(path: Path) -> tuple[Counter, list[float], list[tuple[float, int]]]:
    """Every frame of a tlog through pymavlink (``recv_match`` until None): the count per type, the time
    stamps (wall s in realtime) and (stamp, time_boot_ms) of each ATTITUDE."""
    conn = mavutil.mavlink_connection(str(path))
    counts: Counter = Counter()
    stamps: list[float] = []
    attitude: list[tuple[float, int]] = []
    try:
        while True:
            msg = conn.recv_match()
            if msg is None:
                break
            kind = msg.get_type()
            counts[kind] += 1
            stamps.append(msg._timestamp)
            if kind == "ATTITUDE":
                attitude.append((msg._timestamp, msg.time_boot_ms))
    finally:
        conn.close()
    assert counts.get("BAD_DATA", 0) <= 1, f"{path.name}: {counts}"  # at most the frame a kill cut short
    return counts, stamps, attitude


def _sim_to_wall(out: Path) -> float:
    """The wall time (time.time()) of sim time 0: the flight model's tlog stamps each ATTITUDE when it is sent."""
    _, _, attitude = _tlog(out / "telemetry.tlog")
    assert len(attitude) >= 50
    return float(np.median([stamp - ms / 1000.0 for stamp, ms in attitude]))


def _stale_onset(vehicle: Path, after_s: float = 0.0) -> tuple[float, float]:
    """(sim time of the step at which the last command before the first stale step at or after ``after_s``
    arrived, of that stale step).

    The arrival is the step at which ``cmd_time_s`` (the sample the command in effect answers) last changed."""
    header, rows, _ = _whole_csv(vehicle)
    col = {n: rows[:, i] for i, n in enumerate(header)}
    t, state, cmd_t = col["t"], col["stale_state"], col["cmd_time_s"]
    stale = np.flatnonzero(np.isin(state, STALE) & (t >= after_s))
    assert len(stale), "the stale policy never engaged"
    k = int(stale[0])
    assert state[k - 1] == 0, "the step before the first stale step was not fresh"
    changed = np.flatnonzero(cmd_t[1 : k + 1] != cmd_t[:k]) + 1
    arrival = int(changed[-1]) if len(changed) else 0
    return float(t[arrival]), float(t[k])


def _error(data: dict[str, np.ndarray]) -> np.ndarray:
    """Per step: the largest tracking error over the three axes (rad)."""
    return np.max(np.abs(np.stack([data[a] - data[f"{a}_ref"] for a in ("roll", "pitch", "yaw")])), axis=0)


def _assert_stale_engaged(out: Path, fault_wall: float) -> tuple[float, float, float]:
    """The policy engaged within its timeout of the last command, and that soon after the fault; (delay
    after the last command, delay after the fault, sim time of the first stale step), in sim time."""
    fault_sim = fault_wall - _sim_to_wall(out)
    after_s = fault_sim - WALL_SLACK_S  # a scheduling stall long before the fault is not its doing
    arrived, onset = _stale_onset(out / "vehicle.csv", after_s)
    delay = onset - arrived
    assert delay <= STALE_BOUND_S + 1e-9, (arrived, onset)
    after_fault = onset - fault_sim
    assert STALE_TIMEOUT_S - WALL_SLACK_S <= after_fault <= STALE_BOUND_S + WALL_SLACK_S, (fault_sim, onset)
    stale_events = [e for e in _events(out) if e["event"] == "stale" and e["t_s"] >= after_s]
    assert stale_events and stale_events[0]["t_s"] == pytest.approx(onset)
    assert stale_events[0]["detail"]["since_command_s"] <= STALE_BOUND_S + 1e-9
    return delay, after_fault, onset


def _events(out: Path) -> list[dict]:
    text = (out / "events.jsonl").read_text()
    return [json.loads(line) for line in text.split("\n")[:-1]]  # whole lines only, each one valid JSON


def _assert_log_reaches(path: Path, kill_wall: float, sim0_wall: float, *, time_col: str = "t") -> float:
    """A killed process's CSV: whole to its last line, reaching within FLUSH_GAP_S of the kill; its last t."""
    t = _column(path, time_col)
    assert len(t) and np.all(np.diff(t) > 0)
    last_wall = sim0_wall + float(t[-1])
    assert last_wall >= kill_wall - FLUSH_GAP_S, (path.name, kill_wall - last_wall)
    return kill_wall - last_wall


def _assert_tlog_reaches(path: Path, kill_wall: float) -> float:
    """A tlog, parsed by pymavlink to its last complete frame: in order, reaching within FLUSH_GAP_S of the kill,
    and as full as the loop makes it over the time it spans: per step an ATTITUDE and its ATTITUDE_QUATERNION
    (80 % of the steps, for the steps at its two ends), and as many commands as the companion logged answers to
    the samples in that span (80 %: how many it answers depends on how soon it gets a CPU, which this does not
    assert); how long before the kill it ends."""
    counts, stamps, attitude = _tlog(path)
    assert np.all(np.diff(stamps) >= -1e-3)  # in the order written
    assert stamps[-1] >= kill_wall - FLUSH_GAP_S, (path.name, kill_wall - stamps[-1])
    steps = (stamps[-1] - stamps[0]) / PERIOD_S
    assert steps >= 50 and counts["ATTITUDE"] >= 0.8 * steps, (path.name, steps, counts)
    assert counts["ATTITUDE_QUATERNION"] >= 0.8 * steps, counts
    answers = _column(path.parent / "companion.csv", "t")
    first_s, last_s = attitude[0][1] / 1000.0, attitude[-1][1] / 1000.0
    in_span = int(np.count_nonzero((answers >= first_s) & (answers <= last_s)))
    assert in_span >= 1 and counts["SET_ACTUATOR_CONTROL_TARGET"] >= 0.8 * in_span - 2, (path.name, in_span, counts)
    return kill_wall - stamps[-1]


def _figures(**values) -> None:
    """Measured figures, for the record (shown with ``pytest -s`` or ``-rA``)."""
    print("figures: " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in values.items()))


# ------------------------------------------------------------------------------------------------ 1. the fault matrix


def test_killed_companion_engages_the_stale_policy_and_is_reported(tmp_path):
    """(a) SIGKILL the companion: hover policy within its timeout, then to the end; the launcher names the
    companion and SIGKILL, exits 1; the companion's own logs are whole and reach to about a second before."""
    out = tmp_path / "run"
    proc = _launch(out, 3.0)
    _wait_first_flush(out, proc)
    pids = _pids(out)
    kill_wall = time.time()
    os.kill(pids["companion"], signal.SIGKILL)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 1, stderr
    assert "companion" in stderr and "SIGKILL" in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert "companion" in summary["failure"] and "SIGKILL" in summary["failure"]
    assert summary["children"]["companion"] == -signal.SIGKILL
    _assert_none_left(out)

    delay, after_kill, onset = _assert_stale_engaged(out, kill_wall)
    data = read_timeseries(out / "timeseries.csv")
    assert len(data["t"]) == 300 and np.isfinite(data["roll"]).all()
    assert np.all(np.isin(data["stale_state"][data["t"] >= onset], STALE))  # never fresh again: nobody answers

    # Nothing lost: the killed companion's CSV and tlog, up to their last flush.
    sim0 = _sim_to_wall(out)
    csv_gap = _assert_log_reaches(out / "companion.csv", kill_wall, sim0)
    tlog_gap = _assert_tlog_reaches(out / "companion.tlog", kill_wall)
    assert not (out / "companion_summary.json").exists()  # it had no chance to write one: the summary says why
    _figures(stale_delay_after_last_command_s=delay, stale_after_kill_s=after_kill,
             companion_csv_gap_s=csv_gap, companion_tlog_gap_s=tlog_gap)


def test_frozen_companion_stale_then_recovers(tmp_path):
    """(b) SIGSTOP the companion for 2 s, then SIGCONT: stale within its timeout, fresh again at once after
    SIGCONT (the backlog read in one go, only its newest sample answered), tracking error back under the bound;
    nothing died, so the run succeeds. (2 s of samples fit the companion's socket buffer at Linux's defaults;
    a longer freeze does not, and then the companion answers an old sample: refused as too old, see
    test_an_old_command_is_never_applied_as_fresh.)"""
    out = tmp_path / "run"
    # Only the default verdict (held attitude): quick.yaml's "answers-commands" check rightly fails when the
    # 2 s freeze lands on a commanded step, which depends on the wall clock; this test is about the loop.
    proc = _launch(out, 5.0, "criteria.checks=[]")
    _wait_first_flush(out, proc)
    pid = _pids(out)["companion"]
    stop_wall = time.time()
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(2.0)
    finally:
        cont_wall = time.time()
        os.kill(pid, signal.SIGCONT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and "failure" not in summary
    _assert_none_left(out)

    delay, after_stop, onset = _assert_stale_engaged(out, stop_wall)
    cont_sim = cont_wall - _sim_to_wall(out)
    data = read_timeseries(out / "timeseries.csv")
    t, state = data["t"], data["stale_state"]
    # stale for as long as it was frozen (up to the slack of mapping the wall time of SIGCONT to sim time)
    assert np.all(np.isin(state[(t >= onset) & (t < cont_sim - WALL_SLACK_S)], STALE))
    k = int(np.flatnonzero((t > onset) & (state == 0))[0])  # the first fresh step after SIGCONT
    fresh_after = float(t[k]) - cont_sim
    assert -WALL_SLACK_S <= fresh_after <= 0.1, fresh_after  # the first sample after SIGCONT is answered at once
    assert data["cmd_age_s"][k] <= 2 * PERIOD_S + 1e-9  # answering a sample of now, not the backlog's oldest
    # and fresh from then on as much as before the freeze (scheduling stalls of this machine aside)
    before = (t > 0.5) & (t < onset - STALE_TIMEOUT_S)
    assert np.mean(state[k:] == 0) >= np.mean(state[before] == 0) - 0.1
    frozen_s = cont_wall - stop_wall  # as measured here; the stale time follows it, not a fixed 2 s
    stale_s = sum(json.loads((out / "vehicle_summary.json").read_text())["stale_time_s"][s] for s in ("hold", "hover", "cut"))
    assert frozen_s - STALE_BOUND_S - WALL_SLACK_S <= stale_s <= frozen_s + 2 * WALL_SLACK_S, (stale_s, frozen_s)
    link = json.loads((out / "companion_summary.json").read_text())["link"]
    # the samples queued while frozen: skipped, only the newest answered
    assert link["skipped_not_newest"] >= 0.75 * frozen_s / PERIOD_S, (link["skipped_not_newest"], frozen_s)

    err = _error(data)
    peak = float(err[(t >= onset) & (t <= t[k])].max())
    assert peak > 3 * RECOVERED_ERROR_RAD  # the freeze did hurt (else the bound below proves nothing)
    settled = np.flatnonzero((t > t[k]) & (err <= RECOVERED_ERROR_RAD))
    assert len(settled)
    settle_s = float(t[settled[0]] - t[k])
    assert settle_s <= 1.0, settle_s  # back under the bound within a second of the first fresh command ...
    end = t >= t[-1] - 0.5
    assert err[end].max() <= RECOVERED_ERROR_RAD  # ... and under it at the end of the run
    _figures(stale_delay_after_last_command_s=delay, stale_after_sigstop_s=after_stop, fresh_after_sigcont_s=fresh_after,
             peak_error_rad=peak, settle_under_bound_s=settle_s, error_max_after_settling_rad=float(err[settled[0]:].max()), error_max_last_half_second_rad=float(err[end].max()),
             stale_s=stale_s, skipped_not_newest=link["skipped_not_newest"])


MAX_AGE_S = 0.2


def test_an_old_command_is_never_applied_as_fresh(tmp_path):
    """Drive ``aismc-sitl sim`` (realtime, ``--max-command-age 0.2``) from this test as its companion: answer
    every sample for 0.5 s, then send one command answering the sample of t = 0.1 s and nothing more. It is
    refused as too old, and no step applies as fresh a command older than the limit (+ one step). Met in the
    loop: a companion frozen longer than its socket buffer holds (Linux's default 208 KiB: about 2.5 s of
    100 Hz samples; the kernel drops the newest) answers on SIGCONT the newest sample it finds, seconds old."""
    from aismc_sitl.launcher import free_udp_port

    out = tmp_path / "run"
    port = free_udp_port()
    sim = subprocess.Popen([sys.executable, "-m", "aismc_sitl.cli", "sim", str(QUICK), "--connect", f"udpin:127.0.0.1:{port}",
                            "--clock", "realtime", "--set", "duration_s=1.0", "--out", str(out),
                            "--max-command-age", repr(MAX_AGE_S)],
                           cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    peer = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=191)
    try:
        even = [0.5, 0.5, 0.5, 0.5, 0.0, 0.0, 0.0, 0.0]  # equal rotors: no torque, the attitude stays put
        deadline = time.monotonic() + 20.0
        sent_old = False
        next_hb = 0.0
        while sim.poll() is None and time.monotonic() < deadline and not sent_old:
            if time.monotonic() >= next_hb:
                peer.mav.heartbeat_send(ml.MAV_TYPE_ONBOARD_CONTROLLER, ml.MAV_AUTOPILOT_INVALID, 0, 0, ml.MAV_STATE_ACTIVE)
                next_hb = time.monotonic() + 0.1
            msg = peer.recv_match(type="ATTITUDE", blocking=True, timeout=0.05)
            if msg is None:
                continue
            if msg.time_boot_ms < 500:
                peer.mav.set_actuator_control_target_send(msg.time_boot_ms * 1000, 0, 1, 1, even)
            else:
                peer.mav.set_actuator_control_target_send(100 * 1000, 0, 1, 1, even)  # answers t = 0.1 s
                sent_old = True
        assert sent_old
        _, stderr = sim.communicate(timeout=30)
    finally:
        peer.close()
        if sim.poll() is None:
            sim.kill()
            sim.wait()
    assert sim.returncode == 0, stderr
    state, age, t = (_column(out / "vehicle.csv", c) for c in ("stale_state", "cmd_age_s", "t"))
    old = (state == 0) & (age > MAX_AGE_S + PERIOD_S + 1e-9)
    assert not old.any(), [(round(float(a), 3), round(float(b), 3)) for a, b in zip(t[old], age[old])]
    refused = json.loads((out / "vehicle_summary.json").read_text())["commands"]["refused"]
    assert refused["too_old"] == 1, refused


def test_killed_relay_is_reported_by_the_api(tmp_path):
    """(c) SIGKILL the relay of a non-ideal link, through the Python API: ``ChildFailed`` names the relay and
    its signal, the commands stop reaching the vehicle (stale within its timeout), and relay.tlog is whole."""
    out = tmp_path / "run"
    killed: dict[str, float] = {}

    def on_started(pids: dict[str, int]) -> None:
        assert set(pids) == {"relay", "flight model", "companion"}

        def kill() -> None:
            killed["wall"] = time.time()
            os.kill(pids["relay"], signal.SIGKILL)

        threading.Timer(1.0, kill).start()

    with pytest.raises(ChildFailed) as info:
        run_scenario(QUICK, transport="mavlink", clock="realtime", out_dir=out, on_started=on_started,
                     overrides={"duration_s": 3.0, "link.both.latency_s": 0.01})
    exc = info.value
    assert "relay" in str(exc) and "SIGKILL" in str(exc)
    assert exc.returncodes["relay"] == -signal.SIGKILL
    assert exc.result is not None and "relay" in exc.result.summary["failure"]
    assert json.loads((out / "summary.json").read_text())["failure"] == exc.result.summary["failure"]
    _assert_none_left(out)

    delay, after_kill, _ = _assert_stale_engaged(out, killed["wall"])
    assert len(read_timeseries(out / "timeseries.csv")["t"]) == 300
    # Nothing lost: what the relay forwarded, up to its last flush.
    gap = _assert_tlog_reaches(out / "relay.tlog", killed["wall"])
    assert not (out / "relay_summary.json").exists()
    _figures(stale_delay_after_last_command_s=delay, stale_after_kill_s=after_kill, relay_tlog_gap_s=gap)


def test_killed_flight_model_is_reported_and_its_logs_are_whole(tmp_path):
    """(d) SIGKILL the flight model: the launcher names it and SIGKILL, exits 1, stops the companion; the
    flight model's CSV, events and tlog are whole up to its last flush; the summary says the run was cut short."""
    out = tmp_path / "run"
    proc = _launch(out, 3.0)
    _wait_first_flush(out, proc)
    _wait_for(lambda: (out / "vehicle_summary.json").exists(), proc)  # written right after the CSV's flush
    pids = _pids(out)
    kill_wall = time.time()
    os.kill(pids["flight model"], signal.SIGKILL)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 1, stderr
    assert "flight model" in stderr and "SIGKILL" in stderr
    _assert_none_left(out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "stopped"
    assert "flight model" in summary["failure"] and "SIGKILL" in summary["failure"]
    assert "without its final summary" in summary["message"]
    assert json.loads((out / "companion_summary.json").read_text())["exit"] == "terminated"  # stopped by the launcher

    sim0 = _sim_to_wall(out)
    csv_gap = _assert_log_reaches(out / "vehicle.csv", kill_wall, sim0)
    tlog_gap = _assert_tlog_reaches(out / "telemetry.tlog", kill_wall)
    assert _events(out)[0]["event"] == "start"
    merged = read_timeseries(out / "timeseries.csv")  # the merge kept every whole row, and only those
    assert len(merged["t"]) == len(_column(out / "vehicle.csv", "t"))
    _figures(vehicle_csv_gap_s=csv_gap, telemetry_tlog_gap_s=tlog_gap, rows=len(merged["t"]))


def _udp_ports(pid: int) -> list[int]:
    """The local ports of a process's UDP sockets: its socket inodes (/proc/PID/fd) in /proc/PID/net/udp."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[len("socket:[") : -1])
    ports = []
    for line in Path(f"/proc/{pid}/net/udp").read_text().splitlines()[1:]:
        fields = line.split()
        if fields[9] in inodes:
            ports.append(int(fields[1].rsplit(":", 1)[1], 16))
    return ports


def test_flooded_companion_answers_only_the_vehicle_newest(tmp_path):
    """(e) 2 kHz of ATTITUDE at the companion's own socket from a rogue one, for 1.5 s, in the middle of a run.

    The route: the companion the launcher started, found by its pid, its UDP port read from /proc (the
    socket inode of /proc/PID/fd in /proc/PID/net/udp). That is the loop as deployed, not a companion
    re-plumbed against a vehicle of the test's, and the companion's udpout socket takes datagrams from any
    sender, so a rogue on the host reaches it exactly so. Half the flood comes from a stranger (system 7),
    with sample times far in the future; half spoofs the vehicle's ids (1/1) with sample times already past.
    Both carry an absurd attitude and are off the vehicle's 10 ms grid (… 5 ms), so an answered one would
    show. (A spoof of the vehicle's ids with *future* times is obeyed without signing: see tests/test_signing.py.)"""
    out = tmp_path / "run"
    proc = _launch(out, 3.5)
    _wait_first_flush(out, proc)
    pid = _pids(out)["companion"]
    ports = _udp_ports(pid)
    assert len(ports) == 1, ports
    stranger, spoof = ml.MAVLink(None, 7, 1), ml.MAVLink(None, 1, 1)
    sent = Counter()
    rogue = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        t0 = time.monotonic()
        flood_start = time.time()
        n = 0
        while time.monotonic() - t0 < 1.5:
            due = t0 + n / 2000.0
            lag = due - time.monotonic()
            if lag > 0:
                time.sleep(lag)
            mav = stranger if n % 2 else spoof
            ms = 1_000_000 + 10 * n + 5 if mav is stranger else 5 + 10 * (n % 50)
            frame = ml.MAVLink_attitude_message(ms, 0.8, -0.8, 3.0, 5.0, -5.0, 5.0).pack(mav)
            mav.seq = (mav.seq + 1) % 256
            rogue.sendto(frame, ("127.0.0.1", ports[0]))
            sent["stranger" if mav is stranger else "spoof"] += 1
            n += 1
        flood_end = time.time()
        rate = n / (time.monotonic() - t0)
    finally:
        rogue.close()
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    _assert_none_left(out)
    assert sent["stranger"] >= 100 and sent["spoof"] >= 100, sent  # a flood, at whatever rate this machine gave

    data = read_timeseries(out / "timeseries.csv")
    t = data["t"]
    sim0 = _sim_to_wall(out)
    during = (t >= flood_start - sim0) & (t <= flood_end - sim0)
    before = (t > 0.3) & (t < flood_start - sim0 - STALE_TIMEOUT_S)  # the same run without the flood: the baseline
    assert during.sum() >= 0.5 * (flood_end - flood_start) / PERIOD_S and before.sum() >= 10
    ages = data["cmd_age_s"][during]
    assert np.all(np.isfinite(ages))
    # The newest vehicle sample answered: as fresh as before the flood (a lag the flood caused would build
    # up over its 1.5 s), never older than the stale timeout beyond the scheduling stalls seen before it.
    base = data["cmd_age_s"][before]
    assert np.median(ages) <= max(PERIOD_S, float(np.median(base))) + 1e-9
    assert np.mean(ages <= 2 * PERIOD_S + 1e-9) >= np.mean(base <= 2 * PERIOD_S + 1e-9) - 0.1
    assert ages.max() <= max(2 * STALE_TIMEOUT_S, 2 * float(base.max())), (ages.max(), base.max())
    assert np.mean(data["stale_state"][during] == 0) >= np.mean(data["stale_state"][before] == 0) - 0.1
    err = _error(data)[during]
    assert np.median(err) <= CLEAN_ERROR_RAD and err.max() <= RECOVERED_ERROR_RAD  # the flood moved nothing
    # Only the vehicle's samples were answered: every answered time is on its 10 ms grid, none of the flood's.
    answered_ms = np.round(_column(out / "companion.csv", "t") * 1000.0).astype(np.int64)
    assert np.all(answered_ms % 10 == 0)
    csum = json.loads((out / "companion_summary.json").read_text())
    link, sources = csum["link"], csum["sources"]
    assert sources["7/1"]["received"] >= 0.95 * sent["stranger"]  # heard, counted per source, never answered
    assert link["stale_dropped"] + link["duplicates"] >= 0.95 * sent["spoof"]  # past sample times: refused
    # It kept up with the vehicle: it answered as large a share of the samples during the flood as before.
    answered_t = answered_ms / 1000.0
    share = {name: np.isin(np.round(t[w] * 1000).astype(np.int64), answered_ms).mean() for name, w in
             (("during", during), ("before", before))}
    assert share["during"] >= share["before"] - 0.1, share
    assert answered_t.size == link["attitude_processed"]
    vsum = json.loads((out / "vehicle_summary.json").read_text())
    assert sum(vsum["commands"]["refused"].values()) == 0
    _figures(flood_rate_hz=rate, sent=dict(sent), cmd_age_max_during_flood_s=float(ages.max()),
             cmd_age_median_during_flood_s=float(np.median(ages)), error_max_during_flood_rad=float(err.max()),
             stranger_received=sources["7/1"]["received"], stale_dropped=link["stale_dropped"],
             duplicates=link["duplicates"], processed=link["attitude_processed"], steps=len(t))


def test_killed_launcher_leaves_whole_logs_that_merge_recovers(tmp_path):
    """SIGKILL the launcher itself (of a run with a relay): its children get SIGTERM (PR_SET_PDEATHSIG), close
    their logs and end; there is no timeseries.csv or summary.json, and ``aismc-sitl merge OUT_DIR`` writes
    them from the rest (the relay's link from link.yaml)."""
    out = tmp_path / "run"
    proc = _launch(out, 3.0, "link.both.latency_s=0.01")
    _wait_first_flush(out, proc)
    kill_wall = time.time()
    proc.kill()
    proc.communicate(timeout=10)
    _assert_none_left(out, timeout_s=10.0)
    assert not (out / "timeseries.csv").exists() and not (out / "summary.json").exists()
    # Each child stopped on the SIGTERM: whole logs, closed, to the end of what it did.
    for name in ("vehicle.csv", "companion.csv"):
        assert _whole_csv(out / name)[2], f"{name} does not end on a newline"
    vsum = json.loads((out / "vehicle_summary.json").read_text())
    assert vsum["status"] == "stopped" and "SIGTERM" in vsum["message"]
    # (The companion may see the flight model's final POWEROFF heartbeat before its own SIGTERM: both end it cleanly.)
    assert json.loads((out / "companion_summary.json").read_text())["exit"] in ("terminated", "poweroff")
    assert json.loads((out / "relay_summary.json").read_text())["exit"] == "terminated"
    sim0 = _sim_to_wall(out)
    gaps = {name: _assert_log_reaches(out / name, kill_wall, sim0) for name in ("vehicle.csv", "companion.csv")}
    for name in ("telemetry.tlog", "companion.tlog", "relay.tlog"):
        gaps[name] = _assert_tlog_reaches(out / name, kill_wall)
    _figures(**{f"{name.replace('.', '_')}_gap_s": gap for name, gap in gaps.items()})

    merge = subprocess.run([sys.executable, "-m", "aismc_sitl.cli", "merge", str(out)], cwd=REPO,
                           capture_output=True, text=True, timeout=60)
    assert merge.returncode == 0, merge.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["recovered"] is True and summary["status"] == "stopped"
    assert "launcher" in summary["failure"] and "SIGTERM" in summary["message"]
    assert summary["link_observed"]["source"] == "relay" and summary["link"]["relay"]["exit"] == "terminated"
    data = read_timeseries(out / "timeseries.csv")
    assert len(data["t"]) == vsum["steps"] == len(_column(out / "vehicle.csv", "t"))
    # The companion's columns, joined on the commands' sample times: there from the first command on (a few steps
    # of link latency in).
    joined = np.isfinite(data["u_roll"])
    assert joined[5:].all()


def test_merge_of_a_folder_without_a_run_is_a_clear_error(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "aismc_sitl.cli", "merge", str(tmp_path)], cwd=REPO,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "scenario.pickle" in proc.stderr and "Traceback" not in proc.stderr


def test_a_cut_last_line_is_never_read(tmp_path):
    """A log cut by a kill mid-write may end in a line with every field (a number cut short is a number):
    the launcher's reader stops at the last newline."""
    path = tmp_path / "vehicle.csv"
    path.write_text("t,x\n0.0,1.25\n0.01,1.5\n0.02,1.7")  # the last line lost its last digits and its newline
    data = _read_optional(path)
    assert data["t"].tolist() == [0.0, 0.01] and data["x"].tolist() == [1.25, 1.5]
    path.write_text("t,x\n0.0,1.25\n0.01,1.5\n")
    assert _read_optional(path)["t"].tolist() == [0.0, 0.01]


# ------------------------------------------------------------------------------------------------ 2. clean shutdown


@pytest.mark.parametrize("moment", ["start-up", "early", "late"])
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_launcher_stops_cleanly_on_a_signal(tmp_path, signum, moment):
    """SIGINT or SIGTERM to the launcher alone (not its process group) before the children are ready, about
    0.5 s into the run, or 0.4 s before its end: every child stopped promptly (none needed SIGKILL), exit 128 + signal,
    every log closed and valid, summary.json ``stopped`` with the signal named."""
    out = tmp_path / "run"
    duration = 3.0
    proc = _launch(out, duration)
    _wait_for(lambda: (out / "processes.json").exists(), proc, poll_s=0.001)
    if moment != "start-up":
        # processes.json comes a few tens of ms before both children are ready and step 0.
        time.sleep(0.6 if moment == "early" else duration - 0.4)
    sent = time.monotonic()
    os.kill(proc.pid, signum)
    _, stderr = proc.communicate(timeout=60)
    took = time.monotonic() - sent
    assert proc.returncode == 128 + signum, stderr
    assert ("interrupted" if signum == signal.SIGINT else "stopped by SIGTERM") in stderr
    # the children's SIGTERM grace was never used up: none was killed (their exit codes, below), and the
    # launcher did not wait out the grace
    assert took < _SIGTERM_GRACE_S, took
    _assert_none_left(out)

    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "stopped"
    assert signal.Signals(signum).name in summary["failure"]
    assert all(code in (0, 130, -signal.SIGTERM) for code in summary["children"].values()), summary["children"]
    for csv in sorted(out.glob("*.csv")):
        header, rows, newline = _whole_csv(csv)
        assert newline, f"{csv.name} does not end on a newline"
    merged = _whole_csv(out / "timeseries.csv")[1]
    vsum = json.loads((out / "vehicle_summary.json").read_text()) if (out / "vehicle_summary.json").exists() else None
    steps = vsum["steps"] if vsum else 0
    assert len(merged) == steps
    if moment == "start-up":
        # Sent as processes.json appears: forked children can be ready and stepping within a few ms of it.
        assert steps <= 10, steps
    elif moment == "early":
        assert 0 < steps < 150
    else:
        assert 150 <= steps < 300
    if vsum is not None:
        assert vsum["status"] == "stopped"
    if (out / "telemetry.tlog").exists():
        counts, _, _ = _tlog(out / "telemetry.tlog")
        assert counts.get("ATTITUDE", 0) >= steps
    if (out / "companion_summary.json").exists():
        assert json.loads((out / "companion_summary.json").read_text())["exit"] == "terminated"
    _figures(moment=moment, signal=signal.Signals(signum).name, steps=steps, stop_s=took)
