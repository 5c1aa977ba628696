"""How the AISMC's chattering depends on the control rate (paper and robust presets, scenario 1).

Usage: python docs/tools/aismc_rate_study.py [--rates 100 200 500 1000]
Prints a Markdown table: control rate, preset, RMS error per axis (mrad), RMS u and the chattering
metric rms_hf (RMS of u above ~10 Hz) per axis. The physics step follows the control period.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from aismc_sitl import run_scenario

REPO = Path(__file__).resolve().parents[2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rates", type=float, nargs="+", default=[100.0, 200.0, 500.0, 1000.0])
    parser.add_argument("--scenario", default=str(REPO / "scenarios/paper/scenario1-nominal.yaml"))
    args = parser.parse_args()
    print("| rate (Hz) | controller | status | rms error roll/pitch/yaw (mrad) | rms u roll/pitch/yaw (mN m) | chattering rms_hf roll/pitch/yaw (mN m) |")
    print("|---|---|---|---|---|---|")
    for rate in args.rates:
        for ctrl in ("aismc", "aismc:robust"):
            over = {"control_rate_hz": rate, "physics_dt_s": min(0.01, 1.0 / rate)}
            r = run_scenario(args.scenario, controller=ctrl, overrides=over)
            ax = r.summary["axes"]
            err = " / ".join(f"{1e3 * ax[a]['rms_error']:.3f}" for a in ("roll", "pitch", "yaw"))
            u = " / ".join(f"{1e3 * ax[a]['rms_u']:.2f}" for a in ("roll", "pitch", "yaw"))
            ch = " / ".join(f"{1e3 * ax[a]['chattering']['rms_hf']:.3f}" for a in ("roll", "pitch", "yaw"))
            print(f"| {rate:g} | {ctrl} | {r.summary['status']} | {err} | {u} | {ch} |")


if __name__ == "__main__":
    main()
