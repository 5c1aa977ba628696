"""Live tuning: gains as parameters, set_gains keeping the states (mavlink_bridge.tuning)."""

from __future__ import annotations

import math

import pytest

from controller.types import Attitude
from mavlink_bridge.tuning import GainTuner, gain_param_names
from sitl.runner import build_control_stack, resolve_spec

SCENARIO = "scenarios/examples/quick.yaml"


def stack(name="aismc"):
    return build_control_stack(resolve_spec(SCENARIO, name, None, None))


def run(st, t0, n, tuner_at=None):
    """Step ``st`` over ``n`` samples of a slow oscillation; ``tuner_at(k)`` is called before sample k."""
    out = []
    for k in range(n):
        if tuner_at is not None:
            tuner_at(k)
        t = t0 + k * 0.01
        meas = Attitude(0.05 * math.sin(t), -0.03 * math.cos(2 * t), 0.1 * math.sin(0.5 * t), 0.05, -0.02, 0.01)
        out.append(st.step(t, meas).torque)
    return out


@pytest.mark.parametrize("name, count, first", [("aismc", 32, "AISMC_LAM1_R"), ("pid", 13, "PID_KP_R"),
                                                ("smc", 9, "SMC_C_R"), ("px4", 28, "PX4_ANG_P_R"),
                                                ("smc_bl", 9, "SMCBL_C_R"), ("stsmc", 10, "STSMC_C_R")])
def test_every_numeric_gain_is_a_parameter_of_at_most_16_characters(name, count, first):
    names = gain_param_names(stack(name).controller.gains)
    assert len(names) == count == len(set(names)) and names[0] == first
    assert all(len(n) <= 16 for n in names)


def test_setting_a_gain_takes_effect_from_the_next_sample_and_keeps_the_estimates():
    a, b = stack(), stack()
    tuner = GainTuner(b.controller)
    params = {p.name: p for p in tuner.params()}
    before = None

    def retune(k):
        nonlocal before
        if k == 100:
            before = b.controller.telemetry()
            assert params["AISMC_K_R"].apply(2.5) == 2.5
            assert b.controller.telemetry() == before  # sigma, s and the Theta estimates carry over

    ta = run(a, 0.0, 200)
    tb = run(b, 0.0, 200, retune)
    assert ta[:100] == tb[:100] and ta[100:] != tb[100:]
    assert b.controller.gains.K == (2.5, 1.0, 1.0)
    record = tuner.record([{"param": "AISMC_K_R"}])
    assert record["initial"]["K"] == [1.0, 1.0, 1.0] and record["final"]["K"] == [2.5, 1.0, 1.0]


def test_the_same_gains_again_change_nothing_bit_for_bit():
    a, b = stack(), stack()
    tuner = GainTuner(b.controller)
    k_r = next(p for p in tuner.params() if p.name == "AISMC_K_R")
    assert run(a, 0.0, 150) == run(b, 0.0, 150, lambda k: k_r.apply(1.0) if k == 70 else None)


def test_a_value_the_gains_file_would_refuse_is_refused_and_nothing_changes():
    st = stack("pid")
    kp = next(p for p in GainTuner(st.controller).params() if p.name == "PID_KP_Y")
    old = st.controller.gains
    with pytest.raises(ValueError, match="PID_KP_Y: kp"):
        kp.apply(-1.0)
    with pytest.raises(ValueError, match="finite"):
        kp.apply(math.inf)
    assert st.controller.gains is old
