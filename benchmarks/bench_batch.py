"""Speed of the batched engine (sitl.batch), side by side with its limit and with the scalar loop, in one run.

What is measured, in vehicle-steps per second (one control step of one vehicle = 10 ms of its flight):

* ``closed loop``: :func:`sitl.batch.run_batch` of N copies (seeds 0..N-1) of scenario 1's vehicle and
  reference with AISMC ``robust``, the RK4 plant, and a link of 20 ms latency and 10 % Bernoulli loss
  each way (``scenarios/link/latency-20ms.yaml`` plus the loss); ``loop`` is the step loop alone,
  ``total`` also the set-up (specs, plant, controller, link arrays) and the metrics.
* ``spread link``: the closed loop with the link of a real study instead (per vehicle, latency uniform in
  20-80 ms and Bernoulli loss in 5-20 % each way, drawn from seed 2026): many vehicles leave the
  envelope (the engine stops stepping them) and most of the others saturate their rotors every step
  (the mixer's saturation policy, AISMC anti-windup), which the uniform 20 ms link never does. Its
  rate counts, as a study's does, every vehicle over the longest run.
* ``bare RK4``: :meth:`sitl.batch.plant.BatchPlant.advance` alone on the same N vehicles at hover, the
  limit of the closed loop (the plant is a part of it).
* ``scalar loop``: :func:`sitl.runner.run_linked` (the in-process loop with the link) on one vehicle.
* workers: the N vehicles cut into one chunk per worker process (``fork``), end to end (pool start and
  result transfer included), with each worker's set-up and loop time and its CPU seconds.
* per CPU-second: vehicle-steps per second of CPU time the run's processes got (``time.process_time``
  in each), which a loaded machine changes far less than the wall-clock rate. On a shared machine the
  scheduler may give a session one share of the CPUs whatever its number of processes (Linux
  autogroup: the processes of one session are scheduled as a group), so two workers can get no more
  CPU than one: compare ``cpu/wall`` (the cores the run got) with the worker count.

The machine may be loaded by other processes: compare the lines of one run (ratios), not runs.
This is a benchmark, not a test: nothing under ``tests/`` imports it.

    .venv/bin/python benchmarks/bench_batch.py [--n 1 10 100 1000 10000 100000] [--workers 1 2] [--json FILE]
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import dataclasses
import json
import multiprocessing
import os
import platform
import time
from pathlib import Path

import numpy as np

from sitl.batch import run_batch
from sitl.batch.plant import BatchPlant
from sitl.core import CommandPolicy
from sitl.runner import resolve_spec, run_linked

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "scenarios" / "link" / "latency-20ms.yaml"
LOSS = {"link.both.loss.kind": "bernoulli", "link.both.loss.rate": 0.1}
TARGET = 1_000_000  # closed-loop vehicle-steps per second on the whole machine


def base_spec(duration_s: float):
    spec = resolve_spec(SCENARIO, "aismc:robust", None, LOSS)
    return dataclasses.replace(spec, duration_s=duration_s)


def _duration(n: int) -> float:
    """Simulated seconds per case: about 2e6 vehicle-steps, between 1 s and 30 s."""
    return float(min(30.0, max(1.0, round(2e6 / max(n, 1) / 100.0))))


def spread_links(specs: list) -> list:
    """``specs`` with a study's link: per vehicle latency U(20, 80) ms and loss rate U(5, 20) %, both ways."""
    rng = np.random.default_rng(2026)
    out = []
    for s, latency, rate in zip(specs, rng.uniform(0.02, 0.08, len(specs)), rng.uniform(0.05, 0.20, len(specs))):
        d = dataclasses.replace(s.link.down, latency_s=float(latency),
                                loss=dataclasses.replace(s.link.down.loss, rate=float(rate)))
        out.append(dataclasses.replace(s, link=dataclasses.replace(s.link, down=d, up=d)))
    return out


def closed_loop(n: int, duration_s: float, first_seed: int = 0, spread: bool = False) -> dict[str, float]:
    t0 = time.perf_counter()
    c0 = time.process_time()
    spec = base_spec(duration_s)
    specs = [dataclasses.replace(spec, seed=first_seed + i) for i in range(n)]
    if spread:
        specs = spread_links(specs)
    result = run_batch(specs)
    total = time.perf_counter() - t0
    return {"vehicle_steps": float(result.vehicle_steps), "loop_s": result.loop_s, "total_s": total,
            "loop_cpu_s": result.loop_cpu_s, "cpu_s": time.process_time() - c0, "diverged": float(np.sum(result.diverged))}


def _chunk(args: tuple[int, float, int]) -> dict[str, float]:
    return closed_loop(*args)


def _limit_threads() -> None:
    """One BLAS/OpenMP thread per worker (the engine's arrays are elementwise; more threads only compete)."""
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[name] = "1"


def bare_rk4(n: int, duration_s: float) -> float:
    spec = base_spec(duration_s)
    plant = BatchPlant([dataclasses.replace(spec, seed=i) for i in range(n)])
    cmd = np.tile(plant.hover, (4, 1))
    steps = int(round(duration_s * spec.control_rate_hz))
    t0 = time.perf_counter()
    for _ in range(steps):
        plant.advance(spec.control_period_s, cmd)
    return n * steps / (time.perf_counter() - t0)


def scalar(duration_s: float) -> float:
    spec = base_spec(duration_s)
    t0 = time.perf_counter()
    r = run_linked(spec, CommandPolicy())
    return len(r.data["t"]) / (time.perf_counter() - t0)


def with_workers(n: int, duration_s: float, workers: int) -> dict[str, float]:
    """The N vehicles in ``workers`` chunks, one per process, end to end: ``rate`` (vehicle-steps per wall
    second), ``cpu_rate`` (per CPU-second of the workers), wall, the slowest worker's set-up and loop, CPU."""
    sizes = [n // workers + (1 if i < n % workers else 0) for i in range(workers)]
    starts = np.cumsum([0] + sizes[:-1]).tolist()
    ctx = multiprocessing.get_context("fork")
    t0 = time.perf_counter()
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_limit_threads) as pool:
        parts = list(pool.map(_chunk, [(s, duration_s, a) for s, a in zip(sizes, starts) if s]))
    wall = time.perf_counter() - t0
    steps = sum(p["vehicle_steps"] for p in parts)
    cpu = sum(p["cpu_s"] for p in parts)
    return {"rate": steps / wall, "cpu_rate": steps / cpu, "wall_s": wall, "cpu_s": cpu,
            "setup_s": max(p["total_s"] - p["loop_s"] for p in parts), "loop_s": max(p["loop_s"] for p in parts)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[1, 10, 100, 1000, 10000, 100000])
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# bench_batch: {platform.python_version()}, numpy {np.__version__}, {os.cpu_count()} CPUs, "
          f"load average {load:.1f} at start")
    rows = []
    scalar_rate = scalar(5.0)
    print(f"scalar in-process loop with the link (run_linked), one vehicle: {scalar_rate:,.0f} vehicle-steps/s")
    header = f"{'N':>7} {'sim s':>6} {'loop':>11} {'total':>11} {'set-up s':>9} {'loop/CPU-s':>11} " \
             f"{'bare RK4':>11} {'loop/RK4':>9} {'loop/scalar':>12}" + "".join(
                 f" | {w}w e2e {'/CPU-s':>10} {'cpu/wall':>8} {'set-up s':>8}" for w in args.workers)
    print("vehicle-steps/s (wall clock unless /CPU-s); e2e = end to end in worker processes; set-up = total - loop")
    print(header)
    for n in args.n:
        d = _duration(n)
        c = closed_loop(n, d)
        loop_rate = c["vehicle_steps"] / c["loop_s"]
        total_rate = c["vehicle_steps"] / c["total_s"]
        loop_cpu = c["vehicle_steps"] / c["loop_cpu_s"]
        rk4 = bare_rk4(n, d)
        per_workers = {w: with_workers(n, d, w) for w in args.workers}
        row = {"n": n, "sim_s": d, "loop_rate": loop_rate, "total_rate": total_rate, "setup_s": c["total_s"] - c["loop_s"],
               "total_cpu_rate": c["vehicle_steps"] / c["cpu_s"], "rk4_rate": rk4, "scalar_rate": scalar_rate,
               "workers": per_workers, "diverged": c["diverged"]}
        rows.append(row)
        print(f"{n:>7} {d:>6.0f} {loop_rate:>11,.0f} {total_rate:>11,.0f} {row['setup_s']:>9.2f} {loop_cpu:>11,.0f} "
              f"{rk4:>11,.0f} {loop_rate / rk4:>9.2f} {loop_rate / scalar_rate:>12.1f}" + "".join(
                  f" | {p['rate']:>9,.0f} {p['cpu_rate']:>10,.0f} {p['cpu_s'] / p['wall_s']:>8.2f} {p['setup_s']:>8.2f}"
                  for p in per_workers.values()), flush=True)
    n_spread = min(max(args.n), 2000)
    sp, un = closed_loop(n_spread, 10.0, spread=True), closed_loop(n_spread, 10.0)
    sp_rate, un_rate = sp["vehicle_steps"] / sp["loop_cpu_s"], un["vehicle_steps"] / un["loop_cpu_s"]
    print(f"spread link (a study's), N = {n_spread}, 10 s: loop {sp_rate:,.0f} vehicle-steps per CPU-second, "
          f"{sp['diverged'] / n_spread:.0%} diverged; uniform 20 ms link: {un_rate:,.0f}; ratio {sp_rate / un_rate:.2f}")
    best = max(max(p["rate"] for p in r["workers"].values()) for r in rows)
    best_cpu = max(max(p["cpu_rate"] for p in r["workers"].values()) for r in rows)
    print(f"best end-to-end closed loop: {best:,.0f} vehicle-steps/s (target {TARGET:,} on {os.cpu_count()} CPUs), "
          f"{best_cpu:,.0f} per CPU-second; load average {os.getloadavg()[0]:.1f} at the end")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "load_start": load, "spread": {
            "n": n_spread, "loop_cpu_rate": sp_rate, "uniform_loop_cpu_rate": un_rate,
            "diverged": sp["diverged"]}}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
