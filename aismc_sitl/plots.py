"""PNG figures like the paper's Figs. 2-8 (needs the ``plot`` extra: matplotlib, headless Agg backend)."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from controller.types import AXES

__all__ = ["have_matplotlib", "plot_scenario"]


def have_matplotlib() -> bool:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def pyplot():
    """matplotlib's pyplot on the Agg backend (no display). Imported here, on first use: matplotlib is the
    optional ``plot`` extra, and a second of import time no run without plots should pay."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_scenario(results: Sequence, out_dir: str | Path) -> list[Path]:
    """Attitude vs reference, control signals and (AISMC) adaptive estimates of one scenario's runs."""
    plt = pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if not results:
        return []
    name = results[0].spec.name
    written = []

    fig, axs = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    ref = results[0].data
    for ax, axis in zip(axs, AXES):
        ax.plot(ref["t"], ref[f"{axis}_ref"], "k--", lw=1.2, label="reference")
        for r in results:
            ax.plot(r.data["t"], r.data[axis], lw=1.0, label=r.summary["controller"])
        ax.set_ylabel(f"{axis} (rad)")
        ax.grid(alpha=0.3)
    axs[0].legend(loc="best", fontsize=8)
    axs[-1].set_xlabel("t (s)")
    fig.suptitle(f"{name}: attitude")
    fig.tight_layout()
    written.append(out / "attitude.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    fig, axs = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for ax, axis in zip(axs, AXES):
        for r in results:
            ax.plot(r.data["t"], r.data[f"u_{axis}"], lw=0.8, label=r.summary["controller"])
        ax.set_ylabel(f"u_{axis} (N m)")
        ax.grid(alpha=0.3)
    axs[0].legend(loc="best", fontsize=8)
    axs[-1].set_xlabel("t (s)")
    fig.suptitle(f"{name}: control signals")
    fig.tight_layout()
    written.append(out / "controls.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    adaptive = [r for r in results if "theta0_roll" in r.data]
    if adaptive:
        fig, axs = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
        for ax, axis in zip(axs, AXES):
            for r in adaptive:
                for j in range(5):
                    ax.plot(r.data["t"], r.data[f"theta{j}_{axis}"], lw=1.0, label=f"{r.summary['controller']} Theta{j}")
            ax.set_ylabel(f"{axis} estimates")
            ax.set_yscale("symlog", linthresh=1e-4)
            ax.grid(alpha=0.3)
        axs[0].legend(loc="best", fontsize=7, ncol=2)
        axs[-1].set_xlabel("t (s)")
        fig.suptitle(f"{name}: adaptive estimates")
        fig.tight_layout()
        written.append(out / "estimates.png")
        fig.savefig(written[-1], dpi=110)
        plt.close(fig)
    return written
