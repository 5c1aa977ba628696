"""The sweep's heatmaps: per controller, tracking error and divergence over the first two axes (matplotlib
 optional, the ``plot`` extra)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .plots import pyplot
from .sweep_spec import SweepSpec, _axis_column


# --------------------------------------------------------------------------------------------------
# Heatmaps


def _cell_label(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _safe_name(label: str) -> str:
    return "".join(c if c.isalnum() or c in "._-" else "-" for c in label)


def plot_heatmaps(spec: SweepSpec, rows: Sequence[Mapping[str, Any]], out_dir: str | Path) -> list[Path]:
    """Per controller: mean RMS tracking error and divergence fraction over the first two axes.

    Error cells average ``mean_rms_error`` over the completed points of the cell (seeds and further axes
    pooled), shown in mrad on a log colour scale; a cell with no completed point is hatched and says
    ``diverged`` (all its finished points diverged) or ``n/a`` (crashed or timed out). Divergence cells
    are ``diverged / (completed + diverged)``, annotated with both counts; ``n/a`` when none finished.
    """
    plt = pyplot()  # matplotlib first (the optional extra), then its parts
    from matplotlib.colors import LogNorm, Normalize
    from matplotlib.patches import Rectangle

    out = Path(out_dir)
    x_path, x_values = spec.axes[0]
    y_path, y_values = spec.axes[1] if len(spec.axes) > 1 else ("", ("",))
    x_col = _axis_column(x_path)
    y_col = _axis_column(y_path) if y_path else None
    written: list[Path] = []
    labels = list(dict.fromkeys(r["controller"] for r in rows))
    for label in labels:
        mine = [r for r in rows if r["controller"] == label]
        shape = (len(y_values), len(x_values))
        err = np.full(shape, np.nan)
        div = np.full(shape, np.nan)
        text_err = [["" for _ in x_values] for _ in y_values]
        text_div = [["" for _ in x_values] for _ in y_values]
        for iy, yv in enumerate(y_values):
            for ix, xv in enumerate(x_values):
                cell = [r for r in mine if _same(r.get(x_col), xv) and (y_col is None or _same(r.get(y_col), yv))]
                ok = [r["mean_rms_error"] for r in cell if r["status"] == "completed"
                      and isinstance(r["mean_rms_error"], (int, float)) and math.isfinite(r["mean_rms_error"])]
                n_div = sum(r["status"] == "diverged" for r in cell)
                n_fin = n_div + sum(r["status"] == "completed" for r in cell)
                if ok:
                    err[iy, ix] = float(np.mean(ok))
                    text_err[iy][ix] = f"{1e3 * err[iy, ix]:.3g}" + (f"\n({n_div}/{n_fin} div.)" if n_div else "")
                else:
                    text_err[iy][ix] = "diverged" if n_fin and n_div == n_fin else "n/a"
                if n_fin:
                    div[iy, ix] = n_div / n_fin
                    text_div[iy][ix] = f"{div[iy, ix]:.2f}\n({n_div}/{n_fin})"
                else:
                    text_div[iy][ix] = "n/a"
        finite = err[np.isfinite(err) & (err > 0)]
        if finite.size:
            lo, hi = float(finite.min()), float(finite.max())
            if hi <= lo * 1.0001:
                lo, hi = lo / 1.5, hi * 1.5
            norm_err: Any = LogNorm(vmin=1e3 * lo, vmax=1e3 * hi)
        else:
            norm_err = LogNorm(vmin=1e-3, vmax=1.0)
        for kind, data, texts, norm, cmap, bar in (
            ("error", 1e3 * err, text_err, norm_err, "viridis", "mean RMS tracking error (mrad, log scale)"),
            ("diverged", div, text_div, Normalize(0.0, 1.0), "Reds", "fraction of runs that diverged"),
        ):
            fig, ax = plt.subplots(figsize=(1.3 * len(x_values) + 3.0, 0.9 * len(y_values) + 2.2))
            ax.set_facecolor("#d9d9d9")
            masked = np.ma.masked_invalid(data)
            im = ax.imshow(masked, origin="lower", aspect="auto", cmap=cmap, norm=norm)
            fig.colorbar(im, ax=ax, label=bar)
            for iy in range(len(y_values)):
                for ix in range(len(x_values)):
                    nan = not np.isfinite(data[iy, ix])
                    if nan:
                        ax.add_patch(Rectangle((ix - 0.5, iy - 0.5), 1, 1, fill=False, hatch="xx",
                                               edgecolor="#7f0000", lw=0.0))
                    shade = 0.0 if nan else norm(data[iy, ix])
                    dark = (kind == "error" and shade < 0.5) or (kind == "diverged" and shade > 0.6)
                    ax.text(ix, iy, texts[iy][ix], ha="center", va="center", fontsize=8,
                            color="#7f0000" if nan else ("white" if dark else "black"),
                            fontweight="bold" if nan else "normal",
                            bbox=dict(facecolor="white", alpha=0.9, edgecolor="none", pad=1.5) if nan else None)
            ax.set_xticks(range(len(x_values)), [_cell_label(v) for v in x_values])
            ax.set_xlabel(x_path)
            if y_path:
                ax.set_yticks(range(len(y_values)), [_cell_label(v) for v in y_values])
                ax.set_ylabel(y_path)
            else:
                ax.set_yticks([])
            title = "tracking error" if kind == "error" else "divergence"
            ax.set_title(f"{Path(spec.scenario).stem} / {label}: {title}", fontsize=10)
            pooled = "seeds" + (" and further axes" if len(spec.axes) > 2 else "")
            note = (f"completed runs only, {pooled} pooled; hatched: no completed run "
                    "(diverged, or n/a = crashed / timed out)" if kind == "error"
                    else f"diverged / (completed + diverged), {pooled} pooled; hatched n/a: none finished")
            fig.text(0.01, 0.01, note, fontsize=7, color="#444444")
            fig.tight_layout(rect=(0, 0.03, 1, 1))
            path = out / f"heatmap_{kind}_{_safe_name(label)}.png"
            fig.savefig(path, dpi=110)
            plt.close(fig)
            written.append(path)
    return written


def _same(a: Any, b: Any) -> bool:
    """A row's axis value is the grid's value (same type too: ``True`` is not the axis value ``1``)."""
    return type(a) is type(b) and a == b
