"""The verdict of a run: did the vehicle do what its scenario asks? Pure functions over the time series.

Contract: :func:`judge(spec, data, completed) <judge>` takes the scenario (:class:`~sitl.spec.ScenarioSpec`),
the logged columns (numpy arrays keyed by name, as :mod:`sitl.metrics` reads them) and whether the run
reached its end, and returns the ``summary.json`` entries of the verdict:

* ``verdict``: :data:`PASSED` or :data:`FAILED`, the run's outcome. It is failed when any criterion failed.
* ``verdict_reason``: one line, the first criterion to break (the earliest ``first_broken_s``) with its
  value, bound, window and the time it broke; or that every criterion held.
* ``passed``: the same as a bool; ``criteria``: one entry per criterion, each with its ``outcome``
  (:data:`PASSED`, :data:`FAILED` or :data:`NOT_APPLICABLE`), ``value``, ``bound``, ``unit``, ``window_s``
  and ``first_broken_s``.

What is judged, in order: the run completed without diverging (``must_not_diverge``); the default verdict
(:class:`~sitl.spec.DefaultVerdictSpec`: peak and sustained roll/pitch error after ``settle_s``, max tilt),
which every run gets; the whole-run bounds; then the scenario's ``checks``.

"When it broke" (``first_broken_s``) is the first sample at which the window can no longer pass: for a
max bound the first sample beyond it; for an RMS, a total variation or a fraction, the first sample by
which the window's accumulated square error, variation or clipped steps already exceed what the whole
window allows; for a sliding RMS the end of the first window over the bound; for settling the first
sample out of the band after the allowed settling time.
"""

from __future__ import annotations

import math
import re
from typing import Any, Callable, Mapping

import numpy as np

from controller.types import AXES

from .metrics import chattering, moving_average, tracking_error
from .spec import (
    Anchor,
    ChatteringCriterion,
    Criterion,
    EstimateCriterion,
    SaturationCriterion,
    ScenarioSpec,
    SettlingCriterion,
    TrackingCriterion,
    WindowSpec,
)
from .vehicle import VehicleParams

__all__ = [
    "PASSED",
    "FAILED",
    "NOT_APPLICABLE",
    "OUTCOMES",
    "judge",
    "anchor_time",
    "window_bounds",
    "holding_tilt_rad",
    "describe",
    "TILT_AXES",
    "entry",
    "check_name",
    "conclude",
    "tilt_rad",
    "empty_window_entry",
]

#: Outcomes of a criterion; a run's verdict is PASSED or FAILED. Defined here only.
PASSED, FAILED, NOT_APPLICABLE = "passed", "failed", "not applicable"
OUTCOMES = (PASSED, FAILED, NOT_APPLICABLE)

#: The axes whose error tilts the thrust (the default verdict judges these).
TILT_AXES = ("roll", "pitch")

_ANCHOR = re.compile(r"^(?:(start|end|fault)|faults\[(\d+)\](\.end)?|reference\.(roll|pitch|yaw)\[(\d+)\])$")


def holding_tilt_rad(vehicle: VehicleParams) -> float:
    """Largest tilt at which the four rotors at full speed still carry the weight, ``acos(m g / T_max)``, rad."""
    t_max = 4.0 * vehicle.thrust_coeff_n_per_rpm2 * vehicle.rotor_max_rpm**2
    return math.acos(min(1.0, vehicle.hover_thrust_n / t_max))


def anchor_time(spec: ScenarioSpec, anchor: Anchor) -> float:
    """The time (s) a window boundary names; ``ValueError`` for a name the scenario does not have."""
    if not isinstance(anchor, str):
        return float(anchor)
    m = _ANCHOR.match(anchor)
    if m is None:
        raise ValueError(
            f"unknown moment {anchor!r}; expected a time in s, start, end, fault, faults[i], faults[i].end "
            "or reference.<axis>[i]"
        )
    word, fault_i, fault_end, axis, term_i = m.groups()
    if word == "start":
        return 0.0
    if word == "end":
        return spec.duration_s
    if word == "fault":
        if not spec.faults:
            raise ValueError("'fault' names the first fault, and the scenario has no faults")
        return min(f.t_s for f in spec.faults)
    if fault_i is not None:
        i = int(fault_i)
        if i >= len(spec.faults):
            raise ValueError(f"{anchor!r}: the scenario has {len(spec.faults)} fault(s)")
        fault = spec.faults[i]
        if fault_end:
            if fault.end_s is None:
                raise ValueError(f"{anchor!r}: faults[{i}] has no end_s (it lasts to the end of the run)")
            return fault.end_s
        return fault.t_s
    terms = getattr(spec.reference, axis)
    i = int(term_i)
    if i >= len(terms):
        raise ValueError(f"{anchor!r}: reference.{axis} has {len(terms)} term(s)")
    for attr in ("t_s", "t_start_s"):
        if hasattr(terms[i], attr):
            return float(getattr(terms[i], attr))
    raise ValueError(f"{anchor!r}: a {type(terms[i]).__name__} term has no start time")


def window_bounds(spec: ScenarioSpec, window: WindowSpec) -> tuple[float, float]:
    """``(t0, t1)`` of a window, s, cut to the run (then possibly empty: a run shortened below the window's
    start). ``ValueError`` when it names an unknown moment or ends before it starts whatever the run's length."""
    end = anchor_time(spec, window.end)
    if window.last_s is not None:
        t0 = min(end, spec.duration_s) - window.last_s
    else:
        t0 = anchor_time(spec, window.start) + window.skip_s
        if window.first_s is not None:
            end = min(end, t0 + window.first_s)
    t0 = max(t0, 0.0)
    if window.end != "end" and not t0 < end:
        raise ValueError(f"the window is empty: from {t0:g} s to {end:g} s")
    return t0, min(end, spec.duration_s)


# --------------------------------------------------------------------------------------------------
# One criterion over one signal


def entry(name: str, window: tuple[float, float] | None, bound: Any, value: Any, unit: str,
           broken_s: float | None, outcome: str | None = None, note: str = "") -> dict[str, Any]:
    if outcome is None:
        outcome = FAILED if broken_s is not None else PASSED
    e: dict[str, Any] = {"criterion": name, "outcome": outcome, "passed": outcome != FAILED, "value": value,
                         "bound": bound, "unit": unit,
                         "window_s": None if window is None else [float(window[0]), float(window[1])],
                         "first_broken_s": broken_s}
    if note:
        e["note"] = note
    return e


def _first(mask: np.ndarray, t: np.ndarray) -> float | None:
    idx = np.flatnonzero(mask)
    return float(t[idx[0]]) if len(idx) else None


def _max_bound(x: np.ndarray, t: np.ndarray, bound: float) -> tuple[float, float | None]:
    """Max of ``x`` (a non-finite sample counts as infinite) and the first sample above ``bound``."""
    x = np.where(np.isfinite(x), x, np.inf)
    return float(np.max(x)), _first(x > bound, t)


def _mean_bound(x: np.ndarray, t: np.ndarray, bound: float) -> tuple[float, float | None]:
    """Mean of ``x`` over the window and the first sample by which ``sum(x)`` exceeds ``bound * len(x)``."""
    x = np.where(np.isfinite(x), x, np.inf)
    return float(np.mean(x)), _first(np.cumsum(x) > bound * len(x), t)


def _sliding_rms(e: np.ndarray, t: np.ndarray, n: int, bound: float) -> tuple[float, float | None]:
    """Largest RMS of ``e`` over ``n`` consecutive samples and the end time of the first one above ``bound``."""
    e2 = np.where(np.isfinite(e), e * e, np.inf)
    n = max(1, min(n, len(e2)))
    c = np.concatenate(([0.0], np.cumsum(e2)))
    rms = np.sqrt(np.maximum(c[n:] - c[:-n], 0.0) / n)
    return float(np.max(rms)), _first(rms > bound, t[n - 1:])


def _settling(e: np.ndarray, t: np.ndarray, band: float, t0: float, within_s: float) -> tuple[float | None, float | None]:
    """Settling time after ``t0`` (s; None: never settled) and the first sample out of band after the allowance."""
    out = ~(np.abs(e) <= band)
    late = t > t0 + within_s
    broken = _first(out & late, t)
    if not out.any():
        return 0.0, broken
    last_out = np.flatnonzero(out)[-1]
    settled = None if last_out == len(e) - 1 else float(t[last_out + 1] - t0)
    return settled, broken


# --------------------------------------------------------------------------------------------------
# The verdict


class _Run:
    """The time series of one run cut to windows."""

    def __init__(self, spec: ScenarioSpec, data: Mapping[str, np.ndarray]):
        self.spec = spec
        self.data = data
        self.t = np.asarray(data["t"], dtype=float)
        self.errors = {axis: tracking_error(data, axis) for axis in AXES}

    def mask(self, t0: float, t1: float) -> np.ndarray:
        return (self.t >= t0 - 1e-9) & (self.t <= t1 + 1e-9)


def _default_entries(run: _Run, completed: bool) -> list[dict[str, Any]]:
    spec, t = run.spec, run.t
    crit = spec.criteria
    d = crit.default
    out: list[dict[str, Any]] = []
    if crit.must_not_diverge:
        out.append(entry("must_not_diverge", None, False, not completed, "", None if completed else
                          (float(t[-1]) if len(t) else 0.0), note="" if completed else "the run did not reach its end"))
    else:
        out.append(entry("must_not_diverge", None, False, not completed, "", None, NOT_APPLICABLE,
                          note=f"loosened: {crit.loosened_because}"))
    end = spec.duration_s
    if d.settle_s < end:
        window = (d.settle_s, end)
        m = run.mask(*window)
        if m.any():
            tw = t[m]
            dt = float(np.median(np.diff(t))) if len(t) > 1 else spec.control_period_s
            n = max(1, int(round(d.sustained_window_s / dt)))
            for axis in TILT_AXES:
                e = np.abs(run.errors[axis][m])
                value, broken = _max_bound(e, tw, d.peak_error_rad)
                out.append(entry(f"default.peak_error.{axis}", window, d.peak_error_rad, value, "rad", broken))
                value, broken = _sliding_rms(e, tw, n, d.sustained_error_rad)
                out.append(entry(f"default.sustained_error.{axis}", window, d.sustained_error_rad, value,
                                  f"rad RMS over {d.sustained_window_s:g} s", broken))
        else:
            out.append(entry("default.error", window, None, None, "rad", None, NOT_APPLICABLE,
                              note="no samples after settle_s (the run ended first)"))
    else:
        out.append(entry("default.error", None, None, None, "rad", None, NOT_APPLICABLE,
                          note=f"the run ({end:g} s) is not longer than settle_s ({d.settle_s:g} s)"))
    bound = d.max_tilt_rad if d.max_tilt_rad is not None else holding_tilt_rad(spec.vehicle)
    if len(t):
        tilt = tilt_rad(run.data["roll"], run.data["pitch"])
        value, broken = _max_bound(tilt, t, bound)
        out.append(entry("default.max_tilt", (0.0, end), bound, value, "rad", broken))
    return out


def _whole_run_entries(run: _Run) -> list[dict[str, Any]]:
    crit = run.spec.criteria
    window = (0.0, run.spec.duration_s)
    check = TrackingCriterion(max_rms_error_rad=crit.max_rms_error_rad, max_abs_error_rad=crit.max_abs_error_rad)
    out = _tracking(run, check, window, "")
    for e in out:  # the names of the first schema: max_rms_error_rad.roll
        e["criterion"] = e["criterion"].replace("rms_error.", "max_rms_error_rad.").replace("abs_error.", "max_abs_error_rad.")
    return out


def _tracking(run: _Run, c: TrackingCriterion, window: tuple[float, float], prefix: str) -> list[dict[str, Any]]:
    m = run.mask(*window)
    tw = run.t[m]
    out = []
    for axis, bound in c.max_rms_error_rad.items():
        e = run.errors[axis][m]
        mean, broken = _mean_bound(e * e, tw, bound * bound)
        out.append(entry(f"{prefix}rms_error.{axis}", window, bound, math.sqrt(mean), "rad", broken))
    for axis, bound in c.max_abs_error_rad.items():
        value, broken = _max_bound(np.abs(run.errors[axis][m]), tw, bound)
        out.append(entry(f"{prefix}abs_error.{axis}", window, bound, value, "rad", broken))
    return out


def _settling_entries(run: _Run, c: SettlingCriterion, window: tuple[float, float], prefix: str) -> list[dict[str, Any]]:
    m = run.mask(*window)
    out = []
    for axis, band in c.band_rad.items():
        settled, broken = _settling(run.errors[axis][m], run.t[m], band, window[0], c.within_s)
        out.append(entry(f"{prefix}settling.{axis}", window, c.within_s, settled, f"s to within {band:g} rad",
                          broken))
    return out


def _chattering_entries(run: _Run, c: ChatteringCriterion, window: tuple[float, float], prefix: str) -> list[dict[str, Any]]:
    m = run.mask(*window)
    tw = run.t[m]
    out = []
    duration = window[1] - window[0]
    for axis in AXES:
        if axis not in c.max_rms_hf_nm and axis not in c.max_tv_per_s_nm:
            continue
        u = np.asarray(run.data[f"u_{axis}"], dtype=float)[m]
        values = chattering(u, tw)
        if axis in c.max_rms_hf_nm:
            bound = c.max_rms_hf_nm[axis]
            hf = u - moving_average(u, tw)
            _mean, broken = _mean_bound(hf * hf, tw, bound * bound)
            out.append(entry(f"{prefix}rms_hf.{axis}", window, bound, values["rms_hf"], "N m", broken))
        if axis in c.max_tv_per_s_nm:
            bound = c.max_tv_per_s_nm[axis]
            du = np.abs(np.diff(u, prepend=u[:1]))
            broken = _first(np.cumsum(du) > bound * duration, tw)
            out.append(entry(f"{prefix}tv_per_s.{axis}", window, bound, values["tv_per_s"], "N m/s", broken))
    return out


def _saturation_entries(run: _Run, c: SaturationCriterion, window: tuple[float, float], prefix: str) -> list[dict[str, Any]]:
    m = run.mask(*window)
    tw = run.t[m]
    out = []
    for axis, bound in c.max_fraction.items():
        sat = (np.asarray(run.data[f"sat_{axis}"], dtype=float)[m] != 0.0).astype(float)
        value, broken = _mean_bound(sat, tw, bound)
        out.append(entry(f"{prefix}saturated_fraction.{axis}", window, bound, value, "", broken))
    return out


def _estimate_entries(run: _Run, c: EstimateCriterion, window: tuple[float, float], prefix: str) -> list[dict[str, Any]]:
    out = []
    running = run.spec.controller.name
    m = run.mask(*window)
    tw = run.t[m]
    for column, (lo, hi) in c.ranges.items():
        name = f"{prefix}estimate.{column}"
        if running != c.controller:
            out.append(entry(name, window, [lo, hi], None, "", None, NOT_APPLICABLE,
                              note=f"for controller {c.controller}; this run is {running}"))
            continue
        if column not in run.data:
            out.append(entry(name, window, [lo, hi], None, "", float(window[0]), FAILED,
                              note=f"controller {running} logs no column {column!r}"))
            continue
        x = np.asarray(run.data[column], dtype=float)[m]
        finite = np.isfinite(x)
        outside = finite & ((x < lo) | (x > hi))
        value = [float(np.min(x[finite])), float(np.max(x[finite]))] if finite.any() else None
        out.append(entry(name, window, [lo, hi], value, "", _first(outside, tw)))
    return out


# Each check kind's entries: (run, criterion, window, prefix) -> entries.
_CHECKS: dict[type, Callable[[_Run, Any, tuple[float, float], str], list[dict[str, Any]]]] = {
    TrackingCriterion: _tracking,
    SettlingCriterion: _settling_entries,
    ChatteringCriterion: _chattering_entries,
    SaturationCriterion: _saturation_entries,
    EstimateCriterion: _estimate_entries,
}


def check_name(check: Criterion, i: int) -> str:
    """The name of ``criteria.checks[i]`` in the verdict (its ``name``, else ``checks[i]``)."""
    return check.name or f"checks[{i}]"


def tilt_rad(roll: Any, pitch: Any) -> Any:
    """Tilt of the body z axis from the vertical, rad, for roll and pitch angles (arrays or floats)."""
    return np.arccos(np.clip(np.cos(roll) * np.cos(pitch), -1.0, 1.0))


def empty_window_entry(name: str, window: tuple[float, float], duration_s: float, has_rows: bool,
                       completed: bool) -> dict[str, Any] | None:
    """The entry of a check whose window holds no logged sample (None: it holds some and is judged)."""
    if not window[0] < window[1]:
        return entry(name, window, None, None, "", None, NOT_APPLICABLE,
                     note=f"the run ({duration_s:g} s) ends before the window starts")
    if has_rows:
        return None
    if completed:  # a window shorter than a control period: nothing could be judged
        return entry(name, window, None, None, "", float(window[0]), FAILED,
                     note="no sample in the window (shorter than a control period)")
    return entry(name, window, None, None, "", None, NOT_APPLICABLE, note="the run ended before the window")


def judge(spec: ScenarioSpec, data: Mapping[str, np.ndarray], completed: bool) -> dict[str, Any]:
    """The verdict entries of ``summary.json`` (see the module doc). ``completed``: the run reached its end."""
    run = _Run(spec, data)
    entries = _default_entries(run, completed) + _whole_run_entries(run)
    for i, check in enumerate(spec.criteria.checks):
        window = window_bounds(spec, check.window)
        name = check_name(check, i)
        has_rows = window[0] < window[1] and bool(run.mask(*window).any())
        empty = empty_window_entry(name, window, spec.duration_s, has_rows, completed)
        if empty is None:
            entries += _CHECKS[type(check)](run, check, window, f"{name}.")
        else:
            entries.append(empty)
    return conclude(entries)


def conclude(entries: list[dict[str, Any]]) -> dict[str, Any]:
    """The verdict of a run from its criterion entries: failed if any failed; the reason is the first to break."""
    failed = [e for e in entries if e["outcome"] == FAILED]
    if failed:
        first = min(failed, key=lambda e: math.inf if e["first_broken_s"] is None else e["first_broken_s"])
        reason = describe(first)
        if len(failed) > 1:
            reason += f" (and {len(failed) - 1} more failed)"
    else:
        reason = "every criterion held"
        unjudged = [e["criterion"] for e in entries if e["outcome"] == NOT_APPLICABLE]
        if unjudged:
            reason += f" ({len(unjudged)} not applicable: {', '.join(unjudged)})"
    return {"verdict": FAILED if failed else PASSED, "verdict_reason": reason, "passed": not failed,
            "criteria": entries}


def describe(entry: Mapping[str, Any]) -> str:
    """One line for one criterion entry, e.g. ``default.peak_error.roll: 0.89 rad > 0.349 rad from t=5.62 s``."""
    name, value, bound, unit = entry["criterion"], entry["value"], entry["bound"], entry["unit"]
    if entry.get("note") and value is None:
        return f"{name}: {entry['outcome']}: {entry['note']}"
    if name == "must_not_diverge":
        text = f"{name}: {entry.get('note') or 'ran to the end'}"
    elif isinstance(bound, list):
        text = f"{name}: {_num(value)} outside [{_num(bound[0])}, {_num(bound[1])}]"
    elif unit.startswith("s to within"):
        text = f"{name}: {'never settled' if value is None else f'settled after {_num(value)} s'}, allowed {_num(bound)} {unit}"
    else:
        text = f"{name}: {_num(value)} {'>' if entry['outcome'] == FAILED else '<='} {_num(bound)} {unit}".rstrip()
    if entry["first_broken_s"] is not None:
        text += f", broken at t={entry['first_broken_s']:.2f} s"
    if entry["window_s"] is not None:
        t0, t1 = entry["window_s"]
        text += f" (window {t0:g}-{t1:g} s)"
    return text


def _num(x: Any) -> str:
    if isinstance(x, list):
        return "[" + ", ".join(_num(v) for v in x) + "]"
    if isinstance(x, float):
        return f"{x:.4g}"
    return str(x)
