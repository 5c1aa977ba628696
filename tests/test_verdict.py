"""sitl.verdict: the default verdict, windows, each criterion type and when it broke, on synthetic series;
then the issue's failed flight (rotor 2 at 30 %) judged end to end."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sitl.errors import ScenarioError
from aismc_sitl import run_scenario
from sitl.scenario import scenario_from_mapping
from sitl.spec import DefaultVerdictSpec
from sitl.verdict import FAILED, NOT_APPLICABLE, PASSED, anchor_time, holding_tilt_rad, judge, window_bounds

REPO = Path(__file__).resolve().parents[1]
RATE_HZ = 100.0


def spec_of(tmp_path: Path, criteria: dict[str, Any] | None = None, **extra: Any):
    data = {"name": "v", "controller": {"name": "pid"}, "duration_s": 30.0, **extra}
    if criteria is not None:
        data["criteria"] = criteria
    return scenario_from_mapping(data, "v.yaml", tmp_path)


def series(duration_s: float = 30.0, **columns: np.ndarray) -> dict[str, np.ndarray]:
    """A logged run at 100 Hz: zero reference, zero state, except the columns given (errors = angles)."""
    t = np.arange(int(round(duration_s * RATE_HZ))) / RATE_HZ
    zero = np.zeros_like(t)
    data = {c: zero.copy() for c in ("roll", "pitch", "yaw", "roll_ref", "pitch_ref", "yaw_ref", "u_roll", "u_pitch",
                                       "u_yaw", "sat_roll", "sat_pitch", "sat_yaw")}
    data["t"] = t
    for name, value in columns.items():
        data[name] = value(t) if callable(value) else value
    return data


def entry(result: dict[str, Any], name: str) -> dict[str, Any]:
    return next(e for e in result["criteria"] if e["criterion"] == name)


def test_a_steady_tilt_of_tens_of_degrees_fails_the_default_verdict_from_when_it_began(tmp_path):
    """The issue's flight: 0.68 rad roll error from 5 s on, no criteria in the scenario."""
    spec = spec_of(tmp_path)
    result = judge(spec, series(roll=lambda t: np.where(t >= 5.0, 0.68, 0.0)), completed=True)
    assert result["verdict"] == FAILED and result["passed"] is False
    peak = entry(result, "default.peak_error.roll")
    assert peak["outcome"] == FAILED and peak["first_broken_s"] == pytest.approx(5.0)
    assert peak["value"] == pytest.approx(0.68)
    assert entry(result, "default.sustained_error.roll")["outcome"] == FAILED
    assert entry(result, "default.peak_error.pitch")["outcome"] == PASSED
    assert result["verdict_reason"].startswith("default.peak_error.roll: 0.68 > 0.3491 rad, broken at t=5.00 s")


def test_a_level_run_passes_and_says_so(tmp_path):
    result = judge(spec_of(tmp_path), series(), completed=True)
    assert result["verdict"] == PASSED and result["verdict_reason"] == "every criterion held"
    assert {e["outcome"] for e in result["criteria"]} == {PASSED}


def test_a_short_transient_passes_the_default_but_a_steady_12_degrees_does_not(tmp_path):
    spec = spec_of(tmp_path)
    bump = judge(spec, series(pitch=lambda t: np.where((t >= 10.0) & (t < 10.5), math.radians(15), 0.0)), True)
    assert bump["verdict"] == PASSED, bump["verdict_reason"]
    steady = judge(spec, series(pitch=lambda t: np.where(t >= 10.0, math.radians(12), 0.0)), True)
    sustained = entry(steady, "default.sustained_error.pitch")
    assert entry(steady, "default.peak_error.pitch")["outcome"] == PASSED
    assert sustained["outcome"] == FAILED
    # the 3 s window's RMS passes 10 deg once (10/12)^2 of it has 12 deg: 2.08 s in, at 12.08 s
    assert sustained["first_broken_s"] == pytest.approx(10.0 + 3.0 * (10 / 12) ** 2, abs=0.011)


def test_the_settling_window_at_the_start_is_not_judged(tmp_path):
    spec = spec_of(tmp_path)
    assert judge(spec, series(roll=lambda t: np.where(t < 0.9, 0.5, 0.0)), True)["verdict"] == PASSED


def test_a_run_that_did_not_complete_fails_by_must_not_diverge(tmp_path):
    result = judge(spec_of(tmp_path), series(duration_s=3.0), completed=False)
    assert result["verdict"] == FAILED and entry(result, "must_not_diverge")["first_broken_s"] == pytest.approx(2.99)


def test_max_tilt_is_where_the_rotors_no_longer_carry_the_weight(paper_vehicle, tmp_path):
    expected = math.acos(paper_vehicle.hover_thrust_n / (4 * paper_vehicle.thrust_coeff_n_per_rpm2 * 8000.0**2))
    assert holding_tilt_rad(paper_vehicle) == pytest.approx(expected) == pytest.approx(math.radians(72.44), abs=1e-3)
    # a commanded tilt beyond it fails even when tracked perfectly
    tilt = series(roll=np.full(3000, 1.3), roll_ref=np.full(3000, 1.3))
    assert entry(judge(spec_of(tmp_path), tilt, True), "default.max_tilt")["outcome"] == FAILED


def test_a_scenario_tightens_the_default_and_must_say_why_it_loosens_it(tmp_path):
    tight = spec_of(tmp_path, {"default": {"peak_error_rad": 0.1}})
    assert judge(tight, series(roll=np.full(3000, 0.15)), True)["verdict"] == FAILED
    with pytest.raises(ScenarioError, match=r"v\.yaml: criteria\.default\.peak_error_rad: 0\.5 is looser .*loosened_because"):
        spec_of(tmp_path, {"default": {"peak_error_rad": 0.5}})
    with pytest.raises(ScenarioError, match=r"criteria\.default\.max_tilt_rad: 1\.5 is looser"):
        spec_of(tmp_path, {"default": {"max_tilt_rad": 1.5}})
    with pytest.raises(ScenarioError, match=r"criteria\.must_not_diverge: false loosens"):
        spec_of(tmp_path, {"must_not_diverge": False})
    loose = spec_of(tmp_path, {"default": {"peak_error_rad": 0.5, "sustained_error_rad": 0.5},
                               "loosened_because": "acrobatic test"})
    assert judge(loose, series(roll=np.full(3000, 0.4)), True)["verdict"] == PASSED


def test_default_numbers_are_the_derived_ones():
    d = DefaultVerdictSpec()
    # 10 deg held 3 s moves the vehicle g tan(10 deg) 3^2 / 2 = 7.8 m sideways; 20 deg is a third of g sideways
    assert 9.81 * math.tan(d.sustained_error_rad) * d.sustained_window_s**2 / 2 == pytest.approx(7.78, abs=0.01)
    assert math.sin(d.peak_error_rad) == pytest.approx(0.342, abs=1e-3)


@pytest.mark.parametrize(("anchor", "t_s"), [
    ("start", 0.0), ("end", 30.0), ("fault", 5.0), ("faults[0]", 8.0), ("faults[1]", 5.0), ("faults[1].end", 12.0),
    ("reference.roll[1]", 12.0), ("reference.yaw[0]", 1.5), (7.5, 7.5),
])
def test_window_anchors_resolve_to_the_scenario_times(tmp_path, anchor, t_s):
    spec = spec_of(tmp_path, faults=[
        {"type": "loss_of_effectiveness", "rotor": 2, "t_s": 8.0, "loss": 0.3},
        {"type": "loss_of_effectiveness", "rotor": 4, "t_s": 5.0, "loss": 0.3, "end_s": 12.0},
    ], reference={
        "roll": [{"type": "smooth_step", "t_s": 2.0, "amplitude_rad": 0.1}, {"type": "smooth_step", "t_s": 12.0, "amplitude_rad": -0.1}],
        "yaw": [{"type": "sine", "amplitude_rad": 0.1, "frequency_hz": 0.5, "t_start_s": 1.5}],
    })
    # faults are kept in file order; "fault" is the earliest start
    assert anchor_time(spec, anchor) == t_s


@pytest.mark.parametrize(("window", "problem"), [
    ({"start": "fault"}, r"window\.start: 'fault' names the first fault, and the scenario has no faults"),
    ({"start": "faults[0]"}, r"window\.start: 'faults\[0\]': the scenario has 0 fault"),
    ({"end": "reference.roll[3]"}, r"window\.end: 'reference\.roll\[3\]': reference\.roll has 0 term"),
    ({"start": "middle"}, r"window\.start: unknown moment 'middle'"),
    ({"start": 20.0, "skip_s": 1.0, "end": 10.0}, r"window: the window is empty: from 21 s to 10 s"),
    ({"last_s": 3.0, "skip_s": 1.0}, r"window\.last_s: give last_s .* or start/skip_s/first_s, not both"),
])
def test_a_window_the_scenario_cannot_have_is_named(tmp_path, window, problem):
    with pytest.raises(ScenarioError, match=rf"v\.yaml: criteria\.checks\[0\]\.{problem}"):
        spec_of(tmp_path, {"checks": [{"type": "tracking", "window": window, "max_abs_error_rad": {"roll": 0.1}}]})


def test_a_window_cut_away_by_a_shorter_run_is_not_applicable_and_said(tmp_path):
    spec = spec_of(tmp_path, {"checks": [{"name": "late", "type": "tracking", "window": {"start": 1.0},
                                          "max_abs_error_rad": {"roll": 0.01}}]}, duration_s=0.5)
    result = judge(spec, series(duration_s=0.5), True)
    assert entry(result, "late")["outcome"] == NOT_APPLICABLE and result["verdict"] == PASSED
    assert "not applicable: default.error, late" in result["verdict_reason"]


def test_window_bounds_last_first_and_skip(tmp_path):
    spec = spec_of(tmp_path, faults=[{"type": "loss_of_effectiveness", "rotor": 2, "t_s": 8.0, "loss": 0.3}])
    from sitl.spec import WindowSpec

    assert window_bounds(spec, WindowSpec(last_s=5.0)) == (25.0, 30.0)
    assert window_bounds(spec, WindowSpec(start="fault", skip_s=2.0)) == (10.0, 30.0)
    assert window_bounds(spec, WindowSpec(start="fault", first_s=2.0)) == (8.0, 10.0)
    assert window_bounds(spec, WindowSpec(start=5.0, end="fault")) == (5.0, 8.0)


def test_windowed_rms_breaks_when_the_window_can_no_longer_pass(tmp_path):
    """0.1 rad from 20 s in a 0-30 s window bounded at 0.05 RMS: the error energy reaches the window's
    allowance (0.05^2 x 3000 samples) after 750 samples, at 27.5 s."""
    spec = spec_of(tmp_path, {"checks": [{"name": "w", "type": "tracking", "max_rms_error_rad": {"roll": 0.05}}]})
    result = judge(spec, series(roll=lambda t: np.where(t >= 20.0, 0.1, 0.0)), True)
    e = entry(result, "w.rms_error.roll")
    assert e["outcome"] == FAILED and e["value"] == pytest.approx(0.1 * math.sqrt(1000 / 3000))
    assert e["first_broken_s"] == pytest.approx(27.5, abs=0.011)
    assert e["window_s"] == [0.0, 30.0]


def test_a_bound_outside_its_window_does_not_count(tmp_path):
    spec = spec_of(tmp_path, {"checks": [{"name": "late", "type": "tracking", "window": {"start": 10.0},
                                          "max_abs_error_rad": {"roll": 0.01}}]})
    result = judge(spec, series(roll=lambda t: np.where((t > 2.0) & (t < 3.0), 0.1, 0.0)), True)
    assert entry(result, "late.abs_error.roll")["outcome"] == PASSED


def test_settling_time_after_an_event(tmp_path):
    """Error 0.1 exp(-(t - 10)) after 10 s: inside 0.01 rad from 10 + ln 10 = 12.30 s on."""
    def check(within_s: float) -> dict[str, Any]:
        spec = spec_of(tmp_path, {"checks": [{"name": "s", "type": "settling", "window": {"start": 10.0},
                                              "band_rad": {"pitch": 0.01}, "within_s": within_s}]})
        err = lambda t: np.where(t >= 10.0, 0.1 * np.exp(-(t - 10.0)), 0.0)  # noqa: E731
        return entry(judge(spec, series(pitch=err), True), "s.settling.pitch")

    ok = check(3.0)
    assert ok["outcome"] == PASSED and ok["value"] == pytest.approx(math.log(10.0), abs=0.011)
    late = check(2.0)
    assert late["outcome"] == FAILED and late["first_broken_s"] == pytest.approx(12.01, abs=0.011)


def test_never_settling_is_failed_and_said(tmp_path):
    spec = spec_of(tmp_path, {"checks": [{"name": "s", "type": "settling", "band_rad": {"roll": 0.01}, "within_s": 5.0}]})
    e = entry(judge(spec, series(roll=np.full(3000, 0.02)), True), "s.settling.roll")
    assert e["outcome"] == FAILED and e["value"] is None and "never settled" in judge(
        spec, series(roll=np.full(3000, 0.02)), True)["verdict_reason"]


def test_chattering_saturation_and_estimates(tmp_path):
    spec = spec_of(tmp_path, {"checks": [
        {"name": "c", "type": "chattering", "window": {"start": 10.0}, "max_rms_hf_nm": {"roll": 0.01},
         "max_tv_per_s_nm": {"yaw": 1.0}},
        {"name": "sat", "type": "saturation", "max_fraction": {"pitch": 0.1}},
        {"name": "est", "type": "estimates", "controller": "pid", "ranges": {"i_roll": [-1.0, 1.0]}},
        {"name": "aismc-only", "type": "estimates", "controller": "aismc", "ranges": {"theta3_roll": [0.0, 1.0]}},
    ]})
    # +-0.05 N m flipping every step: less its 11-sample moving average (6 of 11 the other sign) 0.05 x 12/11
    flip = lambda t: np.where(t >= 10.0, 0.05 * (-1.0) ** np.arange(len(t)), 0.0)  # noqa: E731
    data = series(u_roll=flip, sat_pitch=lambda t: (t >= 25.0).astype(float), i_roll=lambda t: np.where(t > 20, 2.0, 0.0))
    result = judge(spec, data, True)
    hf = entry(result, "c.rms_hf.roll")
    assert hf["outcome"] == FAILED and hf["value"] == pytest.approx(0.05 * 12 / 11, rel=0.01) and hf["window_s"] == [10.0, 30.0]
    assert entry(result, "c.tv_per_s.yaw")["outcome"] == PASSED
    sat = entry(result, "sat.saturated_fraction.pitch")
    # 500 of 3000 steps clipped; the allowance of 300 is used up 3 s into the clipping
    assert sat["value"] == pytest.approx(500 / 3000) and sat["first_broken_s"] == pytest.approx(27.99, abs=0.011)
    est = entry(result, "est.estimate.i_roll")
    assert est["outcome"] == FAILED and est["value"] == [0.0, 2.0] and est["first_broken_s"] == pytest.approx(20.01)
    other = entry(result, "aismc-only.estimate.theta3_roll")
    assert other["outcome"] == NOT_APPLICABLE and "this run is pid" in other["note"]


def test_an_estimate_the_controller_does_not_log_fails_loudly(tmp_path):
    spec = spec_of(tmp_path, {"checks": [{"type": "estimates", "controller": "pid", "ranges": {"theta9": [0, 1]}}]})
    e = entry(judge(spec, series(), True), "checks[0].estimate.theta9")
    assert e["outcome"] == FAILED and "logs no column 'theta9'" in e["note"]


def test_the_whole_run_bounds_of_the_first_schema_still_apply(tmp_path):
    spec = spec_of(tmp_path, {"max_rms_error_rad": {"yaw": 0.01}, "max_abs_error_rad": {"yaw": 0.5}})
    result = judge(spec, series(yaw=np.full(3000, 0.02)), True)
    assert entry(result, "max_rms_error_rad.yaw")["outcome"] == FAILED
    assert entry(result, "max_abs_error_rad.yaw")["outcome"] == PASSED


def test_rotor_2_losing_30_percent_with_no_controller_able_to_hold_fails_end_to_end():
    """A run of the bench, judged: rotor 2 dead (loss 1.0) at 5 s; no attitude controller here holds a
    quadrotor on three rotors, and the verdict says so instead of `completed`."""
    result = run_scenario(REPO / "scenarios/faults/rotor2-30pct-5s.yaml", controller="pid",
                          overrides={"faults[0].loss": 1.0, "duration_s": 10.0}, transport="inprocess")
    s = result.summary
    assert s["verdict"] == FAILED and s["passed"] is False
    first = min((e for e in s["criteria"] if e["outcome"] == FAILED), key=lambda e: e["first_broken_s"])
    assert first["first_broken_s"] >= 5.0


def test_the_paper_pid_completes_scenario_3_and_fails_it_after_the_fault():
    """The paper's point, now in the verdict: the PID runs to the end of scenario 3 (status `completed`)
    but loses roll and pitch after the 10 s fault; it broke nothing before it."""
    s = run_scenario(REPO / "scenarios/paper/scenario3-actuator-fault.yaml", controller="pid",
                     transport="inprocess").summary
    assert s["status"] == "completed" and s["verdict"] == FAILED
    broken = [e["first_broken_s"] for e in s["criteria"] if e["outcome"] == FAILED]
    assert broken and min(broken) >= 10.0
    assert entry(s, "default.sustained_error.roll")["outcome"] == FAILED  # tens of degrees, held


SCENARIO_FILES = sorted(p for folder in ("paper", "faults", "uncertainty", "noise", "long", "examples")
                        for p in (REPO / "scenarios" / folder).glob("*.yaml"))


@pytest.mark.parametrize("path", SCENARIO_FILES, ids=[f"{p.parent.name}/{p.stem}" for p in SCENARIO_FILES])
def test_every_scenario_runs_to_a_verdict_that_names_when_each_failure_began(path):
    """Each shipped scenario, with the paper PID: a verdict, consistent with its criteria, every failed
    criterion with the time it broke (no outcome is pinned here: that is the table in the report)."""
    s = run_scenario(path, controller="pid", transport="inprocess").summary
    failed = [e for e in s["criteria"] if e["outcome"] == FAILED]
    assert s["verdict"] == (FAILED if failed else PASSED) and s["passed"] is (not failed)
    assert all(e["first_broken_s"] is not None for e in failed), failed
    assert s["verdict_reason"] and {e["outcome"] for e in s["criteria"]} <= {PASSED, FAILED, NOT_APPLICABLE}
