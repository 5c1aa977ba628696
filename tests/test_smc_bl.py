"""Tests for controller.smc_bl: the gains file is the stated derivation from the vehicle, the law is
linear inside the layer and K sign(s) outside, and a constant disturbance up to the design bound leaves
at most the stated steady error."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from aismc_sitl import run_scenario
from controller.authority import loss_torque, max_single_rotor_loss, torque_authority
from controller.mixer import Mixer
from controller.registry import gains_from_mapping
from controller.smc_bl import SMCBL
from controller.types import Attitude, AttitudeReference, AxisReference
from sitl.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
S1 = ROOT / "scenarios" / "paper" / "scenario1-nominal.yaml"
GAINS = yaml.safe_load((ROOT / "scenarios" / "gains" / "smc_bl.yaml").read_text())["presets"]["paper"]
SCENARIO2_DISTURBANCE_NM = 0.065  # 0.06 + 0.005 sin(4 t), its bound
ETA_RAD_S2 = 1.0
DT_S = 0.01
ZERO = AxisReference(0.0, 0.0, 0.0, 0.0)
LEVEL = AttitudeReference(ZERO, ZERO, ZERO)


def design():
    """D, K and phi per axis recomputed from the vehicle file (the derivation of smc_bl.yaml)."""
    v = load_scenario(S1).vehicle
    mixer = Mixer(v.arm_length_m, v.thrust_coeff_n_per_rpm2, v.drag_coeff_nm_per_rpm2, v.rotor_min_rpm, v.rotor_max_rpm)
    tau = torque_authority(mixer, v.hover_thrust_n)
    loss = max_single_rotor_loss(mixer, v.hover_thrust_n, 1)
    d = [t + SCENARIO2_DISTURBANCE_NM for t in loss_torque(mixer, v.hover_thrust_n, loss)]
    k = [min(d[i] + ETA_RAD_S2 * v.inertia[i], tau[i]) for i in range(3)]
    phi = [2.0 * k[i] * DT_S / v.inertia[i] for i in range(3)]
    return v, d, k, phi


def test_gains_file_is_the_derivation():
    _, _, k, phi = design()
    np.testing.assert_allclose(GAINS["K"], k, rtol=2e-3)
    np.testing.assert_allclose(GAINS["phi"], phi, rtol=2e-3)


def test_switching_is_linear_inside_the_layer_and_k_outside():
    v = load_scenario(S1).vehicle
    ctrl = SMCBL(gains_from_mapping("smc_bl", GAINS), v.inertia)
    c, k, phi, j = GAINS["C"][0], GAINS["K"][0], GAINS["phi"][0], v.inertia[0]
    e = 0.25 * phi / c  # s = C e, a quarter of the layer
    u = ctrl.update(0.0, Attitude(-e, 0, 0, 0, 0, 0), LEVEL)
    assert u.roll == pytest.approx(k * c * e / phi, rel=1e-12)
    ctrl.reset()
    u = ctrl.update(0.0, Attitude(-10 * phi / c, 0, 0, 0, 0, 0), LEVEL)
    assert u.roll == pytest.approx(k, rel=1e-12)
    ctrl.reset()
    u = ctrl.update(0.0, Attitude(0, 0, 0, -1.0, 0, 0), LEVEL)  # e_dot = 1: s = 1 outside; J C e_dot added
    assert u.roll == pytest.approx(j * c * 1.0 + k, rel=1e-12)


@pytest.mark.parametrize("axis", ["roll", "yaw"])
def test_constant_disturbance_at_the_bound_leaves_at_most_the_stated_error(axis):
    """A constant torque of 0.9 D on one axis from 1 s: after 10 s the error is within phi D / (K C)."""
    _, d, k, phi = design()
    i = ("roll", "pitch", "yaw").index(axis)
    r = run_scenario(S1, controller="smc_bl", overrides={
        "duration_s": 12.0, "reference": {}, f"disturbance.{axis}.steps": [{"t_s": 1.0, "torque_nm": 0.9 * d[i]}]})
    assert r.summary["status"] == "completed"
    err = np.abs(r.data[axis] - r.data[f"{axis}_ref"])[r.data["t"] > 11.0]
    assert err.max() <= phi[i] * d[i] / (k[i] * GAINS["C"][i])
