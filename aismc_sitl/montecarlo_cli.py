"""``aismc-sitl montecarlo``: a Monte Carlo study on the batched engine, and the files it writes.

Files in ``--out`` (:func:`write_study`):

* ``samples.csv``: one row per (controller, sample): drawn values, scenario seed, outcome, verdict,
  the criterion that broke first (``verdict_criterion``, ``first_broken_s``), per-axis metrics, link counters, and ``replay``: the ``aismc-sitl run`` command for the scalar engine.
* ``summary.json``: the study, its wall time, and per controller the failure probability with its 95 %
  Wilson interval, the percentiles of every metric and the exemplars (with their replay commands).
* ``exemplars/<controller>/{best,median,worst}.csv``: the full time series of the exemplars.
* with matplotlib (the ``plot`` extra): ``cdf_tracking_error.png`` (per controller) and
  ``failure_vs_parameters.png`` (failure probability against the one or two varied parameters whose
  quantile bins spread the failure rate most).

Exit codes: 0 the study ran (its failures are its result, in the summary), 2 bad input.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
from dataclasses import replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

from sitl.batch import UnsupportedLink
from sitl.batch.verdict import VERDICT_RULES
from sitl.core import STALE_POLICIES, CommandPolicy
from sitl.catalog import resolve_scenario
from sitl.errors import ScenarioError
from sitl.runner import write_timeseries
from sitl.scenario import parse_override
from sitl.montecarlo import (
    TRACKING_METRIC,
    StudyResult,
    StudySpec,
    exemplar_series,
    montecarlo,
    study_from_mapping,
)
from .plots import pyplot, have_matplotlib
from .sweep_cli import SweepProgress, _fmt_duration

__all__ = ["add_parser", "cmd_montecarlo", "write_study", "MonteCarloProgress"]

EXIT_OK, EXIT_BAD_INPUT = 0, 2


class MonteCarloProgress(SweepProgress):
    """The sweep's progress line (one line in place on a terminal, time left), counting flights."""

    def line(self, counts: Mapping[str, int], total: int) -> str:
        done = sum(counts.values())
        elapsed = self.clock() - self._t0
        eta = elapsed * (total - done) / done if done else math.nan
        left = "?" if not math.isfinite(eta) else _fmt_duration(eta)
        width = 24
        filled = int(width * done / total) if total else width
        return (f"montecarlo [{'#' * filled}{'.' * (width - filled)}] {done}/{total} flights, "
                f"{counts.get('failed', 0)} failed, {_fmt_duration(elapsed)} elapsed, ~{left} left")

    def flights(self, done: int, total: int, failed: int) -> None:
        self({"passed": done - failed, "failed": failed}, total)


def write_study(result: StudyResult, out_dir: Path, plots: bool = True, exemplars: bool = True) -> list[Path]:
    """Write the files of the module docstring into ``out_dir``; returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    path = out_dir / "samples.csv"
    with path.open("w", newline="") as fh:  # streamed: N = 100,000 rows per controller need not fit as dicts
        writer = None
        for row in result.iter_rows():
            if writer is None:
                writer = csv.DictWriter(fh, fieldnames=list(row))
                writer.writeheader()
            writer.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in row.items()})
    written.append(path)
    s = result.study
    summary = {
        "scenario": os.fspath(s.scenario), "n": s.n, "seed": s.seed, "controllers": list(s.controllers),
        "vary": {k: str(v) for k, v in s.vary.items()}, "set": dict(s.fixed),
        "policy": s.policy.__dict__, "wall_time_s": result.wall_s,
        "engine": "batched (sitl.batch)", "verdict_rules": VERDICT_RULES, "results": result.summary,
    }
    path = out_dir / "summary.json"
    path.write_text(json.dumps(summary, indent=2, default=_json_default) + "\n")
    written.append(path)
    if exemplars:
        for controller, which in exemplar_series(result).items():
            folder = out_dir / "exemplars" / controller.replace(":", "-")
            folder.mkdir(parents=True, exist_ok=True)
            for name, data in which.items():
                p = folder / f"{name}.csv"
                write_timeseries(p, tuple(data), data)
                written.append(p)
    if plots:
        if have_matplotlib():
            written += _plots(result, out_dir)
    return written


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.integer, np.floating)):
        return value.item()
    return str(value)


def _importance(result: StudyResult) -> list[tuple[str, float]]:
    """Varied numeric fields by how much the failure rate spreads across their quantile bins (pooled)."""
    out = []
    for path, dist in result.study.vary.items():
        if not dist.numeric:
            continue
        x = np.asarray(result.values[path], dtype=float)
        fail = np.zeros(len(x))
        for cols in result.rows.values():
            fail += ~cols["passed"].astype(bool)
        edges = np.unique(np.quantile(x, np.linspace(0, 1, 11)))
        if len(edges) < 2:
            continue
        b = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
        rates = [fail[b == i].mean() for i in range(len(edges) - 1) if np.any(b == i)]
        out.append((path, float(max(rates) - min(rates))))
    return sorted(out, key=lambda t: -t[1])


def _plots(result: StudyResult, out_dir: Path) -> list[Path]:
    plt = pyplot()
    written = []
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for controller, cols in result.rows.items():
        v = np.sort(np.asarray(cols[TRACKING_METRIC], dtype=float))
        ax.step(np.where(np.isfinite(v), v, np.nan), np.arange(1, len(v) + 1) / len(v), where="post", label=controller)
    ax.set_xscale("log")
    ax.set_xlabel("RMS tracking error, worst axis (rad)")
    ax.set_ylabel("fraction of samples")
    ax.set_title(f"{Path(result.study.scenario).stem}: {result.study.n} samples per controller")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    path = out_dir / "cdf_tracking_error.png"
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    written.append(path)
    top = _importance(result)[:2]
    if top:
        fig, axs = plt.subplots(1, len(top), figsize=(6 * len(top), 4.5), squeeze=False)
        for ax, (param, _spread) in zip(axs[0], top):
            x = np.asarray(result.values[param], dtype=float)
            edges = np.unique(np.quantile(x, np.linspace(0, 1, 11)))
            b = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
            centres = 0.5 * (edges[:-1] + edges[1:])
            for controller, cols in result.rows.items():
                fail = ~cols["passed"].astype(bool)
                rate = [fail[b == i].mean() if np.any(b == i) else np.nan for i in range(len(centres))]
                ax.plot(centres, rate, marker="o", label=controller)
            ax.set_xlabel(param)
            ax.set_ylabel("failure probability")
            ax.grid(True, alpha=0.3)
            ax.legend()
        fig.tight_layout()
        path = out_dir / "failure_vs_parameters.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)
    return written


def _study_from_args(args: argparse.Namespace) -> StudySpec:
    """The study file (if any) with the command line on top of it."""
    data: dict[str, Any] = {}
    source = "<command line>"
    if args.study:
        try:
            with open(args.study) as fh:
                data = dict(yaml.safe_load(fh) or {})
        except (OSError, yaml.YAMLError) as exc:
            raise ScenarioError(args.study, "", f"cannot read the study file: {exc}") from None
        source = args.study
    if args.scenario:
        data["scenario"] = os.path.abspath(resolve_scenario(args.scenario))
    if "scenario" not in data:
        raise ScenarioError(source, "scenario", "give a scenario file (or `scenario:` in --study)")
    if args.controller:
        data["controllers"] = list(args.controller)
    data.setdefault("controllers", ["aismc:robust"])
    if args.n is not None:
        data["n"] = args.n
    if args.seed is not None:
        data["seed"] = args.seed
    vary = dict(data.get("vary") or {})
    for item in args.vary or ():
        path, sep, text = item.partition("=")
        if not sep:
            raise ScenarioError("--vary", item, "expected PATH=KIND:ARGS, e.g. link.both.latency_s=uniform:0.02:0.08")
        vary[path.strip()] = text
    data["vary"] = vary
    fixed = dict(data.get("set") or {})
    for item in args.set or ():
        key, value = parse_override(item)
        fixed[key] = value
    data["set"] = fixed
    try:
        study = study_from_mapping(data, source)
        return replace(study, policy=CommandPolicy(stale_policy=args.stale_policy,
                                                       max_command_age_s=args.max_command_age))
    except ValueError as exc:
        raise ScenarioError(source, "study", str(exc)) from None


def cmd_montecarlo(args: argparse.Namespace) -> int:
    study = _study_from_args(args)
    progress = None if args.quiet else MonteCarloProgress()
    try:
        result = montecarlo(study, chunk_size=args.chunk_size, workers=args.workers, scheduler=args.scheduler,
                            progress=progress.flights if progress else None)
    except (UnsupportedLink, ValueError) as exc:
        if isinstance(exc, ScenarioError):
            raise
        raise ScenarioError(os.fspath(study.scenario), "batched engine", str(exc)) from None
    out = Path(args.out) if args.out else Path("runs") / f"montecarlo-{Path(study.scenario).stem}"
    write_study(result, out, plots=not args.no_plots)
    if not args.quiet:
        flights = study.n * len(study.controllers)
        print(f"{Path(study.scenario).stem}: {flights} flights in {result.wall_s:.1f} s "
              f"({flights / result.wall_s:.0f} flights/s)")
        for controller, s in result.summary.items():
            lo, hi = s["failure_ci95"]
            p50 = s["percentiles"][TRACKING_METRIC]["p50"]
            print(f"  {controller:14} failure probability {s['failure_probability']:.4f} (95 % CI {lo:.4f}-{hi:.4f}), "
                  f"median worst-axis RMS error {p50:.5f} rad" if p50 is not None else f"  {controller}: no finite error")
        print(f"  verdict: {VERDICT_RULES}")
        print(f"  wrote {out / 'samples.csv'} and {out / 'summary.json'}")
    return EXIT_OK


def add_parser(subparsers: Any) -> None:
    fmt = argparse.ArgumentDefaultsHelpFormatter
    p = subparsers.add_parser("montecarlo", formatter_class=fmt,
                              help="a Monte Carlo study of one scenario on the batched engine")
    p.add_argument("scenario", nargs="?", help="scenario YAML file (or `scenario:` in --study)")
    p.add_argument("--study", metavar="FILE", help="study YAML: scenario, controllers, n, seed, vary, set")
    p.add_argument("--controller", action="append", metavar="NAME[:PRESET]", help="a controller to fly; repeatable")
    p.add_argument("-n", type=int, default=None, help="samples per controller (default: the study's, else 1000)")
    p.add_argument("--seed", type=int, default=None, help="study seed (default: the study's, else 0)")
    p.add_argument("--vary", action="append", metavar="PATH=KIND:ARGS",
                   help="draw a scenario field: uniform:LO:HI, normal:MEAN:STD, loguniform:LO:HI, choice:A,B, "
                        "list:A,B (sample i takes the i-th, cyclically); repeatable")
    p.add_argument("--set", action="append", metavar="PATH=VALUE", help="fix a scenario field (YAML value); repeatable")
    p.add_argument("--stale-policy", choices=STALE_POLICIES, default=CommandPolicy.stale_policy,
                   help="the vehicle's policy for stale commands")
    p.add_argument("--max-command-age", type=float, default=CommandPolicy.max_command_age_s, metavar="S",
                   help="refuse commands answering a sample older than this (sim s)")
    p.add_argument("--workers", type=int, default=1, help="local worker processes")
    p.add_argument("--chunk-size", type=int, default=None,
                   help="samples per batch (default: n / workers, at most 10000: one chunk per worker)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run the chunks on this Dask scheduler (cluster extra)")
    p.add_argument("--out", help="output folder (default: runs/montecarlo-<scenario stem>)")
    p.add_argument("--no-plots", action="store_true", help="do not write PNG figures")
    p.add_argument("--quiet", action="store_true", help="no progress and no summary lines")
    p.set_defaults(func=cmd_montecarlo)

