"""Tests for controller.aismc_derive: the derived robust preset's numbers follow from the vehicle and the
sensor, and the preset does what they were derived for on the bench.

* the derivation's own claims: the held torque G_max / a covers twice the torque authority, the sampled
  fast loop keeps half its stability margin at G_max, the dead zone is DEAD_ZONE_SIGMAS noise std;
* recovery from a loss of effectiveness on ANY single rotor up to the largest loss the vehicle can hold
  (controller.authority.max_single_rotor_loss, 69.8 % for the paper's vehicle): rotors 1-4, four sizes up
  to 95 % of the limit, onsets 5 s and 20 s, every combination (32 runs, not a hand-picked example);
* the same 32 faults with sensor noise, with the recovered bound on the RMS;
* under sensor noise, chattering at most the derived share of the held torque, estimates off their bounds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.aismc_derive import DEAD_ZONE_SIGMAS, KAPPA_MARGIN, sigma_noise_std
from controller.authority import max_single_rotor_loss, vehicle_info
from controller.mixer import Mixer
from controller.registry import make_controller
from aismc_sitl import run_scenario
from sitl.metrics import moving_average
from sitl.runner import build_control_stack
from sitl.scenario import controller_spec

S1 = "scenarios/paper/scenario1-nominal.yaml"
PAPER = ["scenarios/paper/scenario1-nominal.yaml", "scenarios/paper/scenario2-disturbance-uncertainty.yaml",
         "scenarios/paper/scenario3-actuator-fault.yaml"]
MIXER = Mixer(0.243, 2.02e-7, 4.18e-9, 0.0, 8000.0)  # Table I with our rotor limits (paper-quad.yaml)
HOVER_N = 1.590 * 9.81
INERTIA = (0.1065, 0.1105, 0.140)
PERIOD_S = 0.01
LOSS_LIMIT = max_single_rotor_loss(MIXER, HOVER_N, 1)

# "Recovers": the tilt error max(|roll - roll_ref|, |pitch - pitch_ref|) never exceeds TILT_PEAK_RAD, and
# from RECOVERY_TIME_S after the onset to the end of the run (>= 7 s later) stays below TILT_RECOVERED_RAD.
TILT_PEAK_RAD = 0.15
TILT_RECOVERED_RAD = 0.02
RECOVERY_TIME_S = 5.0
RUN_AFTER_ONSET_S = 12.0


def _robust(angle_std: float = 0.0, rate_std: float = 0.0):
    info = vehicle_info(MIXER, HOVER_N, angle_std, rate_std, PERIOD_S)
    return make_controller("aismc", controller_spec("aismc", "robust").gains, INERTIA, vehicle=info), info


def test_paper_vehicle_loss_limit_is_where_the_damaged_rotor_reaches_its_top_speed():
    e = HOVER_N / (4 * 2.02e-7)
    assert LOSS_LIMIT == pytest.approx(1.0 - e / 8000.0 ** 2, abs=1e-8)
    assert LOSS_LIMIT == pytest.approx(0.698, abs=1e-3)
    assert all(max_single_rotor_loss(MIXER, HOVER_N, r) == LOSS_LIMIT for r in (2, 3, 4))


@pytest.mark.parametrize("noise", [(0.0, 0.0), (2e-3, 0.0), (2e-3, 1e-2)])
def test_derived_bounds_meet_the_derivation(noise):
    """G_max / a >= tau (the switching term can ask for any torque the rotors give); kappa at G_max is at most
    KAPPA_MARGIN of the sampled loop's stability limit; the dead zone is DEAD_ZONE_SIGMAS std of the noise
    in sigma (with the noise floor for a clean sensor); the boundary layer is wider than the dead zone."""
    ctrl, info = _robust(*noise)
    g = ctrl.gains
    for i, p in enumerate(ctrl.axis_params):
        a = g.lambda1[i] + g.c[i]
        g_max = g.K[i] + p.theta_max[1] + p.theta_max[2] + a * (p.theta_max[3] + p.theta_max[4])
        assert g_max / a >= info.torque_authority_nm[i]
        alpha = math.exp(-a * PERIOD_S)
        assert g_max / (a * p.boundary_layer * INERTIA[i]) <= KAPPA_MARGIN * (1 + alpha) / (1 - alpha) * (1 + 1e-12)
        s_a, s_r = max(noise[0], 1e-4), max(noise[1], 1e-3)
        assert p.dead_zone == pytest.approx(DEAD_ZONE_SIGMAS * sigma_noise_std(g.lambda1[i], g.lambda2[i], g.c[i], s_a, s_r))
        assert p.boundary_layer > p.dead_zone
        assert p.theta_min[0] < INERTIA[i] < p.theta_max[0] and p.theta_init[0] == INERTIA[i]


def test_explicit_override_wins_and_the_summary_records_what_was_derived():
    """A scenario's explicit boundary_layer replaces the derived one and is recorded as given; the other
    'auto' fields are derived and recorded under controller_derived."""
    r = run_scenario(S1, controller="aismc:robust", overrides={"duration_s": 1.0})
    derived = r.summary["controller_derived"]
    assert set(derived) == {"theta_init", "gamma", "boundary_layer", "adaptation_dead_zone", "theta_min", "theta_max",
                            "leakage"}
    r2 = run_scenario(S1, overrides={"duration_s": 1.0, "controller": {"name": "aismc", "preset": "robust",
                                                                       "gains": {"boundary_layer": [3.0, 3.0, 3.0]}}})
    assert "boundary_layer" not in r2.summary["controller_derived"]
    assert r2.summary["gains"]["boundary_layer"] == [3.0, 3.0, 3.0]
    assert r2.summary["gains"]["theta_max"] == "auto"
    assert [p.boundary_layer for p in build_control_stack(r2.spec).controller.axis_params] == [3.0, 3.0, 3.0]


def _tilt_error(data) -> np.ndarray:
    return np.maximum(np.abs(data["roll"] - data["roll_ref"]), np.abs(data["pitch"] - data["pitch_ref"]))


LOSSES = (0.2, 0.4, 0.6, round(0.95 * LOSS_LIMIT, 3))


@pytest.mark.parametrize("onset_s", [5.0, 20.0])
@pytest.mark.parametrize("loss", LOSSES)
@pytest.mark.parametrize("rotor", [1, 2, 3, 4])
def test_robust_recovers_from_any_single_rotor_loss_up_to_the_limit(rotor, loss, onset_s):
    """Paper scenario 1's reference with a loss on one rotor: the run completes, the tilt error stays
    below TILT_PEAK_RAD and is below TILT_RECOVERED_RAD from RECOVERY_TIME_S after the onset on."""
    fault = {"type": "loss_of_effectiveness", "rotor": rotor, "t_s": onset_s, "loss": loss}
    r = run_scenario(S1, controller="aismc:robust",
                     overrides={"faults": [fault], "duration_s": onset_s + RUN_AFTER_ONSET_S})
    assert r.summary["status"] == "completed"
    tilt = _tilt_error(r.data)
    assert tilt.max() <= TILT_PEAK_RAD, tilt.max()
    after = r.data["t"] >= onset_s + RECOVERY_TIME_S
    assert tilt[after].max() <= TILT_RECOVERED_RAD, tilt[after].max()


# With 2e-3 rad angle and 0.01 rad/s rate noise the recovered loop still wanders with the noise: the
# bound is then on the RMS over the recovered window, and the window's maximum gets twice the clean bound.
NOISY = {"angle_std_rad": 2e-3, "rate_std_rad_s": 1e-2}
TILT_RECOVERED_RMS_NOISY_RAD = 0.02
TILT_RECOVERED_MAX_NOISY_RAD = 0.04


@pytest.mark.parametrize("onset_s", [5.0, 20.0])
@pytest.mark.parametrize("loss", LOSSES)
@pytest.mark.parametrize("rotor", [1, 2, 3, 4])
def test_robust_recovers_from_any_single_rotor_loss_with_sensor_noise(rotor, loss, onset_s):
    """The same 32 faults with sensor noise (the preset derived for it): the run completes, the tilt error
    stays below TILT_PEAK_RAD, and from RECOVERY_TIME_S after the onset its RMS is below
    TILT_RECOVERED_RMS_NOISY_RAD and its maximum below TILT_RECOVERED_MAX_NOISY_RAD."""
    fault = {"type": "loss_of_effectiveness", "rotor": rotor, "t_s": onset_s, "loss": loss}
    r = run_scenario(S1, controller="aismc:robust",
                     overrides={"faults": [fault], "duration_s": onset_s + RUN_AFTER_ONSET_S, "sensor_noise": NOISY})
    assert r.summary["status"] == "completed"
    tilt = _tilt_error(r.data)
    assert tilt.max() <= TILT_PEAK_RAD, tilt.max()
    after = tilt[r.data["t"] >= onset_s + RECOVERY_TIME_S]
    assert np.sqrt(np.mean(after ** 2)) <= TILT_RECOVERED_RMS_NOISY_RAD
    assert after.max() <= TILT_RECOVERED_MAX_NOISY_RAD, after.max()


# Under noise the loop sits with |sigma| at about the dead zone, N = DEAD_ZONE_SIGMAS std of the noise in
# sigma, where the switching term holds the steady torque u: its gain G / (a eps) = u / |sigma| <= u / dz,
# so sigma's noise reaches the torque as u / N per sample, through the u filter (pole exp(-a dt) = 0.35):
# std sqrt((1 - alpha) / (1 + alpha)) u / N = 0.69 u / N (docs/aismc-derivation.md, "Chattering under
# noise"). The equivalent-control term Theta0 beta adds the noise of its error feedback,
# J sqrt(((lambda2 + c lambda1) s_r)^2 + (c lambda2 s_a)^2) / a through the same filter (the floor with no
# disturbance: 3.5 mN m on roll with 0.01 rad/s rate noise). While the estimates leak back after a
# transient the gain is above u / dz (measured up to 1.5x the prediction): the bound is twice it.
HF_MARGIN = 2.0
THETA_FRACTION_MAX = 0.9  # of the derived range: off the bound
# Of the derived range, over the same scenario without noise. Under noise yaw's layer is two dead zones
# wide (46 rad/s^2 against 3.7 without noise), so yaw holds its torque at a larger sigma and its estimates
# settle higher: +0.07 to +0.12 of the range in scenario 2 (0.74 -> 0.81-0.86).
NOISE_THETA_RISE_MAX = 0.2


def _predicted_rms_hf(held_nm: float, inertia: float, noise: dict) -> float:
    l1, l2, c = 5.0, 1.0, 100.0  # the robust preset's surface (the paper's)
    a = l1 + c
    alpha = math.exp(-a * PERIOD_S)
    s_a, s_r = noise.get("angle_std_rad", 0.0), noise.get("rate_std_rad_s", 0.0)
    beta_noise = inertia * math.hypot((l2 + c * l1) * s_r, c * l2 * s_a) / a
    return math.sqrt((1 - alpha) / (1 + alpha)) * math.hypot(held_nm / DEAD_ZONE_SIGMAS, beta_noise)


@pytest.mark.parametrize("noise", [{"angle_std_rad": 2e-3}, {"angle_std_rad": 2e-3, "rate_std_rad_s": 1e-2}],
                         ids=["angle", "angle+rate"])
@pytest.mark.parametrize("scenario", PAPER, ids=["s1", "s2", "s3"])
def test_robust_chatters_as_derived_from_the_held_torque_with_estimates_off_their_bounds(scenario, noise):
    """With sensor noise (seeds 0 and 1): rms_hf of the robust AISMC's torque <= HF_MARGIN x the derived
    noise torque (_predicted_rms_hf of the RMS of its 0.1 s average) on every axis (the factor against the PID is
    about u / (N kp s_a) with angle noise alone, ~30x in scenario 2, whose disturbance needs ~0.09 N m), and
    no Theta_hat_1..4 reaches THETA_FRACTION_MAX of its derived range or rises more than NOISE_THETA_RISE_MAX
    of it above the noiseless run (they adapt to the scenario's torque, not to the noise: scenario 2's yaw
    needs 0.09 N m, 0.75 of the largest holdable fault's, and sits at 0.74 of its range without noise).
    """
    clean = run_scenario(scenario, controller="aismc:robust")
    for seed in (0, 1):
        robust = run_scenario(scenario, controller="aismc:robust", seed=seed, overrides={"sensor_noise": noise})
        assert robust.summary["status"] == "completed"
        t = robust.data["t"]
        for i, axis in enumerate(("roll", "pitch", "yaw")):
            ours = robust.summary["axes"][axis]["chattering"]["rms_hf"]
            held = float(np.sqrt(np.mean(moving_average(robust.data[f"u_{axis}"], t) ** 2)))
            predicted = _predicted_rms_hf(held, INERTIA[i], noise)
            assert ours <= HF_MARGIN * predicted, (axis, ours, predicted)
        d = robust.summary["controller_derived"]
        for i, axis in enumerate(("roll", "pitch", "yaw")):
            for j in range(1, 5):
                lo, hi = d["theta_min"][i][j], d["theta_max"][i][j]
                key = f"theta{j}_{axis}"
                noisy_frac = (robust.data[key].max() - lo) / (hi - lo)
                clean_frac = (clean.data[key].max() - lo) / (hi - lo)
                assert noisy_frac < THETA_FRACTION_MAX, (axis, j, noisy_frac)
                assert noisy_frac < clean_frac + NOISE_THETA_RISE_MAX, (axis, j, noisy_frac, clean_frac)
