"""Lockstep MAVLink loop speed, side by side with a bare pymavlink ping-pong of the same messages, in one run.

What is measured, each with both processes pinned to one CPU (``pin yes``, the launcher's lockstep default
on Linux) and unpinned (``pin no``, where the scheduler places them: on an idle machine it often keeps both
on one core, under load it spreads them), plus the ping-pongs with the two processes pinned to two
different CPUs (``pin split``: the cross-core round trip, deterministically):

* ``lockstep loop``: one :func:`sitl.run_scenario` call of paper scenario 1 (AISMC, 30 s, dt 0.01 s =
  3000 steps, clock lockstep) with ``transport="mavlink"``: the flight model (``aismc-sitl sim``) and the
  companion (``aismc-sitl companion``) as two processes on UDP loopback. Steps/s of the step loop alone,
  from the flight model's ``vehicle_summary.json`` (``loop_wall_s``: step 0 to the end of the last step).
* ``lockstep whole call``: the same call timed from outside: process start-up, the peer handshake, the
  loop, both children's final log flushes (to the launcher's temporary folder) and the merge of their
  logs into the in-memory result (no ``out_dir``, like the in-process benchmark's main line).
* ``ping-pong pymavlink``: the practical ceiling. Two processes (this file, ``--_role``), MAVLink 2
  (``MAVLINK20=1`` before importing ``mavutil``), the same sockets (``mavutil.mavlink_connection``,
  ``udpin`` / ``udpout`` on 127.0.0.1), the same pinning. Per step the "vehicle" builds ATTITUDE and
  ATTITUDE_QUATERNION with pymavlink (``*_encode`` + ``pack``), writes both frames in one datagram as
  the flight model does, and waits (``select`` + ``recv`` + ``parse_buffer``) for the
  SET_ACTUATOR_CONTROL_TARGET answering that sample, which the "companion" sends with
  ``set_actuator_control_target_send`` after parsing the sample the same way. No plant, no controller,
  no logs: what pymavlink plus the kernel cost per round trip.
* ``ping-pong raw UDP``: the same exchange with datagrams of the same sizes (84 bytes out, 55 back) and
  no MAVLink code at all (bare ``socket.sendto``/``recv``): the socket's own round trip, which shows what
  pinning saves.

``pin split`` has ping-pong lines only: the launcher pins both children to one CPU or leaves both free.
``--profile DIR`` adds one more pinned lockstep run with cProfile in both children (the
``AISMC_SITL_PROFILE_DIR`` hook of the flight model and the companion) and prints their top 15.

Every case runs once untimed (imports, caches), then ``repeats`` times, interleaved, so that a change in
machine load hits all cases alike; medians are reported. The targets, for the pinned lockstep loop:
at least 75 % of the pinned pymavlink ping-pong's steps/s, and at least 80x real time at dt = 0.01 s
(8000 steps/s). Both processes of every case share the machine with whatever else runs on it: the load
average is printed, and the numbers mean little when it is well above zero.

    .venv/bin/python benchmarks/bench_mavlink.py [--repeats 3] [--json FILE] [--pin yes no split] [--profile DIR]

This is a benchmark, not a test: nothing under ``tests/`` imports it.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import pstats
import select
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

os.environ["MAVLINK20"] = "1"  # before any pymavlink import: the v2.0 dialect

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(REPO))

__all__ = ["run", "main", "pingpong", "TARGET_CEILING_FRACTION", "TARGET_RTF", "DEFAULT_SCENARIO"]

DEFAULT_SCENARIO = REPO / "scenarios" / "paper" / "scenario1-nominal.yaml"
CONTROLLER = "aismc"
TARGET_CEILING_FRACTION = 0.75  # pinned lockstep loop steps/s / pinned pymavlink ping-pong steps/s
TARGET_RTF = 80.0  # pinned lockstep loop, simulated s per wall s
DEFAULT_CPU = 0  # the launcher's default CPU for pinning (LauncherOptions.cpu)
WARMUP_STEPS = 200  # ping-pong round trips before the timed ones
PINGPONG_TIMEOUT_S = 60.0
KINDS = ("pymavlink", "raw")

# MAVLink common-dialect values used by the ping-pong (spelled out: the roles import nothing of ours)
_MSG_HEARTBEAT, _MSG_ATTITUDE, _MSG_SET_ACTUATOR_CONTROL_TARGET = 0, 30, 139
_MAV_STATE_ACTIVE, _MAV_STATE_POWEROFF = 4, 7


# ---------------------------------------------------------------------------------------------------
# The ping-pong: two roles, each a process running this file


def _pin(cpu: int | None) -> None:
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})


def _role_vehicle(kind: str, port: int, steps: int, cpu: int | None) -> dict[str, Any]:
    """``udpin`` side: publish sample k, wait for its answer; ``steps`` timed round trips after a warm-up."""
    _pin(cpu)
    if kind == "raw":
        return _raw_vehicle(port, steps)
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=1,
                                      dialect="common")
    mav = conn.mav
    fd = conn.port.fileno()

    def datagrams(timeout_s: float):
        """Messages of the next datagram (parser reset per datagram, as the project's Endpoint does)."""
        if not select.select([fd], [], [], timeout_s)[0]:
            raise TimeoutError("no datagram from the companion role")
        data = conn.recv()
        mav.buf, mav.buf_index, mav.expected_length = bytearray(), 0, 8
        return mav.parse_buffer(data) or [] if data else []

    while not any(m.get_msgId() == _MSG_HEARTBEAT for m in datagrams(PINGPONG_TIMEOUT_S)):
        pass  # the companion's HEARTBEAT tells us its address
    t0 = 0.0
    for k in range(WARMUP_STEPS + steps):
        if k == WARMUP_STEPS:
            t0 = time.perf_counter()
        ms = 10 * k
        x = 1e-4 * (k % 1000)
        att = mav.attitude_encode(ms, x, -x, 0.5 * x, 0.01, -0.02, 0.03)
        quat = mav.attitude_quaternion_encode(ms, 1.0, 0.5 * x, -0.5 * x, 0.25 * x, 0.01, -0.02, 0.03)
        frames = []
        for msg in (att, quat):  # one datagram for both, with MAVLink.send's sequence bookkeeping
            frames.append(msg.pack(mav))
            mav.seq = (mav.seq + 1) % 256
        conn.write(b"".join(frames))
        want = ms * 1000
        while not any(m.get_msgId() == _MSG_SET_ACTUATOR_CONTROL_TARGET and m.time_usec == want
                      for m in datagrams(5.0)):
            pass
    wall = time.perf_counter() - t0
    for _ in range(3):
        mav.heartbeat_send(2, 0, 0, 0, _MAV_STATE_POWEROFF)
    conn.close()
    return {"steps": steps, "wall_s": wall}


def _role_companion(kind: str, port: int, cpu: int | None) -> None:
    """``udpout`` side: answer every ATTITUDE with SET_ACTUATOR_CONTROL_TARGET until POWEROFF."""
    _pin(cpu)
    if kind == "raw":
        _raw_companion(port)
        return
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=191,
                                      dialect="common")
    mav = conn.mav
    fd = conn.port.fileno()
    controls = [0.5, 0.5, 0.5, 0.5, 0.0, 0.0, 0.0, 0.0]
    deadline = time.monotonic() + PINGPONG_TIMEOUT_S
    while time.monotonic() < deadline:
        if not select.select([fd], [], [], 0.05)[0]:
            mav.heartbeat_send(18, 8, 0, 0, _MAV_STATE_ACTIVE)  # until the vehicle role has our address
            continue
        data = conn.recv()
        if not data:
            continue
        mav.buf, mav.buf_index, mav.expected_length = bytearray(), 0, 8
        for m in mav.parse_buffer(data) or []:
            mid = m.get_msgId()
            if mid == _MSG_ATTITUDE:
                mav.set_actuator_control_target_send(m.time_boot_ms * 1000, 0, 1, 1, controls)
            elif mid == _MSG_HEARTBEAT and m.system_status == _MAV_STATE_POWEROFF:
                conn.close()
                return
    conn.close()


def _raw_vehicle(port: int, steps: int) -> dict[str, Any]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(PINGPONG_TIMEOUT_S)
    _, peer = sock.recvfrom(65535)
    sock.settimeout(5.0)
    sample = bytes(84)  # the size of the ATTITUDE + ATTITUDE_QUATERNION frames (40 + 44 bytes)
    t0 = 0.0
    for k in range(WARMUP_STEPS + steps):
        if k == WARMUP_STEPS:
            t0 = time.perf_counter()
        sock.sendto(sample, peer)
        sock.recv(65535)
    wall = time.perf_counter() - t0
    for _ in range(3):
        sock.sendto(b"", peer)
    sock.close()
    return {"steps": steps, "wall_s": wall}


def _raw_companion(port: int) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(0.05)
    dest = ("127.0.0.1", port)
    answer = bytes(55)  # the size of a SET_ACTUATOR_CONTROL_TARGET frame
    deadline = time.monotonic() + PINGPONG_TIMEOUT_S
    while time.monotonic() < deadline:
        try:
            data = sock.recv(65535)
        except TimeoutError:
            sock.sendto(b"hello", dest)
            continue
        if not data:
            break
        sock.sendto(answer, dest)
    sock.close()


def _split_cpu(cpu: int) -> int:
    """The CPU the companion role runs on in ``pin split``: another one than ``cpu``."""
    cpus = sorted(os.sched_getaffinity(0))
    others = [c for c in cpus if c != cpu]
    if not others:
        raise ValueError("pin split needs two CPUs")
    return others[0]


def pingpong(kind: str, steps: int, pin: str, cpu: int = DEFAULT_CPU) -> dict[str, Any]:
    """One ping-pong of ``kind`` ("pymavlink" or "raw"): two processes, ``steps`` timed round trips.

    ``pin``: "yes" both on ``cpu``, "no" wherever the scheduler puts them, "split" the vehicle role on
    ``cpu`` and the companion role on another CPU.
    """
    from aismc_sitl.launcher import free_udp_port

    port = free_udp_port()
    cpus = {"yes": (cpu, cpu), "no": (None, None), "split": (cpu, _split_cpu(cpu) if pin == "split" else None)}[pin]
    base = [sys.executable, str(Path(__file__).resolve()), "--_kind", kind, "--_port", str(port)]
    pin_v = [] if cpus[0] is None else ["--_cpu", str(cpus[0])]
    pin_c = [] if cpus[1] is None else ["--_cpu", str(cpus[1])]
    vehicle = subprocess.Popen(base + pin_v + ["--_role", "vehicle", "--_steps", str(steps)], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    time.sleep(0.05)  # let the udpin side bind first (the companion role retries anyway)
    companion = subprocess.Popen(base + pin_c + ["--_role", "companion"], stdout=subprocess.DEVNULL,
                                 stderr=subprocess.PIPE, text=True)
    try:
        out, err = vehicle.communicate(timeout=PINGPONG_TIMEOUT_S + 30)
        companion.wait(10)
    finally:
        for p in (vehicle, companion):
            if p.poll() is None:
                p.kill()
                p.wait()
    if vehicle.returncode != 0:
        raise RuntimeError(f"ping-pong {kind} vehicle role failed ({vehicle.returncode}):\n{err}")
    result = json.loads(out.strip().splitlines()[-1])
    return {"steps": result["steps"], "wall_s": result["wall_s"]}


# ---------------------------------------------------------------------------------------------------
# The lockstep cases


def lockstep_once(scenario: Path, pin: bool, cpu: int = DEFAULT_CPU, profile_dir: Path | None = None) -> dict[str, Any]:
    """One ``run_scenario(..., transport="mavlink")`` call: whole-call wall time and the loop's own timing."""
    from aismc_sitl import run_scenario
    from sitl.runner import ExitStatus

    env_key = "AISMC_SITL_PROFILE_DIR"
    if profile_dir is not None:
        os.environ[env_key] = str(profile_dir)
    try:
        t0 = time.perf_counter()
        result = run_scenario(scenario, controller=CONTROLLER, transport="mavlink", pin_cpu=pin, cpu=cpu)
        whole = time.perf_counter() - t0
    finally:
        if profile_dir is not None:
            os.environ.pop(env_key, None)
    if result.status is not ExitStatus.COMPLETED:
        raise RuntimeError(f"the lockstep run did not complete: {result.message}")
    vehicle = result.summary["link"]["vehicle"]
    companion = result.summary["link"]["companion"] or {}
    if vehicle["lockstep"]["timeouts"]:
        raise RuntimeError(f"the lockstep run had {vehicle['lockstep']['timeouts']} lockstep timeouts")
    steps = int(vehicle["steps"])
    loop = vehicle.get("loop_wall_s") or vehicle["wall_time_s"]  # an older flight model: wall_time_s only
    return {
        "steps": steps,
        "simulated_s": float(vehicle["simulated_s"]),
        "loop_wall_s": float(loop),
        "whole_wall_s": whole,
        "vehicle_wall_s": float(vehicle["wall_time_s"]),
        "vehicle_cpu_s": float(vehicle["cpu_time_s"]),
        # CPU per step of each process: the flight model's loop alone; the companion's whole loop (it also
        # covers the handshake, which costs little CPU, and its mid-run log flushes)
        "vehicle_loop_cpu_us_per_step": 1e6 * float(vehicle.get("loop_cpu_s") or math.nan) / steps,
        "companion_cpu_us_per_step": 1e6 * float(companion.get("timing", {}).get("cpu_time_s") or math.nan) / steps,
        "companion_compute_mean_us": 1e6 * (companion.get("timing", {}).get("compute_mean_s") or math.nan),
    }


# ---------------------------------------------------------------------------------------------------
# Measurement and report


def _measure(cases: dict[str, Callable[[], dict[str, Any]]], repeats: int, warmup: bool,
             log: Callable[[str], None]) -> dict[str, list[dict[str, Any]]]:
    if warmup:
        for name, once in cases.items():
            log(f"warm-up: {name}")
            once()
    runs: dict[str, list[dict[str, Any]]] = {name: [] for name in cases}
    for r in range(repeats):
        for name, once in cases.items():
            res = once()
            runs[name].append(res)
            wall = res.get("loop_wall_s", res.get("wall_s"))
            log(f"repeat {r + 1}/{repeats}: {name}: {res['steps'] / wall:8.0f} steps/s")
    return runs


def _stats(values: list[float]) -> dict[str, float]:
    return {"median": statistics.median(values), "best": max(values), "worst": min(values)}


def _summarise(runs: dict[str, list[dict[str, Any]]], dt_s: float) -> dict[str, dict[str, Any]]:
    """Per case: steps/s (median, best, worst), real-time factor, round trip in us; the raw repeats."""
    out: dict[str, dict[str, Any]] = {}
    for name, rs in runs.items():
        if name.startswith("lockstep"):
            pin = name.rsplit(" ", 1)[-1]
            for label, key in (("loop", "loop_wall_s"), ("whole call", "whole_wall_s")):
                sps = [r["steps"] / r[key] for r in rs]
                s = _stats(sps)
                out[f"lockstep {label}, pin {pin}"] = {
                    "steps_per_s": s, "rtf": {k: v * dt_s for k, v in s.items()},
                    "us_per_step": 1e6 / s["median"], "repeats": rs,
                }
        else:
            sps = [r["steps"] / r["wall_s"] for r in rs]
            s = _stats(sps)
            out[name] = {"steps_per_s": s, "rtf": {k: v * dt_s for k, v in s.items()},
                         "us_per_step": 1e6 / s["median"], "repeats": rs}
    return out


def _table(results: dict[str, dict[str, Any]]) -> str:
    head = f"{'case':34} {'median steps/s':>14} {'best':>8} {'worst':>8} {'median x RT':>11} {'us/step':>8}"
    lines = [head, "-" * len(head)]
    for name, r in results.items():
        s = r["steps_per_s"]
        lines.append(f"{name:34} {s['median']:14.0f} {s['best']:8.0f} {s['worst']:8.0f} {r['rtf']['median']:11.1f} "
                     f"{r['us_per_step']:8.1f}")
    return "\n".join(lines)


def _profile_text(profile_dir: Path, top: int = 15) -> dict[str, str]:
    """cProfile top ``top`` by tottime of each process of the profiled run."""
    texts = {}
    for role in ("sim", "companion"):
        path = profile_dir / f"{role}.pstats"
        if not path.exists():
            texts[role] = f"(no {path.name}: the child did not write a profile)"
            continue
        import io

        buf = io.StringIO()
        pstats.Stats(str(path), stream=buf).sort_stats("tottime").print_stats(top)
        texts[role] = buf.getvalue()
    return texts


def run(
    scenario: str | Path = DEFAULT_SCENARIO,
    repeats: int = 3,
    json_path: str | Path | None = None,
    pins: Sequence[str] = ("yes", "no", "split"),
    steps: int | None = None,
    profile_dir: str | Path | None = None,
    warmup: bool = True,
    cpu: int = DEFAULT_CPU,
    out: Callable[[str], None] = print,
    verbose: bool = True,
) -> dict[str, Any]:
    """Run the whole benchmark; prints the table and the target checks through ``out``; returns the numbers."""
    from sitl.runner import resolve_spec

    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    for p in pins:
        if p not in ("yes", "no", "split"):
            raise ValueError(f"pin: expected yes, no or split, got {p!r}")
    scenario = Path(scenario)
    spec = resolve_spec(scenario, CONTROLLER, None, None)
    dt_s = 1.0 / spec.control_rate_hz
    n_steps = steps if steps is not None else int(round(spec.duration_s * spec.control_rate_hz))
    log = (lambda msg: print(msg, file=sys.stderr, flush=True)) if verbose else (lambda msg: None)
    load_start = os.getloadavg()

    cases: dict[str, Callable[[], dict[str, Any]]] = {}
    loop_pins = [p for p in pins if p != "split"]  # the launcher pins both children to one CPU, or neither
    for p in pins:
        if p != "split":
            cases[f"lockstep pin {p}"] = lambda pinned=p == "yes": lockstep_once(scenario, pinned, cpu)
        for kind in KINDS:
            cases[f"ping-pong {kind}, pin {p}"] = lambda kind=kind, p=p: pingpong(kind, n_steps, p, cpu)
    runs = _measure(cases, repeats, warmup, log)
    load_end = os.getloadavg()
    results = _summarise(runs, dt_s)

    out(f"\nMAVLink lockstep speed: {scenario.name}, controller {CONTROLLER}, {spec.duration_s:g} s at dt "
        f"{dt_s:g} s ({int(round(spec.duration_s / dt_s))} steps); ping-pong {n_steps} round trips; "
        f"median of {repeats}")
    out(f"Python {platform.python_version()}, {os.cpu_count()} CPUs, pinned runs on CPU {cpu}; load average "
        f"{load_start[0]:.2f} at start, {load_end[0]:.2f} at end")
    out(_table(results))
    out("x RT = steps/s x dt (simulated s per wall s); us/step = one round trip (wall) per step, median")
    for p in loop_pins:
        rs = runs[f"lockstep pin {p}"]
        v = statistics.median(r["vehicle_loop_cpu_us_per_step"] for r in rs)
        c = statistics.median(r["companion_cpu_us_per_step"] for r in rs)
        k = statistics.median(r["companion_compute_mean_us"] for r in rs)
        out(f"lockstep pin {p}: CPU per step, median: flight model loop {v:.1f} us, companion {c:.1f} us "
            f"(of which controller compute {k:.1f} us)")

    checks: dict[str, Any] = {}
    lines = []
    for p in loop_pins:
        loop = results[f"lockstep loop, pin {p}"]["steps_per_s"]["median"]
        whole = results[f"lockstep whole call, pin {p}"]["steps_per_s"]["median"]
        ceiling = results[f"ping-pong pymavlink, pin {p}"]["steps_per_s"]["median"]
        raw_us = results[f"ping-pong raw, pin {p}"]["us_per_step"]
        checks[p] = {"loop_over_ceiling": loop / ceiling, "whole_over_ceiling": whole / ceiling,
                     "loop_rtf": loop * dt_s, "whole_rtf": whole * dt_s,
                     "pymavlink_round_trip_us": 1e6 / ceiling, "raw_round_trip_us": raw_us,
                     "loop_us_per_step": 1e6 / loop}
        lines.append(f"pin {p:3}: lockstep loop = {100 * loop / ceiling:5.1f} % of the pymavlink ping-pong "
                     f"({loop:.0f} / {ceiling:.0f} steps/s), {loop * dt_s:5.1f}x real time; whole call "
                     f"{100 * whole / ceiling:5.1f} %, {whole * dt_s:5.1f}x")
    out("\n" + "\n".join(lines))
    pinning: dict[str, Any] = {}
    for p in pins:
        pinning[p] = {kind: results[f"ping-pong {kind}, pin {p}"]["us_per_step"] for kind in KINDS}
        if p in checks:
            pinning[p]["lockstep"] = checks[p]["loop_us_per_step"]
    label = {"yes": "one core", "no": "unpinned", "split": "two cores"}
    out("round trip, us (median): " + "; ".join(
        f"{label[p]}: raw UDP {v['raw']:.1f}, pymavlink {v['pymavlink']:.1f}"
        + (f", lockstep step {v['lockstep']:.1f}" if "lockstep" in v else "") for p, v in pinning.items()))
    target: dict[str, Any] = {"ceiling_fraction_min": TARGET_CEILING_FRACTION, "rtf_min": TARGET_RTF, "pin": "yes"}
    if "yes" in pins:
        y = checks["yes"]
        met_c = y["loop_over_ceiling"] >= TARGET_CEILING_FRACTION
        met_r = y["loop_rtf"] >= TARGET_RTF
        target.update(loop_over_ceiling=y["loop_over_ceiling"], loop_rtf=y["loop_rtf"], ceiling_met=met_c,
                      rtf_met=met_r)
        out(f"target (pinned): lockstep loop >= {100 * TARGET_CEILING_FRACTION:.0f} % of the ping-pong ceiling: "
            f"{100 * y['loop_over_ceiling']:.1f} %, {'MET' if met_c else 'NOT MET'}; >= {TARGET_RTF:g}x real time: "
            f"{y['loop_rtf']:.1f}x, {'MET' if met_r else 'NOT MET'}")
    else:
        out("targets: judged on the pinned runs (--pin yes); not measured")

    report: dict[str, Any] = {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "scenario": str(scenario),
        "controller": CONTROLLER,
        "dt_s": dt_s,
        "steps": int(round(spec.duration_s / dt_s)),
        "pingpong_steps": n_steps,
        "pingpong_warmup_steps": WARMUP_STEPS,
        "repeats": repeats,
        "cpu": cpu,
        "machine": {
            "python": platform.python_version(),
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpu_count": os.cpu_count(),
            "loadavg_start": load_start,
            "loadavg_end": load_end,
        },
        "results": results,
        "checks": checks,
        "round_trip_us": pinning,
        "target": target,
    }
    if profile_dir is not None:
        pdir = Path(profile_dir)
        log(f"profiling one pinned lockstep run into {pdir}")
        lockstep_once(scenario, "yes" in pins, cpu, pdir)
        texts = _profile_text(pdir)
        for role, text in texts.items():
            out(f"\ncProfile of the {role} process (one lockstep run; {pdir / (role + '.pstats')}), top 15 by tottime:")
            out(text.rstrip())
        report["profile"] = {"dir": str(pdir), "text": texts}
    if json_path is not None:
        Path(json_path).write_text(json.dumps(report, indent=2) + "\n")
        out(f"numbers written to {json_path}")
    return report


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Lockstep MAVLink loop speed (paper scenario 1) against a bare pymavlink ping-pong.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--scenario", default=str(DEFAULT_SCENARIO.relative_to(REPO)),
                        help="scenario YAML; a relative path not found from here is taken from the repository root")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per case")
    parser.add_argument("--pin", nargs="+", choices=("yes", "no", "split"),
                        default=["yes", "no", "split"] if len(os.sched_getaffinity(0)) > 1 else ["yes", "no"],
                        help="pin both processes to one CPU (yes), leave them to the scheduler (no), pin the two "
                             "ping-pong roles to two CPUs (split; no lockstep case: the launcher cannot)")
    parser.add_argument("--steps", type=int, default=None, help="ping-pong round trips; default: the scenario's steps")
    parser.add_argument("--json", metavar="FILE", help="also write the numbers to FILE as JSON")
    parser.add_argument("--profile", metavar="DIR",
                        help="also cProfile both processes of one lockstep run (DIR/sim.pstats, DIR/companion.pstats)")
    parser.add_argument("--cpu", type=int, default=DEFAULT_CPU,
                        help="the CPU both processes are pinned to (the launcher's --cpu; another one if CPU 0 is busy)")
    parser.add_argument("--no-warmup", action="store_true", help="skip the untimed first run of each case")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    # The ping-pong roles (this file run as a child process).
    parser.add_argument("--_role", choices=("vehicle", "companion"), help=argparse.SUPPRESS)
    parser.add_argument("--_kind", choices=KINDS, default="pymavlink", help=argparse.SUPPRESS)
    parser.add_argument("--_port", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--_steps", type=int, default=3000, help=argparse.SUPPRESS)
    parser.add_argument("--_cpu", type=int, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args._role == "vehicle":
        print(json.dumps(_role_vehicle(args._kind, args._port, args._steps, args._cpu)), flush=True)
        return 0
    if args._role == "companion":
        _role_companion(args._kind, args._port, args._cpu)
        return 0
    scenario = Path(args.scenario)
    if not scenario.is_absolute() and not scenario.exists():
        scenario = REPO / scenario
    run(scenario, args.repeats, args.json, args.pin, args.steps, args.profile, not args.no_warmup, args.cpu,
        verbose=not args.quiet)
    return 0


if __name__ == "__main__":
    sys.exit(main())
