"""The ``criteria`` section of a scenario: the default verdict, whole-run bounds and the checks.

What the nodes build is judged by :mod:`sitl.verdict`; :func:`check_criteria` checks what spans keys
(windows anchored at moments the scenario has).
"""


from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping


from controller.registry import CONTROLLER_NAMES
from mavlink_bridge.frozen import FrozenDict

from .schema import (
    Anything,
    Boolean,
    ListOf,
    Node,
    Number,
    Record,
    Tagged,
    Text,
    _Context,
    _fmt,
    _got,
    _join,
    _axis_bounds,
)
from .errors import ScenarioError
from .spec import (
    ChatteringCriterion,
    CriteriaSpec,
    DefaultVerdictSpec,
    EstimateCriterion,
    SaturationCriterion,
    ScenarioSpec,
    SettlingCriterion,
    TrackingCriterion,
    WindowSpec,
)
from .verdict import anchor_time, holding_tilt_rad, window_bounds


# --------------------------------------------------------------------------------------------------
# The criteria section: the default verdict, whole-run bounds and the checks (see sitl.verdict)


class _Anchor(Node):
    """A window boundary: a time >= 0 (s) or a named moment (checked against the scenario afterwards)."""

    def build(self, value: Any, path: str, ctx: _Context) -> float | str:
        if isinstance(value, str):
            return value
        return Number(ge=0.0).build(value, path, ctx)


class _Ranges(Node):
    """``{column: [lo, hi]}``: a closed interval per logged column."""

    def build(self, value: Any, path: str, ctx: _Context) -> FrozenDict:
        if not isinstance(value, Mapping) or not value:
            raise ScenarioError(ctx.source, path, f"expected a mapping {{column: [lo, hi]}}, got {_got(value)}")
        out = {}
        for key, pair in value.items():
            sub = _join(path, key)
            if not isinstance(key, str) or not key:
                raise ScenarioError(ctx.source, sub, "expected a column name")
            if not isinstance(pair, (list, tuple)) or len(pair) != 2:
                raise ScenarioError(ctx.source, sub, f"expected [lo, hi], got {_got(pair)}")
            lo, hi = (Number().build(v, _join(sub, i), ctx) for i, v in enumerate(pair))
            if lo > hi:
                raise ScenarioError(ctx.source, sub, f"expected lo <= hi, got [{_fmt(lo)}, {_fmt(hi)}]")
            out[key] = (lo, hi)
        return FrozenDict(out)

    def child(self, key: Any, raw: Any) -> Node | None:
        return Anything() if isinstance(key, str) else None


_WINDOW = Record(
    WindowSpec,
    {"start": _Anchor(), "end": _Anchor(), "skip_s": Number(ge=0.0), "last_s": Number(gt=0.0),
     "first_s": Number(gt=0.0)},
    build_when_absent=True,
)
_CHECK = Tagged(
    {
        "tracking": Record(TrackingCriterion, {
            "name": Text(), "window": _WINDOW, "max_rms_error_rad": _axis_bounds(), "max_abs_error_rad": _axis_bounds(),
        }),
        "settling": Record(SettlingCriterion, {
            "name": Text(), "window": _WINDOW, "band_rad": _axis_bounds(), "within_s": Number(gt=0.0),
        }),
        "chattering": Record(ChatteringCriterion, {
            "name": Text(), "window": _WINDOW, "max_rms_hf_nm": _axis_bounds(), "max_tv_per_s_nm": _axis_bounds(),
        }),
        "saturation": Record(SaturationCriterion, {
            "name": Text(), "window": _WINDOW, "max_fraction": _axis_bounds(Number(ge=0.0, le=1.0)),
        }),
        "estimates": Record(EstimateCriterion, {
            "name": Text(), "window": _WINDOW, "controller": Text(tuple(CONTROLLER_NAMES), what="controller"),
            "ranges": _Ranges(),
        }),
    },
    what="criterion type",
)
_DEFAULT_VERDICT = Record(
    DefaultVerdictSpec,
    {
        "settle_s": Number(ge=0.0),
        "peak_error_rad": Number(gt=0.0),
        "sustained_error_rad": Number(gt=0.0),
        "sustained_window_s": Number(gt=0.0),
        "max_tilt_rad": Number(gt=0.0, le=math.pi / 2),
    },
)
_CRITERIA = Record(
    CriteriaSpec,
    {
        "max_rms_error_rad": _axis_bounds(),
        "max_abs_error_rad": _axis_bounds(),
        "must_not_diverge": Boolean(),
        "default": _DEFAULT_VERDICT,
        "checks": ListOf(_CHECK),
        "loosened_because": Text(),
    },
    build_when_absent=True,
)


def _check_criteria(spec: ScenarioSpec) -> None:
    """The checks that need the whole scenario: windows name moments it has and are not empty; a default
    loosened (a larger number, ``must_not_diverge: false``) says why in ``criteria.loosened_because``."""
    crit = spec.criteria
    for i, check in enumerate(crit.checks):
        path = f"criteria.checks[{i}].window"
        try:
            for key in ("start", "end"):
                where = f"{path}.{key}"
                anchor_time(spec, getattr(check.window, key))
            where = path
            window_bounds(spec, check.window)
        except ValueError as exc:
            raise ScenarioError(spec.source, where, str(exc)) from None
    if crit.loosened_because.strip():
        return
    base = DefaultVerdictSpec()
    for f in dataclasses.fields(DefaultVerdictSpec):
        value, limit = getattr(crit.default, f.name), getattr(base, f.name)
        if f.name == "max_tilt_rad":
            limit = holding_tilt_rad(spec.vehicle)
        if value is not None and value > limit * (1.0 + 1e-12):
            raise ScenarioError(
                spec.source, f"criteria.default.{f.name}",
                f"{_fmt(value)} is looser than the default verdict's {_fmt(limit)}; "
                "say why in criteria.loosened_because, or tighten it",
            )
    if not crit.must_not_diverge:
        raise ScenarioError(
            spec.source, "criteria.must_not_diverge",
            "false loosens the default verdict; say why in criteria.loosened_because",
        )
