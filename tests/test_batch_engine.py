"""The batched engine as a whole: every feature at once, chunking, batch rules and the sensor's noise.

The results of a vehicle must not depend on the other vehicles of its batch (how a study is chunked);
the sensor noise is the counter generator's, so the scalar form (:func:`sitl.batch.sensor.scalar_noise`)
replays it; and the fields a batch shares are errors naming the field when they differ.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from controller.types import Attitude
from sitl.batch import run_batch
from sitl.batch.plant import seeds_of
from sitl.batch.sensor import BatchSensor, scalar_noise
from sitl.runner import resolve_spec, run_inprocess
from sitl.spec import GustSpec, LossOfEffectiveness, SensorNoiseSpec, StuckRotor

ROOT = Path(__file__).resolve().parents[1]
S2 = ROOT / "scenarios" / "paper" / "scenario2-disturbance-uncertainty.yaml"
FORMS = ROOT / "scenarios" / "faults" / "forms-ramp-clear-drag.yaml"
LOSS = ROOT / "scenarios" / "link" / "bursts-gilbert.yaml"


def _mixed_specs(n: int) -> list:
    """Six different vehicles: noise, gusts, a stuck rotor, a bursty link, uncertainty, rotor lag."""
    base = resolve_spec(LOSS, "aismc:robust", None, None)
    base = dataclasses.replace(base, duration_s=4.0)
    out = []
    for i in range(n):
        s = dataclasses.replace(base, seed=100 + i)
        if i % 2:
            s = dataclasses.replace(s, sensor_noise=SensorNoiseSpec(angle_std_rad=0.002, rate_std_rad_s=0.01))
        if i % 3 == 1:
            s = dataclasses.replace(s, disturbance=dataclasses.replace(s.disturbance, gusts=GustSpec(rate_per_s=2.0)))
        if i % 3 == 2:
            s = dataclasses.replace(s, faults=(StuckRotor(rotor=2, t_s=2.0, speed_rpm=4000.0),))
        out.append(s)
    return out


def test_results_do_not_depend_on_how_the_vehicles_are_batched() -> None:
    specs = _mixed_specs(6)
    whole = run_batch(specs)
    parts = [run_batch(specs[:1]), run_batch(specs[1:4]), run_batch(specs[4:])]
    rows = [0, 0, 1, 2, 0, 1]
    which = [0, 1, 1, 1, 2, 2]
    for i in range(6):
        part = parts[which[i]]
        assert whole.summary_of(i) == part.summary_of(rows[i])
        for key in whole.link:
            assert whole.link[key][i] == part.link[key][rows[i]]


def test_gusts_a_stuck_rotor_and_rotor_lag_follow_the_scalar_plant() -> None:
    """No link, no noise: the batched plant's gusts, stuck rotor and rotor lag equal the in-process run's."""
    base = resolve_spec(S2, "aismc:robust", None, None)
    base = dataclasses.replace(base, duration_s=6.0)
    specs = [dataclasses.replace(base, disturbance=dataclasses.replace(base.disturbance, gusts=GustSpec(rate_per_s=3.0))),
             dataclasses.replace(base, faults=(StuckRotor(rotor=3, t_s=2.0, speed_rpm=4300.0),))]
    lag = dataclasses.replace(base.vehicle, motor_time_constant_s=0.02)
    lagged = [dataclasses.replace(s, vehicle=lag) for s in specs]
    batch = run_batch(specs, series=True)
    for _i, spec in enumerate(lagged):
        ref = run_inprocess(spec)
        s = run_batch([spec], series=True).series_of(0)
        for col in ("roll", "pitch", "yaw", "w1", "w3"):
            np.testing.assert_allclose(s[col], ref.data[col], rtol=1e-12, atol=1e-9, err_msg=f"lag {col}")
    for i, spec in enumerate(specs):
        ref = run_inprocess(spec)
        s = batch.series_of(i)
        for col in ("roll", "pitch", "yaw", "w1", "w3"):
            np.testing.assert_allclose(s[col], ref.data[col], rtol=1e-12, atol=1e-9, err_msg=col)


def _fault_form_specs() -> list:
    """Each fault form alone and together, several on one rotor, a stuck rotor that frees again."""
    base = dataclasses.replace(resolve_spec(FORMS, "aismc:robust", None, None), duration_s=12.0)
    forms = {
        "shipped": base.faults,
        "thrust apart": (LossOfEffectiveness(rotor=2, t_s=2.0, thrust_loss=0.4),),
        "drag apart": (LossOfEffectiveness(rotor=4, t_s=2.0, drag_loss=0.7),),
        "ramp": (LossOfEffectiveness(rotor=1, t_s=2.03, loss=0.5, ramp_s=1.337),),
        "clears": (LossOfEffectiveness(rotor=3, t_s=2.0, loss=0.6, end_s=6.005),),
        "ramp that clears mid-ramp": (LossOfEffectiveness(rotor=2, t_s=3.0, thrust_loss=0.5, drag_loss=0.2,
                                                          ramp_s=4.0, end_s=5.0),),
        "two on one rotor": (LossOfEffectiveness(rotor=1, t_s=2.0, thrust_loss=0.3, ramp_s=1.0, end_s=9.0),
                             LossOfEffectiveness(rotor=1, t_s=4.0, drag_loss=0.5, ramp_s=2.0)),
        "stuck that frees": (StuckRotor(rotor=2, t_s=3.0, speed_rpm=4200.0, end_s=5.5),
                             LossOfEffectiveness(rotor=2, t_s=4.0, loss=0.3, end_s=8.0)),
    }
    # the shipped checks are anchored at the shipped faults; the default verdict is kept
    base = dataclasses.replace(base, criteria=dataclasses.replace(base.criteria, checks=()))
    return [dataclasses.replace(base, name=name, faults=faults) for name, faults in forms.items()]


@pytest.mark.parametrize("lag", [None, 0.02], ids=["no lag", "rotor lag"])
def test_every_fault_form_follows_the_scalar_plant(lag: float | None) -> None:
    """Thrust and drag losses apart, a gradual onset, a fault that clears (also mid-ramp), several faults on
    one rotor, a stuck rotor that frees: one batch, each vehicle's series equal to its in-process run."""
    specs = _fault_form_specs()
    if lag is not None:
        specs = [dataclasses.replace(s, vehicle=dataclasses.replace(s.vehicle, motor_time_constant_s=lag))
                 for s in specs]
    batch = run_batch(specs, series=True)
    for i, spec in enumerate(specs):
        ref = run_inprocess(spec)
        s = batch.series_of(i)
        assert len(s["roll"]) == len(ref.data["roll"]), spec.name
        for col in ("roll", "pitch", "yaw", "p", "q", "r", "w1", "w2", "w3", "w4", "u_roll", "u_yaw"):
            np.testing.assert_allclose(s[col], ref.data[col], rtol=1e-12, atol=1e-9, err_msg=f"{spec.name} {col}")
        got, want = batch.summary_of(i)["axes"], ref.summary["axes"]
        for axis in want:
            for key in ("rms_u", "rms_error", "max_abs_error"):
                assert got[axis][key] == pytest.approx(want[axis][key], rel=1e-9, abs=1e-12), (spec.name, axis, key)


def test_sensor_noise_is_the_counter_generators_and_its_scalar_form_replays_it() -> None:
    spec = dataclasses.replace(resolve_spec(S2, "pid", None, None), seed=11,
                               sensor_noise=SensorNoiseSpec(angle_std_rad=0.01, rate_std_rad_s=0.02,
                                                            angle_bias_rad=(0.001, 0.0, 0.0)))
    sensor = BatchSensor([spec, spec])
    x = np.zeros((6, 2))
    for k in (0, 1, 500):
        m = sensor.measure(x, k)
        noise = scalar_noise(seeds_of(11)[1], k, 0.01, 0.02)
        expected = np.array(noise) + np.array([0.001, 0, 0, 0, 0, 0])
        np.testing.assert_array_equal(m[:, 0], m[:, 1])
        np.testing.assert_allclose(m[:, 0], expected, rtol=0, atol=1e-18)
    assert np.std(sensor.measure(np.zeros((6, 1)), 3)) > 0


def test_sensor_wraps_the_measured_yaw_like_the_scalar_sensor() -> None:
    from sitl.sensors import Sensor

    spec = resolve_spec(S2, "pid", None, None)
    sensor = BatchSensor([spec])
    scalar = Sensor(spec.sensor_noise, 0)
    for yaw in (-7.0, -np.pi, np.pi, 3.5, 12.0, 1e6):
        x = np.array([[0.0], [0.0], [yaw], [0.0], [0.0], [0.0]])
        assert sensor.measure(x, 0)[2, 0] == scalar.measure(Attitude(0.0, 0.0, yaw, 0.0, 0.0, 0.0)).yaw


@pytest.mark.parametrize("field,value", [("duration_s", 5.0), ("control_rate_hz", 50.0), ("physics_dt_s", 0.005)])
def test_fields_a_batch_shares_are_errors_naming_the_field_when_they_differ(field: str, value: float) -> None:
    spec = resolve_spec(S2, "pid", None, None)
    with pytest.raises(ValueError, match=field):
        run_batch([spec, dataclasses.replace(spec, **{field: value})])


def test_a_controller_without_a_batched_law_is_an_error_pointing_to_the_scalar_engine() -> None:
    from sitl.batch.controllers import UnsupportedController

    spec = resolve_spec(S2, "pid", None, None)
    spec = dataclasses.replace(spec, controller=dataclasses.replace(spec.controller, name="nosuch"))
    with pytest.raises(UnsupportedController, match="controller.name: 'nosuch'.*scalar engine"):
        run_batch([spec])


def test_a_wall_clock_is_an_error_naming_the_field() -> None:
    spec = resolve_spec(S2, "pid", None, None)
    with pytest.raises(ValueError, match="clock: 'realtime'"):
        run_batch([dataclasses.replace(spec, clock="realtime")])
