"""The scenario loader's schema vocabulary: nodes that validate a parsed YAML value at a key path.

Each :class:`Node` builds a value from the raw YAML (``build(value, path, ctx)``), raising
:class:`~sitl.errors.ScenarioError` that names the source, the path (``faults[0].rotor``) and what was
expected. :class:`Record` maps keys onto a dataclass; :class:`Tagged` picks a record by a ``type`` key.
The scenario's sections are built from these in :mod:`sitl.scenario`.
"""


from __future__ import annotations

import copy
import dataclasses
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import yaml

from controller.numbers import is_integer, is_real
from controller.types import AXES
from mavlink_bridge.frozen import FrozenDict

from .errors import ScenarioError, clipped
from .vehicle import VehicleParams


# --------------------------------------------------------------------------------------------------
# Immutable containers

# FrozenDict is defined in mavlink_bridge.frozen (the link specs need the same class, and mavlink_bridge
# must not import sitl); it is re-exported here as sitl.scenario.FrozenDict.
yaml.SafeDumper.add_representer(FrozenDict, yaml.SafeDumper.represent_dict)


def _freeze(value: Any) -> Any:
    """Lists to tuples and mappings to :class:`FrozenDict`, recursively."""
    if isinstance(value, Mapping):
        return FrozenDict({k: _freeze(v) for k, v in value.items()})
    if isinstance(value, (list, tuple)):
        return tuple(_freeze(v) for v in value)
    return value


def _thaw(value: Any) -> Any:
    """A mutable deep copy (mappings to dicts, tuples to lists) for applying overrides."""
    if isinstance(value, Mapping):
        return {k: _thaw(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_thaw(v) for v in value]
    return copy.deepcopy(value)


# --------------------------------------------------------------------------------------------------
# Schema vocabulary


def _join(path: str, key: Any) -> str:
    """``faults`` + 0 -> ``faults[0]``; ``faults[0]`` + ``rotor`` -> ``faults[0].rotor``."""
    if isinstance(key, int) and not isinstance(key, bool):
        return f"{path}[{key}]"
    if key == "":
        key = "''"  # an empty key (``"": 1``) would vanish from the path
    return f"{path}.{key}" if path else str(key)


def _got(value: Any) -> str:
    if isinstance(value, Mapping):
        return "a mapping"
    if isinstance(value, (list, tuple)):
        return f"a list of {len(value)}"
    if value is None:
        return "null"
    return clipped(value)


def _fmt(x: float) -> str:
    return f"{x:g}"


def _without_key(message: str, key: str | None) -> str:
    """``"K: expected ..."`` -> ``"expected ..."`` when the path already names ``K``."""
    return message[len(key) + 2 :] if key and message.startswith(f"{key}: ") else message


def _blame(message: str, keys: Iterable[Any]) -> Any:
    """The key a ``ValueError`` message names (the earliest, then longest, whole-word match), if any.

    YAML keys need not be strings (``0:``, ``null:``): they are matched as text and returned as they are,
    so that the path renders them as the file has them (``presets.paper[0]``)."""
    best: tuple[int, int, Any] | None = None
    for key in keys:
        text = str(key)
        m = re.search(rf"(?<![\w]){re.escape(text)}(?![\w])", message)
        if m and (best is None or (m.start(), -len(text)) < (best[0], best[1])):
            best = (m.start(), -len(text), key)
    return None if best is None else best[2]


_OMIT = object()  # "no value": the dataclass default applies


@dataclass
class _Context:
    """What building needs besides the data: where it came from and what was built before."""

    source: str  # file named in messages
    base_dir: Path  # relative paths resolve here
    gains_dir: Path
    vehicle: VehicleParams | None = None  # set by the ``vehicle`` entry, read by ``faults``


class Node:
    """One schema element: validates a raw YAML value and builds the typed value.

    ``child(key, raw)`` is the node under ``key`` (None when the schema has no such key); the override
    machinery walks it, so an override can only name a path the schema knows. ``raw`` is the current
    raw value of this node (None when absent), for nodes whose children depend on it.
    """

    def build(self, value: Any, path: str, ctx: _Context) -> Any:
        raise NotImplementedError

    def child(self, key: Any, raw: Any) -> Node | None:
        return None

    def expected_children(self, raw: Any) -> str:
        return "it is a single value with no sub-keys"

    def absent(self, path: str, ctx: _Context) -> Any:
        """Value when the key is missing from its mapping; ``_OMIT`` lets the dataclass default apply."""
        return _OMIT


class Anything(Node):
    """Any YAML value, frozen (lists to tuples, mappings to :class:`FrozenDict`)."""

    def build(self, value: Any, path: str, ctx: _Context) -> Any:
        return _freeze(value)


class FreeMapping(Node):
    """A mapping whose keys are checked elsewhere (controller gains, inline vehicle)."""

    def build(self, value: Any, path: str, ctx: _Context) -> Any:
        if not isinstance(value, Mapping):
            raise ScenarioError(ctx.source, path, f"expected a mapping, got {_got(value)}")
        return _freeze(value)

    def child(self, key: Any, raw: Any) -> Node | None:
        return FreeMapping() if isinstance(key, str) else None


@dataclass(frozen=True)
class Number(Node):
    """A finite real number (an int is accepted, a bool is not) within optional bounds; built as float."""

    gt: float | None = None
    ge: float | None = None
    le: float | None = None
    lt: float | None = None

    def describe(self) -> str:
        if self.ge is not None and self.le is not None:
            return f"a number in [{_fmt(self.ge)}, {_fmt(self.le)}]"
        if self.ge is not None and self.lt is not None:
            return f"a number in [{_fmt(self.ge)}, {_fmt(self.lt)})"
        parts = [
            f"> {_fmt(self.gt)}" if self.gt is not None else "",
            f">= {_fmt(self.ge)}" if self.ge is not None else "",
        ]
        parts.append(f"<= {_fmt(self.le)}" if self.le is not None else "")
        parts.append(f"< {_fmt(self.lt)}" if self.lt is not None else "")
        bounds = " and ".join(p for p in parts if p)
        return f"a number {bounds}" if bounds else "a finite number"

    def build(self, value: Any, path: str, ctx: _Context) -> float:
        if not is_real(value):
            raise ScenarioError(ctx.source, path, f"expected {self.describe()}, got {_got(value)}")
        if (
            (self.gt is not None and not value > self.gt)
            or (self.ge is not None and not value >= self.ge)
            or (self.le is not None and not value <= self.le)
            or (self.lt is not None and not value < self.lt)
        ):
            raise ScenarioError(ctx.source, path, f"expected {self.describe()}, got {_got(value)}")
        return float(value)


@dataclass(frozen=True)
class Integer(Node):
    """An integer (not a bool, not ``3.0``) within optional inclusive bounds."""

    ge: int | None = None
    le: int | None = None

    def build(self, value: Any, path: str, ctx: _Context) -> int:
        if self.ge is not None and self.le is not None:
            want = f"an integer {self.ge}..{self.le}"
        elif self.ge is not None:
            want = f"an integer >= {self.ge}"
        else:
            want = "an integer"
        if not is_integer(value, self.ge, self.le):
            raise ScenarioError(ctx.source, path, f"expected {want}, got {_got(value)}")
        return int(value)


class Boolean(Node):
    """``true`` or ``false`` (not 0/1)."""

    def build(self, value: Any, path: str, ctx: _Context) -> bool:
        if not isinstance(value, bool):
            raise ScenarioError(ctx.source, path, f"expected true or false, got {_got(value)}")
        return value


@dataclass(frozen=True)
class Text(Node):
    """A string, optionally one of ``choices``, optionally non-empty."""

    choices: tuple[str, ...] | None = None
    nonempty: bool = False
    what: str = "value"

    def build(self, value: Any, path: str, ctx: _Context) -> str:
        if self.choices is not None and value not in self.choices:
            raise ScenarioError(
                ctx.source, path, f"unknown {self.what} {_got(value)}; expected one of {list(self.choices)}"
            )
        if not isinstance(value, str) or (self.nonempty and not value.strip()):
            raise ScenarioError(
                ctx.source, path, f"expected a {'non-empty ' if self.nonempty else ''}string, got {_got(value)}"
            )
        return value


@dataclass(frozen=True)
class Vector3(Node):
    """A list of three numbers, one per axis (roll, pitch, yaw); built as a tuple of floats."""

    item: Number = Number()

    def build(self, value: Any, path: str, ctx: _Context) -> tuple[float, float, float]:
        if not isinstance(value, (list, tuple)) or len(value) != 3:
            raise ScenarioError(ctx.source, path, f"expected a list of 3 numbers [roll, pitch, yaw], got {_got(value)}")
        x, y, z = (self.item.build(v, _join(path, i), ctx) for i, v in enumerate(value))
        return (x, y, z)

    def child(self, key: Any, raw: Any) -> Node | None:
        return self.item if isinstance(key, int) else None

    def expected_children(self, raw: Any) -> str:
        return "expected an index [0], [1] or [2]"


@dataclass(frozen=True)
class Nullable(Node):
    """``null`` (built as None) or a value of ``item``."""

    item: Node

    def build(self, value: Any, path: str, ctx: _Context) -> Any:
        return None if value is None else self.item.build(value, path, ctx)

    def child(self, key: Any, raw: Any) -> Node | None:
        return self.item.child(key, raw)


@dataclass(frozen=True)
class ListOf(Node):
    """A list of ``item`` s, built as a tuple."""

    item: Node

    def build(self, value: Any, path: str, ctx: _Context) -> tuple[Any, ...]:
        if not isinstance(value, (list, tuple)):
            raise ScenarioError(ctx.source, path, f"expected a list, got {_got(value)}")
        return tuple(self.item.build(v, _join(path, i), ctx) for i, v in enumerate(value))

    def child(self, key: Any, raw: Any) -> Node | None:
        return self.item if isinstance(key, int) and not isinstance(key, bool) else None

    def expected_children(self, raw: Any) -> str:
        return "expected a list index like [0]"


def _required_fields(factory: Any) -> frozenset[str]:
    if not dataclasses.is_dataclass(factory):
        return frozenset()
    return frozenset(
        f.name
        for f in dataclasses.fields(factory)
        if f.init and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    )


class Record(Node):
    """A mapping with a fixed set of keys, each with its node, built by ``factory(**kwargs)``.

    Unknown keys are refused (the message lists the allowed ones). Absent keys are left out of
    ``kwargs`` so the dataclass default applies (unless ``build_when_absent``: then the record is built
    from ``{}``, which still takes the dataclass defaults of the leaves). ``required`` defaults to the
    dataclass fields without a default. A ``ValueError``/``TypeError`` from ``factory`` (a
    ``__post_init__`` check) is reported at the key its message names.
    """

    def __init__(
        self,
        factory: Callable[..., Any],
        fields: Mapping[str, Node],
        required: Iterable[str] | None = None,
        what: str = "key",
        build_when_absent: bool = False,
    ):
        self.factory = factory
        self.fields = dict(fields)
        self.required = frozenset(required) if required is not None else _required_fields(factory) & set(self.fields)
        self.what = what
        self.build_when_absent = build_when_absent

    def absent(self, path: str, ctx: _Context) -> Any:
        # build_when_absent: build from {} so nested nodes can normalise (e.g. FrozenDict, not dict).
        return self.build({}, path, ctx) if self.build_when_absent else _OMIT

    def allowed(self) -> list[str]:
        return sorted(self.fields)

    def check_keys(self, value: Any, path: str, ctx: _Context) -> None:
        if not isinstance(value, Mapping):
            raise ScenarioError(ctx.source, path, f"expected a mapping with keys {self.allowed()}, got {_got(value)}")
        for key in value:
            if key not in self.fields:
                raise ScenarioError(
                    ctx.source, _join(path, key), f"unknown {self.what}; expected one of {self.allowed()}"
                )

    def build_fields(self, value: Any, path: str, ctx: _Context) -> dict[str, Any]:
        """Validated values by key, in the table's order, absent keys filled by ``absent`` or left out."""
        self.check_keys(value, path, ctx)
        kwargs: dict[str, Any] = {}
        for key, node in self.fields.items():
            sub = _join(path, key)
            if key in value:
                kwargs[key] = node.build(value[key], sub, ctx)
                continue
            default = node.absent(sub, ctx)
            if default is not _OMIT:
                kwargs[key] = default
            elif key in self.required:
                raise ScenarioError(ctx.source, sub, f"missing; required (the keys are {self.allowed()})")
        return kwargs

    def make(self, kwargs: dict[str, Any], path: str, ctx: _Context) -> Any:
        try:
            return self.factory(**kwargs)
        except (ValueError, TypeError) as exc:
            key = _blame(str(exc), kwargs)
            raise ScenarioError(ctx.source, _join(path, key) if key else path, _without_key(str(exc), key)) from None

    def build(self, value: Any, path: str, ctx: _Context) -> Any:
        return self.make(self.build_fields(value, path, ctx), path, ctx)

    def child(self, key: Any, raw: Any) -> Node | None:
        return self.fields.get(key) if isinstance(key, str) else None

    def expected_children(self, raw: Any) -> str:
        return f"expected one of {self.allowed()}"


class Tagged(Node):
    """A mapping whose ``tag`` key (``type``) picks one of several :class:`Record` s for the rest."""

    def __init__(self, variants: Mapping[str, Record], tag: str = "type", what: str = "type"):
        self.variants = dict(variants)
        self.tag = tag
        self.what = what

    def build(self, value: Any, path: str, ctx: _Context) -> Any:
        kinds = sorted(self.variants)
        if not isinstance(value, Mapping):
            raise ScenarioError(
                ctx.source, path, f"expected a mapping {{{self.tag}: <one of {kinds}>, ...}}, got {_got(value)}"
            )
        if self.tag not in value:
            raise ScenarioError(ctx.source, _join(path, self.tag), f"missing; expected one of {kinds}")
        kind = value[self.tag]
        if not isinstance(kind, str) or kind not in self.variants:
            raise ScenarioError(
                ctx.source, _join(path, self.tag), f"unknown {self.what} {_got(kind)}; expected one of {kinds}"
            )
        rest = {k: v for k, v in value.items() if k != self.tag}
        variant = self.variants[kind]
        for key in rest:
            if key not in variant.fields:
                allowed = sorted([self.tag, *variant.fields])
                raise ScenarioError(
                    ctx.source, _join(path, key), f"unknown key for {self.tag} {kind!r}; expected one of {allowed}"
                )
        return variant.build(rest, path, ctx)

    def _variant(self, raw: Any) -> Record | None:
        kind = raw.get(self.tag) if isinstance(raw, Mapping) else None
        return self.variants.get(kind) if isinstance(kind, str) else None

    def child(self, key: Any, raw: Any) -> Node | None:
        if key == self.tag:
            return Text(tuple(sorted(self.variants)))
        variant = self._variant(raw)
        if variant is None:  # unknown type: building reports it
            return Anything() if isinstance(key, str) else None
        return variant.child(key, raw)

    def expected_children(self, raw: Any) -> str:
        variant = self._variant(raw)
        keys = sorted([self.tag, *(variant.fields if variant else ())])
        return f"expected one of {keys}"


def _axis_bounds(item: Number = Number(gt=0.0)) -> Record:
    # Built even when absent so that the field is a FrozenDict (hashable), not the dataclass's dict().
    return Record(
        lambda **bounds: FrozenDict(bounds),
        {axis: item for axis in AXES},
        required=(),
        what="axis",
        build_when_absent=True,
    )
