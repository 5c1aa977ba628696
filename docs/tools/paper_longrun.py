"""Long-run behaviour of the AISMC `paper` preset: gain growth, saturation onset, loss of tracking.

Usage: python docs/tools/paper_longrun.py [--duration 300] [--rates 100 1000] [--noise 0 2e-3]
       python docs/tools/paper_longrun.py --theta0      # what Theta_hat_0 converges to, vs the inertia
       python docs/tools/paper_longrun.py --antiwindup  # Table II figures with and without anti-windup
       python docs/tools/paper_longrun.py --map         # the discrete-time u filter and sign relay
       python docs/tools/paper_longrun.py --plot runs/longrun.png   # G(t) and saturation, scenario 1 (needs matplotlib)

Prints the Markdown tables of docs/reproduction.md ("Long runs of the paper preset"). Every run is in
process (the same loop as `aismc-sitl run --transport inprocess`), the physics step is min(0.01 s, the
control period). The definitions (switching gain, fit, onset, loss of tracking) are the functions below;
tests/test_paper_longrun.py uses the same ones.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np

from aismc_sitl import run_scenario
from controller import aismc

REPO = Path(__file__).resolve().parents[2]
AXES = ("roll", "pitch", "yaw")
PAPER = REPO / "scenarios" / "paper"
# name -> (scenario file, extra overrides). 'fault-r2-30' is ours, not the paper's: rotor 2 loses 30 % at 5 s.
CASES: dict[str, tuple[Path, dict[str, Any]]] = {
    "s1": (PAPER / "scenario1-nominal.yaml", {}),
    "s2": (PAPER / "scenario2-disturbance-uncertainty.yaml", {}),
    "s3": (PAPER / "scenario3-actuator-fault.yaml", {}),
    "fault-r2-30": (PAPER / "scenario3-actuator-fault.yaml", {"faults.0.rotor": 2, "faults.0.loss": 0.3, "faults.0.t_s": 5.0}),
}
SAT_WINDOW_S = 5.0  # saturation fractions are taken over consecutive windows this long
SAT_ONSET_FRACTION = 0.5  # "sustained saturation begins": the first window saturated at least this often
LOST_WINDOW_S = 1.0  # tracking is lost at the first window of this length ...
LOST_RMS_RAD = 0.1  # ... whose RMS error exceeds this (0.1 rad = 5.7 deg; the 30 s runs stay below 0.04)
REPORT_WINDOWS = ((0.0, 30.0), (30.0, 75.0), (75.0, 150.0), (150.0, 300.0))


def overrides(case: str, rate_hz: float, angle_noise_rad: float, duration_s: float) -> dict[str, Any]:
    """The `--set` overrides of one run (also printed, so each row has its command)."""
    over: dict[str, Any] = {"duration_s": duration_s, "control_rate_hz": rate_hz, "physics_dt_s": min(0.01, 1.0 / rate_hz)}
    if angle_noise_rad:
        over["sensor_noise.angle_std_rad"] = angle_noise_rad
    over.update(CASES[case][1])
    return over


def command(case: str, rate_hz: float, angle_noise_rad: float, duration_s: float, controller: str = "aismc") -> str:
    sets = " ".join(f"--set {k}={v:g}" if isinstance(v, float) else f"--set {k}={v}"
                    for k, v in overrides(case, rate_hz, angle_noise_rad, duration_s).items())
    return f"aismc-sitl run {CASES[case][0].relative_to(REPO)} --controller {controller} --transport inprocess {sets}"


def run_case(case: str, rate_hz: float, angle_noise_rad: float = 0.0, duration_s: float = 300.0,
             controller: str = "aismc"):
    """One in-process run of the named case; returns the RunResult."""
    return run_scenario(CASES[case][0], controller=controller,
                        overrides=overrides(case, rate_hz, angle_noise_rad, duration_s))


def switching_gain(result, axis: str) -> np.ndarray:
    """G = K + Theta1 + Theta2 + a (Theta3 + Theta4), the gain of sign(sigma) in u_dot (N m/s)."""
    g, i, d = result.spec.controller.gains, AXES.index(axis), result.data
    a = g["lambda1"][i] + g["c"][i]
    return g["K"][i] + d[f"theta1_{axis}"] + d[f"theta2_{axis}"] + a * (d[f"theta3_{axis}"] + d[f"theta4_{axis}"])


def window_fractions(t: np.ndarray, flag: np.ndarray, window_s: float = SAT_WINDOW_S) -> tuple[np.ndarray, np.ndarray]:
    """Start times and mean of ``flag`` over consecutive windows of ``window_s``."""
    idx = np.floor(t / window_s + 1e-9).astype(int)
    n = idx.max() + 1
    counts = np.bincount(idx, minlength=n)
    sums = np.bincount(idx, weights=flag.astype(float), minlength=n)
    keep = counts > 0
    return np.arange(n)[keep] * window_s, sums[keep] / counts[keep]


def saturation_onset(result, axis: str, fraction: float = SAT_ONSET_FRACTION) -> float | None:
    """Start (s) of the first window saturated at least ``fraction`` of the time, or None."""
    starts, frac = window_fractions(result.data["t"], result.data[f"sat_{axis}"])
    hit = np.nonzero(frac >= fraction)[0]
    return float(starts[hit[0]]) if len(hit) else None


def first_saturation(result, axis: str) -> float | None:
    """Time (s) of the first saturated sample on the axis, or None."""
    hit = np.nonzero(result.data[f"sat_{axis}"])[0]
    return float(result.data["t"][hit[0]]) if len(hit) else None


def tracking_error(result, axis: str) -> np.ndarray:
    e = result.data[axis] - result.data[f"{axis}_ref"]
    return (e + math.pi) % (2.0 * math.pi) - math.pi if axis == "yaw" else e


def tracking_lost(result, axis: str) -> float | None:
    """Start (s) of the first LOST_WINDOW_S window whose RMS error exceeds LOST_RMS_RAD, or None."""
    t = result.data["t"]
    starts, ms = window_fractions(t, tracking_error(result, axis) ** 2, LOST_WINDOW_S)
    hit = np.nonzero(np.sqrt(ms) > LOST_RMS_RAD)[0]
    return float(starts[hit[0]]) if len(hit) else None


def growth_fit(result, axis: str, t0: float, t1: float | None = None) -> tuple[float, float, float, float] | None:
    """Least-squares fit ln G(t) = ln G(t0) + (t - t0) / tau over [t0, t1].

    t1 defaults to the axis's first saturated sample after t0 (the anti-windup then freezes adaptation) or
    the end of the run. Returns (tau_s, r2, t0, t1), or None when the window is shorter than 5 s.
    """
    t = result.data["t"]
    if t1 is None:
        sat = np.nonzero((result.data[f"sat_{axis}"] > 0) & (t >= t0))[0]
        t1 = float(t[sat[0]]) if len(sat) else float(t[-1])
    if t1 - t0 < 5.0:
        return None
    m = (t >= t0) & (t <= t1)
    y = np.log(switching_gain(result, axis)[m])
    slope, icpt = np.polyfit(t[m], y, 1)
    r2 = 1.0 - np.sum((y - (slope * t[m] + icpt)) ** 2) / np.sum((y - y.mean()) ** 2)
    return (1.0 / slope if slope > 0 else math.inf), float(r2), t0, t1


def relay_prediction(result, axis: str) -> tuple[float, float]:
    """Period-2 sign relay around the exact u filter: (|sigma| per unit G, growth time constant tau in s).

    With sigma_k ~ u_k / J (the model acceleration estimate feeds u straight into sigma) and
    u_{k+1} = alpha u_k - g G sign(sigma_k), alpha = exp(-a dt), g = (1 - alpha) / a, the cycle is
    u = +-g G / (1 + alpha), so |sigma| = g G / ((1 + alpha) J); dG/dt = (gamma1 + gamma2 + a^2 (gamma3 +
    gamma4)) |sigma| then grows G exponentially with tau = (1 + alpha) J / (g (gamma1 + gamma2 + a^2 (...))).
    """
    g, i = result.spec.controller.gains, AXES.index(axis)
    a, dt = g["lambda1"][i] + g["c"][i], result.spec.control_period_s
    j = _inertia(result.spec.vehicle)[i]
    alpha = math.exp(-a * dt)
    gain = (1.0 - alpha) / a
    per_g = gain / ((1.0 + alpha) * j)
    gm = g["gamma"]
    return per_g, 1.0 / (per_g * (gm[1] + gm[2] + a * a * (gm[3] + gm[4])))


def _inertia(vehicle) -> tuple[float, float, float]:
    """(Jx, Jy, Jz) of a VehicleParams, kg m^2."""
    return (vehicle.jx_kg_m2, vehicle.jy_kg_m2, vehicle.jz_kg_m2)


def measured_sigma_per_g(result, axis: str, t0: float, t1: float) -> float:
    """Mean |sigma| / G over [t0, t1] (compare with relay_prediction)."""
    t = result.data["t"]
    m = (t >= t0) & (t <= t1)
    return float(np.mean(np.abs(result.data[f"sigma_{axis}"][m]) / switching_gain(result, axis)[m]))


def _at(result, column: str, t_s: float) -> float:
    t = result.data["t"]
    return float(result.data[column][min(np.searchsorted(t, t_s), len(t) - 1)])


def _fmt(x: float | None, spec: str = ".0f") -> str:
    return "-" if x is None else format(x, spec)


def longrun_tables(cases: list[str], rates: list[float], noises: list[float], duration_s: float) -> None:
    """The table of docs/reproduction.md ("Long runs of the paper preset"), then one command per row."""
    windows = [(lo, min(hi, duration_s)) for lo, hi in REPORT_WINDOWS if lo < duration_s]
    print("| case | rate (Hz) | angle noise (rad) | verdict | Theta_hat3 roll at 30 / 75 / 150 / "
          f"{duration_s:g} s | tau of G roll / pitch / yaw (s) [fit window s, R^2 if < 0.999] "
          "| first saturation roll / pitch / yaw (s) | sustained saturation from r / p / y (s) "
          f"| yaw saturated: {' / '.join(f'{lo:g}-{hi:g}' for lo, hi in windows)} s "
          f"| tracking lost r / p / y (s) | roll RMS above 10 Hz, {duration_s:g} s (N m) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    commands = []
    for case in cases:
        for rate in rates:
            for noise in noises:
                r = run_case(case, rate, noise, duration_s)
                th3 = " / ".join(f"{_at(r, 'theta3_roll', ts):.3g}" for ts in (30, 75, 150, duration_s))
                fits = []
                for ax in AXES:
                    f = growth_fit(r, ax, 30.0)
                    if f is None:
                        fits.append("-")
                    else:
                        r2 = f", {f[1]:.3f}" if f[1] < 0.999 else ""
                        fits.append(f"{f[0]:.1f} [{f[2]:.0f}-{f[3]:.0f}{r2}]")
                first = " / ".join(_fmt(first_saturation(r, ax), ".1f") for ax in AXES)
                onset = " / ".join(_fmt(saturation_onset(r, ax)) for ax in AXES)
                t = r.data["t"]
                fr = [f"{100 * r.data['sat_yaw'][(t >= lo) & (t < hi)].mean():.0f}" for lo, hi in windows]
                lost = " / ".join(_fmt(tracking_lost(r, ax)) for ax in AXES)
                ch = r.summary["axes"]["roll"]["chattering"]["rms_hf"]
                verdict = f"{r.summary['status']}, {'passed' if r.summary['passed'] else 'failed'}"
                print(f"| {case} | {rate:g} | {noise:g} | {verdict} | {th3} | {' / '.join(fits)} | {first} | {onset} "
                      f"| {' / '.join(fr)} % | {lost} | {ch:.3f} |")
                commands.append(command(case, rate, noise, duration_s))
    print()
    print("Commands (one per row):")
    for c in commands:
        print("    " + c)


def relay_check(rates: list[float]) -> None:
    """Measured |sigma|/G on roll in the clean scenario 1 against the period-2 relay prediction."""
    print("| rate (Hz) | mean abs(sigma)/G roll, 30-60 s | predicted | tau of G roll, fit | tau predicted |")
    print("|---|---|---|---|---|")
    for rate in rates:
        r = run_case("s1", rate, 0.0, 120.0)
        per_g, tau = relay_prediction(r, "roll")
        f = growth_fit(r, "roll", 30.0)
        print(f"| {rate:g} | {measured_sigma_per_g(r, 'roll', 30.0, 60.0):.4f} | {per_g:.4f} | "
              f"{_fmt(None if f is None else f[0], '.1f')} | {tau:.1f} |")


def theta0_table(duration_s: float) -> None:
    """Theta_hat_0 at the end of 30 s and long runs, paper and robust presets, against the inertia."""
    print("| case | controller | Theta0 r/p/y after 30 s | after "
          f"{duration_s:g} s | controller's J r/p/y | plant's J r/p/y |")
    print("|---|---|---|---|---|---|")
    for case in ("s1", "s2", "s3", "fault-r2-30"):
        for ctrl in ("aismc", "aismc:robust"):
            vals = []
            for dur in (30.0, duration_s):
                r = run_case(case, 100.0, 0.0, dur, ctrl)
                vals.append(" / ".join(f"{r.data[f'theta0_{ax}'][-1]:.4f}" for ax in AXES))
            u = r.spec.uncertainty
            plant = r.spec.vehicle.scaled(u.inertia_scale, u.thrust_coeff_scale, u.drag_coeff_scale)
            print(f"| {case} | {ctrl} | {vals[0]} | {vals[1]} | {_jstr(r.spec.vehicle)} | {_jstr(plant)} |")


def _jstr(vehicle) -> str:
    return " / ".join(f"{x:.4f}" for x in _inertia(vehicle))


def antiwindup_table(duration_s: float = 30.0) -> None:
    """Table II figures of the paper preset with the anti-windup as it is and with it switched off.

    The paper has no anti-windup; ours resets u to the applied torque and undoes that step's adaptation
    when the mixer saturates an axis. Switching it off here replaces AISMC.applied by a no-op in this
    process only (the controller code is unchanged).
    """
    print("| case | anti-windup | status | yaw saturated | RMS u roll / pitch / yaw (N m) | RMS error r/p/y (mrad) |")
    print("|---|---|---|---|---|---|")
    original = aismc.AISMC.applied
    for case in ("s1", "s2", "s3"):
        for on in (True, False):
            aismc.AISMC.applied = original if on else (lambda self, torque, saturated: None)
            try:
                r = run_case(case, 100.0, 0.0, duration_s)
            finally:
                aismc.AISMC.applied = original
            ax = r.summary["axes"]
            u = " / ".join(f"{ax[a]['rms_u']:.3f}" for a in AXES)
            e = " / ".join(f"{1e3 * ax[a]['rms_error']:.2f}" for a in AXES)
            print(f"| {case} | {'on' if on else 'off'} | {r.summary['status']} | "
                  f"{100 * r.summary['saturated_fraction']['yaw']:.1f} % | {u} | {e} |")


def filter_map(rates: list[float], j_kg_m2: float = 0.1065, a: float = 105.0) -> None:
    """The u filter's pole, exact and forward Euler; the sign relay's cycle; the boundary-layer pole limit."""
    print("| rate (Hz) | a dt | exact pole exp(-a dt) | Euler pole 1 - a dt | relay cycle u, exact (N m per unit G) "
          "| relay cycle u, Euler | G/eps limit (pole = -1), exact | Euler |")
    print("|---|---|---|---|---|---|---|---|")
    for rate in rates:
        dt = 1.0 / rate
        alpha, g_exact = math.exp(-a * dt), (1.0 - math.exp(-a * dt)) / a
        beta, g_euler = 1.0 - a * dt, dt
        # u_{k+1} = p u_k - g G sign(u_k / J): the period-2 cycle +-U has U = g G / (1 + p) (|p| < 1).
        cyc_exact, cyc_euler = g_exact / (1.0 + alpha), g_euler / (1.0 + beta)
        # Inside the boundary layer u_{k+1} = (p - g G / (eps J)) u_k: the pole reaches -1 at G/eps = (1+p) J / g.
        lim_exact, lim_euler = (1.0 + alpha) * j_kg_m2 / g_exact, (1.0 + beta) * j_kg_m2 / g_euler
        print(f"| {rate:g} | {a * dt:.3f} | {alpha:.4f} | {beta:.4f} | {cyc_exact:.5f} | {cyc_euler:.5f} | "
              f"{lim_exact:.1f} | {lim_euler:.1f} |")


def plot_growth(path: str, duration_s: float) -> None:
    """Scenario 1: ln G on roll and yaw with the fitted exponentials, and the yaw saturated fraction per
    5 s window, at 100 Hz and 1 kHz, clean and with 2e-3 rad angle noise. Written to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_g, ax_s) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for rate, noise, style in ((100.0, 0.0, "C0"), (100.0, 2e-3, "C1"), (1000.0, 0.0, "C2"), (1000.0, 2e-3, "C3")):
        r = run_case("s1", rate, noise, duration_s)
        t = r.data["t"]
        label = f"{rate:g} Hz, noise {noise:g} rad"
        for axis, ls in (("roll", "-"), ("yaw", ":")):
            ax_g.semilogy(t, switching_gain(r, axis), style, ls=ls, lw=1, label=f"{label}, {axis}")
        f = growth_fit(r, "roll", 30.0)
        if f is not None:
            tau, _, t0, t1 = f
            m = (t >= t0) & (t <= t1)
            g0 = switching_gain(r, "roll")[m][0]
            ax_g.semilogy(t[m], g0 * np.exp((t[m] - t0) / tau), "k--", lw=0.8)
        starts, frac = window_fractions(t, r.data["sat_yaw"])
        ax_s.step(starts, 100 * frac, style, where="post", label=label)
    ax_g.set_ylabel("switching gain G (N m/s)")
    ax_g.set_title("AISMC paper preset, scenario 1: G = K + Theta1 + Theta2 + a (Theta3 + Theta4); dashed: fit on roll")
    ax_g.legend(fontsize=7, ncol=2)
    ax_s.set_ylabel("yaw saturated per 5 s window (%)")
    ax_s.set_xlabel("t (s)")
    ax_s.legend(fontsize=7)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    parser.add_argument("--rates", type=float, nargs="+", default=[100.0, 1000.0])
    parser.add_argument("--noise", type=float, nargs="+", default=[0.0, 2e-3], help="angle noise, 1 sigma, rad")
    parser.add_argument("--duration", type=float, default=300.0, help="s")
    parser.add_argument("--theta0", action="store_true", help="print the Theta_hat_0 table instead")
    parser.add_argument("--antiwindup", action="store_true", help="print the anti-windup table instead")
    parser.add_argument("--map", action="store_true", help="print the discrete-time filter and relay figures instead")
    parser.add_argument("--relay", action="store_true", help="print measured vs predicted relay growth instead")
    parser.add_argument("--plot", metavar="PNG", help="draw G(t) and the yaw saturation of scenario 1 instead")
    args = parser.parse_args()
    if args.plot:
        plot_growth(args.plot, args.duration)
    elif args.theta0:
        theta0_table(args.duration)
    elif args.antiwindup:
        antiwindup_table()
    elif args.map:
        filter_map(args.rates)
    elif args.relay:
        relay_check(args.rates)
    else:
        longrun_tables(args.cases, args.rates, args.noise, args.duration)


if __name__ == "__main__":
    main()
