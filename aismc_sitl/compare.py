"""Run scenarios x controllers and tabulate them like the paper's Table II.

``compare`` returns the results and writes, under ``out_dir``: ``<scenario>/<controller>/`` run folders,
``compare.csv`` (one row per run), ``compare.json`` and, with the ``plot`` extra, PNG figures per scenario.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

from controller.types import AXES
from sitl.catalog import resolve_scenario
from sitl.runner import RunResult
from sitl.scenario import load_scenario

from .api import run_scenario
from .plots import have_matplotlib, plot_scenario

__all__ = ["compare", "scenario_files", "format_table_ii", "format_details", "DEFAULT_CONTROLLERS"]

DEFAULT_CONTROLLERS = ("aismc", "aismc:robust", "pid", "px4", "px4:scaled", "smc", "smc_bl", "stsmc")  # the paper's and the baselines


def scenario_files(path: str | Path) -> list[Path]:
    """A scenario file, or every ``*.yaml`` in a directory (sorted); a ``str`` may be a built-in name."""
    p = resolve_scenario(path)
    if p.is_dir():
        files = sorted(p.glob("*.yaml"))
        if not files:
            raise FileNotFoundError(f"{p}: no *.yaml scenario files in this directory")
        return files
    return [p]


def compare(
    scenarios: str | Path | Iterable[str | Path],
    controllers: Sequence[str] = DEFAULT_CONTROLLERS,
    out_dir: str | Path | None = None,
    transport: str = "mavlink",
    plots: bool = True,
    on_run: Callable[[str, str], Callable[[float], None] | None] | None = None,
    overrides: Mapping[str, Any] | None = None,
    **transport_options: Any,
) -> list[RunResult]:
    """Run every scenario with every controller (``NAME`` or ``NAME:PRESET``); see the module docstring.

    Every scenario file is validated, with ``overrides`` (dotted paths, as ``run --set``) applied to each,
    before the first run starts. ``on_run(scenario, controller)`` may return a progress callback for that run.
    """
    files = scenario_files(scenarios) if isinstance(scenarios, (str, Path)) else [Path(s) for s in scenarios]
    specs = [load_scenario(f, overrides) for f in files]  # validate everything first
    results: list[RunResult] = []
    for spec in specs:
        for ctrl in controllers:
            run_dir = None if out_dir is None else Path(out_dir) / spec.name / ctrl.replace(":", "-")
            progress = on_run(spec.name, ctrl) if on_run else None
            results.append(
                run_scenario(spec, controller=ctrl, out_dir=run_dir, transport=transport, progress=progress, **transport_options)
            )
    if out_dir is not None:
        out = Path(out_dir)
        write_compare(out, results)
        if plots:
            if have_matplotlib():
                for spec in specs:
                    plot_scenario([r for r in results if r.spec.name == spec.name], out / spec.name)
    return results


def _row(r: RunResult) -> dict[str, Any]:
    s = r.summary
    row: dict[str, Any] = {"scenario": s["scenario"], "controller": s["controller"], "status": s["status"]}
    for axis in AXES:
        a = s["axes"][axis]
        row[f"rms_u_{axis}"] = a["rms_u"]
        row[f"rms_error_{axis}"] = a["rms_error"]
        row[f"max_abs_error_{axis}"] = a["max_abs_error"]
        row[f"chatter_rms_hf_{axis}"] = a["chattering"]["rms_hf"]
        row[f"chatter_tv_per_s_{axis}"] = a["chattering"]["tv_per_s"]
    row["passed"] = s.get("passed", "")
    row["verdict"] = s.get("verdict", "")
    row["verdict_reason"] = s.get("verdict_reason", "")
    return row


def write_compare(out: Path, results: Sequence[RunResult]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    rows = [_row(r) for r in results]
    if rows:
        with open(out / "compare.csv", "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    (out / "compare.json").write_text(json.dumps([r.summary for r in results], indent=2) + "\n")


def format_table_ii(results: Sequence[RunResult]) -> str:
    """RMS of the control signals per controller and scenario, shaped like the paper's Table II (N m)."""
    scenarios = list(dict.fromkeys(r.summary["scenario"] for r in results))
    controllers = list(dict.fromkeys(r.summary["controller"] for r in results))
    by = {(r.summary["scenario"], r.summary["controller"]): r.summary for r in results}
    width = 27
    head1 = f"{'':14}" + "".join(f"{s[: width - 2]:>{width}}" for s in scenarios)
    head2 = f"{'controller':14}" + "".join(f"{'u_roll':>9}{'u_pitch':>9}{'u_yaw':>9}" for _ in scenarios)
    lines = ["RMS of the control signals, N m (cf. the paper's Table II)", head1, head2]
    for c in controllers:
        cells = ""
        for s in scenarios:
            summ = by.get((s, c))
            if summ is None:
                cells += f"{'-':>9}" * 3
                continue
            mark = "" if summ["status"] == "completed" else "!"
            cells += "".join(f"{summ['axes'][a]['rms_u']:>8.3f}{mark or ' '}" for a in AXES)
        lines.append(f"{c:14}" + cells)
    if any(r.summary["status"] != "completed" for r in results):
        lines.append("! = the run did not complete (diverged or stopped); its RMS covers the part that ran")
    return "\n".join(lines)


def format_details(results: Sequence[RunResult]) -> str:
    """Tracking error and chattering per run: RMS error (mrad), max error (mrad), HF RMS of u (mN m)."""
    lines = [
        "Tracking and chattering: RMS error / max |error| in mrad, chattering = RMS of u above ~10 Hz in mN m",
        f"{'scenario':34}{'controller':14}{'status':11}{'verdict':9}"
        + "".join(f"{'rms_' + a:>10}" for a in AXES)
        + "".join(f"{'max_' + a:>10}" for a in AXES)
        + "".join(f"{'chat_' + a:>11}" for a in AXES),
    ]
    for r in results:
        s = r.summary
        ax = s["axes"]
        lines.append(
            f"{s['scenario'][:33]:34}{s['controller']:14}{s['status']:11}{s.get('verdict', ''):9}"
            + "".join(f"{1e3 * ax[a]['rms_error']:>10.2f}" for a in AXES)
            + "".join(f"{1e3 * ax[a]['max_abs_error']:>10.2f}" for a in AXES)
            + "".join(f"{1e3 * ax[a]['chattering']['rms_hf']:>11.3f}" for a in AXES)
        )
    return "\n".join(lines)
