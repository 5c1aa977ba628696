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
:data:`SCENARIO_KEYS` built from the schema nodes of :mod:`sitl.schema` (:class:`Record`, :class:`Number`, ...);
overrides and error messages then work for it with no other change. The ``link`` section
(:class:`mavlink_bridge.link.LinkSpec`) is the example of a section with merge rules of its own: a preset,
then ``both``, then ``up`` / ``down`` (:mod:`sitl.scenario_link`); the criteria are
:mod:`sitl.scenario_criteria`, the YAML reading :mod:`sitl.yaml_load`.

Called by the CLI and the runner; :func:`controller_spec` serves ``--controller NAME[:PRESET]``.
"""

from __future__ import annotations

import dataclasses
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import yaml

from controller.numbers import is_real
from controller.reference import SIGNALS
from controller.registry import CONTROLLER_NAMES, gains_from_mapping
from controller.types import AXES
from mavlink_bridge.frozen import FrozenDict
from mavlink_bridge.link_spec import (
    LinkSpec,
)

from .schema import (
    Anything,
    Boolean,
    FreeMapping,
    Integer,
    ListOf,
    Node,
    Nullable,
    Number,
    Record,
    Tagged,
    Text,
    Vector3,
    _Context,
    _OMIT,
    _blame,
    _fmt,
    _freeze,
    _got,
    _join,
    _thaw,
    _without_key,
)
from .scenario_criteria import _CRITERIA, _check_criteria
from .scenario_link import _LinkNode
from .yaml_load import parse_yaml_value, _display, load_yaml
from .catalog import gains_dir as _builtin_gains_dir, is_path_text, resolve_scenario, resolve_vehicle
from .catalog import default_vehicle_path as _builtin_vehicle_path
from .errors import ScenarioError, clipped
from .spec import (
    CLOCK_MODES,
    AxisDisturbance,
    ControllerSpec,
    DisturbanceSpec,
    GustSpec,
    LossOfEffectiveness,
    ReferenceSpec,
    ScenarioSpec,
    SensorNoiseSpec,
    StuckRotor,
    UncertaintySpec,
)
from .vehicle import VehicleParams, vehicle_from_mapping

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
                is_real(x) for x in (v if isinstance(v, tuple) else (v,)) if isinstance(x, int))), key)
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
    node: Node = root
    container: Any = data  # a mapping or a list, as the walk goes down
    path = ""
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
        value = parse_yaml_value(raw)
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
