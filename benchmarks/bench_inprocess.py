"""In-process speed of aismc-sitl, side by side with RotorPy's own simulator, in one run.

What is measured (simulated seconds / wall seconds = real-time factor, "x real time"):

* ``aismc-sitl <controller>``: one call of :func:`sitl.run_scenario` on paper scenario 1 (30 s,
  RK4 at 0.01 s, 100 Hz control) with the time series built in memory; the wall time covers the whole
  call (YAML load and validation, building the plant and controller, the loop, the arrays and the
  summary metrics). Controllers: ``aismc`` (preset paper), ``pid``, ``smc``, ``aismc:robust``.
* ``aismc-sitl aismc +files``: the same AISMC call with ``out_dir``, so ``timeseries.csv`` and
  ``summary.json`` are also written (to a temporary folder).
* ``rotorpy ...``: ``rotorpy.environments.Environment(...).run(t_final, terminate=False)`` with the
  Hummingbird :class:`Multirotor`, :class:`SE3Control`, a :class:`HoverTraj`, no wind and
  ``sim_rate = 100`` (t_step = 0.01 s); once with the Environment's default IMU and motion-capture
  models, once with stand-ins that only copy the state (``simulate()`` always calls both, and
  ``Environment.run`` always builds its plotter from them, so they cannot be switched off outright).
  Building the Environment is inside the timed region, like building the run for aismc-sitl. Skipped,
  with the install command printed, when ``import rotorpy`` fails.

Every case runs once untimed (imports, caches), then ``repeats`` times, the cases interleaved so that a
change in machine load hits all of them alike. The table gives the median and the best of the repeats.
The target is a median of at least 500x real time for the in-memory AISMC run.

``--profile`` adds, for one AISMC run: cProfile's top 15 functions by own time (tottime) in microseconds
per control step, and a replay breakdown that times each part of the loop alone over the recorded inputs
of a real run (no profiler overhead), against the measured time per step.

This is a benchmark, not a test: nothing under ``tests/`` imports it.

    .venv/bin/python benchmarks/bench_inprocess.py [--repeats 5] [--json FILE] [--profile] [--no-rotorpy]
"""

from __future__ import annotations

import argparse
import cProfile
import datetime
import io
import json
import math
import os
import platform
import pstats
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from controller.types import Attitude, Torque
from aismc_sitl import run_scenario
from sitl.runner import (
    ExitStatus,
    build_control_stack,
    build_plant,
    build_sensor,
    build_summary,
    columns_from_rows,
    resolve_spec,
    run_inprocess,
)

__all__ = ["run", "main", "component_breakdown", "TARGET_RTF", "DEFAULT_SCENARIO"]

REPO = Path(__file__).resolve().parents[1]
DEFAULT_SCENARIO = REPO / "scenarios" / "paper" / "scenario1-nominal.yaml"
TARGET_RTF = 500.0  # required median real-time factor of the in-memory AISMC run
TARGET_CASE = "aismc-sitl aismc"
CONTROLLERS = ("aismc", "pid", "smc", "aismc:robust")
ROTORPY_REFERENCE = "rotorpy SE3 hover, no IMU/mocap"  # the RotorPy line the ratios are taken against
INSTALL_ROTORPY = "pip install rotorpy   (into this venv: .venv/bin/pip install rotorpy)"


# ---------------------------------------------------------------------------------------------------
# aismc-sitl cases


Timing = tuple[float, float, float]  # (wall s, process CPU s, simulated s) of one run


def _sitl_case(scenario: Path, controller: str, write_files: bool) -> Callable[[], Timing]:
    """A callable doing one timed run of ``run_scenario``."""

    def once() -> Timing:
        if write_files:
            with tempfile.TemporaryDirectory(prefix="bench-aismc-") as tmp:
                c0, t0 = time.process_time(), time.perf_counter()
                result = run_scenario(scenario, controller=controller, out_dir=tmp)
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        else:
            c0, t0 = time.process_time(), time.perf_counter()
            result = run_scenario(scenario, controller=controller)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        if result.status is not ExitStatus.COMPLETED:
            raise RuntimeError(f"{controller} on {scenario.name} did not complete: {result.message}")
        return wall, cpu, float(result.summary["simulated_s"])

    return once


# ---------------------------------------------------------------------------------------------------
# RotorPy cases


def _rotorpy_available() -> tuple[bool, str]:
    """(importable, version or the import error)."""
    os.environ.setdefault("MPLBACKEND", "Agg")  # rotorpy.environments imports pyplot
    try:
        import rotorpy.environments  # noqa: F401
    except ImportError as exc:
        return False, str(exc)
    from importlib.metadata import PackageNotFoundError, version

    try:
        return True, version("rotorpy")
    except PackageNotFoundError:
        return True, "unknown"


class _StateImu:
    """IMU stand-in for RotorPy's ``simulate()``: no noise model, gyro = true body rate, accel = 0."""

    def __init__(self) -> None:
        self._zero = np.zeros(3)

    def measurement(self, state: dict, statedot: dict, with_noise: bool = True) -> dict:
        return {"accel": self._zero, "gyro": state["w"]}


class _StateMocap:
    """Motion-capture stand-in for RotorPy's ``simulate()``: the true pose and twist, no noise."""

    with_artifacts = False

    def measurement(self, state: dict, with_noise: bool = True, with_artifacts: bool = False) -> dict:
        return {"x": state["x"], "v": state["v"], "q": state["q"], "w": state["w"]}


def _rotorpy_case(duration_s: float, default_sensors: bool) -> Callable[[], Timing]:
    from rotorpy.controllers.quadrotor_control import SE3Control
    from rotorpy.environments import Environment
    from rotorpy.trajectories.hover_traj import HoverTraj
    from rotorpy.vehicles.hummingbird_params import quad_params
    from rotorpy.vehicles.multirotor import Multirotor
    from rotorpy.wind.default_winds import NoWind

    def once() -> Timing:
        c0, t0 = time.process_time(), time.perf_counter()
        sensors = {} if default_sensors else {"imu": _StateImu(), "mocap": _StateMocap()}
        env = Environment(
            vehicle=Multirotor(quad_params),
            controller=SE3Control(quad_params),
            trajectory=HoverTraj(),
            wind_profile=NoWind(),
            sim_rate=100,
            **sensors,
        )
        result = env.run(t_final=duration_s, terminate=False)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        if "Success" not in result["exit"].value and "Timeout" not in result["exit"].value:
            raise RuntimeError(f"RotorPy run ended early: {result['exit'].value}")
        return wall, cpu, float(result["time"][-1])

    return once


# ---------------------------------------------------------------------------------------------------
# Timing


def _measure(cases: dict[str, Callable[[], Timing]], repeats: int,
             warmups: dict[str, Callable[[], Any]], log: Callable[[str], None]) -> dict[str, dict[str, Any]]:
    """Warm each case up once, then run all cases ``repeats`` times, interleaved."""
    for name, warm in warmups.items():
        log(f"warm-up: {name}")
        warm()
    walls: dict[str, list[float]] = {name: [] for name in cases}
    cpus: dict[str, list[float]] = {name: [] for name in cases}
    sims: dict[str, float] = {}
    for r in range(repeats):
        for name, once in cases.items():
            wall, cpu, sim = once()
            walls[name].append(wall)
            cpus[name].append(cpu)
            sims[name] = sim
            log(f"repeat {r + 1}/{repeats}: {name}: {wall:.3f} s wall for {sim:.2f} s simulated")
    out: dict[str, dict[str, Any]] = {}
    for name, w in walls.items():
        sim = sims[name]
        out[name] = {
            "simulated_s": sim,
            "wall_s": w,
            "median_wall_s": statistics.median(w),
            "best_wall_s": min(w),
            "median_rtf": sim / statistics.median(w),
            "best_rtf": sim / min(w),
            "cpu_s": cpus[name],
            "median_cpu_rtf": sim / statistics.median(cpus[name]),
        }
    return out


# ---------------------------------------------------------------------------------------------------
# Profile


def _profile_top(scenario: Path, top: int = 15) -> tuple[list[dict[str, Any]], str, int]:
    """cProfile of one in-memory AISMC run: the ``top`` functions by tottime, in us per control step."""
    profiler = cProfile.Profile()
    profiler.enable()
    result = run_scenario(scenario, controller="aismc")
    profiler.disable()
    n = len(result.t_s)
    stats = pstats.Stats(profiler)
    rows = []
    for (filename, line, func), (_cc, nc, tt, ct, _callers) in stats.stats.items():  # type: ignore[attr-defined]
        rows.append({
            "function": f"{_short_path(filename)}:{line}({func})",
            "calls": nc,
            "calls_per_step": nc / n,
            "tottime_s": tt,
            "cumtime_s": ct,
            "tottime_us_per_step": tt * 1e6 / n,
            "cumtime_us_per_step": ct * 1e6 / n,
        })
    rows.sort(key=lambda r: r["tottime_s"], reverse=True)
    text = io.StringIO()
    pstats.Stats(profiler, stream=text).sort_stats("tottime").print_stats(top)
    return rows[:top], text.getvalue(), n


def _short_path(filename: str) -> str:
    try:
        return str(Path(filename).resolve().relative_to(REPO))
    except ValueError:
        return filename if filename.startswith(("<", "~")) else Path(filename).name


def _best_time(setup: Callable[[], Callable[[], Any]], loops: int) -> float:
    """Best wall time (s) of ``loops`` calls of the function ``setup()`` returns (setup not timed)."""
    best = math.inf
    for _ in range(loops):
        fn = setup()
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def component_breakdown(scenario: Path, loops: int = 7) -> dict[str, Any]:
    """Time each part of the in-process loop alone, in microseconds per control step.

    One real AISMC run records the inputs of every step (true state, reference, torque); each component
    is then driven over the same inputs by a fresh object and timed as a whole loop (best of ``loops``).
    The log-row and divergence-check lines replicate the expressions of ``sitl.runner.run_inprocess``.
    """
    t0 = time.perf_counter()
    spec = resolve_spec(scenario, "aismc", None, None)
    load_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    _built = (build_plant(spec), build_sensor(spec), build_control_stack(spec))  # noqa: F841
    build_s = time.perf_counter() - t0

    walls = []
    for _ in range(loops):
        t0 = time.perf_counter()
        recorded = run_inprocess(spec)
        walls.append(time.perf_counter() - t0)
    data = recorded.data
    n = len(data["t"])
    period = spec.control_period_s
    ts = [k * period for k in range(n)]
    states = [Attitude(*v) for v in zip(*(data[c].tolist() for c in ("roll", "pitch", "yaw", "p", "q", "r")))]
    torques = [Torque(*v) for v in zip(*(data[c].tolist() for c in ("u_roll", "u_pitch", "u_yaw")))]
    stack0 = build_control_stack(spec)
    refs = [stack0.reference(t) for t in ts]
    sensor0 = build_sensor(spec)
    meas = [sensor0.measure(x) for x in states]
    mixed = [stack0.mixer.mix(tq, stack0.thrust_n) for tq in torques]
    rpms = [m.rotor_rpm for m in mixed]
    outs = []
    stack1 = build_control_stack(spec)
    for t, m in zip(ts, meas):
        outs.append(stack1.step(t, m))
    replay_max_dev = max(abs(a - b) for out, tq in zip(outs, torques) for a, b in zip(out.torque, tq))
    tel_example = stack1.telemetry()
    limit = spec.divergence_limit_rad

    def sensor_loop():
        measure = build_sensor(spec).measure
        return lambda: [measure(x) for x in states]

    def reference_loop():
        ref = build_control_stack(spec).reference
        return lambda: [ref(t) for t in ts]

    def update_loop():
        update = build_control_stack(spec).controller.update
        return lambda: [update(t, m, r) for t, m, r in zip(ts, meas, refs)]

    def applied_loop():
        applied = build_control_stack(spec).controller.applied
        return lambda: [applied(m.applied, m.saturated) for m in mixed]

    def mixer_loop():
        stack = build_control_stack(spec)
        mix, thrust = stack.mixer.mix, stack.thrust_n
        return lambda: [mix(tq, thrust) for tq in torques]

    def stack_loop():
        step = build_control_stack(spec).step
        return lambda: [step(t, m) for t, m in zip(ts, meas)]

    def plant_loop():
        advance = build_plant(spec).advance
        return lambda: [advance(period, w) for w in rpms]

    def plant_read_loop():
        plant = build_plant(spec)
        cls = type(plant)
        state, rotor = cls.state.fget, cls.rotor_rpm.fget  # type: ignore[attr-defined]
        return lambda: [(state(plant), rotor(plant), state(plant)) for _ in ts]

    def attitude_new_loop():
        rows = [tuple(x) for x in states]
        return lambda: [Attitude(*x) for x in rows]

    def telemetry_loop():
        telemetry = build_control_stack(spec).controller.telemetry
        return lambda: [telemetry() for _ in ts]

    def row_loop():
        tel = tel_example

        def go():
            rows: list[tuple] = []
            append = rows.append
            for t, x, rpm, out in zip(ts, states, rpms, outs):
                ref, tq, sat = out.reference, out.torque, out.saturated
                append((t, *x, *rpm, ref.roll.angle, ref.pitch.angle, ref.yaw.angle, *tq, *sat, *tel.values()))
            return rows

        return go

    def divergence_loop():
        isfinite = math.isfinite

        def go():
            for x in states:
                if not (abs(x.roll) < limit and abs(x.pitch) < limit and all(isfinite(v) for v in x)):
                    raise AssertionError("the recorded run diverged")

        return go

    rows = row_loop()()
    columns = recorded.columns

    def arrays_once():
        return lambda: columns_from_rows(columns, rows)

    def summary_once():
        return lambda: build_summary(spec, data, ExitStatus.COMPLETED, "")

    us = 1e6 / n
    parts: list[tuple[str, float]] = [
        ("sensor.measure (Attitude out, yaw wrap check)", _best_time(sensor_loop, loops) * us),
        ("reference eval (3 Sum x 3 SmoothStep, AxisReference x13)", _best_time(reference_loop, loops) * us),
        ("AISMC.update (euler_rates + 3 x _Axis.step + Torque)", _best_time(update_loop, loops) * us),
        ("AISMC.applied (anti-windup hook)", _best_time(applied_loop, loops) * us),
        ("Mixer.mix (hot path, MixerResult)", _best_time(mixer_loop, loops) * us),
        ("plant.advance (clip + 1 RK4 step)", _best_time(plant_loop, loops) * us),
        ("plant.state x2 + rotor_rpm (2 Attitude NamedTuples)", _best_time(plant_read_loop, loops) * us),
        ("AISMC.telemetry (21-key dict, f-string keys)", _best_time(telemetry_loop, loops) * us),
        ("log row tuple (runner's append expression)", _best_time(row_loop, loops) * us),
        ("divergence check (runner's expression)", _best_time(divergence_loop, loops) * us),
        ("columns_from_rows (once, per step)", _best_time(arrays_once, loops) * us),
        ("build_summary / metrics (once, per step)", _best_time(summary_once, loops) * us),
        ("load + validate YAML (once, per step)", load_s * us),
        ("build plant, sensor, stack (once, per step)", build_s * us),
    ]
    stack_us = _best_time(stack_loop, loops) * us
    inside = sum(v for k, v in parts if k.startswith(("reference", "AISMC.update", "AISMC.applied", "Mixer")))
    total_us = min(walls) * us
    return {
        "steps": n,
        "loop_best_wall_s": min(walls),
        "loop_median_wall_s": statistics.median(walls),
        "run_inprocess_us_per_step_best": total_us,
        "control_stack_step_us_per_step": stack_us,
        "control_stack_glue_us_per_step": stack_us - inside,
        "components_us_per_step": dict(parts),
        "namedtuple_new_us": _best_time(attitude_new_loop, loops) * us,
        "replay_max_torque_deviation_nm": replay_max_dev,
        "sum_of_parts_us_per_step": sum(v for k, v in parts if "YAML" not in k) + (stack_us - inside),
    }


# ---------------------------------------------------------------------------------------------------
# Report


def _table(results: dict[str, dict[str, Any]], reference: str | None) -> str:
    ref_rtf = results[reference]["median_rtf"] if reference in results else None
    head = f"{'name':36} {'median wall s':>13} {'median x RT':>12} {'best x RT':>10} {'ratio':>8} {'CPU x RT':>9}"
    lines = [head, "-" * len(head)]
    for name, r in results.items():
        ratio = f"{r['median_rtf'] / ref_rtf:7.1f}x" if ref_rtf else "     n/a"
        lines.append(f"{name:36} {r['median_wall_s']:13.3f} {r['median_rtf']:12.1f} {r['best_rtf']:10.1f} {ratio:>8}"
                     f" {r['median_cpu_rtf']:9.1f}")
    return "\n".join(lines)


def run(
    scenario: str | Path = DEFAULT_SCENARIO,
    repeats: int = 5,
    json_path: str | Path | None = None,
    profile: bool = False,
    rotorpy: bool = True,
    out: Callable[[str], None] = print,
    verbose: bool = True,
) -> dict[str, Any]:
    """Run the whole benchmark; prints the table (and profile) through ``out`` and returns the numbers."""
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    scenario = Path(scenario)
    spec = resolve_spec(scenario, None, None, None)
    duration = spec.duration_s
    log = (lambda msg: print(msg, file=sys.stderr, flush=True)) if verbose else (lambda msg: None)
    load_start = os.getloadavg()

    cases: dict[str, Callable[[], Timing]] = {}
    warmups: dict[str, Callable[[], Any]] = {}
    for ctl in CONTROLLERS:
        cases[f"aismc-sitl {ctl}"] = _sitl_case(scenario, ctl, write_files=False)
        warmups[f"aismc-sitl {ctl}"] = cases[f"aismc-sitl {ctl}"]
    cases["aismc-sitl aismc +files"] = _sitl_case(scenario, "aismc", write_files=True)
    warmups["aismc-sitl aismc +files"] = cases["aismc-sitl aismc +files"]

    rotorpy_info: dict[str, Any] = {"requested": rotorpy}
    reference: str | None = None
    if rotorpy:
        ok, detail = _rotorpy_available()
        rotorpy_info.update(installed=ok, version=detail if ok else None)
        if ok:
            cases[ROTORPY_REFERENCE] = _rotorpy_case(duration, default_sensors=False)
            cases["rotorpy SE3 hover, default IMU/mocap"] = _rotorpy_case(duration, default_sensors=True)
            warmups["rotorpy (1 s)"] = _rotorpy_case(1.0, default_sensors=True)
            reference = ROTORPY_REFERENCE
        else:
            rotorpy_info["error"] = detail
            out(f"RotorPy is not importable ({detail}); skipping its lines. Install it with: {INSTALL_ROTORPY}")

    results = _measure(cases, repeats, warmups, log)
    load_end = os.getloadavg()
    target_rtf = results[TARGET_CASE]["median_rtf"]
    met = target_rtf >= TARGET_RTF

    out(f"\nIn-process speed: {scenario.name}, {duration:g} s simulated, physics dt {spec.physics_dt_s:g} s, "
        f"{spec.control_rate_hz:g} Hz control; median and best of {repeats}")
    out(f"Python {platform.python_version()}, {os.cpu_count()} CPUs, load average {load_start[0]:.2f} at start, "
        f"{load_end[0]:.2f} at end")
    out(_table(results, reference))
    if reference:
        out(f"ratio = median real-time factor / that of '{reference}'")
    else:
        out("ratio: n/a (RotorPy skipped)")
    out("x RT = simulated s / wall s; CPU x RT = simulated s / process CPU s (median; less sensitive to other load)")
    out(f"target: '{TARGET_CASE}' median >= {TARGET_RTF:g}x real time: {target_rtf:.1f}x, "
        f"{'MET' if met else 'NOT MET'}")

    report: dict[str, Any] = {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "scenario": str(scenario),
        "simulated_s": duration,
        "physics_dt_s": spec.physics_dt_s,
        "control_rate_hz": spec.control_rate_hz,
        "repeats": repeats,
        "machine": {
            "python": platform.python_version(),
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpu_count": os.cpu_count(),
            "loadavg_start": load_start,
            "loadavg_end": load_end,
        },
        "rotorpy": rotorpy_info,
        "ratio_reference": reference,
        "results": results,
        "target": {"case": TARGET_CASE, "median_rtf_min": TARGET_RTF, "median_rtf": target_rtf, "met": met},
    }

    if profile:
        log("profiling one AISMC run")
        top, text, n = _profile_top(scenario)
        out(f"\ncProfile, one '{TARGET_CASE}' run ({n} control steps); top 15 by tottime. The profiler adds "
            "its own cost to every call, so these overstate; the replay breakdown below does not.")
        out(f"{'tottime us/step':>15} {'cumtime us/step':>15} {'calls/step':>10}  function")
        for r in top:
            out(f"{r['tottime_us_per_step']:15.2f} {r['cumtime_us_per_step']:15.2f} {r['calls_per_step']:10.2f}  "
                f"{r['function']}")
        log("replay breakdown")
        bd = component_breakdown(scenario)
        out(f"\nReplay breakdown, us per control step (each part alone over the recorded inputs; best of 7). "
            f"run_inprocess: {bd['run_inprocess_us_per_step_best']:.1f} us/step best "
            f"({bd['steps']} steps in {bd['loop_best_wall_s'] * 1e3:.1f} ms)")
        for name, v in bd["components_us_per_step"].items():
            out(f"{v:9.2f}  {name}")
        out(f"{bd['control_stack_glue_us_per_step']:9.2f}  ControlStack.step glue (isfinite check, ControlOutput, "
            f"calls) [step total {bd['control_stack_step_us_per_step']:.2f}]")
        out(f"{bd['sum_of_parts_us_per_step']:9.2f}  sum of parts (without YAML load); the rest of run_inprocess is "
            "its loop (unpacking, calls, locals)")
        out(f"one Attitude(...) NamedTuple construction: {bd['namedtuple_new_us'] * 1e3:.0f} ns; "
            f"replay fidelity: max torque deviation {bd['replay_max_torque_deviation_nm']:.1e} N m")
        report["profile"] = {"cprofile_top15": top, "cprofile_text": text, "breakdown": bd}

    if json_path is not None:
        Path(json_path).write_text(json.dumps(report, indent=2) + "\n")
        out(f"numbers written to {json_path}")
    return report


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="In-process speed of aismc-sitl (paper scenario 1), side by side with RotorPy.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--scenario", default=str(DEFAULT_SCENARIO.relative_to(REPO)),
                        help="scenario YAML; a relative path not found from here is taken from the repository root")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per case")
    parser.add_argument("--json", metavar="FILE", help="also write the numbers to FILE as JSON")
    parser.add_argument("--profile", action="store_true", help="profile one AISMC run (cProfile + replay breakdown)")
    parser.add_argument("--no-rotorpy", action="store_true", help="skip the RotorPy lines")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    args = parser.parse_args(argv)
    scenario = Path(args.scenario)
    if not scenario.is_absolute() and not scenario.exists():
        scenario = REPO / scenario
    run(scenario, args.repeats, args.json, args.profile, not args.no_rotorpy, verbose=not args.quiet)
    return 0


if __name__ == "__main__":
    sys.exit(main())
