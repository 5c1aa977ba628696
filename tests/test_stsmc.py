"""Tests for controller.stsmc: the gains meet Levant's sufficient condition for the stated disturbance
derivative bound, the implicit step solves its equation, the loop has no numerical chattering, and a
constant disturbance leaves the stated O(h) error."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from aismc_sitl import run_scenario
from controller.authority import loss_torque, max_single_rotor_loss
from controller.mixer import Mixer
from controller.registry import gains_from_mapping
from controller.stsmc import STSMC, sufficient_k1
from sitl.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
S1 = ROOT / "scenarios" / "paper" / "scenario1-nominal.yaml"
GAINS = yaml.safe_load((ROOT / "scenarios" / "gains" / "stsmc.yaml").read_text())["presets"]["paper"]
SCENARIO2_DISTURBANCE_NM = 0.065
RAMP_S = 0.5
G_MIN, G_MAX = 0.7, 1.3


def lipschitz_bounds():
    v = load_scenario(S1).vehicle
    mixer = Mixer(v.arm_length_m, v.thrust_coeff_n_per_rpm2, v.drag_coeff_nm_per_rpm2, v.rotor_min_rpm, v.rotor_max_rpm)
    loss = max_single_rotor_loss(mixer, v.hover_thrust_n, 1)
    d = [t + SCENARIO2_DISTURBANCE_NM for t in loss_torque(mixer, v.hover_thrust_n, loss)]
    return v, [d[i] / (v.inertia[i] * RAMP_S) for i in range(3)]


def test_gains_meet_levants_sufficient_condition():
    _, lip = lipschitz_bounds()
    for i in range(3):
        assert GAINS["k2"][i] > lip[i] / G_MIN
        assert GAINS["k2"][i] == pytest.approx(2 * lip[i] / G_MIN, rel=2e-3)
        assert GAINS["k1"][i] == pytest.approx(sufficient_k1(lip[i], GAINS["k2"][i], G_MIN, G_MAX), rel=2e-3)


def test_sufficient_k1_refuses_a_k2_below_the_bound():
    with pytest.raises(ValueError, match=r"k2=1.0 must exceed L / G_m"):
        sufficient_k1(1.0, 1.0, 0.7, 1.3)


@pytest.mark.parametrize("s, z", [(1e-4, 0.0), (0.5, 0.2), (-0.3, -1.0), (2e-3, 0.2)])
def test_implicit_step_solves_its_equation(s, z):
    """x + h k1 |x|^(1/2) sign(x) + h^2 k2 sign(x) = s - h z (sign(x) in [-1, 1] when x = 0), and
    w = k1 |x|^(1/2) sign(x) + z+ with z+ = z + h k2 sign(x)."""
    v = load_scenario(S1).vehicle
    ctrl = STSMC(gains_from_mapping("stsmc", GAINS), v.inertia)
    h, k1, k2 = 0.01, GAINS["k1"][0], GAINS["k2"][0]
    ctrl.z[0] = z
    w = ctrl._implicit(0, s, h)
    sg = (ctrl.z[0] - z) / (h * k2)
    assert -1.0 - 1e-12 <= sg <= 1.0 + 1e-12
    root = (w - ctrl.z[0]) / k1  # |x|^(1/2) sign(x)
    x = math.copysign(root * root, root)
    assert x + h * k1 * root + h * h * k2 * sg == pytest.approx(s - h * z, abs=1e-12)
    if x != 0.0:
        assert sg == math.copysign(1.0, x)


def test_no_numerical_chattering_on_paper_scenario_1():
    """Implicit steps: the torque's high-frequency RMS stays below 1 mN m on every axis (the explicit
    discretisation gives about 0.3 N m with the same gains)."""
    r = run_scenario(S1, controller="stsmc")
    assert r.summary["status"] == "completed"
    assert all(r.summary["axes"][a]["chattering"]["rms_hf"] < 1e-3 for a in ("roll", "pitch", "yaw"))


def test_constant_disturbance_leaves_the_stated_sampling_error():
    """A constant roll torque d from 1 s: the steady error is h d / (J C) (the docstring's price), within
    20 %."""
    v, _ = lipschitz_bounds()
    d = 0.5
    r = run_scenario(S1, controller="stsmc", overrides={
        "duration_s": 10.0, "reference": {}, "disturbance.roll.steps": [{"t_s": 1.0, "torque_nm": d}]})
    err = np.abs(r.data["roll"] - r.data["roll_ref"])[r.data["t"] > 8.0]
    expected = 0.01 * d / (v.inertia[0] * GAINS["C"][0])
    assert err.max() == pytest.approx(expected, rel=0.2)
