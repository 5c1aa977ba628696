"""Delay margin of each controller on each paper scenario, with the batched engine.

The delay margin here is the largest one-way link latency ``L`` (the same each way, so a command is
applied ``T ceil(L / T)`` twice after its sample) such that the run passes at ``L`` and at every
latency of the grid below it. Two verdicts: no divergence (the classical delay margin: the loop stays
stable), and the scenario's whole verdict (``sitl.verdict.judge``: the default verdict, the scenario's
tracking windows and chattering bounds) with, on top, an RMS error of roll and pitch <= 0.05 rad (about
3 degrees, half the smallest reference step). The grid is 0 to 200 ms in steps of 5 ms; every latency of one (scenario, controller)
pair is one vehicle of one batch.

    .venv/bin/python docs/tools/delay_margin.py [--controllers aismc aismc:robust pid smc] [--step-ms 5]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from mavlink_bridge.link_spec import DirectionSpec, LinkSpec
from sitl.batch import run_batch
from sitl.runner import resolve_spec

REPO = Path(__file__).resolve().parents[2]
PAPER = sorted((REPO / "scenarios" / "paper").glob("*.yaml"))
TRACKING_RAD = 0.05


def margins(controller: str, scenario: Path, latencies_s: np.ndarray) -> tuple[float | None, float | None]:
    spec = resolve_spec(scenario, controller, None, None)
    specs = [dataclasses.replace(spec, link=LinkSpec(up=DirectionSpec(latency_s=float(L)),
                                                       down=DirectionSpec(latency_s=float(L))))
             for L in latencies_s]
    result = run_batch(specs)
    rms = result.metrics["rms_error"][:2]
    stable = ~result.diverged
    verdict = result.passed & np.all(np.nan_to_num(rms, nan=np.inf) <= TRACKING_RAD, axis=0)
    return _margin(latencies_s, stable), _margin(latencies_s, verdict)


def _margin(latencies_s: np.ndarray, passed: np.ndarray) -> float | None:
    if not passed[0]:
        return None
    first_fail = np.flatnonzero(~passed)
    last = latencies_s[-1] if first_fail.size == 0 else latencies_s[first_fail[0] - 1]
    return float(last)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", nargs="+", default=["aismc", "aismc:robust", "pid", "smc"])
    ap.add_argument("--step-ms", type=float, default=5.0)
    ap.add_argument("--max-ms", type=float, default=200.0)
    args = ap.parse_args(argv)
    latencies = np.arange(0.0, args.max_ms + 1e-9, args.step_ms) / 1000.0
    t0 = time.perf_counter()
    print("| controller | " + " | ".join(p.stem for p in PAPER) + " |")
    print("|---|" + "---|" * len(PAPER))
    for controller in args.controllers:
        cells = []
        for scenario in PAPER:
            own, tracking = margins(controller, scenario, latencies)
            fmt = lambda v: "fails at 0 ms" if v is None else (f">= {v * 1e3:.0f} ms" if v == latencies[-1] else f"{v * 1e3:.0f} ms")
            cells.append(f"{fmt(own)} / {fmt(tracking)}")
        print(f"| {controller} | " + " | ".join(cells) + " |", flush=True)
    print(f"\n(no divergence / the scenario's verdict and RMS roll and pitch <= {TRACKING_RAD} rad; grid {args.step_ms:g} ms up to {args.max_ms:g} ms; "
          f"{time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
