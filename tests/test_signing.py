"""MAVLink 2 signing (mavlink_bridge/signing.py) and who may command the vehicle, with real sockets and processes."""

from __future__ import annotations

import hashlib
import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from mavlink_bridge.endpoint import Endpoint
from mavlink_bridge.signing import KEY_ENV, SigningError, enable, generate_key, load_key, now_10us
from aismc_sitl.launcher import free_udp_port

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

# slow: starts processes or runs long simulations; `pytest -m "not slow"` is the quick development run
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
QUICK = ROOT / "scenarios" / "examples" / "quick.yaml"


# -- the key -------------------------------------------------------------------------------------------
def test_key_from_hex_file_passphrase_file_and_environment(tmp_path):
    key = generate_key()
    hex_file = tmp_path / "key.hex"
    hex_file.write_text(key.hex() + "\n")
    hex_file.chmod(0o600)
    assert load_key(hex_file, env={}) == key
    phrase = tmp_path / "phrase"
    phrase.write_text("correct horse battery staple\n")
    phrase.chmod(0o600)
    assert load_key(phrase, env={}) == hashlib.sha256(b"correct horse battery staple").digest()  # as MAVProxy
    assert load_key(None, env={KEY_ENV: key.hex()}) == key
    assert load_key(None, env={}) is None
    assert load_key(hex_file, env={KEY_ENV: "other"}) == key  # the file wins


def test_bad_key_sources_are_clear_errors_that_never_show_the_key(tmp_path, capsys):
    with pytest.raises(SigningError, match=r"signing key file .*missing: cannot read it"):
        load_key(tmp_path / "missing", env={})
    empty = tmp_path / "empty"
    empty.write_text("  \n")
    with pytest.raises(SigningError, match="empty"):
        load_key(empty, env={})
    with pytest.raises(SigningError, match=rf"\${KEY_ENV}: empty"):
        load_key(None, env={KEY_ENV: ""})
    shared = tmp_path / "shared"
    shared.write_text("s3cret-passphrase")
    shared.chmod(0o644)
    load_key(shared, env={})
    err = capsys.readouterr().err
    assert "readable by other users" in err and "s3cret" not in err


def test_a_key_must_be_32_bytes():
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{free_udp_port()}", source_system=1)
    try:
        with pytest.raises(SigningError, match="32 bytes"):
            enable(conn.mav, b"short")
    finally:
        conn.close()


# -- the endpoint ----------------------------------------------------------------------------------------
@pytest.fixture
def vehicle_and_companion():
    key = generate_key()
    port = free_udp_port()
    vehicle = Endpoint(f"udpin:127.0.0.1:{port}", 1, 1, signing_key=key).start()
    companion = Endpoint(f"udpout:127.0.0.1:{port}", 1, 191, signing_key=key).start()
    yield key, port, vehicle, companion
    vehicle.stop()
    companion.stop()


def _drain(ep: Endpoint, settle_s: float = 0.05) -> list:
    time.sleep(settle_s)
    return ep.poll()


def _command(mav, usec: int = 1000):
    return mav.set_actuator_control_target_encode(usec, 0, 1, 1, [0.5] * 8)


def test_signed_frames_pass_and_unsigned_wrong_key_and_replays_are_refused_by_reason(vehicle_and_companion):
    key, port, vehicle, companion = vehicle_and_companion
    companion.send(_command(companion.mav, 1000))
    got = _drain(vehicle)
    assert [m.get_type() for m in got] == ["SET_ACTUATOR_CONTROL_TARGET"]
    assert got[0].get_signed()
    captured = bytes(got[0].get_msgbuf())

    plain = Endpoint(f"udpout:127.0.0.1:{port}", 1, 191).start()  # spoofs the companion's ids, no key
    wrong = Endpoint(f"udpout:127.0.0.1:{port}", 1, 191, signing_key=generate_key()).start()
    replay = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        plain.send(_command(plain.mav, 2000))
        wrong.send(_command(wrong.mav, 3000))
        replay.sendto(captured, ("127.0.0.1", port))
        assert _drain(vehicle) == []
        assert vehicle.guard.summary()["refused"] == {"unsigned": 1, "bad_signature": 1, "replay": 1}
        assert vehicle.stats["signing_refused"] == 3 and vehicle.stats["bad_data"] == 0
        companion.send(_command(companion.mav, 4000))  # the genuine stream still gets through
        assert [m.time_usec for m in _drain(vehicle)] == [4000]
    finally:
        plain.stop()
        wrong.stop()
        replay.close()


def test_a_forged_future_timestamp_does_not_lock_out_the_genuine_stream(vehicle_and_companion):
    """pymavlink alone records a frame's timestamp before checking its signature: one forged frame with a
    far-future timestamp and the companion's ids would make every genuine frame after it 'old'."""
    key, port, vehicle, companion = vehicle_and_companion
    companion.send(_command(companion.mav, 1000))
    assert len(_drain(vehicle)) == 1
    forger = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=191,
                                        dialect="common")
    try:
        forger.setup_signing(generate_key(), sign_outgoing=True, link_id=0)  # the companion's stream
        forger.mav.signing.timestamp = 2**47  # ~446 years ahead
        forger.mav.set_actuator_control_target_send(2000, 0, 1, 1, [1.0] * 8)
        assert _drain(vehicle) == []
        companion.send(_command(companion.mav, 3000))
        assert [m.time_usec for m in _drain(vehicle)] == [3000]
        assert vehicle.guard.summary()["refused"]["bad_signature"] == 1
    finally:
        forger.close()


def test_pymavlink_alone_is_locked_out_by_that_forgery():
    """Why Guard exists: the same forgery against pymavlink's own check_signature."""
    key = generate_key()
    port = free_udp_port()
    rx = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=1, dialect="common")
    tx = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=191, dialect="common")
    forger = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=191, dialect="common")
    try:
        rx.setup_signing(key, sign_outgoing=False)
        tx.setup_signing(key, sign_outgoing=True)
        forger.setup_signing(generate_key(), sign_outgoing=True, link_id=tx.mav.signing.link_id)  # tx's stream
        forger.mav.signing.timestamp = 2**47
        rx.mav.robust_parsing = True

        def received() -> list:
            time.sleep(0.05)
            out = []
            while (m := rx.recv_msg()) is not None:
                out.append(m.get_type())
            return out

        tx.mav.heartbeat_send(18, 8, 0, 0, 4)
        assert received() == ["HEARTBEAT"]
        forger.mav.heartbeat_send(18, 8, 0, 0, 4)
        received()
        tx.mav.heartbeat_send(18, 8, 0, 0, 4)
        assert "HEARTBEAT" not in received()  # the genuine frame is now refused as old
    finally:
        for c in (rx, tx, forger):
            c.close()


def test_send_timestamps_follow_the_wall_clock(vehicle_and_companion):
    _, _, vehicle, companion = vehicle_and_companion
    for k in range(50):
        companion.send(_command(companion.mav, k))
    frames = [bytes(m.get_msgbuf()) for m in _drain(vehicle)]
    stamps = [int.from_bytes(f[-12:-6], "little") for f in frames]
    assert len(stamps) == 50 and stamps == sorted(set(stamps))
    assert abs(stamps[-1] - now_10us()) < 100_000  # within 1 s of the clock, not start + 50 ticks


def test_interoperates_with_pymavlink_signing_both_ways():
    key = generate_key()
    port = free_udp_port()
    ours = Endpoint(f"udpin:127.0.0.1:{port}", 1, 1, signing_key=key).start()
    theirs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190,
                                        dialect="common")
    try:
        theirs.setup_signing(key, sign_outgoing=True)
        theirs.mav.heartbeat_send(6, 8, 0, 0, 4)
        assert [m.get_type() for m in _drain(ours)] == ["HEARTBEAT"]
        ours.send(ours.mav.heartbeat_encode(2, 0, 0, 0, 4))
        msg = theirs.recv_match(type="HEARTBEAT", blocking=True, timeout=2)
        assert msg is not None and msg.get_signed() and theirs.mav.signing.goodsig_count >= 1
    finally:
        ours.stop()
        theirs.close()


# -- the loop: rogues that answer every ATTITUDE do not move the vehicle ------------------------------------
class Rogue(threading.Thread):
    """Answers every ATTITUDE the vehicle sends it with full-thrust-on-one-side rotor commands carrying the
    sample's own time_usec, as the companion's ids (1/191). ``key``: sign with it; ``future``: with a
    far-future signing timestamp (an attempt to poison the replay window); ``frames``: send these
    captured frames instead (a replay)."""

    def __init__(self, port: int, key: bytes | None = None, future: bool = False, frames: list[bytes] | None = None):
        super().__init__(daemon=True)
        self.port, self.key, self.future, self.frames = port, key, future, frames
        self.stop = threading.Event()
        self.sent = 0

    def run(self) -> None:
        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.port}", source_system=1, source_component=191,
                                          dialect="common")
        try:
            if self.key is not None:
                conn.setup_signing(self.key, sign_outgoing=True, link_id=0)  # the companion's stream
                conn.mav.check_signature = lambda *args: True  # it still reads the vehicle's telemetry
                if self.future:
                    conn.mav.signing.timestamp = 2**47
            conn.mav.heartbeat_send(18, 8, 0, 0, 4)  # the vehicle (udpin) now sends us its telemetry
            frames = list(self.frames or [])
            while not self.stop.is_set():
                if self.frames is not None:
                    if frames:
                        conn.write(frames.pop(0))
                        self.sent += 1
                    else:
                        frames = list(self.frames)
                    time.sleep(0.0005)
                    continue
                msg = conn.recv_match(type="ATTITUDE", blocking=True, timeout=0.05)
                if msg is not None:
                    conn.mav.set_actuator_control_target_send(msg.time_boot_ms * 1000, 0, 1, 1, [1.0, 1.0, 0.0, 0.0] + [0.0] * 4)
                    self.sent += 1
        finally:
            conn.close()


def _tlog_frames(path: Path, msg_id: int) -> list[bytes]:
    """The frames of one message id in a tlog (8-byte time stamp + frame each)."""
    buf = path.read_bytes()
    out, i = [], 0
    while i + 8 + 10 <= len(buf):
        f = i + 8
        end = f + 10 + buf[f + 1] + 2 + (13 if buf[f + 2] & 1 else 0)
        if buf[f + 7] | buf[f + 8] << 8 | buf[f + 9] << 16 == msg_id:
            out.append(buf[f:end])
        i = end
    return out


def _sim_port(out: Path) -> int:
    procs = json.loads((out / "processes.json").read_text())["children"]
    argv = next(c["argv"] for c in procs if c["name"] == "flight model")
    return int(argv[argv.index("--connect") + 1].rsplit(":", 1)[1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the launcher's pinning and pids: Linux")
def test_rogues_without_the_key_a_wrong_key_and_replays_do_not_move_the_vehicle(tmp_path):
    """Lockstep, signed with a key file. A first run is recorded. In a second run four rogues answer every
    ATTITUDE as the companion (its ids) with rotor commands that would flip the vehicle: unsigned, signed
    with a wrong key, signed with a wrong key and a far-future timestamp, and replaying the first run's
    signed commands. The second run's time series is the first one's, byte for byte; each kind of attack
    is refused under its reason."""
    from aismc_sitl import run_scenario

    key_file = tmp_path / "key"
    key_file.write_text(generate_key().hex())
    key_file.chmod(0o600)
    overrides = {"duration_s": 20.0}
    base = run_scenario(QUICK, controller="aismc:robust", transport="mavlink", out_dir=tmp_path / "base",
                        overrides=overrides, signing_key_file=str(key_file))
    assert base.summary["signing"] is True
    captured = _tlog_frames(tmp_path / "base" / "companion.tlog", 139)  # SET_ACTUATOR_CONTROL_TARGET
    assert len(captured) == 2000 and all(f[2] & 1 for f in captured)

    rogues: list[Rogue] = []
    out = tmp_path / "attacked"

    def started(_pids: dict) -> None:
        port = _sim_port(out)
        rogues.extend([Rogue(port), Rogue(port, key=generate_key()), Rogue(port, key=generate_key(), future=True),
                       Rogue(port, frames=captured)])
        for r in rogues:
            r.start()
        time.sleep(0.3)  # the loop is paused in lockstep only when we answer slowly; give the rogues a start

    try:
        attacked = run_scenario(QUICK, controller="aismc:robust", transport="mavlink", out_dir=out,
                                overrides=overrides, signing_key_file=str(key_file), on_started=started)
    finally:
        for r in rogues:
            r.stop.set()
        for r in rogues:
            r.join(5)
    print(f"rogue frames sent (unsigned, wrong key, future stamp, replay): {[r.sent for r in rogues]}; "
          f"refused by the vehicle: {json.loads((out / 'vehicle_summary.json').read_text())['signing']['refused']}")
    assert all(r.sent > 0 for r in rogues), [r.sent for r in rogues]
    assert (out / "timeseries.csv").read_bytes() == (tmp_path / "base" / "timeseries.csv").read_bytes()
    vsum = json.loads((out / "vehicle_summary.json").read_text())
    refused = vsum["signing"]["refused"]
    assert refused["unsigned"] > 0 and refused["bad_signature"] > 0 and refused["replay"] > 0, refused
    assert vsum["commands"]["accepted"] == 2000 and vsum["commands"]["refused_total"] == 0
    assert attacked.summary["link"]["vehicle"]["commanders"] == [{"system": 1, "component": 191}]


def test_sim_cli_refuses_a_bad_key_file_plainly(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "aismc_sitl.cli", "sim", str(QUICK), "--connect",
                           f"udpin:127.0.0.1:{free_udp_port()}", "--signing-key-file", str(tmp_path / "nope")],
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 2
    assert "signing key file" in proc.stderr and "cannot read it" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_listening_beyond_loopback_unsigned_is_warned(capsys):
    from mavlink_bridge.endpoint import warn_if_exposed

    warn_if_exposed("x", "udpin:0.0.0.0:14550", signed=False)
    assert "beyond loopback without MAVLink signing" in capsys.readouterr().err
    for url, signed in (("udpin:127.0.0.1:14550", False), ("udpin:0.0.0.0:14550", True), ("udpout:10.0.0.2:14550", False)):
        warn_if_exposed("x", url, signed=signed)
        assert capsys.readouterr().err == ""


def test_launcher_children_listen_on_loopback_only(tmp_path):
    from aismc_sitl import run_scenario

    run_scenario(QUICK, transport="mavlink", out_dir=tmp_path, overrides={"duration_s": 0.5})
    for child in json.loads((tmp_path / "processes.json").read_text())["children"]:
        urls = [a for a in child["argv"] if a.startswith(("udpin:", "udpout:", "tcp:", "tcpin:"))]
        assert urls and all(u.split(":")[1] == "127.0.0.1" for u in urls), child


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the launcher's pinning and pids: Linux")
def test_without_signing_the_same_spoofing_rogue_does_move_the_vehicle(tmp_path):
    """The control case of the test above: the allow-list checks ids, and ids can be spoofed; only signing
    authenticates. Without it the rogue's answers (as 1/191) are taken and the trajectory changes."""
    from aismc_sitl import run_scenario

    overrides = {"duration_s": 20.0}
    base = tmp_path / "base"
    run_scenario(QUICK, controller="aismc:robust", transport="mavlink", out_dir=base, overrides=overrides)
    out = tmp_path / "attacked"
    rogues: list[Rogue] = []

    def started(_pids: dict) -> None:
        rogues.append(Rogue(_sim_port(out)))
        rogues[0].start()
        time.sleep(0.3)

    try:
        run_scenario(QUICK, controller="aismc:robust", transport="mavlink", out_dir=out, overrides=overrides,
                     on_started=started)
    finally:
        for r in rogues:
            r.stop.set()
            r.join(5)
    assert rogues[0].sent > 0
    assert (out / "timeseries.csv").read_bytes() != (base / "timeseries.csv").read_bytes()


def test_a_per_run_key_signs_the_whole_loop_through_the_relay(tmp_path, monkeypatch):
    """``signing=True`` in realtime with a non-ideal link: flight model, relay and companion share a fresh key
    (in their environment only); everything arrives signed and nothing is refused; the key is in no file."""
    import aismc_sitl.launcher
    from aismc_sitl import run_scenario

    key = generate_key()
    monkeypatch.setattr(aismc_sitl.launcher, "generate_key", lambda: key)  # to look for it in the outputs
    r = run_scenario(QUICK, controller="aismc:robust", transport="mavlink", clock="realtime", out_dir=tmp_path,
                     overrides={"duration_s": 1.0, "link.both.latency_s": 0.005}, signing=True)
    s = r.summary
    assert s["signing"] is True and s["status"] == "completed"
    vehicle, companion, relay = s["link"]["vehicle"], s["link"]["companion"], s["link"]["relay"]
    # Everything that arrived was signed and accepted: every command the vehicle took and every sample the
    # companion read came through signing (how many arrive in 1 s of wall time is the machine's business).
    vsum = json.loads((tmp_path / "vehicle_summary.json").read_text())
    csum = json.loads((tmp_path / "companion_summary.json").read_text())
    assert vsum["commands"]["accepted"] >= 1 and csum["link"]["attitude_received"] >= 1
    assert vehicle["signing"]["accepted"] >= vsum["commands"]["received"] and vehicle["signing"]["refused_total"] == 0
    assert companion["signing"]["accepted"] >= csum["link"]["attitude_received"]
    assert companion["signing"]["refused_total"] == 0
    for side in ("a", "b"):
        assert relay["sides"][side]["signing"]["enabled"] and relay["sides"][side]["signing"]["refused_total"] == 0
    # Every frame the companion sent (its tlog) is signed; the key itself is written nowhere.
    frames = _tlog_frames(tmp_path / "companion.tlog", 139)
    assert frames and all(f[2] & 1 for f in frames)
    for path in tmp_path.rglob("*"):  # logs, summaries, stderr, processes.json (the command lines)
        if path.is_file():
            data = path.read_bytes()
            assert key not in data and key.hex().encode() not in data, path.name


def test_a_signed_relay_forwards_only_authentic_frames(tmp_path):
    """The relay with the key: an unsigned rogue's frames at its vehicle side are refused (counted) and never
    forwarded; the signed vehicle's frames reach the companion side with their signatures intact."""
    from aismc_sitl.relay import RelayOptions, run_relay
    from mavlink_bridge.link_spec import LinkSpec

    key = generate_key()
    pa, pb = free_udp_port(), free_udp_port()
    opts = RelayOptions(a_url=f"udpin:127.0.0.1:{pa}", b_url=f"udpin:127.0.0.1:{pb}", duration_s=1.5,
                        out_dir=tmp_path, signing_key=key)
    result: dict = {}
    t = threading.Thread(target=lambda: result.setdefault("r", run_relay(LinkSpec(), opts)), daemon=True)
    t.start()
    vehicle = Endpoint(f"udpout:127.0.0.1:{pa}", 1, 1, signing_key=key).start()
    companion = Endpoint(f"udpout:127.0.0.1:{pb}", 1, 191, signing_key=key).start()
    rogue = Endpoint(f"udpout:127.0.0.1:{pa}", 1, 1).start()  # spoofs the vehicle, no key
    try:
        # The relay learns side b's peer from its HEARTBEAT: say it until the relay echoes one of the
        # vehicle's back (then both sides are known), however long the relay thread takes to start.
        got: list = []
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            companion.send(companion.mav.heartbeat_encode(18, 8, 0, 0, 4))
            vehicle.send(vehicle.mav.heartbeat_encode(2, 3, 0, 0, 4))
            if companion.wait(0.05) and any(m.get_type() == "HEARTBEAT" for m in companion.poll()):
                break
        for k in range(20):
            vehicle.send(vehicle.mav.attitude_encode(10 * k, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0))
            rogue.send(rogue.mav.attitude_encode(10 * k + 5, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        while len(got) < 20 and time.monotonic() < deadline + 5.0:  # loopback: no loss, only delay
            if companion.wait(0.05):
                got += [m for m in companion.poll() if m.get_type() == "ATTITUDE"]
    finally:
        for ep in (vehicle, companion, rogue):
            ep.stop()
    t.join(5)
    assert [m.time_boot_ms for m in got] == [10 * k for k in range(20)]
    assert all(m.get_signed() for m in got) and companion.guard.summary()["refused_total"] == 0
    side_a = result["r"].summary["sides"]["a"]["signing"]
    assert side_a["refused"]["unsigned"] == 20


def test_sim_cli_refuses_a_bad_allow_entry_plainly():
    proc = subprocess.run([sys.executable, "-m", "aismc_sitl.cli", "sim", str(QUICK), "--connect",
                           f"udpin:127.0.0.1:{free_udp_port()}", "--allow", "1:300"],
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 2
    assert "'1:300': expected SYSTEM:COMPONENT, two integers 0..255" in proc.stderr
