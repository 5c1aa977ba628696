"""Sweep throughput with 2 workers against 1, and the cost per step of the lockstep link emulator, in one run.

What is measured:

* ``sweep``: one grid of points (default paper scenario 1, 10 s each, ``transport="mavlink"``, clock
  lockstep, latency {0, 20} ms x loss {0, 0.1} x controllers {aismc:robust, pid} = 8 points) run by
  :func:`aismc_sitl.sweep.run_sweep` (``plots=False``, each call its own temporary output folder) once with
  ``workers=2`` and once with ``workers=1`` (points one after another), in the same process. With
  ``--repeats N`` the two alternate (1, 2, 2, 1, 1, 2, ...), so that a change in machine load hits both
  alike. The figure is SITL runs per minute of wall time of the whole ``run_sweep`` call (pool start,
  every point's two-process MAVLink loop from process start to merged logs, ``sweep.csv``). Also printed:
  the median wall time of one point inside the sweep, the CPU seconds per point (this process and every
  finished descendant: pool workers, flight models, companions), how many cores the sequential sweep
  already keeps busy (before the children were forked from their worker, their start-up made a short
  point keep 1.4 cores busy), and the ratio that CPU time allows: sequential wall / max(sequential wall / workers, its CPU s /
  usable cores), and how many cores other jobs on the machine kept busy meanwhile (``/proc/stat`` busy
  time minus this benchmark's own CPU time, over the wall time); the ceiling is printed again with only
  the cores those jobs left free. **Target: 2 workers >= 1.7x the runs per
  minute of 1 worker** (2-core machine).
* ``link``: one :func:`sitl.run_scenario` call of scenario 1 (30 s = 3000 steps, aismc:robust,
  ``transport="mavlink"``, lockstep, pinned like the launcher's default) with the ideal link (the flight
  model's pass-through: no link object at all) and with a link that takes the emulated path but changes no
  message's fate or time: by default ``link.both.loss.kind=bernoulli``, ``link.both.loss.rate=1e-9`` (a
  direction is ideal only when latency, jitter, loss, duplication, reordering, serial line and outages
  are all off: ``DirectionSpec.is_ideal`` in ``mavlink_bridge/link.py``; a loss model with a rate > 0
  makes it non-ideal, and one draw per message at 1e-9 loses nothing in 3000 steps). Per-step wall time
  of the flight model's step loop (``loop_wall_s / steps`` of ``vehicle_summary.json``) and its CPU time
  (``loop_cpu_s / steps``). Each run is checked: 3000 steps, no lockstep timeout, emulated (or not) as
  expected, nothing lost or duplicated, the command age 0. Ideal and impaired alternate (ABBA) after one
  untimed run of each. **Target: overhead (impaired / ideal - 1 of the per-step wall time) under 10 %**,
  judged on the best run of each case (timeit's rule: the least disturbed run). Even with no other job
  on the machine the runs of one case fall in two clusters up to ~70 % apart (the CPU time per step too:
  the VM), so a median depends on how many runs of each case the slow cluster caught; the medians' figure
  is printed too, marked "inconclusive" when the ideal runs' interquartile range exceeds 10 % of their
  median. A third line estimates the overhead from CPU time, which waiting for other jobs does not
  inflate: pinned, both processes share one core, so extra flight-model CPU per step adds to the step's
  wall time one for one: (best impaired - best ideal CPU us/step) / best ideal wall us/step.
* ``link micro``: :class:`mavlink_bridge.link.LinkDirection` alone, ideal spec against the same impaired
  spec, best of 5: ``submit`` + ``pop_due`` of one message at the same time (us per message), and one
  lockstep step's traffic (ATTITUDE and ATTITUDE_QUATERNION down and popped, the command up and popped;
  us per step). In the loop the ideal link uses no LinkDirection at all, so the impaired step figure is
  the emulator's own share of the loop's extra CPU per step; the rest is the flight model's emulated-path
  glue (framing each message on its own, the frames' objects, the pre-framed write, the command's
  hand-over through the up direction).

    .venv/bin/python benchmarks/bench_sweep.py                      # about 1.5 min
    .venv/bin/python benchmarks/bench_sweep.py --repeats 3 --link-repeats 15 --json out.json
    .venv/bin/python benchmarks/bench_sweep.py --only link --impaired link.both.duplicate_p=1e-9

Other jobs on the machine change every figure here: the cores they kept busy are printed per run, and the
load average and every separate run are kept in ``--json``.
This is a benchmark, not a test: nothing under ``tests/`` imports it.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import resource
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Sequence

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(REPO))

__all__ = ["main", "bench_sweep", "bench_link", "bench_link_micro", "TARGET_SPEEDUP", "TARGET_LINK_OVERHEAD"]

DEFAULT_SCENARIO = REPO / "scenarios" / "paper" / "scenario1-nominal.yaml"
TARGET_SPEEDUP = 1.7  # runs/min with 2 workers / runs/min with 1 worker
TARGET_LINK_OVERHEAD = 0.10  # per-step wall time, impaired-but-equivalent link / ideal link - 1
DEFAULT_IMPAIRED = ("link.both.loss.kind=bernoulli", "link.both.loss.rate=1e-9")
MICRO_MESSAGES = 100_000
MICRO_ROUNDS = 5


def _median(xs: Sequence[float]) -> float:
    return statistics.median(xs) if xs else float("nan")


def _cpu_s() -> float:
    """CPU s of this process and of every finished descendant it (or they) waited for."""
    total = 0.0
    for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
        ru = resource.getrusage(who)
        total += ru.ru_utime + ru.ru_stime
    return total


_HZ = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _machine_busy_s() -> float | None:
    """CPU s all processes of the machine have used since boot (``/proc/stat``: all but idle and iowait)."""
    try:
        with open("/proc/stat") as fh:
            fields = [int(x) for x in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)
    return (sum(fields[:8]) - idle) / _HZ  # user nice system idle iowait irq softirq steal


class _Others:
    """How many cores other jobs kept busy during a block: machine busy CPU s minus ours, over wall s."""

    def __init__(self) -> None:
        self.machine0, self.ours0, self.t0 = _machine_busy_s(), _cpu_s(), time.perf_counter()

    def cores(self) -> float | None:
        machine = _machine_busy_s()
        if machine is None or self.machine0 is None:
            return None
        wall = time.perf_counter() - self.t0
        return max(0.0, ((machine - self.machine0) - (_cpu_s() - self.ours0)) / wall)


# --------------------------------------------------------------------------------------------------
# 1. Sweep throughput


def bench_sweep(scenario: str, duration_s: float, latency_ms: Sequence[float], loss: Sequence[float],
                controllers: Sequence[str], workers: int, repeats: int, keep: Path | None,
                out: Callable[[str], None]) -> dict[str, Any]:
    from aismc_sitl.sweep import SweepSpec, expand, run_sweep, shorthand_axes

    spec = SweepSpec(scenario=scenario, axes=tuple(shorthand_axes(latency_ms, loss)),
                     controllers=tuple(controllers), transport="mavlink", duration_s=duration_s,
                     overrides=(("clock", "lockstep"),))
    n_points = len(expand(spec))
    runs: list[dict[str, Any]] = []
    for rep in range(repeats):
        order = (1, workers) if rep % 2 == 0 else (workers, 1)
        for w in order:
            folder = Path(tempfile.mkdtemp(prefix=f"bench-sweep-w{w}-r{rep}-", dir=keep))
            cpu0 = _cpu_s()
            load0 = os.getloadavg()[0]
            others = _Others()
            t0 = time.perf_counter()
            result = run_sweep(spec, folder, workers=w, plots=False)
            wall = time.perf_counter() - t0
            cpu = _cpu_s() - cpu0
            others_cores = others.cores()
            counts = result.counts
            point_walls = [r["wall_time_s"] for r in result.rows if isinstance(r.get("wall_time_s"), (int, float))]
            run = {
                "workers": w, "repeat": rep, "points": n_points, "wall_s": wall,
                "runs_per_min": 60.0 * n_points / wall, "counts": counts,
                "point_wall_median_s": _median(point_walls), "cpu_s": cpu, "cpu_s_per_point": cpu / n_points,
                "loadavg_1min_start": load0, "others_cores": others_cores, "out_dir": str(folder) if keep else None,
            }
            runs.append(run)
            failed = counts.get("crashed", 0) + counts.get("timeout", 0)
            out(f"  sweep workers={w} repeat {rep}: {n_points} points in {wall:.1f} s = {run['runs_per_min']:.1f} runs/min "
                f"(point median {run['point_wall_median_s']:.2f} s, CPU {run['cpu_s_per_point']:.2f} s/point, "
                f"{counts['completed']} completed, {counts['diverged']} diverged, {failed} failed; "
                f"other jobs {_fmt_cores(others_cores)} cores)")
            if keep is None:
                shutil.rmtree(folder, ignore_errors=True)
    by_w = {w: [r for r in runs if r["workers"] == w] for w in (1, workers)}
    rpm = {w: _median([r["runs_per_min"] for r in rs]) for w, rs in by_w.items()}
    pairs = [b["runs_per_min"] / a["runs_per_min"] for a, b in zip(by_w[1], by_w[workers])]
    ratio = rpm[workers] / rpm[1]
    # What the CPU time allows: the sequential sweep's wall time over the least wall time its CPU seconds
    # need on the usable cores (one point alone already runs its two children's start-up in parallel).
    ncpu = len(os.sched_getaffinity(0))
    ceilings = [r["wall_s"] / max(r["wall_s"] / workers, r["cpu_s"] / ncpu) for r in by_w[1]]
    # The same with only the cores other jobs left free (measured during the sequential sweep).
    free_ceilings = [r["wall_s"] / max(r["wall_s"] / workers, r["cpu_s"] / max(0.05, ncpu - (r["others_cores"] or 0.0)))
                     for r in by_w[1]]
    failed = sum(r["counts"].get("crashed", 0) + r["counts"].get("timeout", 0) for r in runs)
    return {
        "spec": spec.to_dict(), "points": n_points, "workers": workers, "repeats": repeats, "runs": runs,
        "runs_per_min": {str(w): v for w, v in rpm.items()},
        "point_wall_median_s": {str(w): _median([r["point_wall_median_s"] for r in rs]) for w, rs in by_w.items()},
        "cpu_s_per_point": {str(w): _median([r["cpu_s_per_point"] for r in rs]) for w, rs in by_w.items()},
        "ratio": ratio, "ratio_per_repeat": pairs, "failed_points": failed,
        "cpu_bound_ceiling": _median(ceilings), "cpu_bound_ceiling_per_repeat": ceilings,
        "cpu_bound_ceiling_free_cores": _median(free_ceilings),
        "busy_cores_sequential": _median([r["cpu_s"] / r["wall_s"] for r in by_w[1]]),
        "others_cores": {str(w): _median([r["others_cores"] for r in rs if r["others_cores"] is not None])
                         for w, rs in by_w.items()},
        "target": TARGET_SPEEDUP, "met": ratio >= TARGET_SPEEDUP and failed == 0,
    }


# --------------------------------------------------------------------------------------------------
# 2. The lockstep link emulator in the loop


def _one_link_run(scenario: str, controller: str, overrides: dict[str, Any], cpu: int | None,
                  duration_s: float | None) -> dict[str, Any]:
    from aismc_sitl import run_scenario
    from aismc_sitl.launcher import LauncherOptions

    ov = {"clock": "lockstep", **({"duration_s": duration_s} if duration_s else {}), **overrides}
    opts = LauncherOptions() if cpu is None else LauncherOptions(cpu=cpu)
    folder = tempfile.mkdtemp(prefix="bench-link-")
    try:
        t0 = time.perf_counter()
        res = run_scenario(scenario, controller=controller, transport="mavlink", overrides=ov, out_dir=folder,
                           options=opts)
        call_s = time.perf_counter() - t0
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    v = res.summary["link"]["vehicle"]
    lo = res.summary.get("link_observed") or {}
    steps = v["steps"]
    vlink = v.get("link") or {}
    return {
        "status": res.status.name.lower(), "steps": steps, "steps_planned": v.get("steps_planned"),
        "loop_wall_s": v["loop_wall_s"], "loop_cpu_s": v["loop_cpu_s"],
        "us_per_step": 1e6 * v["loop_wall_s"] / steps, "cpu_us_per_step": 1e6 * v["loop_cpu_s"] / steps,
        "call_s": call_s, "lockstep": v.get("lockstep"), "emulated": bool(vlink.get("emulated")),
        "commands_applied": v["commands"]["applied"],
        "lost": (lo.get("down_lost") or 0) + (lo.get("up_lost") or 0),
        "duplicated": sum(((vlink.get(d) or {}).get("observed") or {}).get("duplicated", 0) or 0 for d in ("down", "up")),
        "cmd_age_max_s": lo.get("cmd_age_max_s"),
        "cmd_age_median_s": (v["commands"].get("cmd_age_s") or {}).get("median"),
    }


def _check_link_run(r: dict[str, Any], emulated: bool) -> list[str]:
    problems = []
    if r["status"] != "completed":
        problems.append(f"status {r['status']}")
    if r["steps"] != r["steps_planned"]:
        problems.append(f"{r['steps']} of {r['steps_planned']} steps")
    if (r["lockstep"] or {}).get("timeouts"):
        problems.append(f"{r['lockstep']['timeouts']} lockstep timeouts")
    if r["emulated"] != emulated:
        problems.append(f"link emulated={r['emulated']}, expected {emulated}")
    if r["lost"] or r["duplicated"]:
        problems.append(f"{r['lost']} lost, {r['duplicated']} duplicated")
    if r["cmd_age_max_s"] not in (0, 0.0, None):
        problems.append(f"cmd_age max {r['cmd_age_max_s']}")
    return problems


def bench_link(scenario: str, controller: str, impaired: dict[str, Any], repeats: int, cpu: int | None,
               duration_s: float | None, warmup: bool, out: Callable[[str], None]) -> dict[str, Any]:
    cases = {"ideal": ({}, False), "impaired": (impaired, True)}
    if warmup:
        for ov, _ in cases.values():
            _one_link_run(scenario, controller, ov, cpu, duration_s)
    runs: dict[str, list[dict[str, Any]]] = {name: [] for name in cases}
    problems: list[str] = []
    for rep in range(repeats):
        order = ("ideal", "impaired") if rep % 2 == 0 else ("impaired", "ideal")
        for name in order:
            ov, emulated = cases[name]
            others = _Others()
            r = _one_link_run(scenario, controller, ov, cpu, duration_s)
            r["others_cores"] = others.cores()
            r["loadavg_1min"] = os.getloadavg()[0]
            runs[name].append(r)
            bad = _check_link_run(r, emulated)
            problems += [f"{name} repeat {rep}: {p}" for p in bad]
            out(f"  link {name:8s} repeat {rep}: {r['us_per_step']:.1f} us/step wall, {r['cpu_us_per_step']:.1f} us/step CPU "
                f"({r['steps']} steps, emulated={r['emulated']}, call {r['call_s']:.2f} s, other jobs {_fmt_cores(r['others_cores'])} cores)"
                + (f"  PROBLEM: {'; '.join(bad)}" if bad else ""))
    med = {n: _median([r["us_per_step"] for r in rs]) for n, rs in runs.items()}
    best = {n: min(r["us_per_step"] for r in rs) for n, rs in runs.items()}
    cpu_med = {n: _median([r["cpu_us_per_step"] for r in rs]) for n, rs in runs.items()}
    pairs = [b["us_per_step"] / a["us_per_step"] - 1.0 for a, b in zip(runs["ideal"], runs["impaired"])]
    overhead = med["impaired"] / med["ideal"] - 1.0
    # Run-to-run spread of the ideal case (interquartile range / median): other jobs on the machine. When
    # it exceeds the target the wall-time verdict cannot resolve the target.
    ideal_walls = sorted(r["us_per_step"] for r in runs["ideal"])
    q = statistics.quantiles(ideal_walls, n=4) if len(ideal_walls) >= 2 else [ideal_walls[0]] * 3
    spread = (q[2] - q[0]) / q[1]
    # The same overhead from the flight model's CPU time: pinned lockstep runs both processes on one core,
    # so a step's wall time is the two processes' CPU plus the socket; extra flight-model CPU per step
    # adds to it one for one. Best (least disturbed) runs of each case, over the ideal's best wall step.
    cpu_best = {n: min(r["cpu_us_per_step"] for r in rs) for n, rs in runs.items()}
    cpu_extra_best = cpu_best["impaired"] - cpu_best["ideal"]
    overhead_cpu_est = cpu_extra_best / best["ideal"]
    return {
        "scenario": scenario, "controller": controller, "impaired_overrides": impaired, "repeats": repeats,
        "cpu": cpu, "runs": runs,
        "us_per_step_median": med, "us_per_step_best": best, "cpu_us_per_step_median": cpu_med,
        "overhead": overhead, "overhead_best": best["impaired"] / best["ideal"] - 1.0,
        "overhead_cpu": cpu_med["impaired"] / cpu_med["ideal"] - 1.0,
        "overhead_per_pair": pairs, "overhead_pair_median": _median(pairs),
        "ideal_spread_iqr": spread, "inconclusive": spread > TARGET_LINK_OVERHEAD,
        "cpu_us_per_step_best": cpu_best, "cpu_extra_us_per_step_best": cpu_extra_best,
        "overhead_cpu_estimate": overhead_cpu_est,
        "problems": problems, "target": TARGET_LINK_OVERHEAD,
        "met": best["impaired"] / best["ideal"] - 1.0 < TARGET_LINK_OVERHEAD and not problems,
        "met_median": overhead < TARGET_LINK_OVERHEAD and not problems,
        "met_cpu_estimate": overhead_cpu_est < TARGET_LINK_OVERHEAD and not problems,
    }


def _spec_from_overrides(impaired: dict[str, Any]) -> Any:
    """The impaired link's DirectionSpec (``both``), through the scenario loader like a run's."""
    from sitl.scenario import load_scenario

    return load_scenario(str(DEFAULT_SCENARIO), impaired).link.down


def bench_link_micro(impaired: dict[str, Any], n: int = MICRO_MESSAGES) -> dict[str, Any]:
    from mavlink_bridge.link import LinkDirection
    from mavlink_bridge.link_spec import DirectionSpec

    specs = {"ideal": DirectionSpec(), "impaired": _spec_from_overrides(impaired)}
    data = bytes(40)
    res: dict[str, Any] = {"messages": n, "rounds": MICRO_ROUNDS}
    for name, spec in specs.items():
        best = float("inf")
        for _ in range(MICRO_ROUNDS):
            d = LinkDirection(spec, 1)
            submit, pop_due = d.submit, d.pop_due
            t0 = time.perf_counter()
            for k in range(n):
                t = k * 0.01
                submit(t, data, "ATTITUDE")
                pop_due(t)
            best = min(best, time.perf_counter() - t0)
        assert d.stats["delivered"] == n, d.stats
        # One lockstep step of the flight model: ATTITUDE + ATTITUDE_QUATERNION offered down and popped,
        # the command offered up and popped (record=True, as the flight model makes them).
        steps = n // 3
        best_step = float("inf")
        for _ in range(MICRO_ROUNDS):
            down, up = LinkDirection(spec, 1), LinkDirection(spec, 2)
            dsub, dpop, usub, upop = down.submit, down.pop_due, up.submit, up.pop_due
            t0 = time.perf_counter()
            for k in range(steps):
                t = k * 0.01
                dsub(t, data, "ATTITUDE")
                dsub(t, data, "ATTITUDE_QUATERNION")
                dpop(t)
                usub(t, data, "SET_ACTUATOR_CONTROL_TARGET")
                upop(t)
            best_step = min(best_step, time.perf_counter() - t0)
        assert down.stats["delivered"] == 2 * steps and up.stats["delivered"] == steps
        res[name] = {"is_ideal": d.is_ideal, "us_per_message": 1e6 * best / n, "us_per_step": 1e6 * best_step / steps}
    res["extra_us_per_message"] = res["impaired"]["us_per_message"] - res["ideal"]["us_per_message"]
    res["extra_us_per_step"] = res["impaired"]["us_per_step"] - res["ideal"]["us_per_step"]
    return res


# --------------------------------------------------------------------------------------------------


def _fmt_cores(x: float | None) -> str:
    return "?" if x is None else f"{x:.2f}"


def _parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    from sitl.scenario import parse_override

    return dict(parse_override(item) for item in items)


def run(args: argparse.Namespace) -> dict[str, Any]:
    quiet = args.quiet
    out = (lambda s: None) if quiet else (lambda s: print(s, flush=True))
    scenario = str(Path(args.scenario).resolve())
    impaired = _parse_overrides(args.impaired)
    load_start = os.getloadavg()
    started = datetime.datetime.now().isoformat(timespec="seconds")
    t0 = time.perf_counter()
    report: dict[str, Any] = {"started": started}
    out(f"Python {platform.python_version()}, {os.cpu_count()} CPUs, usable {sorted(os.sched_getaffinity(0))}; "
        f"load average {load_start[0]:.2f} {load_start[1]:.2f} {load_start[2]:.2f} at start")
    if "sweep" in args.only:
        out("sweep throughput:")
        report["sweep"] = bench_sweep(scenario, args.duration, args.latency_ms, args.loss, args.controllers,
                                      args.workers, args.repeats, Path(args.keep) if args.keep else None, out)
    if "link" in args.only:
        out(f"link emulator in the loop (impaired = {impaired}):")
        report["link"] = bench_link(scenario, args.link_controller, impaired, args.link_repeats, args.cpu,
                                    args.link_duration, not args.no_warmup, out)
        report["link_micro"] = bench_link_micro(impaired)
    load_end = os.getloadavg()
    report["machine"] = {
        "python": platform.python_version(), "platform": platform.platform(), "processor": platform.processor(),
        "cpu_count": os.cpu_count(), "loadavg_start": load_start, "loadavg_end": load_end,
    }
    report["elapsed_s"] = time.perf_counter() - t0
    return report


def print_table(report: dict[str, Any]) -> None:
    def met(flag: bool) -> str:
        return "met" if flag else "NOT MET"

    print()
    print(f"{'measure':46s} {'value':>22s}  {'target':>10s}  result")
    if "sweep" in report:
        s = report["sweep"]
        w = s["workers"]
        r1, rw = s["runs_per_min"]["1"], s["runs_per_min"][str(w)]
        print(f"{'sweep, ' + str(s['points']) + ' points, workers=1: runs/min':46s} {r1:>22.1f}")
        print(f"{'sweep, ' + str(s['points']) + ' points, workers=' + str(w) + ': runs/min':46s} {rw:>22.1f}")
        print(f"{'  point wall median, s (1 / ' + str(w) + ' workers)':46s} "
              f"{s['point_wall_median_s']['1']:>10.2f} / {s['point_wall_median_s'][str(w)]:<9.2f}")
        print(f"{'  CPU s per point (1 / ' + str(w) + ' workers)':46s} "
              f"{s['cpu_s_per_point']['1']:>10.2f} / {s['cpu_s_per_point'][str(w)]:<9.2f}")
        print(f"{'  cores busy, sequential sweep (CPU s / wall s)':46s} {s['busy_cores_sequential']:>22.2f}")
        print(f"{'  CPU-bound ceiling of the ratio (all / free)':46s} "
              f"{format(s['cpu_bound_ceiling'], '.2f') + 'x':>10s} / {format(s['cpu_bound_ceiling_free_cores'], '.2f') + 'x':<9s}")
        oc = s["others_cores"]
        print(f"{'  cores other jobs kept busy (1 / ' + str(w) + ' workers)':46s} "
              f"{_fmt_cores(oc.get('1')):>10s} / {_fmt_cores(oc.get(str(w))):<9s}")
        extra = f" (failed points: {s['failed_points']})" if s["failed_points"] else ""
        shown = math.floor(s["ratio"] * 100) / 100  # rounded down: "1.70x" is never a 1.697 that missed 1.7
        print(f"{'ratio workers=' + str(w) + ' / workers=1':46s} {shown:>21.2f}x  {'>= ' + format(s['target'], 'g') + 'x':>10s}  "
              f"{met(s['met'])}{extra}")
    if "link" in report:
        k = report["link"]
        m, b, c = k["us_per_step_median"], k["us_per_step_best"], k["cpu_us_per_step_median"]
        print(f"{'link ideal: us/step wall (median / best)':46s} {m['ideal']:>10.1f} / {b['ideal']:<9.1f}")
        print(f"{'link impaired: us/step wall (median / best)':46s} {m['impaired']:>10.1f} / {b['impaired']:<9.1f}")
        print(f"{'  flight model CPU us/step (ideal / impaired)':46s} {c['ideal']:>10.1f} / {c['impaired']:<9.1f}")
        print(f"{'  overhead of CPU medians; of pairs, median':46s} "
              f"{format(100 * k['overhead_cpu'], '+.1f') + '%':>10s} / {format(100 * k['overhead_pair_median'], '+.1f') + '%':<9s}")
        extra = f" ({len(k['problems'])} problems: {k['problems'][0]})" if k["problems"] else ""
        tgt = '< ' + format(100 * k['target'], 'g') + ' %'
        n = k["repeats"]
        print(f"{'link emulator overhead (best of ' + str(n) + ', wall)':46s} {100 * k['overhead_best']:>+21.1f}%  "
              f"{tgt:>10s}  {met(k['met'])}{extra}")
        note = (f" (inconclusive: ideal runs' IQR is {100 * k['ideal_spread_iqr']:.0f} % of their median)"
                if k["inconclusive"] else "")
        print(f"{'link emulator overhead (medians, wall)':46s} {100 * k['overhead']:>+21.1f}%  {tgt:>10s}  "
              f"{met(k['met_median'])}{note}")
        cb = k["cpu_us_per_step_best"]
        print(f"{'  flight model CPU us/step, best (ideal / imp)':46s} {cb['ideal']:>10.1f} / {cb['impaired']:<9.1f}")
        print(f"{'link overhead from CPU: best extra / best wall':46s} {100 * k['overhead_cpu_estimate']:>+21.1f}%  "
              f"{tgt:>10s}  {met(k['met_cpu_estimate'])}")
    if "link_micro" in report:
        u = report["link_micro"]
        print(f"{'LinkDirection submit+pop_due, us/msg (id / imp)':46s} "
              f"{u['ideal']['us_per_message']:>10.2f} / {u['impaired']['us_per_message']:<9.2f}")
        print(f"{'LinkDirection, one step 3 msgs, us (id / imp)':46s} "
              f"{u['ideal']['us_per_step']:>10.2f} / {u['impaired']['us_per_step']:<9.2f}")
        if "link" in report:
            k = report["link"]
            extra = k["cpu_us_per_step_median"]["impaired"] - k["cpu_us_per_step_median"]["ideal"]
            print(f"{'  in-loop extra CPU us/step; LinkDirection share':46s} "
                  f"{extra:>10.1f} / {u['impaired']['us_per_step']:<9.2f}")
    mach = report["machine"]
    print(f"load average {mach['loadavg_start'][0]:.2f} at start, {mach['loadavg_end'][0]:.2f} at the end; "
          f"{report['elapsed_s']:.0f} s")


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--only", nargs="+", choices=("sweep", "link"), default=["sweep", "link"], help="parts to run")
    p.add_argument("--scenario", default=str(DEFAULT_SCENARIO), help="scenario of both parts")
    p.add_argument("--duration", type=float, default=10.0, help="sweep: simulated s per point")
    p.add_argument("--latency-ms", type=float, nargs="+", default=[0.0, 20.0], help="sweep: latency axis, ms")
    p.add_argument("--loss", type=float, nargs="+", default=[0.0, 0.1], help="sweep: loss axis (bernoulli rate)")
    p.add_argument("--controllers", nargs="+", default=["aismc:robust", "pid"], help="sweep: controllers axis")
    p.add_argument("--workers", type=int, default=2, help="sweep: workers of the parallel sweep (against 1)")
    p.add_argument("--repeats", type=int, default=2, help="sweep: each of the two sweeps this many times, alternating")
    p.add_argument("--keep", metavar="DIR", help="sweep: keep the sweeps' output folders under DIR")
    p.add_argument("--link-controller", default="aismc:robust", help="link: controller")
    p.add_argument("--link-duration", type=float, default=None, help="link: simulated s (default: the scenario's, 30 s)")
    p.add_argument("--link-repeats", type=int, default=11, help="link: runs of each case, alternating")
    p.add_argument("--impaired", nargs="+", default=list(DEFAULT_IMPAIRED), metavar="PATH=VALUE",
                   help="link: overrides of the impaired case (must keep every message's fate and time)")
    p.add_argument("--cpu", type=int, default=None, help="link: pin both processes to this CPU (default: the launcher's)")
    p.add_argument("--no-warmup", action="store_true", help="link: no untimed first run of each case")
    p.add_argument("--json", metavar="FILE", help="write every number here")
    p.add_argument("--quiet", action="store_true", help="only the table")
    args = p.parse_args(argv)
    if args.workers < 2:
        p.error("--workers must be >= 2 (it is compared with 1)")
    report = run(args)
    print_table(report)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2, default=str) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
