"""The companion as the launcher runs it: a real subprocess on a real UDP socket.

The vehicle here is a bare pymavlink ``udpin`` peer (tests/companion_peers.py; no project code on its side);
project code appears only on the checking side, as the oracle: the command of each answered sample
must equal, bit for bit, what ``sitl.runner.build_control_stack(spec).step`` gives for the same decoded
sample sequence. Every wait is bounded by a timeout; lockstep exchanges need no sleeps.
"""

from __future__ import annotations

import json
import math
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from controller.reference import AttitudeCommandFilter
from mavlink_bridge.wire import euler_from_quaternion_wxyz, f32, quaternion_wxyz
from sitl.runner import read_timeseries, resolve_spec
from sitl.scenario import default_vehicle_path, scenario_from_mapping

from companion_peers import TIMEOUT_S, Oracle, Vehicle, sample

# slow: starts processes or runs long simulations; `pytest -m "not slow"` is the quick development run
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
QUICK = REPO / "scenarios" / "examples" / "quick.yaml"
COMPANION = "import sys; from aismc_sitl.companion import main; sys.exit(main(sys.argv[1:]))"
ML = mavutil.mavlink


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(port: int, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-c", COMPANION, "--connect", f"udpout:127.0.0.1:{port}", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
    )


def read_line(proc: subprocess.Popen, timeout: float = TIMEOUT_S) -> str:
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    assert ready, "the companion printed nothing"
    return proc.stdout.readline()


def handshake(vehicle: Vehicle, proc: subprocess.Popen) -> tuple:
    """Wait for the companion's HEARTBEAT, answer with ours, read its ready line."""
    hb = vehicle.recv("HEARTBEAT")
    vehicle.heartbeat()
    ready = json.loads(read_line(proc))
    return hb, ready


def finish(proc: subprocess.Popen, timeout: float = TIMEOUT_S) -> tuple[int, str, str]:
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"the companion did not exit within {timeout} s; stderr: {err}")
    return proc.returncode, out, err


@pytest.fixture
def link():
    """A vehicle on a fresh port and, once started by the test, the companion; both cleaned up."""
    port = free_udp_port()
    vehicle = Vehicle(port)
    procs: list[subprocess.Popen] = []

    def launch(*args: str) -> subprocess.Popen:
        proc = start(port, *args)
        procs.append(proc)
        return proc

    yield vehicle, launch
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    vehicle.close()


def exchange(vehicle: Vehicle, oracle: Oracle, ms: int, att: tuple[float, ...], reference=None):
    """Send one ATTITUDE; the next command must be for it and equal the oracle's, bit for bit."""
    vehicle.attitude(ms, att)
    cmd = vehicle.recv("SET_ACTUATOR_CONTROL_TARGET")
    assert cmd.time_usec == ms * 1000
    assert list(cmd.controls) == oracle.step(ms, att, reference)
    return cmd


def default_spec(controller: str):
    """What the companion runs without a scenario: zero reference, the paper vehicle (built independently)."""
    data = {"name": "t", "vehicle": str(default_vehicle_path()), "controller": {"name": controller}}
    return scenario_from_mapping(data, "<test>", REPO)


def test_answers_each_attitude_with_the_stack_command_and_logs_on_poweroff(link, tmp_path):
    vehicle, launch = link
    out_dir = tmp_path / "c"
    proc = launch(str(QUICK), "--out", str(out_dir))
    hb, ready = handshake(vehicle, proc)
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 191)
    assert (hb.type, hb.autopilot, hb.system_status) == (
        ML.MAV_TYPE_ONBOARD_CONTROLLER, ML.MAV_AUTOPILOT_INVALID, ML.MAV_STATE_ACTIVE
    )
    assert ready["event"] == "ready"
    assert ready["vehicle"]["system_id"] == 1 and ready["vehicle"]["component_id"] == 1
    assert ready["vehicle"]["type"] == ML.MAV_TYPE_QUADROTOR

    oracle = Oracle(resolve_spec(QUICK, None, None, None))
    n = 150  # 0 .. 1.49 s: the roll and pitch reference steps of quick.yaml are under way
    for k in range(n):
        cmd = exchange(vehicle, oracle, 10 * k, sample(k))
        assert (cmd.group_mlx, cmd.target_system, cmd.target_component) == (0, 1, 1)
        assert cmd.controls[4:] == [0.0] * 4
    vehicle.heartbeat(ML.MAV_STATE_POWEROFF)
    rc, out, err = finish(proc)
    assert rc == 0, err
    assert json.loads(out.splitlines()[-1])["exit"] == "poweroff"

    data = read_timeseries(out_dir / "companion.csv")
    tel_keys = tuple(oracle.stack.telemetry())
    assert list(data)[:10] == ["t", "roll_ref", "pitch_ref", "yaw_ref", "u_roll", "u_pitch", "u_yaw",
                              "sat_roll", "sat_pitch", "sat_yaw"]
    assert tuple(data)[10:-4] == tel_keys and list(data)[-4:] == ["w_cmd1", "w_cmd2", "w_cmd3", "w_cmd4"]
    assert data["t"].tolist() == [k / 100 for k in range(n)]
    assert data["roll_ref"].tolist() == [o.reference.roll.angle for o in oracle.outputs]
    assert data["u_pitch"].tolist() == [o.torque.pitch for o in oracle.outputs]
    assert data["w_cmd3"].tolist() == [o.rotor_rpm[2] for o in oracle.outputs]
    assert data[tel_keys[0]][-1] == oracle.stack.telemetry()[tel_keys[0]]
    assert max(abs(v) for v in data["roll_ref"]) > 0.02  # the reference moved: not a trivial comparison

    summary = json.loads((out_dir / "companion_summary.json").read_text())
    assert summary["exit"] == "poweroff" and summary["exit_code"] == 0
    link_stats = summary["link"]
    assert link_stats["attitude_received"] == link_stats["attitude_processed"] == link_stats["commands_sent"] == n
    for key in ("lost_by_seq", "duplicates", "stale_dropped", "skipped_not_newest"):
        assert link_stats[key] == 0, key
    assert summary["reference"]["mode"] == "scenario"
    assert summary["timing"]["last_sample_s"] == (n - 1) / 100

    tlog = mavutil.mavlink_connection(str(out_dir / "companion.tlog"), dialect="common")
    types = []
    while (msg := tlog.recv_match()) is not None:
        types.append(msg.get_type())
    assert types.count("SET_ACTUATOR_CONTROL_TARGET") == n and types.count("ATTITUDE") == n


def test_lost_duplicate_stale_and_pending_samples_are_counted_and_not_answered(link, tmp_path):
    vehicle, launch = link
    out_dir = tmp_path / "c"
    proc = launch("--controller", "pid", "--out", str(out_dir))
    handshake(vehicle, proc)
    oracle = Oracle(default_spec("pid"))
    for k in range(5):
        exchange(vehicle, oracle, 10 * k, sample(k))
    # 3 frames lost: a gap in the vehicle's sequence numbers.
    vehicle.mav.seq = (vehicle.mav.seq + 3) % 256
    exchange(vehicle, oracle, 50, sample(5))
    # The same frame twice (same seq): one answer; the next command is for the next sample.
    frame = vehicle.packed_attitude(60, sample(6))
    vehicle.conn.write(frame)
    vehicle.conn.write(frame)
    cmd = vehicle.recv("SET_ACTUATOR_CONTROL_TARGET")
    assert cmd.time_usec == 60_000 and list(cmd.controls) == oracle.step(60, sample(6))
    exchange(vehicle, oracle, 70, sample(7))
    # A new frame repeating the newest time, then one older than it: both dropped.
    vehicle.attitude(70, sample(70))
    vehicle.attitude(30, sample(30))
    exchange(vehicle, oracle, 80, sample(8))
    # Three fresh samples pending at once (one datagram): only the newest is answered.
    vehicle.conn.write(b"".join(vehicle.packed_attitude(m, sample(m)) for m in (90, 100, 110)))
    cmd = vehicle.recv("SET_ACTUATOR_CONTROL_TARGET")
    assert cmd.time_usec == 110_000 and list(cmd.controls) == oracle.step(110, sample(110))
    # Reordered: seq s + 1 (t = 130 ms) arrives before seq s (t = 120 ms), which is then stale.
    late = vehicle.packed_attitude(120, sample(12))
    vehicle.conn.write(vehicle.packed_attitude(130, sample(13)))
    cmd = vehicle.recv("SET_ACTUATOR_CONTROL_TARGET")
    assert cmd.time_usec == 130_000 and list(cmd.controls) == oracle.step(130, sample(13))
    vehicle.conn.write(late)
    exchange(vehicle, oracle, 140, sample(14))
    vehicle.heartbeat(ML.MAV_STATE_POWEROFF)
    rc, _, err = finish(proc)
    assert rc == 0, err
    assert vehicle.drain_commands(0.05) == []  # nothing more was answered

    s = json.loads((out_dir / "companion_summary.json").read_text())["link"]
    assert s["lost_by_seq"] == 3
    assert s["reordered"] == 1
    assert s["duplicates"] == 2  # same seq; same time_boot_ms as the newest processed
    assert s["stale_dropped"] == 2  # t = 30 ms after 70 ms; the reordered 120 ms after 130 ms
    assert s["skipped_not_newest"] == 2  # 90 and 100 ms
    assert s["attitude_processed"] == s["commands_sent"] == len(oracle.outputs) == 12
    assert s["attitude_received"] == 12 + 1 + 2 + 2 + 1
    assert read_timeseries(out_dir / "companion.csv")["t"].tolist() == [
        k / 100 for k in (0, 1, 2, 3, 4, 5, 6, 7, 8, 11, 13, 14)
    ]


def test_set_attitude_target_switches_to_a_filtered_live_reference(link, tmp_path):
    vehicle, launch = link
    out_dir = tmp_path / "c"
    proc = launch("--controller", "pid", "--out", str(out_dir))
    handshake(vehicle, proc)
    oracle = Oracle(default_spec("pid"))
    level = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for k in range(20):
        exchange(vehicle, oracle, 10 * k, level)
    live = AttitudeCommandFilter(4.0, (0.0, 0.0, 0.0))  # at rest at the scenario reference (zero)

    def command(roll_rad: float) -> tuple[float, float, float]:
        q = quaternion_wxyz(roll_rad, 0.0, 0.0)
        vehicle.mav.set_attitude_target_send(0, 1, 191, 0b111, q, 0.0, 0.0, 0.0, 0.5)
        return euler_from_quaternion_wxyz(*(f32(c) for c in q))  # what the companion decodes

    def fly(setpoint: tuple[float, float, float], n: int) -> list:
        nonlocal k
        cmds = []
        for _ in range(n):
            k += 1
            ms = 10 * k
            cmds.append(exchange(vehicle, oracle, ms, level, live.update(ms / 1000.0, *setpoint)))
        return cmds

    def roll_torque_sign(cmd) -> int:
        """Sign of the commanded roll torque from the rotor speeds: left rotors 2, 3 faster is positive."""
        c = cmd.controls
        left, right = c[1] ** 2 + c[2] ** 2, c[0] ** 2 + c[3] ** 2  # controls are linear in speed, min 0
        return (left > right) - (left < right)

    right_down = fly(command(0.2), 150)
    assert roll_torque_sign(right_down[-1]) == 1 and oracle.outputs[-1].torque.roll > 0
    left_down = fly(command(-0.2), 150)
    assert roll_torque_sign(left_down[-1]) == -1 and oracle.outputs[-1].torque.roll < 0
    vehicle.heartbeat(ML.MAV_STATE_POWEROFF)
    rc, _, err = finish(proc)
    assert rc == 0, err
    assert "reference: live from SET_ATTITUDE_TARGET" in err

    summary = json.loads((out_dir / "companion_summary.json").read_text())
    assert summary["reference"]["mode"] == "live" and summary["reference"]["switched_at_s"] == 0.19
    assert summary["link"]["setpoints_received"] == 2
    data = read_timeseries(out_dir / "companion.csv")
    assert data["roll_ref"][19] == 0.0 and data["roll_ref"][-1] == oracle.outputs[-1].reference.roll.angle
    assert data["roll_ref"][-1] < -0.15


def test_no_vehicle_heartbeat_is_a_clear_error_with_exit_3(tmp_path):
    silent = free_udp_port()  # nobody listens there
    proc = subprocess.Popen(
        [sys.executable, "-c", COMPANION, "--connect", f"udpout:127.0.0.1:{silent}", "--heartbeat-timeout", "1",
         "--out", str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
    )
    t0 = time.monotonic()
    rc, out, err = finish(proc, timeout=8.0)
    assert rc == 3
    assert time.monotonic() - t0 < 1.0 + 5.0
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("aismc-sitl companion: error: ")
    assert f"udpout:127.0.0.1:{silent}" in lines[0] and "HEARTBEAT" in lines[0] and "1 s" in lines[0]
    assert json.loads((tmp_path / "companion_summary.json").read_text())["exit"] == "no_heartbeat"


def test_a_non_finite_sample_is_refused_and_the_run_goes_on(link, tmp_path):
    """NaN or infinity in an ATTITUDE: nothing is computed from it (the controller's state is untouched: the
    next samples' commands equal an oracle that never saw it) and nothing is sent for it."""
    vehicle, launch = link
    proc = launch("--controller", "pid", "--out", str(tmp_path))
    handshake(vehicle, proc)
    oracle = Oracle(default_spec("pid"))
    for k in range(3):
        exchange(vehicle, oracle, 10 * k, sample(k))
    vehicle.attitude(30, (math.nan, 0.0, 0.0, 0.0, 0.0, 0.0))
    vehicle.attitude(40, (0.0, math.inf, 0.0, 0.0, 0.0, 0.0))
    assert vehicle.drain_commands(0.1) == []
    for k in range(5, 8):
        exchange(vehicle, oracle, 10 * k, sample(k))
    vehicle.heartbeat(ML.MAV_STATE_POWEROFF)
    rc, _, err = finish(proc)
    assert rc == 0, err
    summary = json.loads((tmp_path / "companion_summary.json").read_text())
    assert summary["link"]["attitude_non_finite"] == 2 and summary["link"]["commands_sent"] == 6


def test_sigterm_writes_the_logs_and_exits_0(link, tmp_path):
    vehicle, launch = link
    proc = launch("--controller", "pid", "--out", str(tmp_path))
    handshake(vehicle, proc)
    oracle = Oracle(default_spec("pid"))
    for k in range(5):
        exchange(vehicle, oracle, 10 * k, sample(k))
    proc.send_signal(signal.SIGTERM)
    rc, _, err = finish(proc)
    assert rc == 0, err
    assert json.loads((tmp_path / "companion_summary.json").read_text())["exit"] == "terminated"
    assert len(read_timeseries(tmp_path / "companion.csv")["t"]) == 5


def test_silent_vehicle_exits_4(link, tmp_path):
    vehicle, launch = link
    proc = launch("--controller", "pid", "--vehicle-timeout", "0.5", "--out", str(tmp_path))
    handshake(vehicle, proc)
    rc, _, err = finish(proc)
    assert rc == 4
    assert "aismc-sitl companion: error:" in err and "sent nothing" in err
    assert json.loads((tmp_path / "companion_summary.json").read_text())["exit"] == "vehicle_lost"


@pytest.mark.parametrize("url, expected", [("udpx:127.0.0.1:5", "SCHEME"), ("udpin:127.0.0.1:{busy}", "in use")])
def test_bad_url_or_busy_port_exits_2(url, expected):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        url = url.format(busy=busy.getsockname()[1])
        proc = subprocess.run(
            [sys.executable, "-c", COMPANION, "--connect", url], capture_output=True, text=True, cwd=REPO, timeout=30
        )
    assert proc.returncode == 2
    assert proc.stderr.startswith("aismc-sitl companion: error: ") and expected in proc.stderr


# -- sequence numbers ---------------------------------------------------------------------------------------
def test_seq_tracker_counts_losses_duplicates_and_late_frames():
    from aismc_sitl.companion import _DUPLICATE, _LATE, _NEW, _SeqTracker

    tr = _SeqTracker(250, now=0.0)
    assert [tr.check(s, 0.01) for s in (251, 255, 253, 253, 0)] == [_NEW, _NEW, _LATE, _DUPLICATE, _NEW]
    assert (tr.lost, tr.duplicates, tr.reordered, tr.resyncs) == (2, 1, 1, 0)  # 252, 254 lost; 253 came late


def test_seq_tracker_after_an_outage_counts_a_jump_not_a_late_frame():
    """200 frames lost in a 2 s outage move seq on by 201, which without the silence would read as a step
    back of 55: a late or repeated frame."""
    from aismc_sitl.companion import _NEW, _SeqTracker

    tr = _SeqTracker(0, now=0.0)
    t = 0.0
    for s in range(1, 100):
        t += 0.01
        assert tr.check(s, t) == _NEW
    seq = (99 + 201) & 255  # 200 frames lost
    assert tr.check(seq, t + 2.0) == _NEW
    assert (tr.lost, tr.reordered, tr.duplicates, tr.resyncs) == (200, 0, 0, 1)
    assert tr.check((seq + 1) & 255, t + 2.01) == _NEW and tr.lost == 200


def test_seq_tracker_without_silence_still_reads_a_step_back_as_late():
    from aismc_sitl.companion import _LATE, _SeqTracker

    tr = _SeqTracker(10, now=0.0)
    tr.check(12, 0.001)  # 11 lost ...
    assert tr.check(11, 0.002) == _LATE and tr.lost == 0 and tr.resyncs == 0  # ... no: late
