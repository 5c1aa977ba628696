"""ScenarioDeriver: a derived scenario equals the loader's with the same overrides, and fails as it does."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from sitl.errors import ScenarioError
from sitl.scenario import load_yaml, scenario_from_mapping
from sitl.scenario_derive import ScenarioDeriver

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "paper" / "scenario1-nominal.yaml"
FIXED = {"link.both.loss.kind": "bernoulli",
         "faults": [{"type": "loss_of_effectiveness", "rotor": 1, "t_s": 10.0, "loss": 0.0}]}


def _both(overrides: dict) -> tuple[object, object]:
    data = load_yaml(SCENARIO, os.fspath(SCENARIO))
    derived = ScenarioDeriver(data, os.fspath(SCENARIO), SCENARIO.parent, FIXED)
    out = []
    for build in (lambda: derived.derive(overrides),
                  lambda: scenario_from_mapping(data, os.fspath(SCENARIO), SCENARIO.parent, {**FIXED, **overrides})):
        try:
            out.append(build())
        except ScenarioError as exc:
            out.append(str(exc))
    return out[0], out[1]


@pytest.mark.parametrize("overrides", [
    {"link.both.latency_s": 0.05, "link.both.loss.rate": 0.1, "uncertainty.inertia_scale": 1.2,
     "disturbance.all_axes.constant_nm": -0.02, "faults[0].rotor": 3, "faults[0].t_s": 4.5},
    {"vehicle": "paper-quad", "faults[0].loss": 0.2},  # a section others read: the whole loader
    {"duration_s": 5.0, "controller.preset": "robust"},
    {},
])
def test_derived_scenario_equals_the_loaders(overrides: dict) -> None:
    derived, loaded = _both(overrides)
    assert not isinstance(loaded, str)
    assert derived == loaded


@pytest.mark.parametrize("overrides", [
    {"faults[0].rotor": 7},
    {"link.both.latency_s": -1.0},
    {"uncertainty.inertia_scale": 0.0},
    {"disturbance.all_axes.constant_nm": "x"},
    {"duration_s": 0.001},
    {"uncertainty.no_such_field": 1.0},
])
def test_a_bad_value_fails_as_the_loader_fails(overrides: dict) -> None:
    derived, loaded = _both(overrides)
    assert isinstance(loaded, str)
    assert derived == loaded
