"""Many scenarios from one: a resolved base scenario with a few fields overridden per sample, cheaply.

Contract: ``ScenarioDeriver(data, source, base_dir, fixed)`` validates the parsed scenario ``data`` with
the ``fixed`` overrides once (as :func:`sitl.scenario.scenario_from_mapping`); ``derive(overrides)``
then returns the :class:`~sitl.spec.ScenarioSpec` that ``scenario_from_mapping(data, source, base_dir,
{**fixed, **overrides})`` returns, equal field for field, and raises the same
:class:`~sitl.errors.ScenarioError` for a bad value (naming the field and the override that set it).

How: only the top-level sections an override touches (``link``, ``faults``, ...) are validated again,
by the same schema nodes (:data:`sitl.scenario.SCENARIO_KEYS`), from the base's raw mapping with the
overrides applied; the other sections are the base's built values; then the scenario-wide checks run
as the loader runs them. Sections that others read while building (``vehicle``, read by ``faults``;
``gains_dir``, read by ``controller``) make ``derive`` fall back to the whole loader.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any, Mapping

from .errors import ScenarioError, clipped
from .scenario import SCENARIO_KEYS, _apply_override, _canonical, _parse_path, _root, _ScenarioNode, default_gains_dir
from .scenario import scenario_from_mapping
from .schema import _OMIT, _Context, _join, _thaw
from .spec import ScenarioSpec

__all__ = ["ScenarioDeriver"]

_READ_BY_OTHERS = frozenset({"vehicle", "gains_dir"})  # nodes that set the _Context others read


class _Partial(_ScenarioNode):
    """The scenario node with its sections given: the touched ones built, the others the base's."""

    def __init__(self, base: Mapping[str, Any], touched: tuple[str, ...]):
        super().__init__(ScenarioSpec, SCENARIO_KEYS, what="scenario key")
        self.base = base
        self.touched = touched

    def build_fields(self, value: Any, path: str, ctx: _Context) -> dict[str, Any]:
        kwargs = dict(self.base)
        for key in self.touched:  # as Record.build_fields, for these keys only
            node = self.fields[key]
            sub = _join(path, key)
            if key in value:
                kwargs[key] = node.build(value[key], sub, ctx)
                continue
            kwargs.pop(key, None)
            default = node.absent(sub, ctx)
            if default is not _OMIT:
                kwargs[key] = default
        return kwargs


class _Capture(_ScenarioNode):
    """The scenario node that also keeps the built sections (the base the derived specs start from)."""

    fields_built: dict[str, Any]

    def build_fields(self, value: Any, path: str, ctx: _Context) -> dict[str, Any]:
        self.fields_built = super().build_fields(value, path, ctx)
        return self.fields_built


class ScenarioDeriver:
    """See the module docstring."""

    def __init__(self, data: Any, source: str, base_dir: str | os.PathLike[str], fixed: Mapping[str, Any]):
        self.data, self.source, self.base_dir, self.fixed = data, source, Path(base_dir), dict(fixed)
        self.base = scenario_from_mapping(data, source, base_dir, self.fixed)  # a bad fixed value fails here
        root = _root()
        raw = _thaw(data)
        for dotted, value in self.fixed.items():
            _apply_override(raw, _parse_path(dotted, source), value, root, source)
        self.raw: dict[str, Any] = raw
        capture = _Capture(ScenarioSpec, SCENARIO_KEYS, what="scenario key")
        self.ctx = _Context(source, self.base_dir, default_gains_dir())
        capture.build(raw, "", self.ctx)
        self.sections = capture.fields_built
        self._parsed: dict[str, list[str | int]] = {}

    def derive(self, overrides: Mapping[str, Any]) -> ScenarioSpec:
        """The base scenario with ``overrides`` (dotted paths) applied and validated; see the module docstring."""
        keys = {}
        for dotted in overrides:
            if dotted not in self._parsed:
                self._parsed[dotted] = _parse_path(dotted, self.source)
            keys[dotted] = self._parsed[dotted]
        heads = {str(k[0]) for k in keys.values()}
        if heads & _READ_BY_OTHERS or not heads <= set(SCENARIO_KEYS):
            return scenario_from_mapping(self.data, self.source, self.base_dir, {**self.fixed, **overrides})
        root = _root()
        raw = dict(self.raw)  # shallow: only the touched sections are copied before the overrides change them
        for head in heads:
            if head in raw:
                raw[head] = _thaw(raw[head])
        applied = []
        for dotted, value in overrides.items():
            _apply_override(raw, keys[dotted], value, root, self.source)
            applied.append((_canonical(keys[dotted]), value))
        touched = tuple(k for k in SCENARIO_KEYS if k in heads)
        try:
            return _Partial(self.sections, touched).build(raw, "", dataclasses.replace(self.ctx))
        except ScenarioError as exc:
            fixed = [(_canonical(_parse_path(p, self.source)), v) for p, v in self.fixed.items()]
            for path, value in [*fixed, *applied]:  # the loader's order: the fixed overrides first
                if exc.source == self.source and (exc.path == path or exc.path.startswith((f"{path}.", f"{path}["))):
                    raise ScenarioError(exc.source, exc.path,
                                        f"{exc.problem} (set by override {path}={clipped(value)})") from None
            raise
