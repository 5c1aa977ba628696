"""The flight-model process as a user sees it: ``aismc-sitl sim`` in a subprocess on a real UDP socket.

The peer is a bare pymavlink client written here (``mavutil`` only, no project code on its side), the
way a PX4/ArduPilot SITL user would talk to the vehicle. Project code appears only on the checking
side, as the oracle: the logged true attitude must match the analytic response to a constant rotor
pattern, and the logged measurements must be what ``build_sensor(spec).measure`` gives for the logged
states. Every wait is bounded; lockstep needs no sleeps; the realtime test asserts what realtime mode
promises (pacing, overruns counted and caught up, order, the stale policy), never a wall-clock speed.
"""

from __future__ import annotations

import json
import math
import os
import random
import re
import signal
import socket
import struct
import subprocess
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil

# slow: starts processes or runs long simulations; `pytest -m "not slow"` is the quick development run
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
QUICK = REPO / "scenarios" / "examples" / "quick.yaml"
TIMEOUT_S = 10.0  # bound of every single wait (the server's start-up included)

os.environ.setdefault("MAVLINK20", "1")  # our client speaks MAVLink 2, as the vehicle does
ML = mavutil.mavlink


# --------------------------------------------------------------------------------------------------
# The client side: pymavlink only


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Client:
    """A pymavlink GCS/companion stand-in: system 1, component 191, ``udpout`` to the vehicle."""

    def __init__(self, port: int, system: int = 1, component: int = 191):
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=system, source_component=component, dialect="common"
        )
        self.mav = self.conn.mav
        self.pending: list = []  # received by hello() after the HEARTBEAT it returns

    def close(self) -> None:
        self.conn.close()

    def hello(self, timeout: float = TIMEOUT_S):
        """Heartbeat every 0.2 s until the vehicle's first HEARTBEAT arrives; returns it.

        Nothing received is dropped: what came with or after that HEARTBEAT is handed out by recv().
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.mav.heartbeat_send(ML.MAV_TYPE_ONBOARD_CONTROLLER, ML.MAV_AUTOPILOT_INVALID, 0, 0, ML.MAV_STATE_ACTIVE)
            end = time.monotonic() + 0.2
            while time.monotonic() < end:
                msg = self.conn.recv_match(blocking=True, timeout=max(0.0, end - time.monotonic()))
                if msg is None:
                    break
                if msg.get_type() == "HEARTBEAT":
                    return msg
                self.pending.append(msg)
        raise AssertionError(f"no vehicle HEARTBEAT within {timeout} s")

    def recv(self, timeout: float = TIMEOUT_S):
        if self.pending:
            return self.pending.pop(0)
        msg = self.conn.recv_match(blocking=True, timeout=timeout)
        assert msg is not None, f"nothing from the vehicle within {timeout} s"
        return msg

    def command(self, time_usec: int, controls, target=(1, 1), group: int = 0) -> None:
        c = list(controls) + [0.0] * (8 - len(controls))
        self.mav.set_actuator_control_target_send(time_usec, group, target[0], target[1], c)

    def raw(self, data: bytes) -> None:
        self.conn.write(data)


def is_poweroff(msg) -> bool:
    return msg.get_type() == "HEARTBEAT" and msg.system_status == ML.MAV_STATE_POWEROFF


def garbage_frames(mav) -> dict[str, bytes]:
    """One datagram per kind of garbage: the Endpoint's reason key -> bytes."""
    rng = random.Random(7)
    noise = bytes(b for b in (rng.getrandbits(8) for _ in range(200)) if b not in (0xFD, 0xFE))[:64]
    good = mav.heartbeat_encode(ML.MAV_TYPE_ONBOARD_CONTROLLER, ML.MAV_AUTOPILOT_INVALID, 0, 0, 4).pack(mav)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    payload = b"\x01\x02\x03"
    header = bytes([0xFD, len(payload), 0, 0, 9, 1, 191]) + struct.pack("<I", 42424)[:3]  # msgid 42424: none
    crc = ML.x25crc(header[1:] + payload).crc
    return {
        "bad_prefix": noise,
        "truncated": good[:7],
        "bad_crc": bytes(bad_crc),
        "unknown_id": header + payload + struct.pack("<H", crc),
    }


# --------------------------------------------------------------------------------------------------
# The server process


def start_sim(port: int, *args: str, scenario: Path | None = QUICK) -> subprocess.Popen:
    argv = [sys.executable, "-m", "aismc_sitl.cli", "sim"] + ([str(scenario)] if scenario else [])
    argv += ["--connect", f"udpin:127.0.0.1:{port}", *args]
    return subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen, timeout: float = TIMEOUT_S) -> tuple[int, list[dict], str]:
    """(exit code, stdout JSON lines, stderr) once the process has ended (killed after ``timeout``)."""
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        raise AssertionError(f"the sim did not end within {timeout} s; stderr:\n{err}") from None
    lines = [json.loads(line) for line in out.splitlines() if line.strip()]
    return proc.returncode, lines, err


def read_csv(path: Path) -> dict[str, np.ndarray]:
    from sitl.runner import read_timeseries

    return read_timeseries(path)


def _vehicle():
    from sitl.runner import resolve_spec

    return resolve_spec(QUICK, None, None, None).vehicle


def control_of(rpm: float) -> float:
    v = _vehicle()
    return (rpm - v.rotor_min_rpm) / (v.rotor_max_rpm - v.rotor_min_rpm)


@pytest.fixture
def procs():
    """Processes and clients started by a test; killed/closed at the end whatever happened."""
    started: list[Any] = []
    yield started
    for p in started:
        if isinstance(p, subprocess.Popen):
            if p.poll() is None:
                p.kill()
            p.communicate()
        else:
            p.close()


# --------------------------------------------------------------------------------------------------
# One lockstep session with a well-behaved client, plus refused commands and garbage in between

ROLL_DELTA = 0.0025  # control units: rotors 2, 3 above hover and 1, 4 below -> positive roll torque
BAD_EVERY = 20  # at samples k % BAD_EVERY == 5: every kind of bad command and garbage before the answer


@dataclass
class Session:
    out: Path
    code: int
    stdout: list[dict]
    stderr: str
    heartbeats: list = field(default_factory=list)
    attitudes: list = field(default_factory=list)
    quaternions: list = field(default_factory=list)
    system_times: list = field(default_factory=list)
    statustexts: list = field(default_factory=list)
    refused_sent: dict = field(default_factory=dict)
    garbage_sent: dict = field(default_factory=dict)
    good_sent: int = 0
    good_controls: tuple = ()


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Session:
    out = tmp_path_factory.mktemp("lockstep")
    port = free_udp_port()
    proc = start_sim(port, "--clock", "lockstep", "--lockstep-timeout", "5", "--out", str(out),
                     "--set", "duration_s=2", "--set", "sensor_noise.angle_std_rad=0.001",
                     "--set", "sensor_noise.rate_std_rad_s=0.002")
    client = Client(port)
    h = control_of(_vehicle().hover_rpm)
    good = (h - ROLL_DELTA, h + ROLL_DELTA, h + ROLL_DELTA, h - ROLL_DELTA)
    bad = {  # reason -> (target, group, controls); each would visibly change the rotors if applied
        "wrong_target": [((2, 1), 0, (1.0, 1.0, 0.0, 0.0)), ((1, 50), 0, (1.0, 1.0, 0.0, 0.0))],
        "wrong_group": [((1, 1), 1, (1.0, 1.0, 0.0, 0.0))],
        "non_finite": [((1, 1), 0, (math.nan, h, h, h)), ((1, 1), 0, (h, math.inf, h, h))],
        "out_of_range": [((1, 1), 0, (1.5, h, h, h)), ((1, 1), 0, (h, h, h, -0.1))],
    }
    s = Session(out, 0, [], "", refused_sent=dict.fromkeys(["not_allowed", *bad, "too_old"], 0), good_controls=good)
    # A stranger: not the first peer whose HEARTBEAT the vehicle heard (our client), so not a commander.
    stranger = Client(port, system=1, component=190)
    garbage = garbage_frames(client.mav)
    s.garbage_sent = dict.fromkeys(garbage, 0)
    try:
        first = client.hello()
        s.heartbeats.append(first)
        while True:
            msg = client.recv()
            mtype = msg.get_type()
            if mtype == "HEARTBEAT":
                s.heartbeats.append(msg)
                if is_poweroff(msg):
                    break
            elif mtype == "ATTITUDE":
                s.attitudes.append(msg)
                k = len(s.attitudes) - 1
                usec = msg.time_boot_ms * 1000
                if k % BAD_EVERY == 5:
                    for reason, cases in bad.items():
                        for target, group, controls in cases:
                            client.command(usec, controls, target, group)
                            s.refused_sent[reason] += 1
                    for reason, data in garbage.items():
                        client.raw(data)
                        s.garbage_sent[reason] += 1
                    stranger.command(usec, (1.0, 1.0, 0.0, 0.0))  # valid in every other respect
                    s.refused_sent["not_allowed"] += 1
                    if usec >= 600_000:  # the answer to a sample 0.6 s old (max_command_age_s 0.5)
                        client.command(usec - 600_000, (1.0, 1.0, 0.0, 0.0))
                        s.refused_sent["too_old"] += 1
                client.command(usec, good)
                s.good_sent += 1
            elif mtype == "ATTITUDE_QUATERNION":
                s.quaternions.append(msg)
            elif mtype == "SYSTEM_TIME":
                s.system_times.append(msg)
            elif mtype == "STATUSTEXT":
                s.statustexts.append(msg)
        s.code, s.stdout, s.stderr = finish(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        client.close()
        stranger.close()
    return s


def summary_of(out: Path) -> dict:
    return json.loads((out / "vehicle_summary.json").read_text())


def events_of(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]


def test_session_completes_with_ready_and_end_lines(session):
    assert session.code == 0, session.stderr
    ready = [e for e in session.stdout if e["event"] == "ready"]
    assert ready and ready[0]["peer"] == {"system": 1, "component": 191, "type": ML.MAV_TYPE_ONBOARD_CONTROLLER}
    assert session.stdout[-1]["event"] == "end" and session.stdout[-1]["status"] == "completed"
    assert summary_of(session.out)["steps"] == 200 == len(session.attitudes)


def test_heartbeat_says_quadrotor_autopilot_standby_active_then_poweroff(session):
    hbs = session.heartbeats
    assert all(h.get_srcSystem() == 1 and h.get_srcComponent() == 1 for h in hbs)
    assert all(h.type == ML.MAV_TYPE_QUADROTOR and h.autopilot == ML.MAV_AUTOPILOT_GENERIC for h in hbs)
    assert hbs[0].system_status == ML.MAV_STATE_STANDBY
    assert not hbs[0].base_mode & ML.MAV_MODE_FLAG_SAFETY_ARMED
    active = [h for h in hbs if h.system_status == ML.MAV_STATE_ACTIVE]
    assert len(active) >= 2  # 2 s of sim time at 1 Hz
    assert all(h.base_mode == ML.MAV_MODE_FLAG_SAFETY_ARMED and h.custom_mode == 0 for h in active)
    # no custom-mode flag with custom mode 0: MAVProxy would name that ArduCopter's STABILIZE
    assert not any(h.base_mode & ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED for h in hbs)
    assert is_poweroff(hbs[-1])
    assert len(session.statustexts) >= 2  # start and end


def test_attitude_stream_is_sim_timed_and_matches_the_logged_measurements(session):
    from mavlink_bridge.wire import f32, quaternion_wxyz

    data = read_csv(session.out / "vehicle.csv")
    ms = [a.time_boot_ms for a in session.attitudes]
    assert ms == [10 * k for k in range(200)]
    for name, field_ in (("roll", "roll"), ("pitch", "pitch"), ("yaw", "yaw"), ("p", "rollspeed"),
                         ("q", "pitchspeed"), ("r", "yawspeed")):
        sent = np.array([getattr(a, field_) for a in session.attitudes])
        np.testing.assert_array_equal(sent, [f32(v) for v in data[f"meas_{name}"]])
    assert [q.time_boot_ms for q in session.quaternions] == ms
    q_sent = np.array([(q.q1, q.q2, q.q3, q.q4) for q in session.quaternions])
    q_logged = np.array([quaternion_wxyz(r, p, y) for r, p, y in
                         zip(data["meas_roll"], data["meas_pitch"], data["meas_yaw"])])
    np.testing.assert_allclose(q_sent, q_logged, atol=1e-7)  # float32 fields
    # SYSTEM_TIME at 1 Hz of sim time; in lockstep its unix time is the run epoch + sim time.
    assert [m.time_boot_ms for m in session.system_times] == [0, 1000]
    epochs = {m.time_unix_usec - 1000 * m.time_boot_ms for m in session.system_times}
    assert len(epochs) == 1 and abs(epochs.pop() / 1e6 - time.time()) < 600


def test_roll_follows_the_rotor_pattern_exactly(session):
    """Rotors 2, 3 above hover, 1, 4 below: a constant positive roll torque, so roll = a t^2 / 2 exactly."""
    from sitl.runner import resolve_spec

    v = resolve_spec(QUICK, None, None, None).vehicle
    data = read_csv(session.out / "vehicle.csv")
    w = np.array([data[f"w{i}"][1:] for i in range(1, 5)])  # speeds in effect after step 0
    assert np.all(w == w[:, :1]), "every applied command must be the good one"
    w1, w2, w3, w4 = w[:, 0]
    assert w2 == w3 > v.hover_rpm > w1 == w4
    s = v.thrust_coeff_n_per_rpm2 * v.arm_length_m / math.sqrt(2.0)
    accel = s * (w2**2 + w3**2 - w1**2 - w4**2) / v.jx_kg_m2
    t = data["t"]
    np.testing.assert_allclose(data["roll"], 0.5 * accel * t**2, rtol=1e-9, atol=1e-15)
    assert np.all(data["pitch"] == 0.0) and np.all(data["yaw"] == 0.0)
    assert session.attitudes[-1].roll > 0.3  # and the client sees it: positive = right side down


def test_refused_commands_are_counted_by_reason_and_never_applied(session):
    commands = summary_of(session.out)["commands"]
    assert commands["refused"] == session.refused_sent
    assert commands["accepted"] == session.good_sent == 200
    assert commands["received"] == session.good_sent + sum(session.refused_sent.values())
    first_refusals = [e for e in events_of(session.out) if e["event"] == "refused"]
    assert sorted(e["detail"]["reason"] for e in first_refusals) == sorted(session.refused_sent)
    # not applied: see test_roll_follows_the_rotor_pattern_exactly (every applied speed is the good one)


def test_garbage_is_counted_and_the_loop_keeps_running(session):
    summary = summary_of(session.out)
    assert summary["steps"] == summary["steps_planned"] == 200
    assert summary["endpoint"]["bad_data_by_reason"] == session.garbage_sent
    assert summary["endpoint"]["bad_data"] == sum(session.garbage_sent.values())


def test_lockstep_applies_the_answer_to_each_sample(session):
    from aismc_sitl.flight_model import SERVER_COLUMNS

    header = (session.out / "vehicle.csv").read_text().splitlines()[0].split(",")
    assert tuple(header) == SERVER_COLUMNS
    data = read_csv(session.out / "vehicle.csv")
    np.testing.assert_allclose(data["cmd_time_s"], data["t"], rtol=0, atol=1e-12)  # time_usec / 1e6
    assert np.all(data["cmd_age_s"] == 0.0) and np.all(data["stale_state"] == 0)
    summary = summary_of(session.out)
    assert summary["lockstep"]["timeouts"] == 0
    assert summary["stale_time_s"]["fresh"] == pytest.approx(2.0)


def test_vehicle_csv_is_what_write_timeseries_writes(session, tmp_path):
    from sitl.runner import write_timeseries
    from aismc_sitl.flight_model import SERVER_COLUMNS

    data = read_csv(session.out / "vehicle.csv")
    write_timeseries(tmp_path / "again.csv", SERVER_COLUMNS, data)
    assert (tmp_path / "again.csv").read_bytes() == (session.out / "vehicle.csv").read_bytes()


def test_measurements_are_the_sensor_of_the_in_process_loop(session):
    """Same seeds, one measurement per step, in order: what ``run_inprocess`` would have measured."""
    from controller.types import Attitude
    from mavlink_bridge.wire import attitude_fields
    from sitl.runner import build_sensor, resolve_spec

    spec = resolve_spec(QUICK, None, None, {"duration_s": 2, "sensor_noise.angle_std_rad": 0.001,
                                             "sensor_noise.rate_std_rad_s": 0.002})
    sensor = build_sensor(spec)
    data = read_csv(session.out / "vehicle.csv")
    cols = ("roll", "pitch", "yaw", "p", "q", "r")
    for k in range(len(data["t"])):
        meas = sensor.measure(Attitude(*(data[c][k] for c in cols)))
        expected = attitude_fields(data["t"][k], meas)[1:]
        assert tuple(data[f"meas_{c}"][k] for c in cols) == expected, f"step {k}"


def test_mavlogdump_reads_the_tlog_with_sim_time_stamps(session):
    tlog = session.out / "telemetry.tlog"
    proc = subprocess.run(
        [sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types", "ATTITUDE", str(tlog)],
        capture_output=True, text=True, timeout=TIMEOUT_S,
    )
    assert proc.returncode == 0, proc.stderr
    lines = [line for line in proc.stdout.splitlines() if "ATTITUDE" in line]
    assert len(lines) == 200
    stamps = [datetime.strptime(re.match(r"(\S+ \S+):", line).group(1), "%Y-%m-%d %H:%M:%S.%f") for line in lines]
    span = (stamps[-1] - stamps[0]).total_seconds()
    assert span == pytest.approx(1.99, abs=2e-3)  # run epoch + sim time, not the (much shorter) wall time


# --------------------------------------------------------------------------------------------------
# Failures at start


def test_port_in_use_is_a_clear_error_with_exit_2(procs):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        t0 = time.monotonic()
        proc = start_sim(port, "--wait-peer", "5")
        procs.append(proc)
        code, _, err = finish(proc)
    assert code == 2
    assert time.monotonic() - t0 < TIMEOUT_S
    assert err.strip().splitlines()[-1].startswith("aismc-sitl sim: error:")
    assert f"port {port} is already in use" in err


def test_bad_url_is_exit_2(procs):
    proc = subprocess.Popen([sys.executable, "-m", "aismc_sitl.cli", "sim", str(QUICK), "--connect", "serial:/dev/x"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    procs.append(proc)
    code, _, err = finish(proc)
    assert code == 2 and "expected a connection string" in err


def test_lockstep_without_peer_times_out_with_exit_3(procs, tmp_path):
    port = free_udp_port()
    t0 = time.monotonic()
    proc = start_sim(port, "--clock", "lockstep", "--wait-peer", "0.5", "--out", str(tmp_path))
    procs.append(proc)
    code, lines, err = finish(proc)
    assert code == 3
    assert time.monotonic() - t0 < TIMEOUT_S
    assert "no HEARTBEAT from a commander within 0.5 s" in err and "heard no HEARTBEAT" in err
    assert not any(e["event"] == "ready" for e in lines)
    assert summary_of(tmp_path)["status"] == "no_peer"


def test_udpout_heartbeats_standby_at_1hz_wall_while_waiting_for_a_peer(procs):
    """The vehicle dials out (``udpout``) to a listener that never answers: STANDBY, 1 Hz, then exit 3."""
    port = free_udp_port()
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, dialect="common")
    procs.append(listener)
    proc = subprocess.Popen([sys.executable, "-m", "aismc_sitl.cli", "sim", str(QUICK), "--connect",
                             f"udpout:127.0.0.1:{port}", "--clock", "lockstep", "--wait-peer", "2.5"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    procs.append(proc)
    stamps = []
    deadline = time.monotonic() + TIMEOUT_S
    while time.monotonic() < deadline and proc.poll() is None:
        msg = listener.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if msg is not None:
            assert msg.system_status in (ML.MAV_STATE_STANDBY, ML.MAV_STATE_POWEROFF)
            stamps.append((time.monotonic(), msg.system_status))
    code, _, err = finish(proc)
    assert code == 3, err
    standby = [t for t, status in stamps if status == ML.MAV_STATE_STANDBY]
    assert len(standby) == 3  # at 0, 1 and 2 s of the 2.5 s wait: 1 Hz, neither a burst nor silence


# --------------------------------------------------------------------------------------------------
# A client that stops answering


def serve_until_poweroff(client: Client, answer, timeout: float = TIMEOUT_S) -> list:
    """Answer ATTITUDEs while ``answer(k)`` is true; return the attitudes seen, up to POWEROFF."""
    client.hello()
    seen = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = client.recv()
        if is_poweroff(msg):
            return seen
        if msg.get_type() == "ATTITUDE":
            k = len(seen)
            seen.append(msg)
            if answer(k):
                client.command(msg.time_boot_ms * 1000, [0.55, 0.55, 0.55, 0.55])
    raise AssertionError("no POWEROFF heartbeat")


@pytest.mark.parametrize("policy", ["hover", "hold", "cut"])
def test_dead_client_in_lockstep_times_out_once_and_the_run_completes(procs, tmp_path, policy):
    """The client answers 30 samples and goes silent: one timeout, then freerun under the stale policy."""
    from sitl.runner import resolve_spec

    port = free_udp_port()
    proc = start_sim(port, "--clock", "lockstep", "--lockstep-timeout", "0.2", "--stale-policy", policy,
                     "--stale-timeout", "0.05", "--hover-decay", "0.2", "--set", "duration_s=2",
                     "--out", str(tmp_path))
    procs.append(proc)
    client = Client(port)
    procs.append(client)
    seen = serve_until_poweroff(client, lambda k: k < 30)
    code, _, err = finish(proc)
    assert code == 0, err
    assert len(seen) == 200  # one 0.2 s timeout (counted below), not one per sample
    s = summary_of(tmp_path)
    assert s["status"] == "completed" and s["steps"] == 200
    assert s["lockstep"] == {"timeouts": 1, "resumes": 0, "free_steps": 169}
    names = [(e["event"], round(e["t_s"], 6)) for e in events_of(tmp_path)]
    assert ("lockstep_timeout", 0.3) in names
    assert ("stale", 0.35) in names  # last command at 0.29, stale once more than 0.05 s old
    assert s["stale_time_s"][policy] == pytest.approx(2.0 - 0.35)
    data = read_csv(tmp_path / "vehicle.csv")
    v = resolve_spec(QUICK, None, None, None).vehicle
    stale = data["t"] >= 0.35 - 1e-9
    assert np.all(data["stale_state"][stale] == {"hold": 1, "hover": 2, "cut": 3}[policy])
    assert np.all(data["stale_state"][~stale] == 0)
    # Ideal rotors: the speeds logged at row k+1 are those applied at step k.
    applied, t_applied = data["w1"][1:], data["t"][:-1]
    in_stale = t_applied >= 0.35 - 1e-9
    last = applied[~in_stale][-1]  # the command's speed: 0.55 of the range, as float32 on the wire
    assert last == pytest.approx(v.rotor_min_rpm + 0.55 * (v.rotor_max_rpm - v.rotor_min_rpm), rel=1e-7)
    if policy == "hold":
        expected = np.full(in_stale.sum(), last)
    elif policy == "cut":
        expected = np.full(in_stale.sum(), v.rotor_min_rpm)
    else:
        expected = v.hover_rpm + (last - v.hover_rpm) * np.exp(-(t_applied[in_stale] - 0.35) / 0.2)
    np.testing.assert_allclose(applied[in_stale], expected, rtol=1e-12)
    assert np.all(applied[~in_stale] == last)


def test_lockstep_resumes_when_the_client_answers_again(procs, tmp_path):
    """Five unanswered samples (a lost burst): one timeout, free steps, then lockstep again."""
    port = free_udp_port()
    proc = start_sim(port, "--clock", "lockstep", "--lockstep-timeout", "0.2", "--set", "duration_s=2",
                     "--out", str(tmp_path))
    procs.append(proc)
    client = Client(port)
    procs.append(client)
    seen = serve_until_poweroff(client, lambda k: not 50 <= k < 55)
    code, _, err = finish(proc)
    assert code == 0, err
    assert len(seen) == 200
    s = summary_of(tmp_path)
    assert s["lockstep"]["timeouts"] == 1 and s["lockstep"]["resumes"] == 1
    assert s["lockstep"]["free_steps"] >= 4
    events = [e["event"] for e in events_of(tmp_path)]
    assert events.index("lockstep_timeout") < events.index("lockstep_resumed")
    data = read_csv(tmp_path / "vehicle.csv")
    resumed = next(e for e in events_of(tmp_path) if e["event"] == "lockstep_resumed")["t_s"]
    after = data["t"] > resumed + 1e-9
    assert np.all(data["cmd_age_s"][after] == 0.0)  # back in lockstep: every sample answered before its step


# --------------------------------------------------------------------------------------------------
# Realtime pacing, signals, divergence

# What realtime mode promises, none of it a wall-clock speed (the period error and command age figures are
# in benchmarks/bench_realtime.py): step k is released no earlier than t0 + k * period (so the loop takes
# at least the simulated time); a late release is counted as an overrun, never a crash, and the late steps
# run at once, so a stall is caught up instead of shifting the rest of the run; every sample is sent, in
# order; a command never answers a sample not yet sent; without answers the stale policy engages, and
# answers recover it.
REALTIME_S = 3.0
STALL_AT_MS, SKIP_MS = (500, 1000), (1200, 2200)  # SIGSTOP the server at 0.5 s; answer nothing in 1.2-2.2 s


def test_realtime_paces_counts_overruns_catches_up_and_keeps_order(procs, tmp_path):
    port = free_udp_port()
    proc = start_sim(port, "--clock", "realtime", "--set", f"duration_s={REALTIME_S}", "--stale-policy", "hover",
                     "--out", str(tmp_path))
    procs.append(proc)
    client = Client(port)
    procs.append(client)
    client.hello()
    sample_ms, stall_s = [], 0.0
    deadline = time.monotonic() + REALTIME_S + 3 * TIMEOUT_S
    while time.monotonic() < deadline:
        msg = client.recv()
        if msg.get_type() == "ATTITUDE":
            ms = msg.time_boot_ms
            sample_ms.append(ms)
            if not SKIP_MS[0] <= ms < SKIP_MS[1]:
                client.command(ms * 1000, [0.5493] * 4)
            if ms == STALL_AT_MS[0]:  # a stall far longer than a period: the releases after it are late
                t0 = time.monotonic()
                proc.send_signal(signal.SIGSTOP)
                time.sleep(0.5)
                proc.send_signal(signal.SIGCONT)
                stall_s = time.monotonic() - t0
        elif is_poweroff(msg):
            break
    code, _, err = finish(proc)
    assert code == 0, err
    n = int(round(REALTIME_S * 100))
    assert sample_ms == [10 * k for k in range(n)]  # every sample, in order, none skipped
    s = summary_of(tmp_path)
    assert s["status"] == "completed" and s["steps"] == n
    # Paced: never faster than the wall clock (the loop ends at the release of step n).
    assert s["loop_wall_s"] >= REALTIME_S
    # The stall was counted as overruns and caught up: the run is not longer by the stall.
    assert s["realtime"]["overruns"] >= 1 and s["realtime"]["lateness_max_s"] >= 0.5 * stall_s
    assert s["loop_wall_s"] < REALTIME_S + 0.5 * stall_s, (s["loop_wall_s"], stall_s)
    data = read_csv(tmp_path / "vehicle.csv")
    age = data["cmd_age_s"][np.isfinite(data["cmd_age_s"])]
    assert age.size and age.min() >= 0.0  # a command never answers a sample the vehicle has not sent yet
    # No answers in the skip window: the hover policy engaged there; the answers after it made it fresh.
    t, state = data["t"], data["stale_state"]
    window = (t >= SKIP_MS[0] / 1000) & (t < SKIP_MS[1] / 1000)
    assert np.any(state[window] == s["stale_state_codes"]["hover"])
    names = [(e["event"], e["t_s"]) for e in events_of(tmp_path) if e["event"] in ("stale", "fresh")]
    assert any(name == "fresh" and t_s >= SKIP_MS[1] / 1000 for name, t_s in names), names


@pytest.mark.parametrize("sig, expected", [(signal.SIGTERM, 0), (signal.SIGINT, 130)])
def test_signal_finishes_the_step_writes_the_logs_and_exits(procs, tmp_path, sig, expected):
    port = free_udp_port()
    proc = start_sim(port, "--clock", "realtime", "--set", "duration_s=30", "--out", str(tmp_path))
    procs.append(proc)
    client = Client(port)
    procs.append(client)
    client.hello()
    n = 0
    while n < 20:
        if client.recv().get_type() == "ATTITUDE":
            n += 1
    proc.send_signal(sig)
    code, lines, err = finish(proc)
    assert code == expected, err
    s = summary_of(tmp_path)
    assert s["status"] == "stopped" and s["signal"] == sig.name
    assert 20 <= s["steps"] < 3000
    assert len(read_csv(tmp_path / "vehicle.csv")["t"]) == s["steps"]
    assert lines[-1]["event"] == "end" and lines[-1]["exit_code"] == expected
    assert any(is_poweroff(m) for m in iter(lambda: client.conn.recv_match(blocking=True, timeout=1.0), None))


def test_divergence_ends_the_run_with_exit_1(procs, tmp_path):
    port = free_udp_port()
    proc = start_sim(port, "--clock", "lockstep", "--out", str(tmp_path))
    procs.append(proc)
    client = Client(port)
    procs.append(client)
    client.hello()
    while True:
        msg = client.recv()
        if msg.get_type() == "ATTITUDE":
            client.command(msg.time_boot_ms * 1000, [0.0, 1.0, 1.0, 0.0])  # full roll torque
        elif is_poweroff(msg):
            break
    code, lines, err = finish(proc)
    assert code == 1, err
    s = summary_of(tmp_path)
    assert s["status"] == "diverged" and s["steps"] < s["steps_planned"]
    data = read_csv(tmp_path / "vehicle.csv")
    assert len(data["t"]) == s["steps"]
    assert lines[-1] == {"event": "end", "status": "diverged", "message": s["message"], "steps": s["steps"],
                         "exit_code": 1}


# --------------------------------------------------------------------------------------------------
# The Python API


def test_options_are_checked_before_any_socket_opens():
    from aismc_sitl.flight_model import ServerOptions, serve
    from sitl.runner import resolve_spec

    spec = resolve_spec(QUICK, None, None, None)
    url = f"udpin:127.0.0.1:{free_udp_port()}"
    with pytest.raises(ValueError, match="attitude_rate_hz"):
        serve(spec, ServerOptions(url, attitude_rate_hz=2000.0))
    with pytest.raises(ValueError, match="stale_policy"):
        serve(spec, ServerOptions(url, stale_policy="drop"))
    with pytest.raises(ValueError, match="wait_peer_s"):
        serve(spec, ServerOptions(url, clock="lockstep", wait_peer_s=0.0))
    with pytest.raises(ValueError, match="clock"):
        serve(spec, ServerOptions(url, clock="fast"))


def test_freerun_without_peer_starts_at_once_and_waits_for_no_one(tmp_path):
    """``wait_peer_s = 0`` in freerun: ready at once with no peer; rotors at hover (state waiting). Nobody
    commanded the vehicle, so the run is ``uncommanded`` (exit 1), not ``completed``."""
    from aismc_sitl.flight_model import ServerOptions, StaleState, serve
    from sitl.runner import resolve_spec

    spec = resolve_spec(QUICK, None, None, {"duration_s": 1})
    infos = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:
        sink.bind(("127.0.0.1", 0))
        opts = ServerOptions(f"udpout:127.0.0.1:{sink.getsockname()[1]}", clock="freerun", wait_peer_s=0.0,
                             attitude_rate_hz=500.0, out_dir=tmp_path)
        result = serve(spec, opts, ready=infos.append)
    assert infos[0]["peer"] is None and result.exit_code == 1
    assert result.summary["status"] == "uncommanded" and "none of the 0 rotor commands" in result.message
    assert result.summary["steps"] == 500
    assert np.all(result.data["stale_state"] == StaleState.WAITING)
    assert np.all(result.data["w1"] == spec.vehicle.hover_rpm)
    assert np.all(np.isnan(result.data["cmd_time_s"]))


# --------------------------------------------------------------------------------------------------
# Memory of a long run: what is written leaves memory, and nothing logged changes


_VOLATILE = ("wall_time_s", "cpu_time_s", "realtime_factor", "loop_wall_s", "loop_steps_per_s", "loop_cpu_s", "url",
             "peer_heartbeats", "endpoint")


def _serve_answered(out_dir, monkeypatch, flush_s: float, fold: int):
    """Scenario quick for 3 s in lockstep through a lossy, delaying emulated link, answered by a pymavlink
    client in a thread; the log flush and the link-record fold at the given cadence. (result, server)."""
    import threading

    import aismc_sitl.flight_model as ms
    from sitl.runner import resolve_spec

    monkeypatch.setattr(ms, "_FLUSH_INTERVAL_S", flush_s)
    monkeypatch.setattr(ms, "_SUMMARY_INTERVAL_S", flush_s)
    monkeypatch.setattr(ms, "_LINK_RECORD_FOLD", fold)
    servers = []
    real_init = ms._Server.__init__

    def init(self, *args, **kwargs):
        real_init(self, *args, **kwargs)
        servers.append(self)

    monkeypatch.setattr(ms._Server, "__init__", init)
    spec = resolve_spec(QUICK, None, None, {"duration_s": 3, "link.both.loss.kind": "bernoulli",
                                             "link.both.loss.rate": 0.2, "link.both.latency_s": 0.015})
    port = free_udp_port()
    client = Client(port)
    peer = threading.Thread(target=serve_until_poweroff, args=(client, lambda k: True), daemon=True)
    peer.start()
    try:
        result = ms.serve(spec, ms.ServerOptions(f"udpin:127.0.0.1:{port}", clock="lockstep", out_dir=out_dir))
        peer.join(TIMEOUT_S)
    finally:
        client.close()
    return result, servers[0]


def test_written_rows_and_the_link_record_leave_memory_and_the_logs_stay_the_same(tmp_path, monkeypatch):
    """Flushing every step (rows written are dropped, the link's record folded, the running summary rewritten
    from the ages kept) gives the same vehicle.csv, the same summary and the same ``ServerResult.data`` (read
    back from the CSV) as one flush at the end; without ``out_dir`` the data come from memory, the same."""
    often, srv = _serve_answered(tmp_path / "often", monkeypatch, 0.0, 1)
    once, _ = _serve_answered(tmp_path / "once", monkeypatch, 1e9, 1 << 62)
    assert often.summary["steps"] == once.summary["steps"] == 300
    assert srv.logs.rows_written == 300 and len(srv.rows) == 0  # nothing but the ages kept
    assert len(srv.ages) == often.summary["commands"]["cmd_age_s"]["n"] > 200
    assert srv.down.recorded == 0 and srv.down._folded is not None  # folded at every flush
    assert (tmp_path / "often" / "vehicle.csv").read_bytes() == (tmp_path / "once" / "vehicle.csv").read_bytes()

    def stable(path):
        s = json.loads(path.read_text())
        return {k: v for k, v in s.items() if k not in _VOLATILE}

    a, b = stable(tmp_path / "often" / "vehicle_summary.json"), stable(tmp_path / "once" / "vehicle_summary.json")
    assert a == b
    assert a["link"]["down"]["observed"]["lost"] > 30 and a["commands"]["cmd_age_s"]["max"] >= 0.04
    assert list(often.data) == list(once.data)
    for name in often.columns:
        np.testing.assert_array_equal(often.data[name], once.data[name], err_msg=name)
    # Without out_dir the rows stay in memory and are the data; the same values.
    mem, _ = _serve_answered(None, monkeypatch, 0.0, 1)
    assert isinstance(mem.data, dict) and not isinstance(once.data, dict)
    for name in often.columns:
        np.testing.assert_array_equal(mem.data[name], once.data[name], err_msg=name)
    assert mem.summary["commands"] == once.summary["commands"]


# --------------------------------------------------------------------------------------------------
# Issue 13: commanders, lockstep start and resume, client services, the tlog's time


def _gcs_heartbeat(client: Client, system: int = 255, component: int = 190) -> None:
    """A ground station's HEARTBEAT on the client's link (as through a router: two components, one link)."""
    mav = client.mav
    ids = mav.srcSystem, mav.srcComponent
    mav.srcSystem, mav.srcComponent = system, component
    try:
        mav.heartbeat_send(ML.MAV_TYPE_GCS, ML.MAV_AUTOPILOT_INVALID, 0, 0, ML.MAV_STATE_ACTIVE)
    finally:
        mav.srcSystem, mav.srcComponent = ids


def test_a_ground_station_heard_first_neither_starts_lockstep_nor_commands(procs, tmp_path):
    port = free_udp_port()
    proc = start_sim(port, "--clock", "lockstep", "--set", "duration_s=2", "--out", str(tmp_path))
    procs.append(proc)
    client = Client(port)
    procs.append(client)
    deadline, end = time.monotonic() + TIMEOUT_S, None
    while end is None or time.monotonic() < end:  # only the GCS: the vehicle answers, and keeps waiting
        assert time.monotonic() < deadline, "the vehicle never answered the ground station"
        _gcs_heartbeat(client)
        msg = client.conn.recv_match(blocking=True, timeout=0.1)
        assert msg is None or msg.get_type() != "ATTITUDE"
        if msg is not None and msg.get_type() == "HEARTBEAT":
            assert msg.system_status == ML.MAV_STATE_STANDBY
            end = end or time.monotonic() + 0.8  # it has heard us: 0.8 s more of STANDBY, no sample
    seen = serve_until_poweroff(client, lambda k: True)
    code, lines, err = finish(proc)
    assert code == 0, err
    assert len(seen) == 200
    assert lines[0]["peer"] == {"system": 1, "component": 191, "type": ML.MAV_TYPE_ONBOARD_CONTROLLER}
    s = summary_of(tmp_path)
    assert s["commanders"] == [{"system": 1, "component": 191}]
    assert s["commanders_from"] == "first onboard controller heartbeat"
    assert s["heard"]["255:190"] == ML.MAV_TYPE_GCS
    assert s["commands"]["accepted"] == 200 and s["lockstep"]["timeouts"] == 0


def test_every_command_refused_is_an_uncommanded_run_said_once_on_stderr(procs, tmp_path):
    port = free_udp_port()
    proc = start_sim(port, "--clock", "realtime", "--set", "duration_s=1", "--allow", "1:99", "--out", str(tmp_path))
    procs.append(proc)
    client = Client(port)
    procs.append(client)
    seen = serve_until_poweroff(client, lambda k: True)
    code, lines, err = finish(proc)
    assert len(seen) == 100
    assert code == 1 and lines[-1]["status"] == "uncommanded"
    s = summary_of(tmp_path)
    assert s["status"] == "uncommanded" and s["commands"]["accepted"] == 0
    assert s["commands"]["refused"]["not_allowed"] == s["commands"]["received"] > 0
    assert "refused: not_allowed" in s["message"]
    said = [line for line in err.splitlines() if "refusing rotor commands" in line]
    assert len(said) == 1 and "from 1:191" in said[0] and "not_allowed" in said[0] and "1:99" in said[0]


def test_lockstep_resumes_when_the_returning_answers_are_too_old(procs, tmp_path):
    """After a timeout the vehicle free-runs far ahead, so the commander's next answers are refused as too
    old; they still prove it is back, and lockstep resumes (a late companion is not refused forever)."""
    port = free_udp_port()
    # 200 s of sim: free-running the rest of it takes the vehicle about a second of wall time, so the answers
    # of a client back after 0.05 s arrive while it still free-runs, however loaded the machine (with 20 s
    # the vehicle could reach the end first, a race, not the rule under test).
    proc = start_sim(port, "--clock", "lockstep", "--lockstep-timeout", "0.2", "--max-command-age", "0.03",
                     "--set", "duration_s=200", "--out", str(tmp_path))
    procs.append(proc)
    client = Client(port)
    procs.append(client)
    client.hello()
    seen = 0
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        msg = client.pending.pop(0) if client.pending else client.conn.recv_match(blocking=True, timeout=1.0)
        if msg is None:
            if proc.poll() is not None:  # the run ended; its final heartbeats may have been lost in the backlog
                break
            continue
        if is_poweroff(msg):
            break
        if msg.get_type() != "ATTITUDE":
            continue
        seen += 1
        if 50 <= seen - 1 < 55:  # silent for five samples: one timeout, and the vehicle free-runs ...
            continue
        if seen - 1 == 55:
            time.sleep(0.05)  # ... far ahead while we are away: every answer from the backlog is too old
        client.command(msg.time_boot_ms * 1000, [0.55] * 4)
    code, _, err = finish(proc, timeout=60.0)
    assert code == 0, err
    s = summary_of(tmp_path)
    assert s["commands"]["refused"]["too_old"] > 0
    assert s["lockstep"]["timeouts"] >= 1 and s["lockstep"]["resumes"] == s["lockstep"]["timeouts"]
    # lockstep again, not free-running to the end (the old rule: every one of the 1,949 steps after the timeout)
    assert s["lockstep"]["free_steps"] < s["steps"] - 56


def test_lockstep_tlog_time_runs_forward_from_the_first_entry(session):
    log = mavutil.mavlink_connection(str(session.out / "telemetry.tlog"), dialect="common")
    stamps, first = [], None
    while (msg := log.recv_match()) is not None:
        stamps.append(msg._timestamp)
        first = first or msg
    assert len(stamps) > 400
    assert stamps[0] > 1e9  # a Unix time, not 1970
    assert all(b >= a for a, b in zip(stamps, stamps[1:]))


def test_a_client_reads_and_sets_parameters_and_asks_for_autopilot_version(procs, tmp_path):
    port = free_udp_port()
    proc = start_sim(port, "--clock", "realtime", "--set", "duration_s=2", "--out", str(tmp_path))
    procs.append(proc)
    client = Client(port, 255, 190)
    procs.append(client)
    client.hello()
    client.mav.param_request_list_send(1, 1)
    client.mav.param_set_send(1, 1, b"SIM_MAX_CMD_AGE", 0.2, ML.MAV_PARAM_TYPE_REAL32)
    client.mav.param_set_send(1, 1, b"SIM_STALE_POLICY", 7.0, ML.MAV_PARAM_TYPE_REAL32)  # not a policy: refused
    client.mav.command_long_send(1, 1, ML.MAV_CMD_REQUEST_MESSAGE, 0, ML.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    client.mav.command_long_send(1, 1, ML.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0)
    values, acks, version, sys_status = {}, {}, None, None
    deadline = time.monotonic() + TIMEOUT_S
    while time.monotonic() < deadline and not is_poweroff(msg := client.recv()):
        kind = msg.get_type()
        if kind == "PARAM_VALUE":
            values.setdefault(msg.param_id, []).append((msg.param_value, msg.param_count, msg.param_index))
        elif kind == "COMMAND_ACK":
            acks[msg.command] = msg.result
        elif kind == "AUTOPILOT_VERSION":
            version = msg
        elif kind == "SYS_STATUS":
            sys_status = msg
    finish(proc)
    assert len(values) == 6 and all(v[0][1] == 6 for v in values.values())
    assert values["SIM_MAX_CMD_AGE"][-1][0] == pytest.approx(0.2)  # set, and the PARAM_VALUE says so
    assert values["SIM_STALE_POLICY"][-1][0] == 1.0  # refused: still hover
    assert acks == {ML.MAV_CMD_REQUEST_MESSAGE: ML.MAV_RESULT_ACCEPTED, ML.MAV_CMD_GET_HOME_POSITION: ML.MAV_RESULT_UNSUPPORTED}
    assert version is not None and version.capabilities & ML.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    assert sys_status is not None and sys_status.voltage_battery == 65535
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    sets = [e["detail"] for e in events if e["event"] == "param_set"]
    assert [(e["param"], e["accepted"]) for e in sets] == [("SIM_MAX_CMD_AGE", True), ("SIM_STALE_POLICY", False)]
