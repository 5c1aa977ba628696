"""Acceptance: the long-run behaviour of the AISMC `paper` preset as docs/reproduction.md documents it.

The paper preset's sign relay, sampled at 100 Hz, never lets |sigma| reach zero, and its adaptive laws
only grow: the switching gain G grows exponentially until the rotors saturate. The bounds are our
measurements (docs/tools/paper_longrun.py, whose definitions these tests share) with the margins stated
beside each; if one fails, the behaviour changed and the docs must change with it.
"""

from __future__ import annotations

import importlib.util
import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest

TOOL = Path(__file__).resolve().parents[1] / "docs" / "tools" / "paper_longrun.py"
_spec = importlib.util.spec_from_file_location("paper_longrun", TOOL)
longrun = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(longrun)


@cache
def run(case: str, rate_hz: float, noise_rad: float, duration_s: float):
    return longrun.run_case(case, rate_hz, noise_rad, duration_s)


def at(result, column: str, t_s: float) -> float:
    t = result.data["t"]
    return float(result.data[column][np.searchsorted(t, t_s) - 1])


def test_theta3_grows_to_the_documented_values_at_100hz():
    """Measured on scenario 1, 100 Hz, clean: Theta3 roll 0.0495 at 30 s, 1.18 at 75 s (x0.6..x1.6 here)."""
    r = run("s1", 100.0, 0.0, 120.0)
    assert 0.03 < at(r, "theta3_roll", 30.0) < 0.08
    assert 0.7 < at(r, "theta3_roll", 75.0) < 1.9
    assert np.all(np.diff(r.data["theta3_roll"]) >= 0.0)  # the paper's law 3 only ever increases


def test_switching_gain_time_constant_at_100hz_and_relay_prediction():
    """G grows as exp(t / tau), tau = 14.7 s on roll (fit 30 s to the first saturation, R^2 > 0.99);
    the period-2 relay model predicts 10.5 s from |sigma| = g G / ((1 + alpha) J), and the measured
    mean |sigma| / G is 0.73 of that prediction: the cycle is not exactly symmetric."""
    r = run("s1", 100.0, 0.0, 120.0)
    tau, r2, t0, t1 = longrun.growth_fit(r, "roll", 30.0)
    assert 11.0 < tau < 19.0, tau
    assert r2 > 0.99 and t1 - t0 > 30.0
    per_g, tau_pred = longrun.relay_prediction(r, "roll")
    assert 9.5 < tau_pred < 11.5
    ratio = longrun.measured_sigma_per_g(r, "roll", 30.0, 60.0) / per_g
    assert 0.6 < ratio < 0.9, ratio
    assert 1.1 < tau / tau_pred < 1.8


@pytest.mark.slow
def test_growth_is_about_seven_times_slower_at_1khz():
    """At 1 kHz the relay cycle is 9x smaller: tau = 102 s on roll (fit over 30-150 s here) against 14.7 s
    at 100 Hz, within 5 % of the relay prediction (96.7 s), and nothing saturates."""
    fast, slow = run("s1", 1000.0, 0.0, 150.0), run("s1", 100.0, 0.0, 120.0)
    tau_fast = longrun.growth_fit(fast, "roll", 30.0)[0]
    tau_slow = longrun.growth_fit(slow, "roll", 30.0)[0]
    assert 80.0 < tau_fast < 130.0, tau_fast
    assert 5.0 * tau_slow < tau_fast < 10.0 * tau_slow
    assert 0.9 < tau_fast / longrun.relay_prediction(fast, "roll")[1] < 1.2
    assert not any(fast.data[f"sat_{ax}"].any() for ax in longrun.AXES)
    assert at(fast, "theta3_roll", 150.0) < 0.1  # 0.056 measured; 1.49 at 100 Hz


@pytest.mark.slow
def test_saturation_begins_in_the_documented_windows_at_100hz():
    """Scenario 1, 100 Hz, clean, 300 s: yaw saturated at least half of every 5 s window from 55 s, roll
    and pitch from 85 s (+-10 s here); yaw then 100 % of 150-300 s; still no loss of tracking by the
    1 s RMS > 0.1 rad rule, while the roll torque chatters above 1 N m RMS (1.52 measured)."""
    r = run("s1", 100.0, 0.0, 300.0)
    assert not r.summary["diverged"]
    assert 45.0 <= longrun.saturation_onset(r, "yaw") <= 65.0
    assert 75.0 <= longrun.saturation_onset(r, "roll") <= 95.0
    t = r.data["t"]
    late = t >= 150.0
    assert r.data["sat_yaw"][late].mean() > 0.99
    assert longrun.tracking_lost(r, "yaw") is None
    assert r.summary["axes"]["roll"]["chattering"]["rms_hf"] > 1.0


@pytest.mark.parametrize("case, lo, hi", [("s1", 0.01, 0.03), ("s2", 0.33, 0.45), ("s3", 0.015, 0.04)])
def test_yaw_already_saturates_in_the_30s_paper_runs(case, lo, hi):
    """The 30 s paper runs at 100 Hz: yaw saturated 1.9 / 39.2 / 2.8 % of the time (the anti-windup acts;
    scenario 2's plant has 0.54 of the model's control effectiveness, 13.6 % on the old nominal plant)."""
    r = run(case, 100.0, 0.0, 30.0)
    assert lo < r.summary["saturated_fraction"]["yaw"] < hi


@pytest.mark.slow
def test_rotor2_fault_loses_yaw_after_about_a_minute():
    """Rotor 2 at 30 % loss from 5 s, 100 Hz: yaw lost (1 s RMS error > 0.1 rad) at 66 s (55-80 here);
    at 1 kHz the same fault keeps tracking for 300 s."""
    slow = run("fault-r2-30", 100.0, 0.0, 120.0)
    assert 55.0 <= longrun.tracking_lost(slow, "yaw") <= 80.0
    fast = run("fault-r2-30", 1000.0, 0.0, 100.0)
    assert all(longrun.tracking_lost(fast, ax) is None for ax in longrun.AXES)


def test_angle_noise_drives_the_predicted_linear_growth():
    """Angle noise n reaches sigma as (c lambda1 + lambda2) n, mean |sigma| = (c lambda1 + lambda2) n
    sqrt(2 / pi) = 0.80 rad/s^2 for n = 2e-3 rad, so Theta3 grows by gamma3 a 0.80 = 0.0084 /s whatever the
    rate: 0.275 at 30 s at 1 kHz against 0.253 predicted (x0.8..x1.3 here); at 100 Hz the relay adds its
    own growth on top (0.64 at 30 s)."""
    noise = 2e-3
    fast = run("s1", 1000.0, noise, 30.0)
    slow = run("s1", 100.0, noise, 30.0)
    g = fast.spec.controller.gains
    a = g["lambda1"][0] + g["c"][0]
    mean_abs_sigma = (g["c"][0] * g["lambda1"][0] + g["lambda2"][0]) * noise * math.sqrt(2.0 / math.pi)
    predicted = g["gamma"][3] * a * mean_abs_sigma * 30.0
    assert 0.8 * predicted < at(fast, "theta3_roll", 30.0) < 1.3 * predicted
    assert at(slow, "theta3_roll", 30.0) > 1.5 * at(fast, "theta3_roll", 30.0)


@pytest.mark.slow
def test_theta0_does_not_approach_the_inertia():
    """Theta_hat0 is documented as an adaptive gain on beta, not an inertia estimate: on roll it is 0.0006
    after 30 s of scenario 1 (Jx = 0.1065 kg m^2) and -0.097 after 300 s of scenario 2."""
    jx = run("s1", 100.0, 0.0, 30.0).spec.vehicle.jx_kg_m2
    assert at(run("s1", 100.0, 0.0, 30.0), "theta0_roll", 30.0) < 0.05 * jx
    assert at(run("s2", 100.0, 0.0, 300.0), "theta0_roll", 300.0) < 0.0
