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
