"""Tests for controller.aismc: signs, the printed law's divergence, irregular samples, anti-windup,
the exact discretisation of u, adaptation bounds, gains validation and reset.

The closed loops here drive the nominal paper vehicle (inertia of Table I) with the torque applied
directly to :func:`sitl.dynamics.rk4_step_const` (no mixer, no rotor limits): what is tested is the
control law, not the actuators.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np
import pytest
import yaml

from controller.aismc import AISMC, AISMCGains
from controller.authority import VehicleInfo, vehicle_info
from controller.mixer import Mixer
from controller.reference import AttitudeSignal, Constant, SmoothStep
from controller.registry import gains_from_mapping
from controller.types import AXES, Attitude, AttitudeReference, AxisReference, Torque
from sitl.dynamics import rk4_step_const

GAINS_YAML = Path(__file__).resolve().parents[1] / "scenarios" / "gains" / "aismc.yaml"
with GAINS_YAML.open() as _f:
    PRESETS = yaml.safe_load(_f)["presets"]

INERTIA_KG_M2 = (0.1065, 0.1105, 0.140)  # Table I, nominal
PERIOD_S = 0.01  # 100 Hz, the paper's control rate
PLANT_MAX_STEP_S = 0.01  # longest RK4 step of the test plant
ZERO_REF = AxisReference(0.0, 0.0, 0.0, 0.0)
LEVEL_REF = AttitudeReference(ZERO_REF, ZERO_REF, ZERO_REF)
# 0.1 rad on roll at 0.5 s, smooth to the third derivative (the AISMC needs the jerk).
ROLL_STEP = AttitudeSignal(SmoothStep(t_s=0.5, amplitude_rad=0.1), Constant(0.0), Constant(0.0))

TRACKING_RMS_RAD = 5e-3  # tracking criterion: RMS of (roll - roll_ref) over the run
BOUND_RAD = 0.2  # "bounded": |roll|, |pitch| stay below this (the reference peaks at 0.1 rad)
DIVERGED_RAD = 1.0  # "diverged": |roll| or |pitch| above this


# What the controller knows of the paper's vehicle (Table I rotors at hover) with a clean sensor at 100 Hz.
PAPER_MIXER = Mixer(0.243, 2.02e-7, 4.18e-9, 0.0, 8000.0)
PAPER_HOVER_N = 1.590 * 9.81


def paper_info(angle_std_rad: float = 0.0, rate_std_rad_s: float = 0.0) -> VehicleInfo:
    return vehicle_info(PAPER_MIXER, PAPER_HOVER_N, angle_std_rad, rate_std_rad_s, PERIOD_S)


def make_aismc(preset: str, vehicle: VehicleInfo | None = None, **overrides: object) -> AISMC:
    """An AISMC with the gains of ``preset`` (scenarios/gains/aismc.yaml), some keys overridden; its
    'auto' fields derived for the paper's vehicle (``vehicle``, default a clean sensor)."""
    mapping = dict(PRESETS[preset])
    mapping.update(overrides)
    return AISMC(gains_from_mapping("aismc", mapping), INERTIA_KG_M2, vehicle=vehicle or paper_info())


class LoopResult(NamedTuple):
    """Closed-loop run: sample times (s), true state at each sample, roll reference (rad), torque (N m)."""

    t_s: np.ndarray
    state: np.ndarray  # (n, 6): roll, pitch, yaw (rad), p, q, r (rad/s)
    roll_ref_rad: np.ndarray
    torque_nm: np.ndarray  # (n, 3)
    diverged: bool

    @property
    def roll_error_rms_rad(self) -> float:
        return float(np.sqrt(np.mean((self.state[:, 0] - self.roll_ref_rad) ** 2)))

    @property
    def max_tilt_rad(self) -> float:
        return float(np.max(np.abs(self.state[:, :2])))


def closed_loop(
    ctrl: AISMC,
    sim_times_s: Sequence[float],
    ctrl_times_s: Sequence[float] | None = None,
    noise: tuple[float, float] | None = None,
    seed: int = 0,
    on_sample=None,
) -> LoopResult:
    """Run ``ctrl`` on the nominal vehicle, sampling at ``sim_times_s`` (s of simulated time).

    ``ctrl_times_s`` are the timestamps the controller is given (default: the sim times); they differ
    from the sim times to model a timestamp jump. Between samples the torque is held and the plant is
    integrated over the simulated interval (zero for a repeated sample). ``noise`` is the standard
    deviation of white measurement noise on the angles (rad) and body rates (rad/s).
    ``on_sample(ctrl)`` is called after every sample. Stops early if |roll| or |pitch| exceeds
    ``DIVERGED_RAD`` or the state is not finite.
    """
    rng = np.random.default_rng(seed)
    ctrl_times_s = sim_times_s if ctrl_times_s is None else ctrl_times_s
    x = (0.0,) * 6
    ts, xs, refs, us = [], [], [], []
    diverged = False
    for i, (t_sim, t_ctrl) in enumerate(zip(sim_times_s, ctrl_times_s)):
        ref = ROLL_STEP.eval(t_sim)
        meas = x
        if noise is not None:
            meas = tuple(
                float(v) for v in np.asarray(x) + np.concatenate([rng.normal(0, noise[0], 3), rng.normal(0, noise[1], 3)])
            )
        u = ctrl.update(t_ctrl, Attitude(*meas), ref)
        ctrl.applied(u, (False, False, False))
        if on_sample is not None:
            on_sample(ctrl)
        ts.append(t_sim)
        xs.append(x)
        refs.append(ref.roll.angle)
        us.append(tuple(u))
        if not all(math.isfinite(v) for v in x) or max(abs(x[0]), abs(x[1])) > DIVERGED_RAD:
            diverged = True
            break
        if i + 1 < len(sim_times_s):
            h = sim_times_s[i + 1] - t_sim
            n = math.ceil(h / PLANT_MAX_STEP_S - 1e-9)
            for _ in range(n):
                x = rk4_step_const(x, u, INERTIA_KG_M2, h / n)
    return LoopResult(np.array(ts), np.array(xs), np.array(refs), np.array(us), diverged)


def uniform_times(duration_s: float, period_s: float = PERIOD_S) -> list[float]:
    return [k * period_s for k in range(int(round(duration_s / period_s)) + 1)]


def measured(axis: int, angle_rad: float) -> Attitude:
    """At rest, level, except ``axis`` (0 roll, 1 pitch, 2 yaw) at ``angle_rad``."""
    values = [0.0] * 6
    values[axis] = angle_rad
    return Attitude(*values)


def thetas(telemetry: dict[str, float], axis: str) -> list[float]:
    return [telemetry[f"theta{j}_{axis}"] for j in range(5)]


# --------------------------------------------------------------------------------------------------
# (1) Sign sanity

SIGN_SAMPLES = 6  # samples taken at rest before the torque is checked
OFFSET_RAD = 0.05


@pytest.mark.parametrize("preset", ["paper", "robust"])
@pytest.mark.parametrize("axis", [0, 1, 2], ids=AXES)
def test_positive_error_gives_negative_torque_and_is_symmetric(preset, axis):
    """Measured OFFSET_RAD above the reference (at rest): after the first sample the torque on that
    axis is negative at every sample; measured below gives exactly the opposite torque; the other
    axes get exactly zero."""
    above, below = make_aismc(preset), make_aismc(preset)
    ref = AttitudeReference(
        AxisReference(0.2, 0.0, 0.0, 0.0), AxisReference(-0.1, 0.0, 0.0, 0.0), AxisReference(1.0, 0.0, 0.0, 0.0)
    )
    ref_angle = ref[axis].angle
    base = [0.2, -0.1, 1.0, 0.0, 0.0, 0.0]  # on the reference everywhere
    for k in range(SIGN_SAMPLES):
        m_above, m_below = list(base), list(base)
        m_above[axis] = ref_angle + OFFSET_RAD
        m_below[axis] = ref_angle - OFFSET_RAD
        u_above = above.update(k * PERIOD_S, Attitude(*m_above), ref)
        u_below = below.update(k * PERIOD_S, Attitude(*m_below), ref)
        if k == 0:
            assert u_above[axis] == 0.0  # the integrated torque starts at zero
            continue
        assert u_above[axis] < -1e-4, f"sample {k}: {u_above}"
        np.testing.assert_allclose(u_below[axis], -u_above[axis], rtol=1e-12, atol=0)
        for other in set(range(3)) - {axis}:
            assert u_above[other] == 0.0 and u_below[other] == 0.0


@pytest.mark.parametrize("preset", ["paper", "robust"])
def test_yaw_error_is_wrapped(preset):
    """Reference -3.1 rad (= 2 pi - 3.1 = 3.183 rad), measured 3.1 rad: the short way the vehicle is
    2 pi - 6.2 = 0.083 rad *below* the reference, so the yaw torque is positive (an unwrapped error of
    +6.2 rad would give a negative one)."""
    ctrl = make_aismc(preset)
    ref = AttitudeReference(ZERO_REF, ZERO_REF, AxisReference(-3.1, 0.0, 0.0, 0.0))
    for k in range(SIGN_SAMPLES):
        u = ctrl.update(k * PERIOD_S, measured(2, 3.1), ref)
    assert u.yaw > 1e-4
    assert ctrl.telemetry()["sigma_yaw"] < 0.0


# --------------------------------------------------------------------------------------------------
# (2) The printed law diverges, the corrected one tracks


def test_printed_law_diverges_within_5_s():
    """Preset ``printed`` on the nominal closed loop: |roll| or |pitch| exceeds 1 rad within 5 s."""
    result = closed_loop(make_aismc("printed"), uniform_times(5.0))
    assert result.diverged, f"max tilt {result.max_tilt_rad:.3g} rad after 5 s"
    assert result.t_s[-1] <= 5.0


@pytest.mark.parametrize("preset", ["paper", "robust"])
def test_corrected_law_tracks_roll_step(preset):
    """Same loop, corrected law: RMS roll error < 5 mrad over 10 s, pitch and yaw stay below 1 mrad."""
    result = closed_loop(make_aismc(preset), uniform_times(10.0))
    assert not result.diverged
    assert result.roll_error_rms_rad < TRACKING_RMS_RAD
    assert np.max(np.abs(result.state[:, 1:3])) < 1e-3


# --------------------------------------------------------------------------------------------------
# (3) Irregular sample times

IRREGULAR_DURATION_S = 10.0
JUMP_AT_S = 5.0  # where the timestamp jumps
JUMP_S = 10.0  # by how much (>> max_dt_s = 0.1 s)


def sample_schedule(kind: str, seed: int = 1) -> tuple[list[float], list[float]]:
    """(sim times, controller timestamps) for one impairment.

    ``jitter``: periods uniform in [0.005, 0.015] s. ``dropped``: every 20th gap is 5 periods long
    (the plant runs on with the torque held). ``repeated``: every 7th sample arrives twice (same
    timestamp, no time passes). ``huge_gap``: from JUMP_AT_S on, the controller's timestamps are
    JUMP_S ahead of simulated time (one 10 s gap between two consecutive samples). ``all``: all four.
    """
    rng = np.random.default_rng(seed)
    jitter = kind in ("jitter", "all")
    drop = kind in ("dropped", "all")
    repeat = kind in ("repeated", "all")
    jump = kind in ("huge_gap", "all")
    sim = [0.0]
    k = 0
    while sim[-1] < IRREGULAR_DURATION_S:
        k += 1
        if repeat and k % 7 == 0:
            sim.append(sim[-1])
            continue
        period = rng.uniform(0.005, 0.015) if jitter else PERIOD_S
        if drop and k % 20 == 0:
            period *= 5
        sim.append(sim[-1] + period)
    ctrl = [t + JUMP_S if jump and t >= JUMP_AT_S else t for t in sim]
    return sim, ctrl


@pytest.mark.parametrize("kind", ["jitter", "dropped", "repeated", "huge_gap", "all"])
@pytest.mark.parametrize("preset", ["paper", "robust"])
def test_irregular_samples_keep_loop_bounded_and_tracking(preset, kind):
    """Under each sample-time impairment the loop stays bounded (|roll|, |pitch| < 0.2 rad) and tracks
    (RMS roll error < 5 mrad over 10 s)."""
    sim, ctrl_t = sample_schedule(kind)
    result = closed_loop(make_aismc(preset), sim, ctrl_t)
    assert not result.diverged
    assert result.max_tilt_rad < BOUND_RAD
    assert result.roll_error_rms_rad < TRACKING_RMS_RAD


def _varied_measurement(k: int) -> Attitude:
    """A deterministic, non-trivial measurement sequence (rad, rad/s)."""
    return Attitude(0.05 * math.sin(0.3 * k), -0.04 * math.cos(0.2 * k), 0.03 * math.sin(0.1 * k),
                    0.2 * math.cos(0.3 * k), -0.1 * math.sin(0.25 * k), 0.05 * math.cos(0.15 * k))


@pytest.mark.parametrize("repeat_dt_s", [0.0, -0.003], ids=["same_t", "out_of_order"])
@pytest.mark.parametrize("preset", ["paper", "robust"])
def test_repeated_sample_returns_identical_torque_and_changes_no_state(preset, repeat_dt_s):
    """A sample with dt <= 0 (even with a different measurement) returns the previous torque object
    unchanged, leaves the telemetry unchanged, and the later outputs equal those of a twin controller
    that never saw it, bit for bit."""
    ctrl, twin = make_aismc(preset), make_aismc(preset)
    for k in range(30):
        t = k * PERIOD_S
        u = ctrl.update(t, _varied_measurement(k), LEVEL_REF)
        assert twin.update(t, _varied_measurement(k), LEVEL_REF) == u
        if k in (10, 20):
            before = ctrl.telemetry()
            again = ctrl.update(t + repeat_dt_s, _varied_measurement(k + 100), LEVEL_REF)
            assert again is u
            assert ctrl.telemetry() == before


@pytest.mark.parametrize("preset", ["paper", "robust"])
def test_gap_longer_than_max_dt_is_integrated_as_max_dt(preset):
    """After a 10 s gap the controller is in exactly the state it reaches after a gap of max_dt_s
    (outputs and telemetry equal for the next 20 samples); a gap of max_dt_s / 2 gives another state.

    Times, period and max_dt_s are dyadic (1/128 s, 1/8 s) so every dt is exact and the runs can be
    compared bit for bit."""
    period, max_dt = 2.0**-7, 0.125
    runs = {}
    for gap in (10.0, max_dt, 0.5 * max_dt):
        ctrl = make_aismc(preset, max_dt_s=max_dt)
        outputs = []
        for k in range(40):
            t = k * period + (gap - period if k >= 20 else 0.0)  # the gap sits between samples 19 and 20
            outputs.append((ctrl.update(t, _varied_measurement(k), LEVEL_REF), ctrl.telemetry()))
        runs[gap] = outputs
    assert runs[10.0] == runs[max_dt]
    assert runs[10.0][:20] == runs[0.5 * max_dt][:20]
    assert all(a != b for a, b in zip(runs[10.0][20:], runs[0.5 * max_dt][20:]))


# --------------------------------------------------------------------------------------------------
# (4) Anti-windup

AW_SAMPLES = 10  # samples before the saturated one (|sigma| exceeds the robust dead zone by then)
AW_MEAS = Attitude(0.3, -0.25, 0.2, 0.0, 0.0, 0.0)


def _saturate_roll_once(preset: str, **overrides: object):
    """Two controllers with the same history; at sample AW_SAMPLES one is told roll saturated at half
    the requested torque. Returns (saturated ctrl, twin, torque requested, telemetry before and after
    that sample's update, applied roll torque)."""
    sat, twin = make_aismc(preset, **overrides), make_aismc(preset, **overrides)
    for k in range(AW_SAMPLES):
        for c in (sat, twin):
            c.applied(c.update(k * PERIOD_S, AW_MEAS, LEVEL_REF), (False, False, False))
    tel_before = sat.telemetry()
    u = sat.update(AW_SAMPLES * PERIOD_S, AW_MEAS, LEVEL_REF)
    assert twin.update(AW_SAMPLES * PERIOD_S, AW_MEAS, LEVEL_REF) == u
    tel_after = sat.telemetry()
    applied_roll = 0.5 * u.roll
    sat.applied(Torque(applied_roll, u.pitch, u.yaw), (True, False, False))
    twin.applied(u, (False, False, False))
    return sat, twin, u, tel_before, tel_after, applied_roll


@pytest.mark.parametrize("preset", ["paper", "robust"])
def test_saturation_resets_integrated_torque_on_roll_only(preset):
    """After applied(..., saturated=(True, False, False)) the roll integrated torque is the applied
    value: a repeated sample returns it, and the next output differs from the unsaturated twin's by
    exactly exp(-a dt) (applied - requested) on roll (to 1e-15 N m) and not at all on pitch and yaw."""
    sat, twin, u, _, _, applied_roll = _saturate_roll_once(preset)
    assert abs(u.roll) > 1e-3  # precondition: a torque worth saturating
    assert sat.update(AW_SAMPLES * PERIOD_S, AW_MEAS, LEVEL_REF) == Torque(applied_roll, u.pitch, u.yaw)
    t_next = (AW_SAMPLES + 1) * PERIOD_S
    u_sat = sat.update(t_next, AW_MEAS, LEVEL_REF)
    u_twin = twin.update(t_next, AW_MEAS, LEVEL_REF)
    a = PRESETS[preset]["lambda1"][0] + PRESETS[preset]["c"][0]
    np.testing.assert_allclose(u_sat.roll - u_twin.roll, math.exp(-a * PERIOD_S) * (applied_roll - u.roll),
                               rtol=0, atol=1e-15)
    assert (u_sat.pitch, u_sat.yaw) == (u_twin.pitch, u_twin.yaw)


@pytest.mark.parametrize("preset", ["paper", "robust"])
def test_saturation_undoes_that_steps_adaptation_on_roll_only(preset):
    """The saturated sample's increment of Theta_hat_0..4 is undone on roll (to 1e-14 relative); pitch
    and yaw keep theirs exactly."""
    sat, _, _, tel_before, tel_after, _ = _saturate_roll_once(preset)
    assert thetas(tel_after, "roll") != thetas(tel_before, "roll")  # precondition: the step adapted
    tel = sat.telemetry()
    np.testing.assert_allclose(thetas(tel, "roll"), thetas(tel_before, "roll"), rtol=1e-14, atol=0)
    for axis in ("pitch", "yaw"):
        assert thetas(tel, axis) == thetas(tel_after, axis)


def test_saturation_freezes_roll_adaptation_for_the_next_step():
    """Preset ``paper`` (no leakage, no dead zone): the sample after a saturated one leaves the roll
    estimates where the undo put them while the twin's move; the sample after that adapts again."""
    sat, twin, _, tel_before, _, _ = _saturate_roll_once("paper")
    t1 = (AW_SAMPLES + 1) * PERIOD_S
    sat.update(t1, AW_MEAS, LEVEL_REF)
    twin.update(t1, AW_MEAS, LEVEL_REF)
    np.testing.assert_allclose(thetas(sat.telemetry(), "roll"), thetas(tel_before, "roll"), rtol=1e-14, atol=0)
    assert thetas(twin.telemetry(), "roll") != thetas(tel_before, "roll")
    frozen = thetas(sat.telemetry(), "roll")
    sat.update(t1 + PERIOD_S, AW_MEAS, LEVEL_REF)
    assert thetas(sat.telemetry(), "roll") != frozen


def test_saturation_undo_restores_estimates_clipped_by_projection():
    """Theta_hat_1..4 pinned at their upper bound (theta_max = theta_init): the step's increase is
    clipped by the projection, so the undo must leave them at the bound, i.e. the pre-step value
    (regression: undoing the unclipped increment left them below the bound, even below theta_min)."""
    bounds = {"theta_min": [0.0] * 5, "theta_max": [1.0] + [PRESETS["paper"]["theta_init"][1]] * 4}
    sat, _, _, tel_before, _, _ = _saturate_roll_once("paper", **bounds)
    np.testing.assert_allclose(thetas(sat.telemetry(), "roll"), thetas(tel_before, "roll"), rtol=1e-14, atol=0)


# --------------------------------------------------------------------------------------------------
# (5) Exact discretisation of u

EXACT_MEAS = Attitude(2.0, -1.2, 1.8, 0.0, 0.0, 0.0)  # large errors: sigma keeps its sign and |sigma| > eps


def _dt_pattern(kind: str) -> list[float]:
    rng = np.random.default_rng(7)
    if kind == "uniform":
        return [PERIOD_S] * 200
    if kind == "jitter":
        return rng.uniform(0.005, 0.015, 200).tolist()
    if kind == "log_uniform":  # 10 us .. 90 ms
        return (10 ** rng.uniform(-5, math.log10(0.09), 200)).tolist()
    if kind == "with_gaps":  # gaps beyond max_dt_s are integrated as max_dt_s
        dts = rng.uniform(0.005, 0.015, 100).tolist()
        dts[30], dts[60] = 0.3, 12.0
        return dts
    raise ValueError(kind)


@pytest.mark.parametrize("pattern", ["uniform", "jitter", "log_uniform", "with_gaps"])
@pytest.mark.parametrize("preset", ["paper", "robust"])
def test_u_follows_exact_first_order_response(preset, pattern):
    """With no adaptation (gamma = 0) and a switching term of constant sign, v is constant and u at
    every sample equals (v/a)(1 - exp(-a tau)), tau the elapsed time (gaps clamped to max_dt_s),
    to 1e-12 N m, for any sequence of steps."""
    g = PRESETS[preset]
    # Explicit numbers win over the robust preset's 'auto' ones (a layer this thin keeps sigma outside it).
    ctrl = make_aismc(preset, gamma=[0.0] * 5, boundary_layer=[0.5] * 3, theta_init=[0.1] + [1e-4] * 4)
    max_dt = g["max_dt_s"]
    th = ctrl.axis_params[0].theta_init
    t, tau = 0.0, 0.0
    dts = [0.0] + _dt_pattern(pattern)
    for dt in dts:
        t += dt
        tau += min(dt, max_dt)
        u = ctrl.update(t, EXACT_MEAS, LEVEL_REF)
        tel = ctrl.telemetry()
        for i, axis in enumerate(AXES):
            l1, l2, c, K = g["lambda1"][i], g["lambda2"][i], g["c"][i], g["K"][i]
            a = l1 + c
            e = EXACT_MEAS[i]
            sign = math.copysign(1.0, e)
            # precondition: the switching term is saturated at sign(e) (sign, or sat beyond eps)
            assert sign * tel[f"sigma_{axis}"] > ctrl.axis_params[i].boundary_layer, (axis, t)
            v = th[0] * (-c * l2 * e) - (K + th[1] + th[2] + a * (th[3] + th[4])) * sign
            np.testing.assert_allclose(u[i], v / a * (1.0 - math.exp(-a * tau)), rtol=0, atol=1e-12)
    assert tau > 1.0  # the response has settled: the whole transient was checked


# --------------------------------------------------------------------------------------------------
# (6) Adaptation under sensor noise

NOISE = (1e-3, 1e-2)  # std dev of angle (rad) and body-rate (rad/s) noise
NOISE_DURATION_S = 20.0


def test_robust_estimates_stay_within_and_off_their_derived_bounds_under_noise():
    """Preset ``robust`` built for this noise, 20 s with sensor noise: every Theta_hat_j on every axis stays
    within its derived [theta_min_j, theta_max_j] at every sample, and none comes near an upper bound
    (within 10 % of it): noise alone must not drive the adaptation."""
    ctrl = make_aismc("robust", vehicle=paper_info(*NOISE))
    lo = np.array(ctrl.derived["theta_min"])  # (axis, j)
    hi = np.array(ctrl.derived["theta_max"])
    history = []
    result = closed_loop(ctrl, uniform_times(NOISE_DURATION_S), noise=NOISE,
                         on_sample=lambda c: history.append([thetas(c.telemetry(), ax) for ax in AXES]))
    assert not result.diverged
    th = np.array(history)  # (samples, axis, j)
    assert np.all(th >= lo) and np.all(th <= hi)
    assert np.all(th[:, :, 1:] < lo[:, 1:] + 0.1 * (hi[:, 1:] - lo[:, 1:]))


@pytest.mark.parametrize("jerk_rad_s3, bound", [(1000.0, "theta_min"), (-1000.0, "theta_max")])
def test_robust_projection_clips_theta0_at_each_bound(jerk_rad_s3, bound):
    """A large reference jerk with measured 0.1 rad above the reference drives Theta_hat_0 down
    (jerk > 0: beta sigma > 0) or up (jerk < 0); over 500 samples it reaches that (derived) bound and
    never passes it. (gamma given as numbers: the derived gamma_0 is slow by design.)"""
    ctrl = make_aismc("robust", gamma=[1e-3] * 5)
    lo, hi = ctrl.derived["theta_min"][0][0], ctrl.derived["theta_max"][0][0]
    ref = AttitudeReference(AxisReference(0.0, 0.0, 0.0, jerk_rad_s3), ZERO_REF, ZERO_REF)
    theta0 = []
    for k in range(500):
        ctrl.applied(ctrl.update(k * PERIOD_S, measured(0, 0.1), ref), (False, False, False))
        theta0.append(ctrl.telemetry()["theta0_roll"])
    assert min(theta0) >= lo and max(theta0) <= hi
    assert theta0[-1] == ctrl.derived[bound][0][0]


def test_paper_estimates_1_to_4_are_non_decreasing_under_noise():
    """Preset ``paper``, 20 s with sensor noise: Theta_hat_1..4 never decrease (on any axis) and do grow."""
    history = []
    result = closed_loop(make_aismc("paper"), uniform_times(NOISE_DURATION_S), noise=NOISE,
                         on_sample=lambda c: history.append([thetas(c.telemetry(), ax)[1:] for ax in AXES]))
    assert not result.diverged
    th = np.array(history)
    assert np.all(np.diff(th, axis=0) >= 0.0)
    assert np.all(th[-1] > th[0])


# --------------------------------------------------------------------------------------------------
# (7) Gains validation


def _paper_gains() -> AISMCGains:
    return gains_from_mapping("aismc", PRESETS["paper"])


BAD_GAINS = {
    "lambda1_length": ("lambda1", {"lambda1": (5.0, 5.0)}),
    "c_length": ("c", {"c": (100.0,) * 4}),
    "theta_init_length": ("theta_init", {"theta_init": (1e-4,) * 4}),
    "gamma_length": ("gamma", {"gamma": (1e-4,) * 6}),
    "theta_max_length": ("theta_max", {"theta_min": (0.0,) * 5, "theta_max": (1.0,) * 3}),
    "lambda2_negative": ("lambda2", {"lambda2": (1.0, -1.0, 1.0)}),
    "K_negative": ("K", {"K": (-1.0, 1.0, 1.0)}),
    "gamma_negative": ("gamma", {"gamma": (1e-4, 1e-4, -1e-4, 1e-4, 1e-4)}),
    "c_zero": ("c", {"c": (0.0, 100.0, 100.0)}),
    "lambda1_nan": ("lambda1", {"lambda1": (5.0, math.nan, 5.0)}),
    "boundary_layer_negative": ("boundary_layer", {"boundary_layer": (-0.5, 0.5, 0.5)}),
    "theta_max_negative": ("theta_max", {"theta_min": (0.0,) * 5, "theta_max": (1.0, 1.0, -1.0, 1.0, 1.0)}),
    "theta_min_above_max": ("theta_min", {"theta_min": (0.3,) * 5, "theta_max": (0.2,) * 5}),
    "theta_min_alone": ("theta_min", {"theta_min": (0.0,) * 5}),
    "switching_unknown": ("switching", {"switching": "tanh"}),
    "accel_estimate_unknown": ("accel_estimate", {"accel_estimate": "imu"}),
    "law_unknown": ("law", {"law": "original"}),
    "leakage_negative": ("leakage", {"leakage": -0.01}),
    "accel_filter_hz_zero": ("accel_filter_hz", {"accel_filter_hz": 0.0}),
    "max_dt_s_zero": ("max_dt_s", {"max_dt_s": 0.0}),
    "max_dt_s_inf": ("max_dt_s", {"max_dt_s": math.inf}),
}


@pytest.mark.parametrize("field, changes", BAD_GAINS.values(), ids=BAD_GAINS.keys())
def test_bad_gains_raise_value_error_naming_the_field(field, changes):
    """Each invalid value raises ValueError whose message starts with the field name."""
    with pytest.raises(ValueError, match=rf"^{field}\b"):
        dataclasses.replace(_paper_gains(), **changes)


# --------------------------------------------------------------------------------------------------
# (8) reset()

RESET_VARIANTS = {
    "paper": ("paper", {}),
    "robust": ("robust", {}),
    "printed": ("printed", {}),
    "robust_derivative": ("robust", {"accel_estimate": "derivative"}),
}


@pytest.mark.parametrize("preset, overrides", RESET_VARIANTS.values(), ids=RESET_VARIANTS.keys())
def test_reset_restores_initial_state_exactly(preset, overrides):
    """After 100 samples (one saturated) and reset(), the telemetry equals a fresh controller's and
    the same inputs give bit-identical outputs to the first pass."""
    ctrl = make_aismc(preset, **overrides)
    initial = ctrl.telemetry()

    def run() -> list[Torque]:
        outputs = []
        for k in range(100):
            u = ctrl.update(0.5 + k * PERIOD_S, _varied_measurement(k), LEVEL_REF)
            ctrl.applied(u, (k == 50, False, False))
            outputs.append(u)
        return outputs

    first = run()
    assert ctrl.telemetry() != initial  # precondition: the run moved the states
    ctrl.reset()
    assert ctrl.telemetry() == initial
    assert ctrl.telemetry() == make_aismc(preset, **overrides).telemetry()
    assert run() == first
