"""Run a scenario as a real MAVLink SITL loop: the flight model and the companion as two processes.

``run_mavlink`` starts ``aismc-sitl sim`` (``udpin`` on a free loopback port) and ``aismc-sitl companion``
(``udpout`` to it) as child processes, waits until each has heard the other's HEARTBEAT, lets the run go
to the end, stops every child cleanly, and merges their logs into the same ``timeseries.csv`` and
``summary.json`` as an in-process run, plus ``telemetry.tlog`` (the flight model's view of the whole
exchange, readable by ``mavlogdump.py`` and MAVExplorer). ``processes.json`` names each child's pid.

The scenario's ``link``: in lockstep and freerun the flight model emulates it in simulated time (a
lockstep run is then reproducible bit for bit from its seed). In realtime, with a link that is not
ideal, a third child, ``aismc-sitl relay``, sits between the two and applies it in wall time (flight
model ``udpout`` -> relay side ``a`` ``udpin``; companion ``udpout`` -> relay side ``b`` ``udpin``; the
relay's link file is written beside the logs as ``link.yaml``, its seed is the scenario's), and the flight
model gets an ideal link. ``summary.json`` then carries ``link.relay`` (``relay_summary.json``), and in
every MAVLink run a flat ``link_observed`` block (:func:`link_observed`) for sweep rows.

Failure handling: a child that dies is reported by name with its exit status and the last lines of its
stderr (``ChildFailed``); what was logged up to then is merged and kept. SIGINT (Ctrl-C) and SIGTERM stop
every child and keep the logs, merged, then raise :class:`RunStopped` (a ``KeyboardInterrupt``): the
launcher takes them over for the run only where they are at their defaults, in the main thread (a caller
with handlers of its own, such as a sweep worker, keeps them); a signal while a child is being started, or
while the children are stopped and the logs merged, is noted and acted on after that, never mid-way. A
child never outlives the launcher, even a killed one (:mod:`aismc_sitl.children`); if the launcher itself was
killed, :func:`recover` (``aismc-sitl merge OUT_DIR``) merges what the children wrote. In
lockstep on Linux both children are pinned to one CPU by default: the loop is strictly sequential, and a
round trip within one core avoids cross-core wake-ups.

Who may command the vehicle: the flight model gets ``--allow 1:191`` (the companion's ids), so a stranger's
rotor commands are refused even if it sends a HEARTBEAT first. With ``signing`` (a fresh random key per
run) or ``signing_key_file``, every frame between the children is MAVLink 2 signed and unsigned, wrongly
signed or replayed frames are refused (:mod:`mavlink_bridge.signing`); the key reaches the children in
their environment, never on a command line or in a log.

Children start as forks of the launcher where that is safe (Linux, one thread), else as new Python
processes (``spawn``, :mod:`aismc_sitl.children`); the runs are the same bit for bit, a fork just skips the
~0.3 s of imports per child.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import select
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import yaml

from mavlink_bridge.link_spec import LinkSpec, link_to_dict
from mavlink_bridge.signing import KEY_ENV, generate_key, key_hex, load_key
from mavlink_bridge.wire import COMPANION_COMPONENT, sim_time_ms
from sitl.runner import (
    CONTROL_COLUMNS,
    VEHICLE_COLUMNS,
    ExitStatus,
    RunResult,
    LINK_COLUMNS,
    build_summary,
    fill_for_metrics,
    load_spec,
    read_timeseries,
    reference_at,
    save_spec,
)
from sitl.core import CommandPolicy
from sitl.spec import ScenarioSpec

from .children import Child, resolve_spawn
from .signals import StopSignals
from .companion import main as companion_main
from .flight_model import ServerOptions
from .flight_model_cli import main as sim_main
from .relay import load_link
from .relay import main as relay_main

__all__ = ["run_mavlink", "merge_logs", "recover", "link_observed", "ChildFailed", "RunStopped", "free_udp_port",
           "LauncherOptions"]

_MSG_ATTITUDE = 30  # MAVLink common MAVLINK_MSG_ID_ATTITUDE


class ChildFailed(RuntimeError):
    """A child process of the loop failed; ``result`` holds what was logged up to then (may be None)."""

    def __init__(self, message: str, result: RunResult | None = None, returncodes: Mapping[str, int | None] | None = None):
        super().__init__(message)
        self.result = result
        self.returncodes = dict(returncodes or {})


class RunStopped(KeyboardInterrupt):
    """The run was stopped by SIGINT or SIGTERM (``signum``); the children were stopped and the logs merged
    and written first. A ``KeyboardInterrupt``, so code that handles Ctrl-C handles both."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _stop_message(signum: int) -> str:
    how = "interrupted (Ctrl-C, SIGINT)" if signum == signal.SIGINT else f"stopped by {signal.Signals(signum).name}"
    return f"{how}: every child stopped, logs kept"


@dataclass(frozen=True)
class LauncherOptions:
    clock: str | None = None  # None: the scenario's clock
    speedup: float = 1.0
    pin_cpu: bool | None = None  # None: pin in lockstep on Linux
    cpu: int = 0
    ready_timeout_s: float = 20.0  # both children must report their peer's heartbeat by then
    run_timeout_s: float | None = None  # None: generous default from the scenario duration
    lockstep_timeout_s: float = ServerOptions.lockstep_timeout_s
    stale_policy: str = CommandPolicy.stale_policy
    stale_timeout_s: float = CommandPolicy.stale_timeout_s
    max_command_age_s: float = CommandPolicy.max_command_age_s
    verbose: bool = False
    spawn: str = "auto"  # how children start: fork | exec | auto (aismc_sitl.children)
    signing: bool = False  # MAVLink 2 signing between the children with a fresh per-run key
    signing_key_file: str | None = None  # ... or with this key (implies signing)


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port that is free on ``host`` right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def run_mavlink(
    spec: ScenarioSpec,
    out_dir: str | Path | None = None,
    progress: Callable[[float], None] | None = None,
    options: LauncherOptions | None = None,
    on_started: Callable[[dict[str, int]], None] | None = None,
    **option_fields: Any,
) -> RunResult:
    """Run ``spec`` through the MAVLink loop (see the module docstring); options as keywords or ``options``.

    ``on_started`` is called once every child is ready, with their process ids by name (``flight model``,
    ``companion``, ``relay``): for a supervisor of its own, or a test that injects faults."""
    opts = options or LauncherOptions(**option_fields)
    clock = opts.clock or spec.clock
    if clock not in ("lockstep", "realtime", "freerun"):
        raise ValueError(f"clock: expected lockstep, realtime or freerun, got {clock!r}")
    pin = opts.pin_cpu if opts.pin_cpu is not None else (clock == "lockstep" and sys.platform.startswith("linux"))
    tmp = None
    if out_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="aismc-sitl-")
        out = Path(tmp.name)
    else:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
    relayed = clock == "realtime" and not spec.link.is_ideal
    spec_path = out / "scenario.pickle"
    # Realtime through the relay: the relay applies the link in wall time, the flight model gets an ideal one.
    save_spec(dataclasses.replace(spec, link=LinkSpec()) if relayed else spec, spec_path)
    port = free_udp_port()
    sim_url = comp_url = f"127.0.0.1:{port}"
    relay_argv: list[str] | None = None
    if relayed:
        port_b = free_udp_port()
        while port_b == port:
            port_b = free_udp_port()
        link_path = out / "link.yaml"
        link_path.write_text("# The scenario's link, resolved (aismc_sitl.relay.link_to_dict), for aismc-sitl relay\n"
                             + yaml.safe_dump({"link": _link_section(spec.link)}, sort_keys=False))
        relay_argv = [sys.executable, "-m", "aismc_sitl.cli", "relay", "--a", f"udpin:127.0.0.1:{port}",
                      "--b", f"udpin:127.0.0.1:{port_b}", "--link", str(link_path), "--seed", str(spec.seed),
                      "--out", str(out)]
        comp_url = f"127.0.0.1:{port_b}"
    common = ["--resolved-spec", str(spec_path), "--out", str(out)]
    # The flight model takes rotor commands from our companion only (its default ids), not the first comer.
    allow = ["--allow", f"1:{COMPANION_COMPONENT}"]
    pin_args = ["--cpu", str(opts.cpu)] if pin else []
    sim_connect = f"udpout:{sim_url}" if relayed else f"udpin:{sim_url}"
    sim_argv = [sys.executable, "-m", "aismc_sitl.cli", "sim", "--connect", sim_connect, "--clock", clock,
                "--speedup", repr(opts.speedup), "--lockstep-timeout", repr(opts.lockstep_timeout_s),
                "--stale-policy", opts.stale_policy, "--stale-timeout", repr(opts.stale_timeout_s),
                "--max-command-age", repr(opts.max_command_age_s),
                "--wait-peer", repr(opts.ready_timeout_s), *allow, *common, *pin_args]
    comp_argv = [sys.executable, "-m", "aismc_sitl.cli", "companion", "--connect", f"udpout:{comp_url}",
                 "--heartbeat-timeout", repr(opts.ready_timeout_s), *common, *pin_args]
    if opts.verbose:
        comp_argv.append("--verbose")
    env = _child_env()
    key = _signing_key(opts)
    env.pop(KEY_ENV, None)
    if key is not None:
        env[KEY_ENV] = key_hex(key)  # the children read it from there: never on a command line or in a log
    spawn = resolve_spawn(opts.spawn)
    children: list[Child] = []
    wall0 = time.perf_counter()
    failure: str | None = None
    stops = StopSignals(wakeup=False, over_defaults_only=True)  # a stop request, acted on by the wait loops
    with stops:
        try:
            relay: Child | None = None
            if relay_argv is not None:
                # First, and ready before the others start: a heartbeat sent to a relay not yet listening is lost.
                relay = Child("relay", relay_argv, out / "relay.stderr.log", env, spawn, relay_main)
                children.append(relay)
                _write_processes(out, children)
                failure = _wait_ready([relay], opts.ready_timeout_s, stops)
            if failure is None and stops.received is None:
                sim = Child("flight model", sim_argv, out / "sim.stderr.log", env, spawn, sim_main)
                children.append(sim)
                comp = Child("companion", comp_argv, out / "companion.stderr.log", env, spawn, companion_main)
                children.append(comp)
                _write_processes(out, children)
                failure = _wait_ready([sim, comp], opts.ready_timeout_s, stops)
            if failure is None and stops.received is None and on_started is not None:
                on_started({c.name: c.pid for c in children})
            if failure is None and stops.received is None:
                failure = _supervise(sim, comp, spec, clock, opts, progress, relay, stops)
        except KeyboardInterrupt as exc:  # a caller's (our handlers note signals instead of raising)
            stops.received = stops.received or getattr(exc, "signum", signal.SIGINT)
        finally:
            for child in reversed(children):
                child.stop()
        stopped_by = stops.received  # also one that came while the children were being stopped
        if stopped_by is not None:
            failure = _stop_message(stopped_by) + (f" (after: {failure})" if failure else "")
        wall = time.perf_counter() - wall0
        codes = {c.name: c.proc.returncode for c in children}
        result = merge_logs(spec, out, wall_time_s=wall, clock=clock, pinned=pin, children=codes,
                            spawn=spawn, signing=key is not None, failure=failure)
        if tmp is None:
            result.write(out)  # also on failure: what was logged up to then is kept
        else:
            result.out_dir = None
            result.extra_files = {}
            tmp.cleanup()
    if stopped_by is not None:
        raise RunStopped(stopped_by)
    if failure is not None:
        raise ChildFailed(failure, result, codes)
    return result


def _signing_key(opts: LauncherOptions) -> bytes | None:
    """The run's signing key: the user's key file, a fresh random key, or None (no signing)."""
    if opts.signing_key_file is not None:
        return load_key(opts.signing_key_file)
    return generate_key() if opts.signing else None


def _write_processes(out: Path, children: list[Child]) -> None:
    """``processes.json``: each child's name, pid, how it was started and its command line (a forked
    child shows the launcher's command line in ``ps``; its process name is ``aismc-sim`` etc.)."""
    info = {"launcher_pid": os.getpid(), "children": [
        {"name": c.name, "pid": c.pid, "spawn": c.spawn, "argv": c.argv[2:]} for c in children]}
    (out / "processes.json").write_text(json.dumps(info, indent=1) + "\n")


def _wait_ready(children: list[Child], timeout_s: float, stops: StopSignals) -> str | None:
    """Wait for a ``ready`` event from every child; a failure message if one dies or time runs out (None
    also when a stop is requested).

    One ``select`` over every pending child's stdout: a ready report is seen as soon as it is printed."""
    pending = {c.name: c for c in children}
    deadline = time.monotonic() + timeout_s + 5.0
    while pending and stops.received is None:
        by_fd = {c.proc.stdout.fileno(): c for c in pending.values()}
        readable, _, _ = select.select(list(by_fd), [], [], 0.05)
        for fd in readable:
            child = by_fd[fd]
            if any(e.get("event") == "ready" for e in child.read_events(0.0)):
                del pending[child.name]
        for child in list(pending.values()):
            if child.poll() is not None:
                return f"{child.describe_exit()}"
        if time.monotonic() > deadline:
            return f"no ready report from {', '.join(pending)} within {timeout_s:g} s (did the two hear each other's HEARTBEAT?)"
    return None


def _link_section(link: LinkSpec) -> dict[str, Any]:
    """``link`` as a scenario link section that the loader (``aismc_sitl.relay.load_link``) reads back
    to an equal LinkSpec: :func:`~aismc_sitl.relay.link_to_dict`, minus what a section may not say
    (a preset label over complete directions, a per_message entry's serial line, which is the direction's)."""

    section = link_to_dict(link)
    section.pop("preset", None)
    for name in ("up", "down"):
        for entry in section[name].get("per_message", {}).values():
            entry.pop("baud", None)
            entry.pop("queue_limit", None)
            entry.pop("per_message", None)
    return section


def _supervise(sim: Child, comp: Child, spec: ScenarioSpec, clock: str, opts: LauncherOptions,
               progress: Callable[[float], None] | None, relay: Child | None, stops: StopSignals) -> str | None:
    """Until the flight model ends or a stop is requested: relay progress, notice a dead child. Returns a
    failure message or None."""
    if opts.run_timeout_s is not None:
        limit = opts.run_timeout_s
    elif clock == "realtime":
        limit = spec.duration_s / opts.speedup * 1.5 + 30.0
    else:
        limit = max(120.0, spec.duration_s * 20.0)
    deadline = time.monotonic() + limit
    companion_failure: str | None = None
    while True:
        for event in sim.read_events(0.1):
            if progress is not None and event.get("event") == "progress":
                progress(min(1.0, float(event.get("t_s", 0.0)) / spec.duration_s))
        if sim.poll() is not None:
            break
        if stops.received is not None:
            return companion_failure
        if companion_failure is None and comp.poll() not in (None, 0):
            # The flight model carries on under its stale-command policy; the run is still a failure.
            # (Exit 0 is the companion's normal end on the final POWEROFF heartbeat.)
            companion_failure = comp.describe_exit()
        if companion_failure is None and relay is not None and relay.poll() is not None:
            companion_failure = relay.describe_exit()  # the relay only ends when stopped
        if time.monotonic() > deadline:
            return f"the run did not end within {limit:.0f} s of wall time; both children stopped"
    if progress is not None:
        progress(1.0)
    if sim.proc.returncode not in (0, 1):  # 1 = the vehicle diverged: a result, not a crash
        return sim.describe_exit()
    # Give the companion a moment to see the final POWEROFF heartbeat and write its logs.
    try:
        comp.proc.wait(5.0)
    except subprocess.TimeoutExpired:
        pass
    if companion_failure is None and comp.proc.returncode not in (0, None):
        companion_failure = comp.describe_exit()
    return companion_failure


def merge_logs(spec: ScenarioSpec, out: Path, **extra: Any) -> RunResult:
    """Join ``vehicle.csv`` (flight model, per step) and ``companion.csv`` (per answered sample) into the
    in-process layout. Each step's controller columns come from the sample its applied command answered
    (``cmd_time_s``); steps with no applied command have NaN there. The reference columns
    (``roll_ref``, ``pitch_ref``, ``yaw_ref``) are the exception: they are the scenario's reference at
    the step's own time (at ``time_boot_ms`` / 1000, as the companion evaluates it), as in an in-process
    run, so the tracking error and its metrics compare the attitude at ``t`` with the reference at ``t``;
    under latency the command in effect answers an older sample, whose reference ``companion.csv`` keeps.
    (In lockstep with an ideal link the two are the same numbers.)"""
    vehicle = _read_optional(out / "vehicle.csv")
    companion = _read_optional(out / "companion.csv")
    vsum = _read_json(out / "vehicle_summary.json")
    csum = _read_json(out / "companion_summary.json")
    rsum = _read_json(out / "relay_summary.json")
    if vehicle is None:
        data = {c: np.zeros(0) for c in VEHICLE_COLUMNS + CONTROL_COLUMNS}
        columns = tuple(data)
    else:
        n = len(vehicle["t"])
        tel = [] if companion is None else [c for c in companion if c not in ("t",) + CONTROL_COLUMNS and not c.startswith("w_cmd")]
        columns = VEHICLE_COLUMNS + CONTROL_COLUMNS + tuple(tel) + LINK_COLUMNS
        data = {c: vehicle[c] for c in VEHICLE_COLUMNS}
        idx = np.full(n, -1)
        if companion is not None and len(companion["t"]):
            key_c = np.round(companion["t"] * 1e6).astype(np.int64)
            order = {int(k): i for i, k in enumerate(key_c)}
            cmd_t = vehicle.get("cmd_time_s", np.full(n, math.nan))
            for i, ct in enumerate(cmd_t):
                if math.isfinite(ct):
                    idx[i] = order.get(int(round(ct * 1e6)), -1)
        have = idx >= 0
        for c in CONTROL_COLUMNS + tuple(tel):
            col = np.full(n, math.nan)
            if companion is not None and c in companion:
                col[have] = companion[c][idx[have]]
            data[c] = col
        refs = reference_at(spec, vehicle["t"])
        for i, c in enumerate(("roll_ref", "pitch_ref", "yaw_ref")):
            data[c] = refs[:, i]
        for c in LINK_COLUMNS:
            data[c] = vehicle.get(c, np.full(n, math.nan))
        if rsum is not None:  # through the relay: the flight model's link was ideal; the relay's tlog knows
            data["delivered"] = _relay_delivered(out / "relay.tlog", vehicle["t"])
        # Rows without an applied command carry no controller output: for the metrics, the torque
        # in effect is the last one applied.
    status = _status_from(vsum)
    message = (vsum or {}).get("message", "") if vsum else "the flight model wrote no summary"
    if vsum is not None and vsum.get("status") == "running":
        # Its last periodic summary (about once a wall second): the flight model never wrote its final one.
        message = (f"the flight model ended without its final summary; the last one it wrote, at "
                   f"t={float(vsum.get('simulated_s') or 0.0):.3f} s ({vsum.get('steps')} steps), says it was still running")
    failure = extra.pop("failure", None)
    summary_data = {k: v for k, v in data.items() if k in columns}
    summary = build_summary(spec, fill_for_metrics(summary_data), status, message, transport="mavlink", **extra)
    summary["link"] = {"vehicle": vsum, "companion": csum}
    if status is ExitStatus.UNCOMMANDED:  # issue 13: whatever the criteria say, nobody flew it
        summary["passed"] = False
    if csum and csum.get("gains") is not None:  # issue 13: the run's gains record (live tuning included)
        summary["gains"] = csum["gains"]
    if rsum is not None:
        summary["link"]["relay"] = rsum
    summary["link_observed"] = link_observed(vsum, rsum)
    if failure:
        summary["failure"] = failure
    result = RunResult(spec, tuple(columns), data, summary, status, message, out_dir=out)
    result.extra_files = {name: out / name for name in ("telemetry.tlog", "vehicle.csv", "companion.csv", "events.jsonl",
                                                        "relay.tlog", "relay_summary.json", "link.yaml") if (out / name).exists()}
    return result


def recover(out_dir: str | Path, wait_s: float = 10.0) -> RunResult:
    """Merge the logs of a run whose launcher died before it could (``aismc-sitl merge OUT_DIR``).

    A killed launcher's children get SIGTERM and close their logs (``vehicle.csv``, ``companion.csv``,
    the tlogs, their summaries), but ``timeseries.csv`` and ``summary.json`` are the launcher's. This
    writes them from what is in ``out_dir``, as :func:`run_mavlink` would have: the resolved scenario
    (``scenario.pickle``; with a relay, its link from ``link.yaml``), the children named in
    ``processes.json`` and their logs, complete up to their last whole line. The summary gets
    ``recovered: true`` and a ``failure`` saying why (an existing summary's ``failure`` is kept). Waits up
    to ``wait_s`` for children still running (the launcher's death reaches them as a SIGTERM); RuntimeError
    if one still is. FileNotFoundError if ``out_dir`` holds no run."""

    out = Path(out_dir)
    spec = load_spec(out / "scenario.pickle")
    if (out / "link.yaml").exists():  # through the relay: the pickle holds the flight model's ideal link

        spec = dataclasses.replace(spec, link=load_link(out / "link.yaml"))
    procs = _read_json(out / "processes.json") or {}
    listed = procs.get("children", [])
    deadline = time.monotonic() + wait_s
    while True:
        running = [f"{c['name']} (pid {c['pid']})" for c in listed if _pid_running(int(c["pid"]))]
        if not running or time.monotonic() >= deadline:
            break
        time.sleep(0.05)
    if running:
        raise RuntimeError(f"{out}: {', '.join(running)} still running after {wait_s:g} s; "
                           "merge the logs once the run has ended")
    vsum = _read_json(out / "vehicle_summary.json") or {}
    csum = _read_json(out / "companion_summary.json") or {}
    old = _read_json(out / "summary.json") or {}
    failure = old.get("failure") or (
        f"the launcher (pid {procs.get('launcher_pid', '?')}) ended before it merged the logs; "
        f"timeseries.csv and summary.json were recovered from the children's logs afterwards")
    spawns = {c.get("spawn") for c in listed}
    result = merge_logs(spec, out, wall_time_s=vsum.get("wall_time_s"), clock=vsum.get("clock", spec.clock),
                        pinned=any("--cpu" in c.get("argv", ()) for c in listed),
                        children={c["name"]: None for c in listed},
                        spawn=spawns.pop() if len(spawns) == 1 else None,
                        signing=bool((csum.get("signing") or {}).get("enabled", False)), failure=failure)
    result.summary["recovered"] = True
    result.write(out)
    return result


def _pid_running(pid: int) -> bool:
    """The process exists and is not a zombie (one not yet reaped has ended for our purpose)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(") ", 1)[1][:1] != "Z"
    except (OSError, IndexError):
        return True


def link_observed(vsum: Mapping[str, Any] | None, rsum: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The link as observed in one run, flat (one scalar per key, for a sweep row).

    ``source`` is ``flight_model`` (emulated in sim time), ``relay`` (realtime through the relay) or None
    (not emulated). Per direction (``down_*``: ATTITUDE, ``up_*``: SET_ACTUATOR_CONTROL_TARGET): messages
    offered and lost, loss rate, longest run of consecutive losses, delay median/p95/p99/max (s, link
    delay of the delivered messages). Then the command age over the steps with a command
    (``cmd_age_*_s``: sensor-to-actuator delay in sim time) and the sim time spent with a stale command
    (``stale_s``: hold + hover + cut) and before the first one (``waiting_s``).
    """
    vlink = (vsum or {}).get("link") or {}
    source = None
    per_dir: dict[str, Any] = {}
    if rsum is not None:
        source = "relay"
        for name, msg_type in (("down", "ATTITUDE"), ("up", "SET_ACTUATOR_CONTROL_TARGET")):
            cvo = rsum.get("directions", {}).get(name, {}).get("configured_vs_observed", {})
            per_dir[name] = (cvo.get(msg_type) or {}).get("observed")
    elif vlink.get("mode") == "sim_time":
        source = "flight_model"
        per_dir = {name: (vlink.get(name) or {}).get("observed") for name in ("down", "up")}
    out: dict[str, Any] = {"source": source}
    for name in ("down", "up"):
        obs = per_dir.get(name) or {}
        delay = obs.get("delay_s") or {}
        out[f"{name}_offered"] = obs.get("offered")
        out[f"{name}_lost"] = obs.get("lost")
        out[f"{name}_loss_rate"] = obs.get("loss_rate")
        out[f"{name}_longest_burst"] = obs.get("longest_burst")
        for q in ("median", "p95", "p99", "max"):
            out[f"{name}_delay_{q}_s"] = delay.get(q)
    age = ((vsum or {}).get("commands") or {}).get("cmd_age_s") or {}
    for q in ("median", "p95", "max"):
        out[f"cmd_age_{q}_s"] = age.get(q)
    stale = (vsum or {}).get("stale_time_s") or {}
    out["stale_s"] = sum(stale.get(k, 0.0) for k in ("hold", "hover", "cut")) if stale else None
    out["waiting_s"] = stale.get("waiting") if stale else None
    return out


def _relay_delivered(tlog: Path, t_s: np.ndarray) -> np.ndarray:
    """Per step: 1 if the relay forwarded that step's ATTITUDE (by ``time_boot_ms``) to the companion, else 0.

    ``relay.tlog`` holds every forwarded frame (8-byte time stamp + the MAVLink frame). NaN everywhere
    when the relay wrote no tlog. Frames still in flight in the relay when it was stopped count as lost.
    """

    try:
        buf = tlog.read_bytes()
    except OSError:
        return np.full(len(t_s), math.nan)
    ms: set[int] = set()
    i, n = 0, len(buf)
    while i + 8 + 12 <= n:
        frame = i + 8
        length = buf[frame + 1]
        if buf[frame] == 0xFE:  # MAVLink 1 (not from the flight model): skip it
            i = frame + 6 + length + 2
            continue
        if buf[frame] != 0xFD:
            break  # not a frame boundary: the rest cannot be read
        msg_id = buf[frame + 7] | buf[frame + 8] << 8 | buf[frame + 9] << 16
        if msg_id == _MSG_ATTITUDE:  # time_boot_ms is the payload's first field (uint32; zeros truncated)
            payload = bytes(buf[frame + 10 : frame + 10 + min(length, 4)]).ljust(4, b"\0")
            ms.add(int.from_bytes(payload, "little"))
        i = frame + 10 + length + 2 + (13 if buf[frame + 2] & 1 else 0)  # + signature when signed
    return np.array([1.0 if sim_time_ms(t) in ms else 0.0 for t in t_s])


def _status_from(vsum: dict | None) -> ExitStatus:
    """The flight model's ``status`` (completed | diverged | uncommanded | stopped | no_peer | error) as an ExitStatus."""
    status = str((vsum or {}).get("status", "")).lower()
    if status == "completed":
        return ExitStatus.COMPLETED
    if status == "diverged":
        return ExitStatus.DIVERGED
    if status == "uncommanded":  # issue 13: every command refused: never a pass
        return ExitStatus.UNCOMMANDED
    return ExitStatus.STOPPED  # stopped by a signal, never started, failed, or no summary at all


def _read_optional(path: Path) -> dict[str, np.ndarray] | None:
    """A CSV log of a child, or None if there is none; complete up to its last whole line.

    A child killed mid-write can leave a partial last line, which may even have every column (a number cut
    short is still a number): a line without its newline is never read."""
    if not path.exists() or path.stat().st_size == 0:
        return None
    with open(path, "rb") as fh:
        fh.seek(-1, os.SEEK_END)
        whole = fh.read(1) == b"\n"
    if whole:
        try:
            return read_timeseries(path)
        except (ValueError, IndexError):
            pass
    lines = path.read_text(encoding="ascii", errors="replace").split("\n")[:-1]  # what follows the last newline is cut
    if not lines:
        return None
    header = lines[0].split(",")
    rows = []
    for line in lines[1:]:
        fields = line.split(",")
        if len(fields) != len(header):
            continue
        try:
            rows.append([float(v) for v in fields])
        except ValueError:
            continue
    arr = np.array(rows, dtype=float).reshape(len(rows), len(header))
    return {name: arr[:, i] for i, name in enumerate(header)}


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None
