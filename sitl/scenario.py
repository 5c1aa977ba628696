"""Scenario YAML in, one validated :class:`sitl.spec.ScenarioSpec` out.

Contract
--------
:func:`load_scenario` reads a scenario file, applies dotted-path overrides to the *raw* mapping, and
validates everything once, against the table-driven schema :data:`SCENARIO_KEYS`. What comes out is a
tree of frozen dataclasses (:mod:`sitl.spec`) holding tuples and :class:`FrozenDict` s, never lists or
dicts, so it can be hashed, pickled and passed down freely. Nothing downstream opens a file.

Every bad input raises :class:`sitl.errors.ScenarioError` whose one-line message names the file, the
field path inside it (``faults[0].rotor``, ``reference.roll[1].bandwidth_rad_s``,
``controller.gains.K``) and what was expected. OS errors and YAML syntax errors are wrapped too.

Relative paths (``vehicle: ../vehicles/x.yaml``, ``gains_dir: ../gains``) are resolved against the
scenario file's folder; ``vehicle: paper-quad`` names a built-in vehicle, and a scenario argument may be
a built-in name (``paper/scenario1-nominal``): :mod:`sitl.catalog` tells names from paths and holds the
built-in data. Defaults are the :mod:`sitl.spec` dataclass defaults; the loader adds only one of its own,
the vehicle (:func:`default_vehicle_path`), because :class:`ScenarioSpec` has no default vehicle.

Adding a top-level section (say ``mavlink``) takes a field on :class:`ScenarioSpec` and one entry in
:data:`SCENARIO_KEYS` built from the schema nodes below (:class:`Record`, :class:`Number`, ...);
overrides and error messages then work for it with no other change. The ``link`` section
(:class:`mavlink_bridge.link.LinkSpec`) is the example of a section with merge rules of its own: a preset,
then ``both``, then ``up`` / ``down`` (see :class:`_LinkNode`).

Called by the CLI and the runner; :func:`controller_spec` serves ``--controller NAME[:PRESET]``.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import functools
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import yaml

from controller.reference import SIGNALS
from controller.registry import CONTROLLER_NAMES, gains_from_mapping
from controller.types import AXES
from mavlink_bridge.frozen import FrozenDict
from mavlink_bridge.link_spec import (
    JITTER_KINDS,
    LOSS_KINDS,
    PRESETS,
    DirectionSpec,
    JitterSpec,
    LinkSpec,
    LossSpec,
    Outage,
)

from .catalog import gains_dir as _builtin_gains_dir, is_path_text, resolve_scenario, resolve_vehicle
from .catalog import default_vehicle_path as _builtin_vehicle_path
from .errors import ScenarioError, clipped
from .spec import (
    CLOCK_MODES,
    AxisDisturbance,
    ChatteringCriterion,
    ControllerSpec,
    CriteriaSpec,
    DefaultVerdictSpec,
    DisturbanceSpec,
    EstimateCriterion,
    GustSpec,
    LossOfEffectiveness,
    ReferenceSpec,
    SaturationCriterion,
    ScenarioSpec,
    SensorNoiseSpec,
    SettlingCriterion,
    StuckRotor,
    TrackingCriterion,
    UncertaintySpec,
    WindowSpec,
)
from .verdict import anchor_time, holding_tilt_rad, window_bounds
from .vehicle import VehicleParams, finite_number as _finite, vehicle_from_mapping

__all__ = [
    "load_scenario",
    "scenario_from_mapping",
    "link_from_mapping",
    "controller_spec",
    "parse_override",
    "load_yaml",
    "default_gains_dir",
    "default_vehicle_path",
    "SCENARIO_KEYS",
    "FrozenDict",
    "Node",
    "Number",
    "Integer",
    "Boolean",
    "Text",
    "Vector3",
    "ListOf",
    "Record",
    "Tagged",
    "Nullable",
]

def default_gains_dir() -> Path:
    """The built-in gains folder (:func:`sitl.catalog.gains_dir`): ``<controller>.yaml`` files."""
    return _builtin_gains_dir()


def default_vehicle_path() -> Path:
    """The built-in vehicle of a scenario that names none (:func:`sitl.catalog.default_vehicle_path`)."""
    return _builtin_vehicle_path()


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
# YAML


_SafeLoader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml's C parser when PyYAML has it


class _StrictLoader(_SafeLoader):  # type: ignore[misc, valid-type]
    """Safe loader that rejects duplicate keys and reads ``1e-3`` as a float (YAML 1.1 wants ``1.0e-3``).

    A node PyYAML's constructors fail on with a plain exception (``!!float abc``: ValueError, ``!!bool x``:
    KeyError, a bad ``!!timestamp``: AttributeError, ``!!map [1]``: TypeError, an int of more digits than
    ``int()`` converts: ValueError) is a ConstructorError at that node, like every other YAML error.
    """

    def construct_object(self, node: yaml.Node, deep: bool = False) -> Any:
        try:
            return super().construct_object(node, deep=deep)
        except yaml.YAMLError:
            raise
        except (ValueError, TypeError, KeyError, AttributeError, IndexError, OverflowError) as exc:
            value = node.value if isinstance(node, yaml.ScalarNode) else type(node).__name__
            shown = repr(value) if len(repr(value)) <= 40 else repr(value)[:37] + "..."
            raise yaml.constructor.ConstructorError(
                None, None, f"cannot read {shown} as {node.tag} ({type(exc).__name__})", node.start_mark
            ) from None

    def get_single_node(self) -> yaml.Node | None:
        """The document's node graph, refused past :data:`YAML_LIMITS` before anything is constructed."""
        node = super().get_single_node()
        if node is not None:
            _check_expansion(node)
        return node


#: What the loader will expand. The committed files have at most 200 nodes; a "billion laughs" document
#: (nested anchors, 9^9 leaves in a few hundred bytes) would take minutes and gigabytes to walk, copy or
#: print. At 10,000 nodes, freezing and copying the document stays within a few tens of milliseconds.
YAML_LIMITS = {"bytes": 1 << 20, "aliases": 500, "nodes": 10_000}


class _PastLimits(yaml.constructor.ConstructorError):
    """Well-formed YAML the loader refuses to expand (:data:`YAML_LIMITS`)."""


def _check_expansion(root: yaml.Node) -> None:
    """Raise a ConstructorError at the first node whose aliases take the document past :data:`YAML_LIMITS`.

    The composed graph shares aliased nodes, so its expanded size is counted once per distinct node
    (post-order, iterative: no recursion limit); an alias that refers to its own ancestor expands forever.
    """
    size: dict[int, int] = {}
    aliases = 0
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    open_ids: set[int] = set()
    while stack:
        node, done = stack.pop()
        key = id(node)
        if done:
            open_ids.discard(key)
            kids = node.value if isinstance(node, yaml.SequenceNode) else (
                [n for pair in node.value for n in pair] if isinstance(node, yaml.MappingNode) else [])
            total = 1 + sum(size[id(k)] for k in kids)
            if total > YAML_LIMITS["nodes"]:
                raise _PastLimits(
                    None, None, f"the aliases expand this to more than {YAML_LIMITS['nodes']:,} nodes (an alias "
                    "bomb?); write the values out", node.start_mark)
            size[key] = total
            continue
        if key in size or key in open_ids:
            aliases += 1
            if key in open_ids:
                raise _PastLimits(
                    None, None, "an alias refers to a node that contains it (endless expansion)", node.start_mark)
            if aliases > YAML_LIMITS["aliases"]:
                raise _PastLimits(
                    None, None, f"more than {YAML_LIMITS['aliases']} aliases; write the values out", node.start_mark)
            continue
        open_ids.add(key)
        stack.append((node, True))
        if isinstance(node, yaml.SequenceNode):
            stack.extend((n, False) for n in reversed(node.value))
        elif isinstance(node, yaml.MappingNode):
            stack.extend((n, False) for pair in reversed(node.value) for n in reversed(pair))


def _construct_mapping(loader: _StrictLoader, node: yaml.MappingNode) -> dict[Any, Any]:
    loader.flatten_mapping(node)
    seen: set[Any] = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=True)
        try:
            duplicate = key in seen
            seen.add(key)
        except TypeError:  # unhashable key: construct_mapping reports it
            continue
        if duplicate:
            raise yaml.constructor.ConstructorError(
                "while constructing a mapping", node.start_mark, f"found duplicate key {clipped(key)}", key_node.start_mark
            )
    return loader.construct_mapping(node, deep=True)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
_StrictLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"), list("-+0123456789")
)


def _display(path: Path) -> str:
    """``path`` as messages show it: relative to the working directory when it is below it."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def _line_column(text: str, position: int) -> tuple[int, int]:
    """1-based (line, column) of character ``position`` of ``text``, counting YAML's line breaks."""
    breaks = list(re.finditer(r"\r\n|[\r\n\x85\u2028\u2029]", text[:position]))
    return len(breaks) + 1, position - (breaks[-1].end() if breaks else 0) + 1


def load_yaml(path: str | os.PathLike[str], source: str | None = None) -> Any:
    """Parse one YAML file, turning every OS or syntax error into a :class:`ScenarioError`.

    ``source`` is the name used in messages (default: the path as given). Malformed YAML is reported
    with its 1-based line and column; duplicate keys are malformed too.
    """
    name = os.fspath(path) if source is None else source
    try:
        with open(path, "rb") as file:
            raw = file.read(YAML_LIMITS["bytes"] + 1)  # never more than the limit into memory
        if len(raw) > YAML_LIMITS["bytes"]:
            raise ScenarioError(name, "", f"file too large: more than {YAML_LIMITS['bytes']:,} bytes")
        text = raw.decode("utf-8")
    except FileNotFoundError:
        raise ScenarioError(name, "", "file not found") from None
    except IsADirectoryError:
        raise ScenarioError(name, "", "is a directory, expected a YAML file") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(name, "", f"not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise ScenarioError(name, "", f"cannot read the file: {exc.strerror or exc}") from None
    try:
        return yaml.load(text, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc)
        if isinstance(exc, yaml.reader.ReaderError):  # no mark, a character position; str(exc) spans lines
            line, column = _line_column(text, exc.position)
            where = f" at line {line}, column {column}"
            char = f"#x{exc.character:04x}" if isinstance(exc.character, int) else repr(exc.character)
            problem = f"unacceptable character {char}: {exc.reason}"
        kind = "YAML refused" if isinstance(exc, _PastLimits) else "malformed YAML"
        raise ScenarioError(name, "", f"{kind}{where}: {problem}") from None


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
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not _finite(value):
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
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(ctx.source, path, f"expected {want}, got {_got(value)}")
        if (self.ge is not None and value < self.ge) or (self.le is not None and value > self.le):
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


# --------------------------------------------------------------------------------------------------
# Section nodes


def _signal_record(cls: type) -> Record:
    """Schema of one :mod:`controller.reference` signal class, read from its dataclass fields."""
    by_type = {"float": Number(), "int": Integer(), "bool": Boolean(), "str": Text()}
    nodes: dict[str, Node] = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        type_name = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", "")
        nodes[f.name] = by_type.get(type_name, Anything())
    return Record(cls, nodes)


_SIGNAL_TERM = Tagged({name: _signal_record(cls) for name, cls in SIGNALS.items()}, what="reference type")


class _VehicleNode(Node):
    """A vehicle file (a path relative to the scenario's folder, or a built-in name) or an inline mapping."""

    def _load(self, file: Path, ctx: _Context) -> VehicleParams:
        name = _display(file)
        return vehicle_from_mapping(load_yaml(file, name), name)

    def build(self, value: Any, path: str, ctx: _Context) -> VehicleParams:
        if isinstance(value, str):
            try:
                if is_path_text(value):
                    file = Path(os.path.normpath(ctx.base_dir / value))
                else:  # a built-in name, or a file there named without a suffix
                    file = Path(os.path.normpath(resolve_vehicle(value, ctx.base_dir)))
                found = file.is_file()
            except OSError as exc:  # e.g. ENAMETOOLONG (is_file swallows only "not found" errors)
                raise ScenarioError(ctx.source, path, f"cannot use this vehicle file path: {exc.strerror or exc}") from None
            except ScenarioError as exc:
                raise ScenarioError(ctx.source, path, f"vehicle {clipped(value)}: {exc.problem}") from None
            if not found:
                what = "is a directory, expected a YAML file" if file.is_dir() else "not found"
                raise ScenarioError(
                    ctx.source,
                    path,
                    f"vehicle file {_display(file)} {what} (paths are relative to the scenario's folder)",
                )
            vehicle = self._load(file, ctx)
        elif isinstance(value, Mapping):
            vehicle = vehicle_from_mapping(value, ctx.source, prefix=f"{path}.")
        else:
            raise ScenarioError(
                ctx.source, path, f"expected a vehicle file path or a mapping of vehicle parameters, got {_got(value)}"
            )
        ctx.vehicle = vehicle
        return vehicle

    def absent(self, path: str, ctx: _Context) -> VehicleParams:
        ctx.vehicle = self._load(default_vehicle_path(), ctx)
        return ctx.vehicle

    def child(self, key: Any, raw: Any) -> Node | None:
        return FreeMapping() if isinstance(raw, Mapping) and isinstance(key, str) else None

    def expected_children(self, raw: Any) -> str:
        where = "not in the file (the default vehicle file applies)" if raw is None else "a file path here"
        return f"the vehicle is {where}: override `vehicle` as a whole, or write it inline"


class _GainsDirNode(Node):
    """``gains_dir``: the folder of the ``<controller>.yaml`` gains files, relative to the scenario's folder.

    Absent: the loader's ``gains_dir`` argument, else the built-in gains (the field is then None). Built
    before ``controller``, which reads it, and kept on the spec so that ``--controller`` reads it too.
    """

    def build(self, value: Any, path: str, ctx: _Context) -> str:
        if not isinstance(value, str) or not value.strip():
            raise ScenarioError(ctx.source, path, f"expected a folder path, got {_got(value)}")
        folder = Path(os.path.normpath(ctx.base_dir / os.path.expanduser(value)))
        try:
            found = folder.is_dir()
        except OSError as exc:
            raise ScenarioError(ctx.source, path, f"cannot use this folder path: {exc.strerror or exc}") from None
        if not found:
            raise ScenarioError(
                ctx.source, path, f"gains folder {_display(folder)} not found (paths are relative to the scenario's folder)"
            )
        ctx.gains_dir = folder
        return str(folder.resolve())

    def absent(self, path: str, ctx: _Context) -> Any:
        return _OMIT if ctx.gains_dir == default_gains_dir() else str(Path(ctx.gains_dir).resolve())


class _RotorSpeed(Number):
    """A rotor speed (rpm) within the limits of the scenario's vehicle."""

    def build(self, value: Any, path: str, ctx: _Context) -> float:
        speed = super().build(value, path, ctx)
        vehicle = ctx.vehicle
        if vehicle is not None and not vehicle.rotor_min_rpm <= speed <= vehicle.rotor_max_rpm:
            raise ScenarioError(
                ctx.source,
                path,
                f"expected a speed within the vehicle's rotor limits [{_fmt(vehicle.rotor_min_rpm)}, "
                f"{_fmt(vehicle.rotor_max_rpm)}] rpm, got {_got(value)}",
            )
        return speed


_ROTOR = Integer(ge=1, le=4)
_FAULT = Tagged(
    {
        "loss_of_effectiveness": Record(
            LossOfEffectiveness,
            {
                "rotor": _ROTOR,
                "t_s": Number(ge=0.0),
                "loss": Number(ge=0.0, le=1.0),
                "thrust_loss": Number(ge=0.0, le=1.0),
                "drag_loss": Number(ge=0.0, le=1.0),
                "ramp_s": Number(ge=0.0),
                "end_s": Number(ge=0.0),
            },
        ),
        "stuck": Record(
            StuckRotor,
            {"rotor": _ROTOR, "t_s": Number(ge=0.0), "speed_rpm": _RotorSpeed(ge=0.0), "end_s": Number(ge=0.0)},
        ),
    },
    what="fault type",
)

_AXIS_DISTURBANCE = Record(
    AxisDisturbance,
    {
        "constant_nm": Number(),
        "sine_amplitude_nm": Number(ge=0.0),
        "sine_frequency_rad_s": Number(ge=0.0),
        "sine_phase_rad": Number(),
        "steps": ListOf(
            Record(
                lambda t_s, torque_nm: (t_s, torque_nm),
                {"t_s": Number(ge=0.0), "torque_nm": Number()},
                required=("t_s", "torque_nm"),
            )
        ),
    },
)


class _DisturbanceNode(Record):
    """Per-axis torques plus ``all_axes`` (the same torque on every axis; exclusive with per-axis keys)."""

    def __init__(self) -> None:
        gusts = Record(
            GustSpec,
            {"rate_per_s": Number(ge=0.0), "duration_s": Number(gt=0.0), "amplitude_std_nm": Vector3(Number(ge=0.0))},
        )
        fields: dict[str, Node] = {axis: _AXIS_DISTURBANCE for axis in AXES}
        fields.update(all_axes=_AXIS_DISTURBANCE, gusts=gusts)
        super().__init__(DisturbanceSpec, fields)

    def build(self, value: Any, path: str, ctx: _Context) -> DisturbanceSpec:
        kwargs = self.build_fields(value, path, ctx)
        if "all_axes" in kwargs:
            both = [axis for axis in AXES if axis in kwargs]
            if both:
                raise ScenarioError(
                    ctx.source,
                    _join(path, "all_axes"),
                    f"cannot be combined with {_join(path, both[0])}; give all_axes or per-axis entries, not both",
                )
            common = kwargs.pop("all_axes")
            kwargs.update({axis: common for axis in AXES})
        return self.make(kwargs, path, ctx)


class _ControllerNode(Record):
    """``{name, preset, gains}``: the preset of ``<gains_dir>/<name>.yaml`` merged with ``gains``."""

    def __init__(self) -> None:
        super().__init__(
            ControllerSpec,
            {
                "name": Text(tuple(CONTROLLER_NAMES), what="controller"),
                "preset": Text(nonempty=True),
                "gains": FreeMapping(),
            },
        )

    def build(self, value: Any, path: str, ctx: _Context) -> ControllerSpec:
        kwargs = self.build_fields(value, path, ctx)
        return _controller_spec(
            kwargs["name"], kwargs.get("preset", "paper"), kwargs.get("gains"), ctx.gains_dir, ctx.source, f"{path}."
        )


def _axis_bounds(item: Number = Number(gt=0.0)) -> Record:
    # Built even when absent so that the field is a FrozenDict (hashable), not the dataclass's dict().
    return Record(
        lambda **bounds: FrozenDict(bounds),
        {axis: item for axis in AXES},
        required=(),
        what="axis",
        build_when_absent=True,
    )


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


# --------------------------------------------------------------------------------------------------
# The link section: preset, then `both`, then `up` / `down`, merged key by key


def _given(**values: Any) -> dict[str, Any]:
    """Factory of an overlay record: the validated keys that were given, nothing else."""
    return values


_JITTER_OVERLAY = Record(
    _given,
    {
        "kind": Text(JITTER_KINDS, what="jitter kind"),
        "width_s": Number(ge=0.0),
        "mean_s": Number(),
        "std_s": Number(ge=0.0),
        "scale_s": Number(ge=0.0),
        "shape": Number(ge=0.1),
    },
    required=(),
)
_LOSS_OVERLAY = Record(
    _given,
    {"kind": Text(LOSS_KINDS, what="loss kind"), "rate": Number(ge=0.0, lt=1.0), "mean_burst": Number(ge=1.0)},
    required=(),
)
# Keys a per_message entry may set: everything but the serial line (baud, queue_limit), which is the
# direction's, and per_message itself.
_MESSAGE_KEYS: dict[str, Node] = {
    "latency_s": Number(ge=0.0),
    "jitter": _JITTER_OVERLAY,
    "loss": _LOSS_OVERLAY,
    "duplicate_p": Number(ge=0.0, le=1.0),
    "reorder_p": Number(ge=0.0, le=1.0),
    "reorder_delay_s": Number(ge=0.0),
    "outages": ListOf(Record(Outage, {"t_start_s": Number(ge=0.0), "t_end_s": Number(ge=0.0)})),
    "in_order": Boolean(),
}
_KINDED: dict[str, type] = {"jitter": JitterSpec, "loss": LossSpec}  # a new `kind` replaces the whole model


@functools.cache
def _mavlink_message_names() -> frozenset[str]:
    """Message names of pymavlink's MAVLink 2 ``common`` dialect (the one our endpoints speak)."""
    from pymavlink.dialects.v20 import common  # imported lazily: only per_message needs it

    return frozenset(cls.msgname for cls in common.mavlink_map.values())


class _MessageMap(FreeMapping):
    """``per_message``: MAVLink message name -> overlay of that type's spec (names checked)."""

    def __init__(self, item: Node) -> None:
        self.item = item

    def build(self, value: Any, path: str, ctx: _Context) -> dict[str, Any]:
        if not isinstance(value, Mapping):
            raise ScenarioError(
                ctx.source, path, f"expected a mapping of MAVLink message names to link settings, got {_got(value)}"
            )
        names = _mavlink_message_names()
        built: dict[str, Any] = {}
        for name, overlay in value.items():
            sub = _join(path, name)
            if not isinstance(name, str) or name not in names:
                close = difflib.get_close_matches(str(name).upper(), names, n=1)
                hint = f"; did you mean {close[0]}?" if close else ""
                raise ScenarioError(
                    ctx.source, sub, f"unknown MAVLink message name {name!r} (common dialect, e.g. ATTITUDE){hint}"
                )
            if isinstance(overlay, Mapping):
                for key in ("baud", "queue_limit"):
                    if key in overlay:
                        raise ScenarioError(
                            ctx.source,
                            _join(sub, key),
                            f"the serial line belongs to the whole direction: set {key} on {path.rsplit('.', 1)[0]}, "
                            "not per message",
                        )
            built[name] = self.item.build(overlay, sub, ctx)
        return built

    def child(self, key: Any, raw: Any) -> Node | None:
        return self.item if isinstance(key, str) else None

    def expected_children(self, raw: Any) -> str:
        return "expected a MAVLink message name, e.g. ATTITUDE_QUATERNION"


_MESSAGE_OVERLAY = Record(_given, _MESSAGE_KEYS, required=())
_DIRECTION_OVERLAY = Record(
    _given,
    {
        **_MESSAGE_KEYS,
        "baud": Nullable(Number(gt=0.0)),
        "queue_limit": Integer(ge=0),
        "per_message": _MessageMap(_MESSAGE_OVERLAY),
    },
    required=(),
)


def _construct(factory: Callable[..., Any], kwargs: dict[str, Any], origins: Mapping[str, str], fallback: str,
               ctx: _Context) -> Any:
    """``factory(**kwargs)``; a ``ValueError`` is reported at the path that set the key it names."""
    try:
        return factory(**kwargs)
    except (ValueError, TypeError) as exc:
        key = _blame(str(exc), kwargs)
        if key is None:
            raise ScenarioError(ctx.source, fallback, str(exc)) from None
        where = origins.get(key) or _join(fallback, key)
        raise ScenarioError(ctx.source, where, _without_key(str(exc), key)) from None


def _overlay_direction(
    base: DirectionSpec,
    layers: list[tuple[str, Mapping[str, Any] | None]],
    path: str,
    ctx: _Context,
    origins: Mapping[str, str] | None = None,
) -> DirectionSpec:
    """``base`` with the overlays of ``layers`` (``(path of the overlay, keys given)``, in order) on top.

    Plain keys replace. ``jitter`` and ``loss`` merge key by key into the current model, except that an
    overlay giving ``kind`` starts a fresh model of that kind. ``outages`` replaces the whole list.
    ``per_message`` entries are built last, each from the finished direction plus its own overlays.
    Errors from the spec classes are reported at the overlay key that set the value they name.
    """
    values = {f.name: getattr(base, f.name) for f in dataclasses.fields(DirectionSpec) if f.name != "per_message"}
    nested = {key: dataclasses.asdict(getattr(base, key)) for key in _KINDED}
    where: dict[str, str] = dict(origins or {})  # "latency_s", "jitter.width_s" -> path that set it
    model_path = {key: _join(path, key) for key in _KINDED}  # where a model's missing key is reported
    messages: dict[str, list[tuple[str, Mapping[str, Any]]]] = {}
    for layer_path, overlay in layers:
        for key, value in (overlay or {}).items():
            key_path = _join(layer_path, key)
            if key in _KINDED:
                if "kind" in value:
                    nested[key] = dataclasses.asdict(_KINDED[key]())
                    where = {k: v for k, v in where.items() if not k.startswith(f"{key}.")}
                model_path[key] = key_path
                for sub, sub_value in value.items():
                    nested[key][sub] = sub_value
                    where[f"{key}.{sub}"] = _join(key_path, sub)
            elif key == "per_message":
                for name, entry in value.items():
                    messages.setdefault(name, []).append((_join(key_path, name), entry))
            else:
                values[key] = value
                where[key] = key_path
    for key, factory in _KINDED.items():
        inner = {k.split(".", 1)[1]: v for k, v in where.items() if k.startswith(f"{key}.")}
        values[key] = _construct(factory, nested[key], inner, model_path[key], ctx)
    direction = _construct(DirectionSpec, values, where, path, ctx)
    if not messages and not base.per_message:
        return direction
    entries = dict(base.per_message)
    for name, entry_layers in messages.items():
        entry_base = dataclasses.replace(
            entries.get(name, direction), baud=direction.baud, queue_limit=direction.queue_limit
        )
        entry_path = _join(_join(path, "per_message"), name)
        entries[name] = _overlay_direction(entry_base, entry_layers, entry_path, ctx, where)
    return _construct(DirectionSpec, {**values, "per_message": entries}, where, path, ctx)


class _LinkNode(Record):
    """``link``: an optional ``preset`` (:data:`mavlink_bridge.link.PRESETS`, default ideal), then the
    ``both`` overlay (applied to up and to down), then the ``up`` / ``down`` overlays, so a key in ``up``
    wins over the same key in ``both``. Each overlay holds any :class:`DirectionSpec` keys."""

    def __init__(self) -> None:
        super().__init__(
            LinkSpec,
            {
                "preset": Text(tuple(PRESETS), what="link preset"),
                "both": _DIRECTION_OVERLAY,
                "up": _DIRECTION_OVERLAY,
                "down": _DIRECTION_OVERLAY,
            },
        )

    def build(self, value: Any, path: str, ctx: _Context) -> LinkSpec:
        given = self.build_fields(value, path, ctx)
        preset = given.get("preset")
        base = PRESETS[preset] if preset is not None else LinkSpec()
        both = (_join(path, "both"), given.get("both"))
        up, down = (
            _overlay_direction(
                getattr(base, name), [both, (_join(path, name), given.get(name))], _join(path, name), ctx
            )
            for name in ("up", "down")
        )
        return LinkSpec(up=up, down=down, preset=preset)


class _ScenarioNode(Record):
    """The top level: :data:`SCENARIO_KEYS`, then the checks that span several keys."""

    def build(self, value: Any, path: str, ctx: _Context) -> ScenarioSpec:
        if not isinstance(value, Mapping):
            got = "an empty file" if value is None else _got(value)
            raise ScenarioError(
                ctx.source, path, f"expected a mapping of scenario keys {self.allowed()} at the top level, got {got}"
            )
        spec = self.factory(source=ctx.source, **self.build_fields(value, path, ctx))
        period = spec.control_period_s
        if spec.physics_dt_s > period * (1.0 + 1e-9):
            raise ScenarioError(
                ctx.source,
                "physics_dt_s",
                f"expected a physics step <= the control period 1/control_rate_hz = {_fmt(period)} s, "
                f"got {_fmt(spec.physics_dt_s)}",
            )
        control_steps = spec.duration_s * spec.control_rate_hz
        if not control_steps >= 1.0 - 1e-9:
            raise ScenarioError(
                ctx.source, "duration_s",
                f"expected at least one control period (1/control_rate_hz = {_fmt(period)} s), got {_fmt(spec.duration_s)} s",
            )
        physics_steps = spec.duration_s / spec.physics_dt_s
        if not physics_steps <= MAX_PHYSICS_STEPS:
            raise ScenarioError(
                ctx.source, "duration_s",
                f"expected at most {MAX_PHYSICS_STEPS:.0e} physics steps (duration_s / physics_dt_s), "
                f"got {physics_steps:.3g}",
            )
        _check_criteria(spec)
        return spec


#: The longest run the loader accepts, in physics steps: a week of simulated time at 1 kHz is 6e8. Beyond it
#: the numbers stop being a run (a step count that overflows, a step of 1e-320 s).
MAX_PHYSICS_STEPS = 1e9


#: Top-level scenario keys, in build order (``vehicle`` before ``faults``, which check rotor limits).
#: Each key is also the :class:`ScenarioSpec` field it fills. Add a section by adding an entry.
SCENARIO_KEYS: dict[str, Node] = {
    "name": Text(nonempty=True),
    "description": Text(),
    "vehicle": _VehicleNode(),
    "gains_dir": _GainsDirNode(),  # before ``controller``, which reads it
    "duration_s": Number(gt=0.0),
    "physics_dt_s": Number(gt=0.0),
    "control_rate_hz": Number(gt=0.0),
    "seed": Integer(ge=0),
    "clock": Text(tuple(CLOCK_MODES), what="clock mode"),
    "divergence_limit_rad": Number(gt=0.0),
    "reference": Record(ReferenceSpec, {axis: ListOf(_SIGNAL_TERM) for axis in AXES}, what="axis"),
    "disturbance": _DisturbanceNode(),
    "uncertainty": Record(
        UncertaintySpec, {k: Number(gt=0.0) for k in ("inertia_scale", "thrust_coeff_scale", "drag_coeff_scale")}
    ),
    "faults": ListOf(_FAULT),
    "sensor_noise": Record(
        SensorNoiseSpec,
        {
            "angle_std_rad": Number(ge=0.0),
            "rate_std_rad_s": Number(ge=0.0),
            "angle_bias_rad": Vector3(),
            "rate_bias_rad_s": Vector3(),
        },
    ),
    "controller": _ControllerNode(),
    "link": _LinkNode(),
    "criteria": _CRITERIA,
}


def _root() -> _ScenarioNode:
    # Built per call so that entries added to SCENARIO_KEYS after import take effect.
    return _ScenarioNode(ScenarioSpec, SCENARIO_KEYS, what="scenario key")


# --------------------------------------------------------------------------------------------------
# Controllers and gains


@dataclass
class _GainsFile:
    source: str
    presets: dict[str, Mapping[str, Any]] = field(default_factory=dict)


def _load_gains_file(name: str, gains_dir: Path, source: str, path: str) -> _GainsFile:
    file = Path(gains_dir) / f"{name}.yaml"
    shown = _display(file)
    if not file.is_file():
        raise ScenarioError(source, path, f"gains file {shown} for controller {name!r} not found")
    data = load_yaml(file, shown)
    if not isinstance(data, Mapping):
        raise ScenarioError(shown, "", f"expected a mapping {{presets: {{<preset>: {{...}}}}}}, got {_got(data)}")
    for key in data:
        if key not in ("presets", "description"):
            raise ScenarioError(shown, _join("", key), "unknown key; expected one of ['description', 'presets']")
    presets = data.get("presets")
    if not isinstance(presets, Mapping) or not presets:
        raise ScenarioError(
            shown, "presets", f"expected a mapping of presets {{<preset>: {{<gain>: value}}}}, got {_got(presets)}"
        )
    for preset, gains in presets.items():
        if not isinstance(gains, Mapping):
            raise ScenarioError(shown, _join("presets", preset), f"expected a mapping of gains, got {_got(gains)}")
    return _GainsFile(shown, {str(k): v for k, v in presets.items()})


def _merge(base: Mapping[str, Any], overrides: Mapping[str, Any], source: str, path: str, what: str) -> dict[str, Any]:
    """``base`` with ``overrides`` on top; nested mappings merge; a key absent from ``base`` is an error."""
    merged = dict(base)
    for key, value in overrides.items():
        sub = _join(path, key)
        if key not in base:
            raise ScenarioError(source, sub, f"unknown {what}; expected one of {sorted(map(str, base))}")
        if isinstance(base[key], Mapping) and isinstance(value, Mapping):
            merged[key] = _merge(base[key], value, source, sub, what)
        else:
            merged[key] = value
    return merged


def _controller_spec(
    name: Any, preset: Any, overrides: Mapping[str, Any] | None, gains_dir: Path, source: str, prefix: str
) -> ControllerSpec:
    name = Text(tuple(CONTROLLER_NAMES), what="controller").build(
        name, f"{prefix}name", _Context(source, Path("."), gains_dir)
    )
    preset = Text(nonempty=True).build(preset, f"{prefix}preset", _Context(source, Path("."), gains_dir))
    overrides = {} if overrides is None else overrides
    if not isinstance(overrides, Mapping):
        raise ScenarioError(source, f"{prefix}gains", f"expected a mapping of gain overrides, got {_got(overrides)}")
    gains_file = _load_gains_file(name, gains_dir, source, f"{prefix}name")
    if preset not in gains_file.presets:
        raise ScenarioError(
            source,
            f"{prefix}preset",
            f"unknown preset {preset!r} for {name}; expected one of {sorted(gains_file.presets)} "
            f"(from {gains_file.source})",
        )
    gains = _freeze(_merge(gains_file.presets[preset], overrides, source, f"{prefix}gains", f"{name} gain"))
    try:
        gains_from_mapping(name, gains)
    except (ValueError, TypeError, OverflowError) as exc:
        key = _blame(str(exc), gains)
        if isinstance(exc, OverflowError):  # float(huge int): the message names no gain, the value does
            key = next((k for k, v in gains.items() if not all(
                _finite(x) for x in (v if isinstance(v, tuple) else (v,)) if isinstance(x, int))), key)
            exc = ValueError(f"expected finite numbers, got an integer too large for a float ({exc})")
        if key is not None and key in overrides:
            raise ScenarioError(source, _join(f"{prefix}gains", key), _without_key(str(exc), str(key))) from None
        if key is not None:
            raise ScenarioError(gains_file.source, _join(_join("presets", preset), key), _without_key(str(exc), str(key))) from None
        raise ScenarioError(
            source, f"{prefix}gains", f"{exc} (preset {preset!r} of {gains_file.source} with the overrides)"
        ) from None
    return ControllerSpec(name=name, preset=preset, gains=gains)


def controller_spec(
    name: str,
    preset: str = "paper",
    overrides: Mapping[str, Any] | None = None,
    gains_dir: str | os.PathLike[str] | None = None,
    *,
    source: str = "<controller>",
) -> ControllerSpec:
    """The :class:`ControllerSpec` for controller ``name`` with gains preset ``preset`` plus ``overrides``.

    Reads ``<gains_dir>/<name>.yaml`` (default :func:`default_gains_dir`), merges ``overrides`` (keys must
    be knobs of the preset) over the preset and validates the result with
    :func:`controller.registry.gains_from_mapping`. ``source`` names the caller in messages (the CLI
    passes ``--controller``). Raises :class:`ScenarioError` for an unknown controller, preset or gain.
    """
    folder = default_gains_dir() if gains_dir is None else Path(gains_dir)
    return _controller_spec(name, preset, overrides, folder, source, "")


# --------------------------------------------------------------------------------------------------
# Overrides

_SEGMENT = re.compile(r"([^.\[\]]+)((?:\[\d+\])*)")


def _parse_path(dotted: str, source: str) -> list[str | int]:
    """``faults[0].loss`` or ``faults.0.loss`` -> ``['faults', 0, 'loss']``."""
    keys: list[str | int] = []
    for part in str(dotted).split("."):
        m = _SEGMENT.fullmatch(part)
        if m is None:
            raise ScenarioError(
                source, str(dotted), "malformed override path; expected dotted keys like faults[0].loss"
            )
        head = m.group(1)
        keys.append(int(head) if head.isdigit() else head)
        keys.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    return keys


def _canonical(keys: list[str | int]) -> str:
    path = ""
    for key in keys:
        path = _join(path, key)
    return path


def _apply_override(data: dict[str, Any], keys: list[str | int], value: Any, root: Node, source: str) -> None:
    """Set ``value`` at ``keys`` in ``data``, refusing a path the schema does not have."""
    node, container, path = root, data, ""
    for i, key in enumerate(keys):
        sub = _join(path, key)
        child = node.child(key, container)
        if child is None:
            raise ScenarioError(source, sub, f"override of an unknown key: {node.expected_children(container)}")
        if isinstance(key, int):
            if not isinstance(container, list) or not 0 <= key < len(container):
                count = len(container) if isinstance(container, list) else 0
                entries = "1 entry" if count == 1 else f"{count} entries"
                raise ScenarioError(source, sub, f"override index out of range: {path or 'the value'} has {entries}")
        elif not isinstance(container, dict):
            raise ScenarioError(
                source, path, f"cannot override {sub}: {path} is {_got(container)} in the file, not a mapping"
            )
        if i == len(keys) - 1:
            container[key] = _thaw(value)
            return
        nxt = container.get(key) if isinstance(container, dict) else container[key]
        if nxt is None and isinstance(child, (Record, FreeMapping)):  # e.g. a section the file omits
            nxt = container[key] = {}
        node, container, path = child, nxt, sub


def parse_override(text: str) -> tuple[str, Any]:
    """``"disturbance.roll.constant_nm=0.1"`` -> ``("disturbance.roll.constant_nm", 0.1)``.

    The value is parsed as YAML (``5`` is an int, ``[1, 2, 3]`` a list, ``pid`` a string). For a
    ``--set KEY=VALUE`` command-line option.
    """
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ScenarioError("<override>", text, "expected KEY=VALUE, e.g. disturbance.roll.constant_nm=0.1")
    try:
        value = yaml.load(raw, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        raise ScenarioError(
            "<override>", key.strip(), f"value {clipped(raw)} is not valid YAML: {getattr(exc, 'problem', exc)}"
        ) from None
    return key.strip(), value


# --------------------------------------------------------------------------------------------------
# Entry points


def scenario_from_mapping(
    data: Any,
    source: str,
    base_dir: str | os.PathLike[str],
    overrides: Mapping[str, Any] | None = None,
    *,
    gains_dir: str | os.PathLike[str] | None = None,
) -> ScenarioSpec:
    """Validate the parsed scenario ``data`` (with ``overrides`` applied first) into a :class:`ScenarioSpec`.

    Parameters
    ----------
    data : mapping
        The scenario as parsed from YAML. Not modified.
    source : str
        Name of the file ``data`` came from, used in every message and stored as ``spec.source``.
    base_dir : path
        Folder that relative paths in ``data`` (``vehicle``) are resolved against.
    overrides : mapping of str to value, optional
        Dotted paths into the raw mapping, e.g. ``{"controller.name": "pid", "faults[0].loss": 0.2}``,
        applied before validation. Each path must exist in the schema (:data:`SCENARIO_KEYS`);
        intermediate mappings are created when the file lacks them, list entries must exist.
    gains_dir : path, optional
        Folder of the ``<controller>.yaml`` gains files (default :func:`default_gains_dir`).

    Raises
    ------
    ScenarioError
        For any invalid value, naming ``source``, the field path and what was expected. An error in an
        overridden value says so.
    """
    root = _root()
    ctx = _Context(source, Path(base_dir), default_gains_dir() if gains_dir is None else Path(gains_dir))
    applied: list[tuple[str, Any]] = []
    if overrides:
        if not isinstance(data, Mapping):
            got = "an empty file" if data is None else _got(data)
            raise ScenarioError(source, "", f"expected a mapping of scenario keys at the top level, got {got}")
        data = _thaw(data)
        for dotted, value in overrides.items():
            keys = _parse_path(dotted, source)
            _apply_override(data, keys, value, root, source)
            applied.append((_canonical(keys), value))
    try:
        return root.build(data, "", ctx)
    except ScenarioError as exc:
        for path, value in applied:
            if exc.source == source and (exc.path == path or exc.path.startswith((f"{path}.", f"{path}["))):
                raise ScenarioError(exc.source, exc.path, f"{exc.problem} (set by override {path}={clipped(value)})") from None
        raise


def link_from_mapping(data: Any, source: str, *, path: str = "link") -> LinkSpec:
    """Validate a ``link`` section on its own (as a scenario's ``link:`` key) into a :class:`LinkSpec`.

    For tools that read a link without a scenario (the wall-time relay's link file). ``path`` is where
    the section sits in ``source`` (``""`` when the file is the section itself); errors are
    :class:`ScenarioError` naming ``source`` and the path, as for a scenario.
    """
    return _LinkNode().build(data, path, _Context(source, Path("."), default_gains_dir()))


def load_scenario(
    path: str | os.PathLike[str],
    overrides: Mapping[str, Any] | None = None,
    *,
    gains_dir: str | os.PathLike[str] | None = None,
) -> ScenarioSpec:
    """Read and validate the scenario file ``path``; see :func:`scenario_from_mapping` for ``overrides``.

    ``path`` given as a ``str`` may also be a built-in scenario's name (``paper/scenario1-nominal``; the
    rules are in :mod:`sitl.catalog`). Raises :class:`ScenarioError` (never ``FileNotFoundError`` or
    ``yaml.YAMLError``) for a missing or unreadable file, malformed YAML, or any invalid value.
    """
    source = os.fspath(path)
    file = resolve_scenario(path)
    if file.is_dir():
        raise ScenarioError(source, "", "is a directory, expected a YAML file (compare runs every scenario in a directory or set)")
    data = load_yaml(file, source)
    return scenario_from_mapping(data, source, file.parent, overrides, gains_dir=gains_dir)
