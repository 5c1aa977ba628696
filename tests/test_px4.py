"""Tests for controller.px4: PX4's cascade with exact values (angle P, rate limit, feed-forward, rate P,
output limit, integrator with its limit, i_factor and directional anti-windup, yaw torque filter), the
normalised-torque scaling, and the loop on paper scenario 1."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from aismc_sitl import run_scenario
from controller.authority import vehicle_info
from controller.mixer import Mixer
from controller.px4 import PX4
from controller.registry import gains_from_mapping
from controller.types import Attitude, AttitudeReference, AxisReference, Torque

GAINS = yaml.safe_load((Path(__file__).resolve().parents[1] / "scenarios" / "gains" / "px4.yaml").read_text())
PAPER = GAINS["presets"]["paper"]
VEHICLE = vehicle_info(Mixer(0.243, 2.02e-7, 4.18e-9, 0.0, 8000.0), 1.590 * 9.81, 0.0, 0.0, 0.01)
TAU = VEHICLE.px4_unit_torque_nm  # one unit of PX4's normalised torque, N m
ZERO = AxisReference(0.0, 0.0, 0.0, 0.0)
LEVEL = AttitudeReference(ZERO, ZERO, ZERO)


def make(**overrides: object) -> PX4:
    return PX4(gains_from_mapping("px4", {**PAPER, **overrides}), vehicle=VEHICLE)


def test_gains_are_px4_defaults():
    """The preset is PX4's defaults (v1.14 parameter files), not a tuning."""
    assert PAPER["angle_p"] == [6.5, 6.5, 2.8] and PAPER["rate_p"] == [0.15, 0.15, 0.2]
    assert PAPER["rate_i"] == [0.2, 0.2, 0.1] and PAPER["rate_d"] == [0.003, 0.003, 0.0]
    assert PAPER["int_lim"] == [0.3, 0.3, 0.3] and PAPER["rate_max_deg_s"] == [220.0, 220.0, 200.0]


def test_rate_p_is_a_fraction_of_the_px4_unit_torque():
    """Level, a roll rate of -1 rad/s: rate error +1 rad/s gives MC_ROLLRATE_P units of PX4's roll torque."""
    u = make(yaw_torque_cutoff_hz=0.0).update(0.0, Attitude(0, 0, 0, -1.0, 0, 0), LEVEL)
    assert u.roll == pytest.approx(0.15 * TAU[0], rel=1e-12) and u.pitch == 0.0 and u.yaw == 0.0


def test_angle_p_feeds_the_rate_loop_and_the_reference_rate_is_fed_forward():
    ctrl = make()
    ref = AttitudeReference(AxisReference(0.01, 0.2, 0.0, 0.0), ZERO, ZERO)
    u = ctrl.update(0.0, Attitude(0, 0, 0, 0, 0, 0), ref)
    assert ctrl.telemetry()["rate_sp_p"] == pytest.approx(6.5 * 0.01 + 0.2, rel=1e-12)
    assert u.roll == pytest.approx(0.15 * (6.5 * 0.01 + 0.2) * TAU[0], rel=1e-12)


def test_rate_setpoint_and_output_are_limited():
    ctrl = make()
    u = ctrl.update(0.0, Attitude(-1.0, 0, 0, -10.0, 0, 0), LEVEL)
    assert ctrl.telemetry()["rate_sp_p"] == pytest.approx(math.radians(220.0), rel=1e-12)
    assert u.roll == TAU[0]  # 0.15 * (3.84 + 10) > 1: clamped to one unit


def test_integral_follows_px4_with_i_factor_and_limit():
    """A constant rate error of 0.1 rad/s: after n steps of 0.01 s the integral is
    n * I * 0.1 * 0.01 * i_factor, i_factor = 1 - (0.1 / 400 deg/s)^2; it stops at MC_RR_INT_LIM."""
    ctrl = make()
    meas = Attitude(0, 0, 0, -0.1, 0, 0)
    i_factor = 1.0 - (0.1 / math.radians(400.0)) ** 2
    for k in range(11):
        u = ctrl.update(0.01 * k, meas, LEVEL)
        ctrl.applied(u, (False, False, False))
    assert ctrl.integral[0] == pytest.approx(10 * 0.2 * 0.1 * 0.01 * i_factor, rel=1e-12)
    for k in range(11, 3000):
        ctrl.update(0.01 * k, meas, LEVEL)
    assert ctrl.integral[0] == 0.3


def test_no_integration_at_the_attenuation_rate():
    ctrl = make()
    meas = Attitude(0, 0, 0, -math.radians(400.0), 0, 0)
    for k in range(5):
        ctrl.update(0.01 * k, meas, LEVEL)
    assert ctrl.integral[0] == pytest.approx(0.0, abs=1e-15)


def test_anti_windup_stops_the_integral_only_in_the_saturated_direction():
    """After a positive saturation of roll, a positive rate error leaves the integral alone while a
    negative one still integrates (PX4's RateControl::updateIntegral)."""
    ctrl = make()
    u = ctrl.update(0.0, Attitude(0, 0, 0, -0.1, 0, 0), LEVEL)
    ctrl.applied(Torque(0.5 * u.roll, 0.0, 0.0), (True, False, False))  # less than asked: positive
    ctrl.update(0.01, Attitude(0, 0, 0, -0.1, 0, 0), LEVEL)
    assert ctrl.integral[0] == 0.0
    ctrl.update(0.02, Attitude(0, 0, 0, 0.1, 0, 0), LEVEL)
    assert ctrl.integral[0] < 0.0


def test_yaw_torque_is_low_passed_at_mc_yaw_tq_cutoff():
    """A yaw rate error step: the yaw torque rises as a first-order lag of 2 Hz (MC_YAW_TQ_CUTOFF)."""
    ctrl = make(rate_i=[0.0, 0.0, 0.0])
    meas = Attitude(0, 0, 0, 0, 0, -0.5)
    target = 0.2 * 0.5 * TAU[2]
    ctrl.update(0.0, meas, LEVEL)
    k = 1.0 - math.exp(-2.0 * math.pi * 2.0 * 0.01)
    expected = target
    for n in range(1, 20):
        u = ctrl.update(0.01 * n, meas, LEVEL)
        expected = expected + k * (target - expected)
    assert u.yaw == pytest.approx(expected, rel=1e-12)


def test_tracks_paper_scenario_1():
    r = run_scenario("scenarios/paper/scenario1-nominal.yaml", controller="px4")
    assert r.summary["status"] == "completed"
    assert r.summary["axes"]["roll"]["rms_error"] < 0.02 and r.summary["axes"]["pitch"]["rms_error"] < 0.02


# --- the scaled preset: PX4's x500 rate-loop dynamics carried to this vehicle -------------------------

SCALED = GAINS["presets"]["scaled"]
INERTIA = (0.1065, 0.1105, 0.140)


def test_scaled_preset_is_the_defaults_with_the_x500_as_reference():
    """Same numbers as ``paper`` (PX4's defaults): only the airframe they refer to differs."""
    assert {k: v for k, v in SCALED.items() if k != "reference_airframe"} == \
        {k: v for k, v in PAPER.items() if k != "reference_airframe"}
    assert SCALED["reference_airframe"] == "x500" and PAPER["reference_airframe"] == "none"


def test_x500_unit_torque_is_the_small_signal_torque_of_one_unit_at_hover():
    """Independent path: rotor speeds from gz's linear command map, torque from the motor model, a
    central difference of +-1e-4 units of roll and yaw command around hover."""
    from controller.px4_scaling import X500, reference_unit_torque

    x = X500
    w_h = math.sqrt(x.mass_kg * x.gravity_m_s2 / (4 * x.motor_constant_n_per_rad2_s2))
    c_h = (w_h - x.rotor_min_rad_s) / (x.rotor_max_rad_s - x.rotor_min_rad_s)

    def torque(roll_u: float, yaw_u: float) -> tuple[float, float]:
        # quad-X, rotors at (+-a, +-a); roll moves each command by +-u/sqrt(2), yaw by +-u (normalised).
        signs_roll, signs_yaw = (1, -1, 1, -1), (1, 1, -1, -1)
        tr = ty = 0.0
        for sr, sy in zip(signs_roll, signs_yaw):
            c = c_h + sr * roll_u / math.sqrt(2) + sy * yaw_u
            w = x.rotor_min_rad_s + c * (x.rotor_max_rad_s - x.rotor_min_rad_s)
            f = x.motor_constant_n_per_rad2_s2 * w * w
            tr += sr * f * x.arm_xy_m
            ty += sy * x.moment_constant_m * f
        return tr, ty

    h = 1e-4
    d_roll = (torque(h, 0)[0] - torque(-h, 0)[0]) / (2 * h)
    d_yaw = (torque(0, h)[1] - torque(0, -h)[1]) / (2 * h)
    unit = reference_unit_torque(X500)
    assert unit[0] == unit[1] == pytest.approx(d_roll, rel=1e-9) and unit[2] == pytest.approx(d_yaw, rel=1e-9)
    assert unit == pytest.approx((5.501, 5.501, 0.7154), abs=1e-3)


def test_rate_gain_scale_keeps_the_x500_rate_loop_per_inertia():
    """scale * rate_x * unit / J on Table I's vehicle equals rate_x * unit_x500 / J_x500, axis by axis."""
    from controller.px4_scaling import X500, rate_gain_scale, reference_rate_plant

    scale = rate_gain_scale(X500, TAU, INERTIA)
    plant = reference_rate_plant(X500)
    for i in range(3):
        assert scale[i] * TAU[i] / INERTIA[i] == pytest.approx(plant[i], rel=1e-12)
    # PX4's default rate poles on the x500 (rate_p * unit / J): 38 rad/s roll/pitch, 3.6 rad/s yaw.
    assert 0.15 * plant[0] == pytest.approx(38.09, abs=0.01) and 0.2 * plant[2] == pytest.approx(3.577, abs=1e-3)
    assert scale == pytest.approx((4.304, 4.465, 2.340), abs=1e-3)
    with pytest.raises(ValueError, match=r"^inertia_kg_m2: expected 3 positive numbers"):
        rate_gain_scale(X500, TAU, (0.1, 0.0, 0.1))


def test_scaled_controller_runs_the_scaled_rate_gains_and_records_them():
    """Level, a rate of -1 rad/s on every axis: the output is scale * MC_*RATE_P units; angle P unscaled."""
    from controller.px4_scaling import X500, rate_gain_scale

    ctrl = PX4(gains_from_mapping("px4", {**SCALED, "yaw_torque_cutoff_hz": 0.0}), INERTIA, vehicle=VEHICLE)
    scale = rate_gain_scale(X500, TAU, INERTIA)
    u = ctrl.update(0.0, Attitude(0, 0, 0, -1.0, -1.0, -1.0), LEVEL)
    assert tuple(u) == pytest.approx(tuple(min(1.0, p * s) * t for p, s, t in zip((0.15, 0.15, 0.2), scale, TAU)),
                                     rel=1e-12)
    assert ctrl.gains.rate_p == (0.15, 0.15, 0.2)  # what was given stays (live tuning sets x500 values)
    assert ctrl.derived["rate_scale"] == scale and ctrl.derived["rate_i"] == pytest.approx(
        tuple(i * s for i, s in zip((0.2, 0.2, 0.1), scale)), rel=1e-12)
    ref = AttitudeReference(AxisReference(0.01, 0.0, 0.0, 0.0), ZERO, ZERO)
    ctrl.update(0.01, Attitude(0, 0, 0, 0, 0, 0), ref)
    assert ctrl.telemetry()["rate_sp_p"] == pytest.approx(6.5 * 0.01, rel=1e-12)


def test_scaling_needs_the_inertia_and_a_known_airframe():
    with pytest.raises(ValueError, match=r"^reference_airframe: scaling PX4's gains needs the nominal inertia"):
        PX4(gains_from_mapping("px4", SCALED), vehicle=VEHICLE)
    with pytest.raises(ValueError, match=r"^reference_airframe: expected one of \['none', 'x500'\], got 'f450'"):
        gains_from_mapping("px4", {**SCALED, "reference_airframe": "f450"})


def test_a_scaled_run_records_what_was_derived():
    r = run_scenario("scenarios/paper/scenario1-nominal.yaml", controller="px4:scaled", overrides={"duration_s": 1.0})
    assert r.summary["controller_derived"]["rate_scale"] == pytest.approx([4.304, 4.465, 2.340], abs=1e-3)
