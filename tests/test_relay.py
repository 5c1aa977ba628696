"""The relay as a process: real UDP between two bare pymavlink peers written here, and the full loop.

The peers are plain ``mavutil`` connections (MAVLink 2), one on each side of ``aismc-sitl relay``;
both live in this process, so a one-way delay is ``time.monotonic()`` at the receiver minus the same
clock at the sender. Topology of the peer tests: the vehicle peer sends to the relay's ``udpin`` side
``a``; the relay's side ``b`` is ``udpout`` to the companion peer, which learns the relay's address from
the first frame it receives. Every wait is bounded by a timeout.
"""

from __future__ import annotations

import json
import os
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"  # before any connection is made: pymavlink picks the v2 dialect from it

from pymavlink import mavutil  # noqa: E402

from mavlink_bridge.link import LinkDirection

from mavlink_bridge.link_spec import PRESETS  # noqa: E402
from aismc_sitl.relay import SUMMARY_NAME, TLOG_NAME, RelayError, RelayExit, RelayOptions, load_link, run_relay  # noqa: E402
from sitl.runner import derived_seeds  # noqa: E402
from sitl.scenario import scenario_from_mapping  # noqa: E402

# slow: starts processes or runs long simulations; `pytest -m "not slow"` is the quick development run
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
QUICK = REPO / "scenarios" / "examples" / "quick.yaml"
CLI = [sys.executable, "-m", "aismc_sitl.cli"]
ML = mavutil.mavlink
TIMEOUT_S = 10.0  # bound of every single wait


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Peer:
    """A bare pymavlink endpoint that keeps the bytes it sent and timestamps the datagrams it receives."""

    def __init__(self, url: str, sysid: int, compid: int):
        self.conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid, dialect="common")
        self.mav = self.conn.mav
        self.parser = ML.MAVLink(None)
        self.parser.robust_parsing = True
        self.fd = self.conn.port.fileno()
        self.sent: list[bytes] = []
        self.datagrams: list[tuple[float, bytes]] = []  # (monotonic arrival, raw datagram)
        self.msgs: list[tuple[float, object]] = []  # (monotonic arrival, parsed message)

    def close(self) -> None:
        self.conn.close()

    def send(self, msg) -> float:
        """Pack with our next sequence number, write one datagram; the monotonic send time."""
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sent.append(bytes(buf))
        t = time.monotonic()
        self.conn.write(buf)
        return t

    def drain(self) -> int:
        """Read every datagram waiting now (stamped at once); the number of messages parsed."""
        n = 0
        while True:
            data = self.conn.recv()
            if not data:
                return n
            t = time.monotonic()
            self.datagrams.append((t, bytes(data)))
            for msg in self.parser.parse_buffer(data) or []:
                self.msgs.append((t, msg))
                n += 1

    def of_type(self, mtype: str) -> list[tuple[float, object]]:
        return [(t, m) for t, m in self.msgs if m.get_type() == mtype]


def pump(peers: list[Peer], until: float) -> None:
    """Receive on every peer until the monotonic time ``until``."""
    fds = {p.fd: p for p in peers}
    while (left := until - time.monotonic()) > 0:
        readable, _, _ = select.select(list(fds), [], [], left)
        for fd in readable:
            fds[fd].drain()


def loopback_round_trips(n: int = 100) -> np.ndarray:
    """Round-trip times (s) of a bare UDP ping-pong over loopback in this process, each reply read through
    select() as pump() reads: what the machine gives right now, the yardstick for a relay's added delay."""
    a, b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        a.bind(("127.0.0.1", 0))
        b.bind(("127.0.0.1", 0))
        rtt = []
        for _ in range(n):
            t0 = time.monotonic()
            a.sendto(b"x" * 60, b.getsockname())
            select.select([b], [], [], 1.0)
            data, peer = b.recvfrom(100)
            b.sendto(data, peer)
            select.select([a], [], [], 1.0)
            a.recvfrom(100)
            rtt.append(time.monotonic() - t0)
            time.sleep(0.002)
        return np.array(rtt)
    finally:
        a.close()
        b.close()


def write_link(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "link.yaml"
    path.write_text(text)
    return path


class Relay:
    """``aismc-sitl relay`` as a subprocess: started, its ready line read, stopped by a signal."""

    def __init__(self, link: str, a: str, b: str, out: Path | None, *args: str):
        cmd = [*CLI, "relay", "--a", a, "--b", b, "--link", link, *args]
        if out is not None:
            cmd += ["--out", str(out)]
        self.out = out
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
        ready, _, _ = select.select([self.proc.stdout], [], [], TIMEOUT_S)
        line = self.proc.stdout.readline() if ready else ""
        if not line:
            self.proc.kill()
            _, err = self.proc.communicate()
            pytest.fail(f"the relay printed no ready line; stderr: {err}")
        self.ready = json.loads(line)

    def stop(self, signum: int = signal.SIGTERM) -> tuple[int, str, str]:
        if self.proc.poll() is None:
            self.proc.send_signal(signum)
        try:
            out, err = self.proc.communicate(timeout=TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate()
            pytest.fail(f"the relay did not exit within {TIMEOUT_S} s of signal {signum}; stderr: {err}")
        return self.proc.returncode, out, err

    def summary(self) -> dict:
        assert self.out is not None
        return json.loads((self.out / SUMMARY_NAME).read_text())


@pytest.fixture
def bench(tmp_path):
    """Relay between a vehicle peer (udpout to side a) and a companion peer (udpin, side b is udpout to it)."""
    made: list = []

    def make(link: str, *args: str) -> tuple[Relay, Peer, Peer]:
        pa, pb = free_udp_port(), free_udp_port()
        companion = Peer(f"udpin:127.0.0.1:{pb}", 1, 191)
        made.append(companion)
        relay = Relay(link, f"udpin:127.0.0.1:{pa}", f"udpout:127.0.0.1:{pb}", tmp_path / "relay", *args)
        made.append(relay)
        vehicle = Peer(f"udpout:127.0.0.1:{pa}", 1, 1)
        made.append(vehicle)
        return relay, vehicle, companion

    yield make
    for obj in reversed(made):
        if isinstance(obj, Relay):
            if obj.proc.poll() is None:
                obj.proc.kill()
                obj.proc.communicate()
        else:
            obj.close()


def handshake(vehicle: Peer, companion: Peer) -> None:
    """Vehicle HEARTBEATs until one reaches the companion (which then knows the relay's address)."""
    deadline = time.monotonic() + TIMEOUT_S
    while not companion.of_type("HEARTBEAT"):
        assert time.monotonic() < deadline, "no HEARTBEAT crossed the relay"
        vehicle.send(vehicle.mav.heartbeat_encode(ML.MAV_TYPE_QUADROTOR, ML.MAV_AUTOPILOT_GENERIC, 0, 0, ML.MAV_STATE_ACTIVE))
        pump([vehicle, companion], time.monotonic() + 0.05)


def attitude(peer: Peer, k: int):
    return peer.mav.attitude_encode(k, 0.01 * k, -0.02, 0.3, 0.1, -0.1, 0.05)


# --------------------------------------------------------------------------------------------------
# --link: a preset, or a link section read exactly as a scenario's


SECTION = {
    "preset": "cellular-lte",
    "both": {"latency_s": 0.02, "jitter": {"std_s": 0.001}},
    "down": {"loss": {"kind": "gilbert_elliott", "rate": 0.05, "mean_burst": 2.0},
             "per_message": {"ATTITUDE": {"duplicate_p": 0.1}}},
}


def test_load_link_preset_and_file_forms_agree_with_the_scenario_loader(tmp_path):
    import yaml

    assert load_link("wifi") is PRESETS["wifi"]
    expected = scenario_from_mapping({"name": "x", "controller": {"name": "pid"}, "link": SECTION}, "x", tmp_path).link
    bare = tmp_path / "bare.yaml"
    bare.write_text(yaml.safe_dump(SECTION))
    nested = tmp_path / "scenario-like.yaml"
    nested.write_text(yaml.safe_dump({"name": "anything", "link": SECTION}))
    assert load_link(bare) == expected == load_link(str(nested))
    assert expected.down.latency_s == 0.02 and expected.up.jitter.std_s == 0.001  # merged onto the preset
    assert expected.down.per_message["ATTITUDE"].duplicate_p == 0.1


def test_load_link_takes_a_builtin_scenario_by_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no scenarios/ folder here: the name is the built-in's
    assert load_link("link/latency-20ms") == load_link(str(REPO / "scenarios" / "link" / "latency-20ms.yaml"))
    assert load_link("link/latency-20ms").up.latency_s == 0.02
    with pytest.raises(RelayError, match="neither a link preset"):
        load_link("link/latency-21ms")


@pytest.mark.parametrize(
    "text, match",
    [
        ("name: quick\nduration_s: 5\n", "a scenario file with no link section"),
        ("down: {loss: {kind: bernoulli, rate: 1.5}}\n", r"down\.loss\.rate: expected a number in \[0, 1\)"),
        ("link: {up: {per_message: {ATTITUD: {}}}}\n", r"link\.up\.per_message\.ATTITUD: .*did you mean ATTITUDE"),
        ("- 1\n", "expected a mapping"),
    ],
)
def test_load_link_names_the_bad_key(tmp_path, text, match):
    path = write_link(tmp_path, text)
    with pytest.raises(RelayError, match=match):
        load_link(path)


def test_run_relay_python_api_stops_after_duration(tmp_path):
    events = []
    options = RelayOptions(a_url=f"udpin:127.0.0.1:{free_udp_port()}", b_url=f"udpout:127.0.0.1:{free_udp_port()}",
                           duration_s=0.2, out_dir=tmp_path)
    result = run_relay(PRESETS["ideal"], options, ready=events.append)
    assert result.exit is RelayExit.DURATION and result.exit_code == 0
    assert [e["event"] for e in events] == ["ready"] and events[0]["link"]["preset"] == "ideal"
    assert json.loads((tmp_path / SUMMARY_NAME).read_text())["exit"] == "duration"
    with pytest.raises(ValueError, match="duration_s"):
        RelayOptions(a_url="udpin:127.0.0.1:1", b_url="udpout:127.0.0.1:2", duration_s=0)


# --------------------------------------------------------------------------------------------------
# (1) acceptance: configured latency, measured one way by the receiving peer


def test_latency_20ms_each_way_median_is_the_link_plus_what_the_machine_adds(bench, tmp_path):
    """The one-way delay is never below the configured 20 ms, and its median exceeds 20 ms by no more than
    the relay's own dispatch lateness (its summary) plus a bare loopback round trip measured here first,
    at their 99th percentiles: a bound from this machine's state, not a fixed number of milliseconds."""
    rtt = loopback_round_trips()
    relay, vehicle, companion = bench(str(write_link(tmp_path, "both: {latency_s: 0.02}\n")), "--seed", "3")
    handshake(vehicle, companion)
    n, period = 300, 0.01
    sent_down: dict[int, float] = {}
    sent_up: dict[int, float] = {}
    t_next = time.monotonic()
    for k in range(1, n + 1):
        sent_down[k] = vehicle.send(attitude(vehicle, k))
        sent_up[k] = companion.send(companion.mav.set_actuator_control_target_encode(k, 0, 1, 1, [0.5] * 8))
        t_next += period
        pump([vehicle, companion], t_next)
    pump([vehicle, companion], time.monotonic() + 0.2)
    code, _, err = relay.stop()
    assert code == 0, err

    down = np.array([t - sent_down[m.time_boot_ms] for t, m in companion.of_type("ATTITUDE")])
    up = np.array([t - sent_up[m.time_usec] for t, m in vehicle.of_type("SET_ACTUATOR_CONTROL_TARGET")])
    s = relay.summary()
    rtt_p99 = float(np.quantile(rtt, 0.99))
    for name, d in (("down", down), ("up", up)):
        assert len(d) == n, f"{name}: {len(d)} of {n} arrived"
        med = float(np.median(d))
        late_p99 = s["directions"][name]["dispatch_late_s"]["p99"]
        print(f"{name}: one-way delay median {med * 1e3:.3f} ms p99 {np.quantile(d, 0.99) * 1e3:.3f} ms "
              f"min {d.min() * 1e3:.3f} max {d.max() * 1e3:.3f} ms; relay dispatch late p99 {late_p99 * 1e3:.3f} ms, "
              f"bare loopback round trip p99 {rtt_p99 * 1e3:.3f} ms")
        assert d.min() > 0.0199, f"{name}: a frame arrived {d.min() * 1e3:.3f} ms after it was sent"
        assert med - 0.02 <= late_p99 + rtt_p99, f"{name}: median one-way delay {med * 1e3:.3f} ms"
    for name in ("down", "up"):
        lat = s["directions"][name]["latency_s"]
        assert lat["median"] == pytest.approx(0.02, abs=1e-9), lat  # the link's own delay: exactly as configured


# --------------------------------------------------------------------------------------------------
# (2) Bernoulli loss: the right fraction, the seed's exact fates, and seq gaps that account for them


def test_bernoulli_loss_fraction_and_seq_gaps(bench, tmp_path):
    from scipy.stats import binom

    seed, n, rate = 11, 1000, 0.2
    link_file = write_link(tmp_path, f"down: {{loss: {{kind: bernoulli, rate: {rate}}}}}\n")
    relay, vehicle, companion = bench(str(link_file), "--seed", str(seed))
    first_seq = vehicle.mav.seq
    for k in range(n):  # the vehicle peer's first frames: nothing else went through 'down' before
        vehicle.send(attitude(vehicle, k))
        if k % 20 == 19:
            pump([companion], time.monotonic() + 0.005)
    pump([companion], time.monotonic() + 0.3)
    code, _, err = relay.stop()
    assert code == 0, err

    got = [m for _, m in companion.of_type("ATTITUDE")]
    lo, hi = binom.interval(0.999, n, 1.0 - rate)
    assert lo <= len(got) <= hi, f"{len(got)} of {n} received, 99.9 % interval [{lo}, {hi}]"

    # The receiver's view, from MAVLink seq alone: each gap of d counts d - 1 lost (plus the ends).
    seqs = [m.get_seq() for m in got]
    lost_by_seq = (seqs[0] - first_seq) & 255
    index = lost_by_seq
    indices = [index]
    for prev, cur in zip(seqs, seqs[1:]):
        d = (cur - prev) & 255
        assert 1 <= d < 128, f"seq step {prev} -> {cur}"
        lost_by_seq += d - 1
        index += d
        indices.append(index)
    lost_by_seq += n - 1 - index
    assert lost_by_seq == n - len(got)
    assert [m.time_boot_ms for m in got] == indices  # frames unchanged: seq and payload agree

    s = relay.summary()["directions"]["down"]
    assert s["received"] == n and s["written"] == len(got) and s["lost"] == n - len(got)
    # The seed fixes which frames are lost: the same stream in-process gives the same fates.
    oracle = LinkDirection(load_link(link_file).down, derived_seeds(seed)[3])
    for k in range(n):
        oracle.submit(0.0, k.to_bytes(2, "little"), "ATTITUDE")
    expected = [int.from_bytes(b, "little") for b in oracle.pop_due(1.0)]
    assert indices == expected


# --------------------------------------------------------------------------------------------------
# (3) + (4) ideal link: everything, in order, bit for bit; garbage counted and not forwarded


def test_ideal_link_forwards_every_frame_bit_identical_in_order(bench):
    relay, vehicle, companion = bench("ideal")
    handshake(vehicle, companion)
    n0 = len(vehicle.sent)  # the handshake heartbeats: forwarded too
    mav = vehicle.mav
    garbage = [b"\x00\x01 not mavlink", bytearray(attitude(vehicle, 0).pack(mav))]
    garbage[1][-1] ^= 0xFF  # bad CRC
    vehicle.mav.seq = (vehicle.mav.seq + 1) % 256  # the corrupt frame used a seq number
    n = 200
    for k in range(n):
        kind = k % 5
        if kind == 0:
            msg = attitude(vehicle, k)
        elif kind == 1:
            msg = mav.statustext_encode(ML.MAV_SEVERITY_INFO, f"frame {k}".encode())
        elif kind == 2:
            msg = mav.set_actuator_control_target_encode(k, 0, 1, 191, [0.0] * 8)  # MAVLink 2 trims the zeros
        elif kind == 3:
            msg = mav.param_value_encode(b"RELAY_TEST", float(k), ML.MAV_PARAM_TYPE_REAL32, n, k)
        else:
            msg = mav.command_long_encode(1, 1, ML.MAV_CMD_DO_SET_MODE, 0, 1, 2, 3, 4, 5, 6, float(k))
        vehicle.send(msg)
        if k in (50, 150):
            vehicle.conn.write(bytes(garbage[k // 100]))
        if k % 10 == 9:
            pump([companion], time.monotonic() + 0.002)
    for _ in range(20):  # and the other way
        companion.send(companion.mav.heartbeat_encode(ML.MAV_TYPE_ONBOARD_CONTROLLER, ML.MAV_AUTOPILOT_INVALID,
                                                      0, 0, ML.MAV_STATE_ACTIVE))
    pump([vehicle, companion], time.monotonic() + 0.3)
    code, _, err = relay.stop()
    assert code == 0, err

    received = b"".join(d for _, d in companion.datagrams)
    assert received == b"".join(vehicle.sent)  # every frame, in order, byte for byte, nothing else
    assert [bytes(m.get_msgbuf()) for _, m in companion.msgs] == vehicle.sent
    assert [bytes(m.get_msgbuf()) for _, m in vehicle.msgs] == companion.sent and len(companion.sent) == 20

    s = relay.summary()
    down = s["directions"]["down"]
    assert down["received"] == down["written"] == n0 + n
    assert down["lost"] == 0 and down["duplicated"] == 0
    assert s["sides"]["a"]["garbage"] == 2 and s["sides"]["b"]["garbage"] == 0
    assert s["link"]["preset"] == "ideal"
    tlog = (relay.out / TLOG_NAME).read_bytes()  # 8-byte timestamp + frame, per forwarded frame
    assert len(tlog) == sum(8 + len(b) for b in vehicle.sent + companion.sent)


@pytest.mark.parametrize("dialect, forwarded", [("common", False), ("ardupilotmega", True)])
def test_messages_outside_the_dialect_are_garbage(bench, dialect, forwarded):
    from pymavlink.dialects.v20 import ardupilotmega

    relay, vehicle, companion = bench("ideal", "--dialect", dialect)
    apm = ardupilotmega.MAVLink(None, srcSystem=1, srcComponent=1)
    apm.seq = 200
    ahrs2 = bytes(apm.ahrs2_encode(0.1, 0.2, 0.3, 10.0, 470000000, 80000000).pack(apm))  # not in common
    vehicle.conn.write(ahrs2)
    vehicle.send(attitude(vehicle, 1))
    pump([companion], time.monotonic() + 0.3)
    code, _, err = relay.stop()
    assert code == 0, err
    received = b"".join(d for _, d in companion.datagrams)
    assert received == (ahrs2 if forwarded else b"") + vehicle.sent[0]
    side_a = relay.summary()["sides"]["a"]
    assert side_a["garbage_by_reason"] == ({} if forwarded else {"unknown_id": 1})


def relay_heartbeats(peer: Peer) -> list:
    return [m for _, m in peer.of_type("HEARTBEAT") if m.get_srcComponent() == 240]


def test_heartbeat_option_announces_the_relay_on_both_sides(bench):
    relay, vehicle, companion = bench("ideal", "--heartbeat")
    vehicle.send(attitude(vehicle, 0))  # a udpin side learns its peer from what it receives
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline and not (relay_heartbeats(vehicle) and relay_heartbeats(companion)):
        pump([vehicle, companion], time.monotonic() + 0.05)
    code, _, err = relay.stop()
    assert code == 0, err
    for peer in (vehicle, companion):
        hb = relay_heartbeats(peer)
        assert hb, "no HEARTBEAT from the relay"
        assert hb[0].type == ML.MAV_TYPE_GENERIC and hb[0].get_srcSystem() == 1
    assert relay.summary()["heartbeats_sent"] >= 1


# --------------------------------------------------------------------------------------------------
# (5) bad input: one line on stderr, exit 2


@pytest.mark.parametrize(
    "link, args, expected",
    [
        ("no-such-preset", (), "'no-such-preset': neither a link preset"),
        ("@bad-key", (), "link.yaml: both.latency: unknown key; expected one of"),
        ("@bad-yaml", (), "malformed YAML"),
        ("ideal", ("--a", "bogus:1:2"), "expected a connection string"),
    ],
)
def test_bad_input_exits_2_with_one_message(tmp_path, link, args, expected):
    if link == "@bad-key":
        link = str(write_link(tmp_path, "both: {latency: 0.02}\n"))
    elif link == "@bad-yaml":
        link = str(write_link(tmp_path, "both: {latency_s: [\n"))
    a = f"udpin:127.0.0.1:{free_udp_port()}"
    b = f"udpout:127.0.0.1:{free_udp_port()}"
    argv = ["--a", a, "--b", b, "--link", link]
    if args:
        argv[argv.index(args[0]) + 1] = args[1]
    proc = subprocess.run([*CLI, "relay", *argv], capture_output=True, text=True, cwd=REPO, timeout=30)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("aismc-sitl relay: error: "), proc.stderr
    assert expected in lines[0]
    assert proc.stdout == ""


def test_port_in_use_exits_2(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        proc = subprocess.run([*CLI, "relay", "--a", f"udpin:127.0.0.1:{port}", "--b", f"udpout:127.0.0.1:{free_udp_port()}",
                               "--link", "ideal"], capture_output=True, text=True, cwd=REPO, timeout=30)
    assert proc.returncode == 2
    assert proc.stderr.startswith("aismc-sitl relay: error: ") and "already in use" in proc.stderr


# --------------------------------------------------------------------------------------------------
# (6) signals and --duration: the summary is written with the counters


@pytest.mark.parametrize("signum, code", [(signal.SIGTERM, 0), (signal.SIGINT, 130)])
def test_signal_writes_summary(bench, signum, code):
    relay, vehicle, companion = bench("ideal")
    assert relay.ready["event"] == "ready" and relay.ready["a"].startswith("udpin:") and relay.ready["link"]["preset"] == "ideal"
    for k in range(10):
        vehicle.send(attitude(vehicle, k))
    pump([companion], time.monotonic() + 0.3)
    rc, out, err = relay.stop(signum)
    assert rc == code, err
    assert json.loads(out.strip().splitlines()[-1])["exit"] == ("terminated" if signum == signal.SIGTERM else "interrupted")
    s = relay.summary()
    down = s["directions"]["down"]
    assert (down["received"], down["delivered"], down["written"], down["lost"]) == (10, 10, 10, 0)
    assert s["directions"]["up"]["received"] == 0
    assert len(companion.of_type("ATTITUDE")) == 10


def test_duration_stops_by_itself(tmp_path):
    out = tmp_path / "relay"
    proc = subprocess.run([*CLI, "relay", "--a", f"udpin:127.0.0.1:{free_udp_port()}",
                           "--b", f"udpout:127.0.0.1:{free_udp_port()}", "--link", "ideal", "--duration", "0.5",
                           "--out", str(out)], capture_output=True, text=True, cwd=REPO, timeout=30)
    assert proc.returncode == 0, proc.stderr
    events = [json.loads(line) for line in proc.stdout.splitlines()]
    assert [e["event"] for e in events] == ["ready", "exit"] and events[1]["exit"] == "duration"
    s = json.loads((out / SUMMARY_NAME).read_text())
    assert 0.5 <= s["timing"]["run_time_s"] < 1.5


# --------------------------------------------------------------------------------------------------
# End to end: flight model <-> relay (20 ms each way) <-> companion


def test_sim_relay_companion_end_to_end(tmp_path):
    rtt = loopback_round_trips()
    pa, pb = free_udp_port(), free_udp_port()
    link_file = write_link(tmp_path, "both: {latency_s: 0.02}\n")
    relay = Relay(str(link_file), f"udpin:127.0.0.1:{pa}", f"udpin:127.0.0.1:{pb}", tmp_path / "relay")
    procs = []
    try:
        sim = subprocess.Popen([*CLI, "sim", str(QUICK), "--connect", f"udpout:127.0.0.1:{pa}", "--clock", "realtime",
                                "--wait-peer", "10", "--out", str(tmp_path / "sim")],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
        procs.append(sim)
        comp = subprocess.Popen([*CLI, "companion", str(QUICK), "--connect", f"udpout:127.0.0.1:{pb}",
                                 "--out", str(tmp_path / "companion")],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
        procs.append(comp)
        for p in procs:
            try:
                p.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                pytest.fail(f"{p.args[3]} did not finish within 30 s")
        assert sim.returncode == 0, sim.stderr
        assert comp.returncode == 0, comp.stderr
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate()
        code, _, err = relay.stop()
    assert code == 0, err

    import csv

    with open(tmp_path / "sim" / "vehicle.csv") as f:
        rows = list(csv.DictReader(f))
    age = np.array([float(r["cmd_age_s"]) for r in rows if float(r["stale_state"]) == 0.0])
    assert len(age) > 0.8 * len(rows)
    med = float(np.median(age))
    print(f"cmd_age_s median {med * 1e3:.1f} ms over {len(age)} fresh steps of {len(rows)}")
    s = relay.summary()
    # Never fresher than the link's 40 ms round trip; older by at most the step that applies it (10 ms) and
    # what this machine adds: the relay's dispatch lateness both ways and a bare loopback round trip.
    added = sum(s["directions"][name]["dispatch_late_s"]["p99"] for name in ("down", "up")) + float(np.quantile(rtt, 0.99))
    assert 0.040 <= med <= 0.050 + added + 1e-9, (med, added)
    for name in ("down", "up"):
        assert s["directions"][name]["written"] > 400
