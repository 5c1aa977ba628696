"""sitl.batch.compact through the engine: dropping stopped vehicles from the stepped arrays changes no number."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from sitl.batch import engine, run_batch
from sitl.batch.compact import take_vehicles
from sitl.batch.controllers import BATCHED
from sitl.runner import resolve_spec
from sitl.spec import GustSpec, SensorNoiseSpec, StuckRotor

ROOT = Path(__file__).resolve().parents[1]
LOSS = ROOT / "scenarios" / "link" / "bursts-gilbert.yaml"
S2 = ROOT / "scenarios" / "paper" / "scenario2-disturbance-uncertainty.yaml"


def _specs(scenario: Path, controller: str) -> list:
    """Nine vehicles: noise, gusts, stuck rotors; some stop at different times (a narrow envelope), the rest fly on."""
    base = dataclasses.replace(resolve_spec(scenario, controller, None, None), duration_s=3.0)
    out = []
    for i in range(9):
        s = dataclasses.replace(base, seed=200 + i)
        if i % 2:
            s = dataclasses.replace(s, sensor_noise=SensorNoiseSpec(angle_std_rad=0.002, rate_std_rad_s=0.01))
        if i % 3 == 1:
            s = dataclasses.replace(s, disturbance=dataclasses.replace(s.disturbance, gusts=GustSpec(rate_per_s=2.0)))
        if i in (2, 4):
            s = dataclasses.replace(s, faults=(StuckRotor(rotor=i % 4, t_s=1.0, speed_rpm=0.0),))
        if i in (3, 5, 6, 8):  # these leave a narrow envelope, at different times
            s = dataclasses.replace(s, divergence_limit_rad=0.002 * i)
        out.append(s)
    return out


def _same(a, b) -> None:
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.steps, b.steps)
    np.testing.assert_array_equal(a.stop_t_s, b.stop_t_s)
    np.testing.assert_array_equal(a.stop_roll_pitch, b.stop_roll_pitch)
    for name in a.metrics:
        np.testing.assert_array_equal(a.metrics[name], b.metrics[name], err_msg=name)
    assert a.link.keys() == b.link.keys()
    for name in a.link:
        np.testing.assert_array_equal(a.link[name], b.link[name], err_msg=name)
    assert a.verdicts == b.verdicts
    np.testing.assert_array_equal(a.passed, b.passed)


@pytest.mark.parametrize("scenario", [LOSS, S2], ids=["link", "no-link"])
@pytest.mark.parametrize("controller", sorted(BATCHED))
def test_dropping_stopped_vehicles_changes_no_result(scenario: Path, controller: str, monkeypatch) -> None:
    specs = _specs(scenario, f"{controller}:{'robust' if controller == 'aismc' else 'paper'}")
    kept = run_batch(specs, _compact_min=len(specs) + 1)
    monkeypatch.setattr(engine, "_COMPACT_SHARE", 0.0)  # drop each vehicle as it stops
    dropped = run_batch(specs, _compact_min=1)
    assert 0 < int(np.sum(kept.diverged)) < len(specs)  # some stopped while others flew on: drops happened
    _same(kept, dropped)


def test_an_array_without_the_vehicle_axis_is_an_error_naming_it() -> None:
    class Part:
        pass

    part = Part()
    part.ring = np.zeros((5, 3))  # type: ignore[attr-defined]
    with pytest.raises(AssertionError, match="Part.ring"):
        take_vehicles(part, np.array([0, 2]), 4)
