"""End-to-end acceptance on the paper's three scenarios (Section IV), in process.

Bounds are our measurements with margin (see docs/reproduction.md for the numbers), not the paper's.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest

from aismc_sitl import ExitStatus, run_scenario

PAPER = Path(__file__).resolve().parents[1] / "scenarios" / "paper"
NOISY = Path(__file__).resolve().parents[1] / "scenarios" / "examples" / "noisy-hover-300s.yaml"
SCENARIOS = {
    1: PAPER / "scenario1-nominal.yaml",
    2: PAPER / "scenario2-disturbance-uncertainty.yaml",
    3: PAPER / "scenario3-actuator-fault.yaml",
}
AXES = ("roll", "pitch", "yaw")
AISMC_PRESETS = ("aismc", "aismc:robust")


@cache
def run(scenario: int, controller: str):
    return run_scenario(SCENARIOS[scenario], controller=controller)


def window_rms(data, axis: str, t0: float, t1: float) -> float:
    t = data["t"]
    e = data[axis] - data[f"{axis}_ref"]
    sel = (t >= t0) & (t < t1)
    return float(np.sqrt(np.mean(e[sel] ** 2)))


@pytest.mark.parametrize("controller", AISMC_PRESETS + ("pid", "smc"))
@pytest.mark.parametrize("scenario", (1, 2, 3))
def test_every_controller_completes_every_paper_scenario(scenario, controller):
    result = run(scenario, controller)
    assert result.status is ExitStatus.COMPLETED, result.message
    assert len(result.data["t"]) == 3000


@pytest.mark.parametrize("controller", AISMC_PRESETS)
@pytest.mark.parametrize("scenario", (1, 2, 3))
def test_aismc_tracks_all_axes(scenario, controller):
    """RMS error under 5 mrad (scenario 2, whose plant has 0.54 of the model's control effectiveness: 10 mrad)
    and never more than 50 mrad on every axis (measured: <= 3.6 and 33 mrad; scenario 2 <= 6.5 and 45)."""
    axes = run(scenario, controller).summary["axes"]
    for axis in AXES:
        assert axes[axis]["rms_error"] < (10e-3 if scenario == 2 else 5e-3), (axis, axes[axis])
        assert axes[axis]["max_abs_error"] < 50e-3, (axis, axes[axis])


@pytest.mark.parametrize("controller", AISMC_PRESETS)
def test_scenario2_aismc_yaw_error_below_pid(controller):
    aismc = run(2, controller).summary["axes"]["yaw"]["rms_error"]
    pid = run(2, "pid").summary["axes"]["yaw"]["rms_error"]
    assert aismc < pid / 2, (aismc, pid)


def _fault_windows(controller: str):
    faulty = run(3, controller).data
    nominal = run(1, controller).data
    for axis in ("roll", "pitch"):
        pre = window_rms(faulty, axis, 0.0, 10.0)
        late = window_rms(faulty, axis, 20.0, 30.0)
        late_nominal = window_rms(nominal, axis, 20.0, 30.0)
        transient = float(np.max(np.abs((faulty[axis] - faulty[f"{axis}_ref"])[faulty["t"] >= 10.0])))
        assert transient > 5 * late, "the fault must show as a transient"
        yield axis, pre, late, late_nominal


def test_scenario3_robust_error_returns_to_pre_fault_level():
    """Fault at 10 s: the roll/pitch RMS error over 20-30 s is within twice the pre-fault (0-10 s) level."""
    for axis, pre, late, late_nominal in _fault_windows("aismc:robust"):
        assert late < 2.0 * pre, (axis, pre, late)
        assert late < late_nominal + 0.3e-3, (axis, late, late_nominal)


def test_scenario3_paper_preset_recovers_to_sub_milliradian():
    """The paper preset compensates the fault (error back under 1 mrad, within 0.3 mrad of the fault-free
    run) but its floor rises to ~6x the pre-fault level: the estimates grown during the transient enlarge
    the sampled relay's limit cycle (docs/reproduction.md)."""
    for axis, pre, late, late_nominal in _fault_windows("aismc"):
        assert late < 1e-3, (axis, late)
        assert late < late_nominal + 0.3e-3, (axis, late, late_nominal)
        assert late > 2.0 * pre  # the documented rise of the floor; if this fails, update the docs


@pytest.mark.parametrize("controller", ("pid", "smc"))
def test_scenario3_baselines_do_not_recover(controller):
    """The paper: 'both the PID and the SMC controllers fail to track' after the fault."""
    late = window_rms(run(3, controller).data, "roll", 20.0, 30.0)
    assert late > 0.05, late


def test_printed_law_diverges_on_paper_scenario1():
    result = run_scenario(SCENARIOS[1], controller="aismc:printed")
    assert result.status is ExitStatus.DIVERGED
    assert result.data["t"][-1] < 10.0


@pytest.fixture(scope="module")
def noisy_runs():
    return {c: run_scenario(NOISY, controller=c) for c in ("aismc:robust", "aismc")}


@pytest.mark.slow
def test_robust_preset_bounded_for_300s_with_noise(noisy_runs):
    result = noisy_runs["aismc:robust"]
    assert result.status is ExitStatus.COMPLETED, result.message
    d = result.data
    assert d["t"][-1] >= 299.98
    bounds = result.summary["controller_derived"]  # the robust preset derives its bounds per axis
    for i, axis in enumerate(AXES):
        for j in range(5):
            est = d[f"theta{j}_{axis}"]
            assert est.min() >= bounds["theta_min"][i][j] - 1e-12
            assert est.max() <= bounds["theta_max"][i][j] + 1e-12
        # No slow drift: the last 100 s track no worse than the 100 s before.
        assert window_rms(d, axis, 200, 300) < 1.5 * window_rms(d, axis, 100, 200) + 1e-3
        assert result.summary["axes"][axis]["rms_error"] < 0.01


def test_paper_preset_estimates_grow_until_the_loop_is_lost_with_noise(noisy_runs):
    """The paper's laws only grow: with noise Theta_hat_3 climbs until the rotors saturate (then the
    anti-windup stops it) and the yaw channel is lost, while the robust preset never saturates."""
    paper, robust = noisy_runs["aismc"], noisy_runs["aismc:robust"]
    d = paper.data
    t = d["t"]
    theta3 = d["theta3_roll"]
    assert np.all(np.diff(theta3) >= 0.0)
    at = lambda s: theta3[np.searchsorted(t, s) - 1]  # noqa: E731
    assert at(30.0) > 3 * at(10.0) and at(100.0) > 1.5 * at(30.0)
    late = t >= 200.0
    assert d["sat_roll"][late].mean() > 0.5
    assert window_rms(d, "yaw", 200.0, 300.0) > 0.1
    assert theta3[-1] > 10 * robust.data["theta3_roll"].max()  # the robust estimate stays low
    assert robust.data["sat_roll"].mean() < 0.01
