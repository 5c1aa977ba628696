"""``aismc-sitl sweep``: its progress display and command line over :func:`aismc_sitl.sweep.run_sweep`."""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Mapping



from sitl.errors import ScenarioError
from sitl.scenario import parse_override
from sitl.verdict import FAILED

from .sweep import run_sweep
from .sweep_spec import (
    DEFAULT_TIMEOUT_MIN_S,
    DEFAULT_TIMEOUT_PER_SIM_S,
    ENGINES,
    LATENCY_PATH,
    LOSS_KIND_FOR_RATE,
    LOSS_RATE_PATH,
    TRANSPORTS,
    SweepSpec,
    expand,
    load_sweep,
    shorthand_axes,
)








# --------------------------------------------------------------------------------------------------
# Progress display


class SweepProgress:
    """``progress`` for :func:`run_sweep`: on a terminal one line updated in place (points done, failed,
    total, estimated time left); otherwise a plain line at most every ``interval_s`` and at the end."""

    def __init__(self, stream: Any = None, interval_s: float = 5.0, clock: Callable[[], float] = time.monotonic):
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval_s = 0.2 if self.tty else interval_s
        self.clock = clock
        self._t0 = clock()
        self._last = -math.inf

    def line(self, counts: Mapping[str, int], total: int) -> str:
        done = sum(counts.values())
        failed = counts.get("crashed", 0) + counts.get("timeout", 0)
        elapsed = self.clock() - self._t0
        eta = elapsed * (total - done) / done if done else math.nan
        left = "?" if not math.isfinite(eta) else _fmt_duration(eta)
        width = 24
        filled = int(width * done / total) if total else width
        return (f"sweep [{'#' * filled}{'.' * (width - filled)}] {done}/{total} points, "
                f"{counts.get('diverged', 0)} diverged, {failed} failed, {_fmt_duration(elapsed)} elapsed, ~{left} left")

    def __call__(self, counts: Mapping[str, int], total: int) -> None:
        now = self.clock()
        done = sum(counts.values())
        final = done >= total
        if not final and now - self._last < self.interval_s:
            return
        if not self.tty and done == 0:
            return
        self._last = now
        text = self.line(counts, total)
        if self.tty:
            self.stream.write("\r" + text + "\x1b[K" + ("\n" if final else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


def _fmt_duration(s: float) -> str:
    s = max(0.0, s)
    if s < 60:
        return f"{s:.0f} s"
    if s < 3600:
        return f"{int(s // 60)} min {int(s % 60):02d} s"
    return f"{int(s // 3600)} h {int(s % 3600 // 60):02d} min"


# --------------------------------------------------------------------------------------------------
# Command line


def _split_values(raw: str) -> list[str]:
    """``0,0.1,[1, 2],{a: 1}`` -> its top-level comma-separated items (brackets and quotes kept whole)."""
    items, depth, quote, cur = [], 0, "", ""
    for ch in raw:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append(cur)
            cur = ""
            continue
        cur += ch
    items.append(cur)
    return [i.strip() for i in items]


def parse_axis(text: str) -> tuple[str, tuple[Any, ...]]:
    """``--axis PATH=V1,V2,...`` -> ``(PATH, (V1, V2, ...))``, each value parsed as YAML like ``--set``."""

    path, sep, raw = text.partition("=")
    items = _split_values(raw) if sep else []
    if not sep or not path.strip() or not items or any(not i for i in items):
        raise ScenarioError("<command line>", f"--axis {text}", "expected PATH=V1,V2,... e.g. sensor_noise.angle_std_rad=0,0.001")
    return path.strip(), tuple(parse_override(f"{path}={item}")[1] for item in items)


def spec_from_args(args: Any) -> SweepSpec:
    """The :class:`SweepSpec` of ``aismc-sitl sweep`` arguments (a sweep file, then the options over it)."""

    def arg(name: str) -> Any:
        return getattr(args, name, None)  # options not given are absent (argparse.SUPPRESS)

    cli_axes = shorthand_axes(arg("latency_ms"), arg("loss")) + [parse_axis(a) for a in arg("axis") or ()]
    overrides = tuple(parse_override(item) for item in arg("set") or ())
    fields: dict[str, Any] = {
        "scenario": arg("scenario"),
        "controllers": tuple(arg("controllers")) if arg("controllers") else None,
        "seeds": tuple(arg("seeds")) if arg("seeds") else None,
        "transport": arg("transport"),
        "duration_s": arg("duration"),
        "workers": arg("workers"),
        "point_timeout_s": arg("point_timeout"),
        "engine": arg("engine"),
    }
    if arg("sweep"):
        base = load_sweep(arg("sweep"), **fields)
        axes = dict(base.axes)
        axes.update(dict(cli_axes))  # an option replaces the file's axis of the same path
        return dataclasses.replace(base, axes=tuple(axes.items()), overrides=base.overrides + overrides)
    if not arg("scenario"):
        raise ScenarioError("<command line>", "SCENARIO", "expected a scenario file, or --sweep FILE naming one")
    fields = {k: v for k, v in fields.items() if v is not None}
    fields.setdefault("transport", "mavlink")
    return SweepSpec(axes=tuple(cli_axes), overrides=overrides, **fields)


def add_parser(subparsers: Any) -> None:
    """Register ``sweep`` on the ``aismc-sitl`` subparsers."""

    unset = argparse.SUPPRESS  # "not given": the sweep file's value, else the default the help names
    p = subparsers.add_parser(
        "sweep", help="run a scenario over a grid of link impairments, parameters, controllers and seeds",
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("scenario", nargs="?", default=unset, help="scenario YAML file (or give it in --sweep FILE)")
    p.add_argument("--sweep", default=unset, metavar="FILE", help="sweep YAML file; the options below replace its values")
    p.add_argument("--latency-ms", default=unset, type=float, nargs="+", metavar="MS",
                   help=f"one-way link latency axis in ms (override {LATENCY_PATH}, in s)")
    p.add_argument("--loss", default=unset, type=float, nargs="+", metavar="RATE",
                   help=f"packet loss axis (override {LOSS_RATE_PATH}; "
                        f"with link.both.loss.kind={LOSS_KIND_FOR_RATE} where > 0)")
    p.add_argument("--axis", default=unset, action="append", metavar="PATH=V1,V2,...",
                   help="an axis over any scenario field, values as YAML, e.g. sensor_noise.angle_std_rad=0,0.001; repeatable")
    p.add_argument("--controllers", default=unset, nargs="+", metavar="NAME[:PRESET]", help="default: the scenario's controller")
    p.add_argument("--seeds", default=unset, type=int, nargs="+", metavar="N", help="default: the scenario's seed")
    p.add_argument("--set", default=unset, action="append", metavar="PATH=VALUE", help="override a field for every point; repeatable")
    p.add_argument("--duration", default=unset, type=float, metavar="S", help="replace the scenario's duration_s")
    p.add_argument("--transport", choices=TRANSPORTS, default=unset,
                   help="mavlink: every point its own two-process SITL loop; inprocess: one process (default: mavlink)")
    p.add_argument("--engine", choices=ENGINES, default=unset,
                   help="in process: auto flies the points the batched engine can run as batches and the rest one by one "
                        "(said per point and in the summary); scalar flies every point one by one (default: auto)")
    p.add_argument("--workers", default=unset, type=int, metavar="N", help=f"local worker processes (default: os.cpu_count() = {os.cpu_count()})")
    p.add_argument("--scheduler", default=unset, metavar="tcp://HOST:PORT", help="run the points on this Dask distributed scheduler (cluster extra)")
    p.add_argument("--point-timeout", default=unset, type=float, metavar="S",
                   help=f"wall time one point may take (default: max({DEFAULT_TIMEOUT_MIN_S:g}, {DEFAULT_TIMEOUT_PER_SIM_S:g} x duration))")
    p.add_argument("--out", default=unset, help="output folder (default: runs/sweep-<scenario file stem>)")
    p.add_argument("--no-plots", action="store_true", help="do not write the heatmap PNGs")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.set_defaults(func=cmd_sweep)


def engine_line(engine: Mapping[str, Any]) -> str:
    """One line: how many points each engine flew, and why the scalar ones did."""
    line = f"engine: {engine.get('batch', 0)} points on the batched engine, {engine.get('scalar', 0)} on the scalar engine"
    reasons = [f"{len(r['points'])} because {r['reason']}" for r in engine.get("scalar_because", [])]
    return line + (f" ({'; '.join(reasons)})" if reasons else "")


def cmd_sweep(args: Any) -> int:
    """``aismc-sitl sweep``: exit 0 when every point completed or diverged (a result), 1 when a point
    crashed or timed out, 2 on bad input (ScenarioError, handled by :func:`aismc_sitl.cli.main`)."""
    spec = spec_from_args(args)
    out_arg, workers, scheduler = (getattr(args, k, None) for k in ("out", "workers", "scheduler"))
    out = Path(out_arg) if out_arg else Path("runs") / f"sweep-{Path(spec.scenario).stem}"
    n = len(expand(spec))
    where = f"on {scheduler}" if scheduler else f"on {min(n, workers or spec.workers or os.cpu_count() or 1)} local workers"
    print(f"sweep: {n} point{'' if n == 1 else 's'} ({spec.transport}) {where}, writing {out}", flush=True)
    result = run_sweep(spec, out, workers=workers, scheduler=scheduler,
                       progress=None if args.quiet else SweepProgress(), plots=not args.no_plots)
    c = result.counts
    failed = sum(r.get("verdict") == FAILED for r in result.rows)
    print(f"sweep: {c['completed']} completed, {c['diverged']} diverged, {c['crashed']} crashed, "
          f"{c['timeout']} timed out in {_fmt_duration(result.wall_time_s)}; "
          f"verdict: {failed} of {c['completed'] + c['diverged']} finished points failed their criteria")
    print(engine_line(result.engine))
    print(f"wrote {result.csv_path} and {result.json_path}")
    if result.plots:
        print(f"heatmaps: {', '.join(p.name for p in result.plots)}")
    elif result.plot_note and not args.no_plots:
        print(result.plot_note)
    return 0 if c["crashed"] == 0 and c["timeout"] == 0 else 1
