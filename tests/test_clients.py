"""The loop with the ground stations and tools people already run: MAVProxy and DroneKit, as real processes.

Layouts (every process its own; udp on loopback):

* ground station: flight model ``udpout`` -> MAVProxy ``--master udpin`` (or DroneKit's ``udpin``);
* router: flight model ``udpout`` -> MAVProxy ``--master udpin``, ``--out udpout`` -> companion ``udpin``,
  with no ``--allow``, in both start orders, lockstep and realtime.

These need the ``clients`` extra (``pip install -e '.[clients]'``: MAVProxy and dronekit2); without it
they skip, saying so.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
QUICK = REPO / "scenarios" / "examples" / "quick.yaml"
BIN = Path(sys.executable).parent
MAVPROXY = BIN / "mavproxy.py"
TIMEOUT_S = 60.0

try:
    import dronekit  # noqa: F401
    import MAVProxy  # noqa: F401
    _MISSING = None if MAVPROXY.exists() else f"{MAVPROXY} not found"
except ImportError as exc:
    _MISSING = f"{exc.name} is not installed"
pytestmark = pytest.mark.skipif(
    _MISSING is not None, reason=f"the clients extra is not installed ({_MISSING}): pip install -e '.[clients]'")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Proc:
    """A child process with its output in files; stopped by its pid."""

    def __init__(self, name: str, argv: list[str], out: Path, stdin: bool = False):
        self.name = name
        self.out = out / f"{name}.out"
        self.err = out / f"{name}.err"
        self.p = subprocess.Popen(argv, cwd=out, stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
                                  stdout=open(self.out, "w"), stderr=open(self.err, "w"), text=True,
                                  env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def text(self) -> str:
        return self.out.read_text(errors="replace")

    def wait_for(self, needle: str, timeout: float = TIMEOUT_S) -> None:
        deadline = time.monotonic() + timeout
        while needle not in self.text():
            if self.p.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"{self.name}: no {needle!r} (exit {self.p.poll()}); stdout:\n{self.text()[-3000:]}"
                                     f"\nstderr:\n{self.err.read_text()[-2000:]}")
            time.sleep(0.05)

    def send(self, line: str) -> None:
        self.p.stdin.write(line + "\n")
        self.p.stdin.flush()

    def wait(self, timeout: float = TIMEOUT_S) -> int:
        try:
            return self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"{self.name} still running after {timeout:g} s; stderr:\n{self.err.read_text()[-2000:]}") from None

    def stop(self) -> None:
        if self.p.poll() is None:
            if self.p.stdin:
                self.p.stdin.close()  # MAVProxy's console ends on EOF
            else:
                self.p.send_signal(signal.SIGTERM)
            try:
                self.p.wait(5)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)


@pytest.fixture
def procs():
    started: list[Proc] = []
    yield started
    for p in reversed(started):
        p.stop()


def mavproxy(out: Path, master_port: int, outs: tuple[int, ...] = (), console: bool = False) -> Proc:
    """MAVProxy headless: ``--non-interactive``, or with ``console`` its command line read from our pipe."""
    argv = [sys.executable, str(MAVPROXY), f"--master=udpin:127.0.0.1:{master_port}", f"--state-basedir={out}",
            "--nowait"] + [f"--out=udpout:127.0.0.1:{p}" for p in outs]
    if not console:
        argv.append("--non-interactive")
    return Proc("mavproxy", argv, out, stdin=console)


def sim(out: Path, port: int, clock: str, duration_s: float, *extra: str) -> Proc:
    return Proc("sim", [sys.executable, "-m", "aismc_sitl.flight_model_cli", str(QUICK), "--connect", f"udpout:127.0.0.1:{port}",
                        "--clock", clock, "--set", f"duration_s={duration_s}", "--out", str(out / "sim"), *extra],
                out)


def companion(out: Path, port: int, *extra: str) -> Proc:
    return Proc("companion", [sys.executable, "-m", "aismc_sitl.companion_cli", str(QUICK), "--connect",
                              f"udpin:127.0.0.1:{port}", "--out", str(out / "companion"), *extra], out)


def companion_param_count() -> int:
    """The quick scenario's controller gains, plus CMP_INTERNALS_HZ."""
    from mavlink_bridge.tuning import gain_param_names
    from sitl.runner import build_control_stack, resolve_spec

    return len(gain_param_names(build_control_stack(resolve_spec(str(QUICK), None, None, None)).controller.gains)) + 1


def summary(out: Path, name: str) -> dict:
    return json.loads((out / name).read_text())


# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("clock", ["lockstep", pytest.param("realtime", marks=pytest.mark.slow)])
@pytest.mark.parametrize("order", ["sim_first", "companion_first"])
def test_mavproxy_routes_the_loop_with_no_allow_list_in_either_start_order(procs, tmp_path, clock, order):
    """MAVProxy between the flight model and the companion, no ``--allow``: its GCS heartbeat never makes it
    the commander, so every command the companion sends is accepted and the run completes and passes."""
    a, b = free_udp_port(), free_udp_port()
    procs.append(mavproxy(tmp_path, a, (b,)))
    if order == "sim_first":
        procs.append(s := sim(tmp_path, a, clock, 3.0))
        if clock == "realtime":
            s.wait_for('"event": "ready"')  # started by MAVProxy's heartbeat; the companion comes later
        else:
            time.sleep(1.0)  # lockstep waits for the commander: the companion comes 1 s later
        procs.append(c := companion(tmp_path, b))
    else:
        procs.append(c := companion(tmp_path, b))
        time.sleep(1.0)
        procs.append(s := sim(tmp_path, a, clock, 3.0))
    assert s.wait() == 0, s.err.read_text()
    assert c.wait() == 0, c.err.read_text()
    v = summary(tmp_path, "sim/vehicle_summary.json")
    assert v["status"] == "completed", v["message"]
    assert v["commanders"] == [{"system": 1, "component": 191}]  # the companion, never MAVProxy (255:230, a GCS)
    assert v["heard"].get("255:230", 6) == 6  # (a short lockstep run may end before its 1 Hz HEARTBEAT)
    cmds = v["commands"]
    assert cmds["refused_total"] == 0 and cmds["accepted"] > 0
    if clock == "lockstep":  # the commander was there for step 0: every step answered, never a timeout
        assert cmds["accepted"] == v["steps"] == 300 and v["lockstep"]["timeouts"] == 0
        assert cmds["cmd_age_s"]["max"] == 0.0
    assert "refusing" not in s.err.read_text()


@pytest.mark.slow
def test_mavproxy_as_ground_station_downloads_the_parameters_and_sees_sys_status(procs, tmp_path):
    """MAVProxy alone: it names no STABILIZE mode, gets the flight model's six parameters (after its FTP
    try is refused at once), sets one (applied at a step boundary, logged as an event) and shows SYS_STATUS."""
    a = free_udp_port()
    procs.append(mp := mavproxy(tmp_path, a, console=True))
    procs.append(s := sim(tmp_path, a, "realtime", 8.0, "--wait-peer", "20"))
    mp.wait_for("Received 6 parameters")
    mp.send("param set SIM_STALE_TMO 0.25")
    mp.send("status SYS_STATUS")
    mp.wait_for("SYS_STATUS {")
    deadline = time.monotonic() + TIMEOUT_S
    while not any(json.loads(line)["event"] == "param_set" for line in (tmp_path / "sim" / "events.jsonl").read_text().splitlines()):
        assert time.monotonic() < deadline, "no param_set event"
        time.sleep(0.1)
    assert s.wait() == 1  # nobody commanded it: uncommanded, exit 1
    v = summary(tmp_path, "sim/vehicle_summary.json")
    assert v["status"] == "uncommanded"
    assert v["clients"]["params"]["SIM_STALE_TMO"] == pytest.approx(0.25)
    change = v["clients"]["param_changes"][0]
    assert change["param"] == "SIM_STALE_TMO" and change["accepted"] and change["by"] == "255:230"
    text = mp.text()
    assert "STABILIZE" not in text.split("Available modes")[0] and "Mode(0x00000080)" in text


@pytest.mark.slow
def test_mavproxy_param_set_changes_a_companion_gain_mid_run(procs, tmp_path):
    """Through the router: MAVProxy fetches the companion's gains (component 191), sets AISMC_K_R, and the
    running controller uses it from the next sample on; the gains record and the controller internals
    (DEBUG_FLOAT_ARRAY at 5 Hz) say so."""
    a, b = free_udp_port(), free_udp_port()
    procs.append(mp := mavproxy(tmp_path, a, (b,), console=True))
    procs.append(s := sim(tmp_path, a, "realtime", 12.0))
    procs.append(c := companion(tmp_path, b, "--internals-rate", "5"))
    mp.wait_for("Received 6 parameters")
    mp.send("set target_component 191")
    mp.send("param fetch")
    mp.wait_for(f"Received {companion_param_count()} parameters")
    mp.send("param set AISMC_K_R 2.5")
    mp.send("status DEBUG_FLOAT_ARRAY")
    assert s.wait() == 0, s.err.read_text()
    assert c.wait() == 0, c.err.read_text()
    cs = summary(tmp_path, "companion/companion_summary.json")
    changes = cs["gains"]["changes"]
    assert len(changes) == 1 and changes[0]["param"] == "AISMC_K_R" and changes[0]["by"] == "255:230"
    assert 0.0 < changes[0]["t_s"] < 12.0
    assert cs["gains"]["initial"]["K"][0] == 1.0 and cs["gains"]["final"]["K"] == [2.5, 1.0, 1.0]
    assert "param set AISMC_K_R = 2.5 by 255:230" in c.err.read_text()
    assert "DEBUG_FLOAT_ARRAY {" in mp.text() and cs["internals"]["instants_sent"] >= 40
    assert summary(tmp_path, "sim/vehicle_summary.json")["status"] == "completed"


def test_dronekit_connect_returns_and_reads_the_attitude(procs, tmp_path):
    """DroneKit as the ground station: connect() returns (it needs the parameters and a mode), then the
    attitude, the AUTOPILOT_VERSION it asks for and the armed state arrive."""
    from dronekit import connect

    a = free_udp_port()
    procs.append(sim(tmp_path, a, "realtime", 6.0, "--wait-peer", "30"))
    vehicle = connect(f"udpin:127.0.0.1:{a}", heartbeat_timeout=30, timeout=30)
    try:
        assert len(vehicle.parameters) == 6 and vehicle.parameters["SIM_RATE_HZ"] == 100.0
        vehicle.wait_ready("attitude", "autopilot_version", timeout=TIMEOUT_S)
        assert abs(vehicle.attitude.roll) < 0.5 and abs(vehicle.attitude.pitch) < 0.5
        caps = vehicle.capabilities
        assert caps.param_float and caps.command_int and not caps.ftp and not caps.mission_int
    finally:
        vehicle.close()
