"""Sensitivity of the AISMC (paper preset) to its adaptation gains gamma, on the paper's scenarios.

Usage: python docs/tools/aismc_gamma_sensitivity.py [--gammas 0 1e-5 3e-5 1e-4 3e-4 1e-3]
Prints a Markdown table (RMS error per axis in mrad, RMS u per axis in N m, status) for each gamma
(all five gamma_i equal) and scenario. The table in docs/reproduction.md comes from this script.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from aismc_sitl import run_scenario

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = sorted((REPO / "scenarios" / "paper").glob("*.yaml"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gammas", type=float, nargs="+", default=[0.0, 1e-5, 3e-5, 1e-4, 3e-4, 1e-3])
    parser.add_argument("--preset", default="paper")
    args = parser.parse_args()
    print("| gamma | scenario | status | rms error roll/pitch/yaw (mrad) | rms u roll/pitch/yaw (N m) | final Theta3 roll |")
    print("|---|---|---|---|---|---|")
    for gamma in args.gammas:
        for path in SCENARIOS:
            over = {"controller.preset": args.preset, "controller.gains.gamma": [gamma] * 5}
            r = run_scenario(path, overrides=over)
            ax = r.summary["axes"]
            err = " / ".join(f"{1e3 * ax[a]['rms_error']:.2f}" for a in ("roll", "pitch", "yaw"))
            u = " / ".join(f"{ax[a]['rms_u']:.3f}" for a in ("roll", "pitch", "yaw"))
            theta3 = r.data["theta3_roll"][-1]
            print(f"| {gamma:g} | {r.spec.name} | {r.summary['status']} | {err} | {u} | {theta3:.3g} |")


if __name__ == "__main__":
    main()
