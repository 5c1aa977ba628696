"""The batched verdict against :func:`sitl.verdict.judge` on the scalar run of the same flight.

For every shipped scenario with criteria (paper, faults, uncertainty, noise, long; shortened where the
windows allow) and several controllers, the batch's verdict, the criterion its reason names and that
criterion's ``first_broken_s`` equal the scalar run's (:func:`sitl.runner.run_inprocess`, or
:func:`sitl.runner.run_linked` with the counter draws of tests/test_batch_link.py). The scalar sensor
draws the batch's counter noise here (:func:`sitl.batch.sensor.scalar_noise`) so that both fly the same
flight. Cases include failing flights (pid on paper scenario 3, the 60 % faults, a run that diverges) and
passing ones, and windows anchored at a fault time that differs per vehicle.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

import sitl.runner
from controller.kinematics import wrap_pi
from sitl.batch import run_batch
from sitl.batch.sensor import scalar_noise
from sitl.batch.verdict import VERDICT_RULES, UnsupportedCriterion, reason_entry
from sitl.runner import resolve_spec, run_inprocess
from sitl.sensors import Sensor
from sitl.spec import ChatteringCriterion, EstimateCriterion, SettlingCriterion, TrackingCriterion, WindowSpec

from test_batch_link import counter_linked  # noqa: F401  (fixture)

ROOT = Path(__file__).resolve().parents[1] / "scenarios"


class CounterSensor(Sensor):
    """The scalar sensor drawing the batch's counter noise (step by step), bias first as both do."""

    def __init__(self, spec, seed):
        super().__init__(spec, seed)
        self._step = 0

    def measure(self, state):
        if not self._enabled:
            return super().measure(state)
        noise = scalar_noise(self.seed, self._step, self._angle_std, self._rate_std)
        self._step += 1
        bias = (*self._angle_bias, *self._rate_bias)
        x = [s + b + n for s, b, n in zip(state, bias, noise)]
        if not -math.pi < x[2] <= math.pi and math.isfinite(x[2]):
            x[2] = wrap_pi(x[2])
        return type(state)(*x)


@pytest.fixture(autouse=True)
def counter_sensor(monkeypatch):
    monkeypatch.setattr(sitl.runner, "Sensor", CounterSensor)


def _same(batch_verdict: dict, summary: dict, what: str) -> None:
    ref = reason_entry(summary["criteria"])
    assert batch_verdict["verdict"] == summary["verdict"], (what, batch_verdict["verdict_reason"], summary["verdict_reason"])
    assert batch_verdict["verdict_criterion"] == (None if ref is None else ref["criterion"]), (
        what, batch_verdict["verdict_reason"], summary["verdict_reason"])
    assert batch_verdict["first_broken_s"] == (None if ref is None else ref["first_broken_s"]), what
    assert batch_verdict["verdict_reason"] == summary["verdict_reason"], what


def _check(specs, what):
    batch = run_batch(specs)
    verdicts = []
    for i, spec in enumerate(specs):
        ref = run_inprocess(spec)
        _same(batch.verdicts[i], ref.summary, f"{what}[{i}] {spec.name} {spec.controller.name}")
        verdicts.append(ref.summary["verdict"])
    return batch, verdicts


# (scenario, overrides) per family; one batch per family and controller (a batch shares duration and reference)
FAMILIES = {
    "paper": [("paper/scenario1-nominal", {}), ("paper/scenario2-disturbance-uncertainty", {}),
              ("paper/scenario3-actuator-fault", {})],
    "faults-5s": [(f"faults/rotor{r}-{p}pct-5s", {"duration_s": 12.0}) for r in (2, 4) for p in (30, 60)],
    "faults-20s": [(f"faults/rotor{r}-{p}pct-20s", {"duration_s": 26.0}) for r in (2, 4) for p in (30, 60)],
    "uncertainty": [("uncertainty/effectiveness-high", {"duration_s": 12.0}),
                    ("uncertainty/effectiveness-loss-40pct", {"duration_s": 12.0})],
    "noise": [("noise/paper-reference-noise", {"duration_s": 12.0})],
    "long": [("long/rotor2-30pct-120s", {"duration_s": 40.0})],
}
CONTROLLERS = ["aismc:robust", "pid", "aismc:paper", "px4", "stsmc"]


def _family(name, controller):
    return [resolve_spec(ROOT / f"{path}.yaml", controller, None, dict(ov) or None) for path, ov in FAMILIES[name]]


@pytest.mark.slow  # about 40 s: 5 controllers on 16 scenarios, each flown by both engines
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_every_shipped_scenario_gets_the_single_runs_verdict(controller: str) -> None:
    outcomes = []
    for family in FAMILIES:
        specs = _family(family, controller)
        if len({(s.duration_s, s.reference) for s in specs}) > 1:  # a family that cannot share a batch
            for s in specs:
                outcomes += _check([s], family)[1]
        else:
            outcomes += _check(specs, family)[1]
    if controller == "pid":
        assert "failed" in outcomes  # pid loses paper scenario 3 (slow recovery): failing cases are compared


@pytest.mark.slow
def test_failing_and_passing_flights_are_both_compared() -> None:
    """pid on paper scenario 3 fails; the robust AISMC there passes: the same criteria decide both."""
    specs = [resolve_spec(ROOT / "paper/scenario3-actuator-fault.yaml", c, None, None) for c in ("pid", "aismc:robust")]
    pid, _ = _check(specs[:1], "pid")
    robust, _ = _check(specs[1:], "robust")
    assert not pid.passed[0] and robust.passed[0]
    assert pid.summary_of(0)["verdict_criterion"] is not None


def test_vehicles_sharing_a_verdict_class_each_get_their_own_verdict() -> None:
    """Copies of passing and failing flights in one batch (the engine builds one outcome per class of
    vehicles whose rules held): each copy still gets the single run's verdict."""
    base = ROOT / "paper/scenario3-actuator-fault.yaml"
    specs = [resolve_spec(base, "pid", None, {"duration_s": 8.0, "faults[0].t_s": t, "seed": seed})
             for t in (2.0, 7.9) for seed in (1, 2)]
    batch, verdicts = _check(specs, "classes")
    assert len(set(verdicts)) == 2, verdicts  # both outcomes are compared


def test_a_drawn_fault_time_moves_each_vehicles_windows() -> None:
    """Three vehicles with the rotor fault at different times: the fault-anchored windows are per vehicle."""
    base = ROOT / "faults/rotor2-60pct-5s.yaml"
    specs = [resolve_spec(base, "px4", None, {"duration_s": 14.0, "faults[0].t_s": t}) for t in (3.0, 5.37, 8.0)]
    _check(specs, "fault time")


def test_a_run_that_diverges_gets_the_scalars_reason() -> None:
    """pid loses a rotor at 80 % and diverges; then the same flight judged only by an RMS over the fault's
    window, whose allowance depends on the samples logged before the stop (flown again: exact)."""
    spec = resolve_spec(ROOT / "faults/rotor2-60pct-5s.yaml", "pid", None, {"duration_s": 20.0, "faults[0].loss": 0.8})
    batch, outcomes = _check([spec], "diverges")
    assert batch.status[0] != 0 and outcomes == ["failed"]
    crit = spec.criteria
    rms_only = dataclasses.replace(
        crit, must_not_diverge=False, loosened_because="the test judges the RMS alone",
        default=dataclasses.replace(crit.default, peak_error_rad=10.0, sustained_error_rad=10.0, max_tilt_rad=10.0),
        checks=(TrackingCriterion(window=WindowSpec(start="fault"), max_rms_error_rad={"roll": 0.2}, name="after-fault"),))
    loose = dataclasses.replace(spec, criteria=rms_only)
    batch, _ = _check([loose], "rms only")
    assert batch.status[0] != 0 and batch.verdicts[0]["verdict_criterion"] == "after-fault.rms_error.roll"


def test_settling_total_variation_and_estimates_follow_judge() -> None:
    """Check types no shipped scenario uses, over windows anchored at a fault and at a reference step."""
    spec = resolve_spec(ROOT / "paper/scenario3-actuator-fault.yaml", "aismc:robust", None, {"duration_s": 20.0})
    checks = spec.criteria.checks + (
        SettlingCriterion(band_rad={"roll": 0.01, "pitch": 0.002}, within_s=1.5, window=WindowSpec(start="fault"),
                          name="settles"),
        ChatteringCriterion(window=WindowSpec(start="fault", skip_s=0.5), max_tv_per_s_nm={"roll": 0.05, "yaw": 10.0},
                            max_rms_hf_nm={"pitch": 0.001}, name="chatter-after-fault"),
        EstimateCriterion(controller="aismc", ranges={"theta3_roll": (0.0, 1e-3), "theta0_pitch": (-10.0, 10.0)},
                          name="estimates"),
        EstimateCriterion(controller="pid", ranges={"theta3_roll": (0.0, 1.0)}, name="not-mine"),
    )
    spec = dataclasses.replace(spec, criteria=dataclasses.replace(spec.criteria, checks=checks))
    _check([spec], "custom checks")


def test_windows_a_short_run_cuts_away_are_not_applicable() -> None:
    spec = resolve_spec(ROOT / "faults/rotor2-30pct-20s.yaml", "aismc:robust", None, {"duration_s": 15.0})
    batch, _ = _check([spec], "short")
    assert "not applicable" in batch.verdicts[0]["verdict_reason"] or not batch.passed[0]


@pytest.mark.slow
def test_linked_vehicles_get_the_scalars_verdict(counter_linked) -> None:  # noqa: F811
    names = ["latency-80ms", "loss-30pct", "outage-0.5s"]
    specs = [resolve_spec(ROOT / "link" / f"{n}.yaml", "aismc:robust", None, None) for n in names]
    batch = run_batch(specs)
    for i, spec in enumerate(specs):
        _same(batch.verdicts[i], counter_linked(spec).summary, names[i])


@pytest.mark.parametrize("controller", ["aismc:paper", "aismc:robust", "pid"])
def test_the_fault_forms_get_the_single_runs_verdict(controller: str) -> None:
    """faults/forms-ramp-clear-drag (gradual onset, a fault that clears, a drag loss apart), windows anchored
    at a fault's end: the batch's verdict is the scalar run's."""
    spec = resolve_spec(ROOT / "faults/forms-ramp-clear-drag.yaml", controller, None, None)
    moved = resolve_spec(ROOT / "faults/forms-ramp-clear-drag.yaml", controller, None,
                         {"faults[0].end_s": 13.0, "faults[0].ramp_s": 4.0, "faults[1].drag_loss": 0.9})
    _check([spec, moved], f"forms {controller}")


def test_an_estimate_check_with_a_link_is_an_error_naming_the_criterion() -> None:
    spec = resolve_spec(ROOT / "noise/paper-reference-noise.yaml", "aismc:robust", None,
                        {"duration_s": 2.0, "link.both.latency_s": 0.02})
    with pytest.raises(UnsupportedCriterion, match=r"switching-gains\.estimate\.theta3_roll.*scalar engine"):
        run_batch([spec])


def test_the_rules_are_said_to_be_the_single_runs() -> None:
    assert "sitl.verdict.judge" in VERDICT_RULES and "not applied" not in VERDICT_RULES
    spec = resolve_spec(ROOT / "paper/scenario1-nominal.yaml", "pid", None, {"duration_s": 2.0})
    assert run_batch([spec]).verdict_rules == VERDICT_RULES
