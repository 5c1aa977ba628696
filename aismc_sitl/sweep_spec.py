"""What a sweep runs: :class:`SweepSpec` (from Python, options or a sweep YAML file), its points and their
overrides; no running here (:mod:`aismc_sitl.sweep` runs them)."""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence



from controller.numbers import is_integer, is_real
from controller.types import AXES
from sitl.errors import ScenarioError
from sitl.catalog import resolve_scenario
from sitl.scenario import load_scenario, load_yaml





STATUSES = ("completed", "diverged", "crashed", "timeout")
TRANSPORTS = ("mavlink", "inprocess")
#: ``engine`` of an in-process sweep: ``auto`` flies the points the batched engine (:mod:`sitl.batch`) can run
#: as batches and the rest one by one with the scalar engine (each row and ``sweep.json`` say which);
#: ``scalar`` flies every point one by one.
ENGINES = ("auto", "scalar")
LATENCY_PATH = "link.both.latency_s"
LOSS_RATE_PATH = "link.both.loss.rate"
#: Kind of loss set beside a ``*.loss.rate`` axis value > 0 (unless the kind is given explicitly).
LOSS_KIND_FOR_RATE = "bernoulli"
#: Extra wall time (s) after ``point_timeout_s`` before a point is stopped from outside: in-process the
#: run stops itself at the next 1 % of progress; the launcher may spend ~45 s more on start and stop.
HARD_GRACE_S = {"inprocess": 2.0, "mavlink": 60.0}
#: Point timeout (wall s) when none is given: ``max(DEFAULT_TIMEOUT_MIN_S, DEFAULT_TIMEOUT_PER_SIM_S x duration)``.
DEFAULT_TIMEOUT_MIN_S = 120.0
DEFAULT_TIMEOUT_PER_SIM_S = 20.0



# --------------------------------------------------------------------------------------------------
# The sweep and its points


@dataclass(frozen=True)
class SweepSpec:
    """What to sweep; see the module docstring.

    Parameters
    ----------
    scenario : str
        Scenario YAML file.
    axes : tuple of (path, values)
        Each a dotted override path (as ``--set`` takes, e.g. ``link.both.latency_s``) and the tuple of
        values it takes. The grid is their cartesian product; the first two are the heatmaps' x and y.
    controllers : tuple of str or None
        ``NAME`` or ``NAME:PRESET`` each; ``None`` keeps the scenario's controller (and its gain overrides).
    seeds : tuple of int or None
        Seeds for the run's random streams; ``None`` keeps the scenario's.
    transport : str
        ``mavlink`` (each point its own two-process SITL loop) or ``inprocess``.
    duration_s : float, optional
        Replaces the scenario's ``duration_s`` (s).
    overrides : tuple of (path, value)
        Applied to every point, before the axes.
    workers : int, optional
        Local worker processes (default ``os.cpu_count()``); ignored with a Dask scheduler.
    point_timeout_s : float, optional
        Wall time one point may take (s); default ``max(120, 20 x duration_s)``.
    engine : str
        In process: ``auto`` (the batched engine where it can, :mod:`aismc_sitl.sweep_batch`) or ``scalar``.
    """

    scenario: str
    axes: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    controllers: tuple[str | None, ...] = (None,)
    seeds: tuple[int | None, ...] = (None,)
    transport: str = "mavlink"
    duration_s: float | None = None
    overrides: tuple[tuple[str, Any], ...] = ()
    workers: int | None = None
    point_timeout_s: float | None = None
    engine: str = "auto"

    def __post_init__(self) -> None:
        # Normalise lists (from YAML or a caller) to tuples so that the spec stays hashable and frozen.
        def setf(name: str, value: Any) -> None:
            object.__setattr__(self, name, value)

        setf("scenario", os.fspath(self.scenario))
        axes = tuple((str(p), tuple(v)) for p, v in (self.axes.items() if isinstance(self.axes, Mapping) else self.axes))
        setf("axes", axes)
        setf("controllers", tuple(self.controllers) or (None,))
        setf("seeds", tuple(self.seeds) or (None,))
        ov = self.overrides.items() if isinstance(self.overrides, Mapping) else self.overrides
        setf("overrides", tuple((str(k), v) for k, v in ov))
        _validate_spec(self)

    def base_overrides(self) -> dict[str, Any]:
        """The overrides every point starts from: ``duration_s`` and :attr:`overrides`."""
        out: dict[str, Any] = {}
        if self.duration_s is not None:
            out["duration_s"] = self.duration_s
        out.update(self.overrides)
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (the layout of a sweep YAML file)."""
        return {
            "scenario": self.scenario,
            "axes": {p: list(v) for p, v in self.axes},
            "controllers": list(self.controllers),
            "seeds": list(self.seeds),
            "transport": self.transport,
            "duration_s": self.duration_s,
            "set": dict(self.overrides),
            "workers": self.workers,
            "point_timeout_s": self.point_timeout_s,
            "engine": self.engine,
        }


def _validate_spec(s: SweepSpec, source: str = "<sweep>") -> None:
    def bad(path: str, problem: str) -> ScenarioError:
        return ScenarioError(source, path, problem)

    if not s.scenario:
        raise bad("scenario", "expected a scenario YAML file")
    if s.transport not in TRANSPORTS:
        raise bad("transport", f"expected one of {', '.join(TRANSPORTS)}, got {s.transport!r}")
    if s.engine not in ENGINES:
        raise bad("engine", f"expected one of {', '.join(ENGINES)}, got {s.engine!r}")
    seen: set[str] = set()
    for i, (path, values) in enumerate(s.axes):
        if not path or path in seen:
            raise bad(f"axes[{i}]", f"expected a distinct override path, got {path!r}")
        seen.add(path)
        if not values:
            raise bad(f"axes.{path}", "expected a non-empty list of values")
    for i, c in enumerate(s.controllers):
        if c is not None and (not isinstance(c, str) or not c):
            raise bad(f"controllers[{i}]", f"expected NAME or NAME:PRESET, got {c!r}")
    if len(set(s.controllers)) != len(s.controllers):
        raise bad("controllers", f"expected distinct controllers, got {list(s.controllers)}")
    for i, seed in enumerate(s.seeds):
        if seed is not None and not is_integer(seed, 0):
            raise bad(f"seeds[{i}]", f"expected an integer >= 0, got {seed!r}")
    if len(set(s.seeds)) != len(s.seeds):
        raise bad("seeds", f"expected distinct seeds, got {list(s.seeds)}")
    for name in ("duration_s", "point_timeout_s"):
        v = getattr(s, name)
        if v is not None and not is_real(v, gt=0.0):
            raise bad(name, f"expected a finite number > 0, got {v!r}")
    if s.workers is not None and not is_integer(s.workers, 1):
        raise bad("workers", f"expected an integer >= 1, got {s.workers!r}")


@dataclass(frozen=True)
class Point:
    """One run of the grid (picklable; everything a worker needs, nothing of the parent's state)."""

    id: str
    index: int
    scenario: str  # absolute path
    controller: str | None  # None: the scenario's
    controller_label: str  # for tables and heatmaps: the controller given, or the scenario's label
    seed: int | None  # None: the scenario's
    axis_values: tuple[tuple[str, Any], ...]
    overrides: tuple[tuple[str, Any], ...]  # fixed overrides, then the axis values (and coupled keys)
    transport: str
    timeout_s: float  # wall time (s) the run may take
    out_dir: str | None = None
    cpu: int | None = None  # mavlink: pin the loop to this CPU; None: claim a free one (Dask)
    attempt: int = 0  # incremented when the point runs again after its worker died under it


def point_overrides(base: Mapping[str, Any], axis_values: Iterable[tuple[str, Any]]) -> dict[str, Any]:
    """``base`` then the axis values, in order. An axis ``...loss.rate`` value > 0 also sets the sibling
    ``...loss.kind`` to :data:`LOSS_KIND_FOR_RATE` unless ``base`` or another axis sets that kind."""
    axis_values = tuple(axis_values)
    out = dict(base)
    given = set(base) | {p for p, _ in axis_values}
    for path, value in axis_values:
        out[path] = value
        if path == "loss.rate" or path.endswith(".loss.rate"):
            kind = path[: -len("rate")] + "kind"
            if kind not in given and is_real(value, gt=0.0):
                out[kind] = LOSS_KIND_FOR_RATE
    return out


def expand(spec: SweepSpec, out_dir: str | Path | None = None) -> list[Point]:
    """The grid of ``spec``, one :class:`Point` per combination (order: see the module docstring).

    Loads the scenario once (with the fixed overrides) for its controller label, seed and duration;
    raises :class:`~sitl.errors.ScenarioError` if that fails. Per-point overrides are not validated here:
    a point whose overrides are invalid is recorded ``crashed`` when it runs.
    """

    scenario = str(resolve_scenario(os.fspath(spec.scenario)).resolve())  # a built-in name: its file
    base = load_scenario(scenario, spec.base_overrides() or None)
    timeout = spec.point_timeout_s or max(DEFAULT_TIMEOUT_MIN_S, DEFAULT_TIMEOUT_PER_SIM_S * base.duration_s)
    combos = list(itertools.product(spec.controllers, *(v for _, v in spec.axes), spec.seeds))
    width = max(4, len(str(len(combos) - 1)))
    out = None if out_dir is None else Path(out_dir).resolve()
    points = []
    for i, (controller, *values, seed) in enumerate(combos):
        axis_values = tuple((path, v) for (path, _), v in zip(spec.axes, values))
        pid = f"p{i:0{width}d}"
        points.append(Point(
            id=pid, index=i, scenario=scenario, controller=controller,
            controller_label=controller if controller is not None else base.controller.label,
            seed=seed, axis_values=axis_values,
            overrides=tuple(point_overrides(spec.base_overrides(), axis_values).items()),
            transport=spec.transport, timeout_s=float(timeout),
            out_dir=None if out is None else str(out / "points" / pid),
        ))
    return points


# --------------------------------------------------------------------------------------------------
# Sweep files


_SWEEP_KEYS = ("scenario", "axes", "latency_ms", "loss", "controllers", "seeds", "transport", "duration_s",
               "set", "workers", "point_timeout_s", "engine")


def shorthand_axes(latency_ms: Sequence[float] | None, loss: Sequence[float] | None) -> list[tuple[str, tuple[Any, ...]]]:
    """``--latency-ms`` (ms -> ``link.both.latency_s`` in s) and ``--loss`` (``link.both.loss.rate``)."""
    axes: list[tuple[str, tuple[Any, ...]]] = []
    if latency_ms:
        axes.append((LATENCY_PATH, tuple(float(v) / 1000.0 for v in latency_ms)))
    if loss:
        axes.append((LOSS_RATE_PATH, tuple(float(v) for v in loss)))
    return axes


def load_sweep(path: str | Path, **replace: Any) -> SweepSpec:
    """Read a sweep YAML file (keys :data:`_SWEEP_KEYS`; ``scenario`` relative to the file's folder).

    ``axes`` is a mapping of override path to list of values (or a list of ``{path, values}``);
    ``latency_ms`` and ``loss`` are the command line's shorthands and come first. ``replace`` sets fields
    of the result (the command line's options win over the file). Errors name the file and the key.
    """

    source = os.fspath(path)
    data = load_yaml(path, source)
    if not isinstance(data, Mapping):
        raise ScenarioError(source, "", f"expected a mapping of sweep keys {list(_SWEEP_KEYS)}")
    unknown = [k for k in data if k not in _SWEEP_KEYS]
    if unknown:
        raise ScenarioError(source, str(unknown[0]), f"unknown sweep key; expected one of {', '.join(_SWEEP_KEYS)}")

    def values(key: str, raw: Any) -> tuple[Any, ...]:
        if not isinstance(raw, list) or not raw:
            raise ScenarioError(source, key, f"expected a non-empty list of values, got {raw!r}")
        return tuple(raw)

    def numbers(key: str) -> tuple[float, ...] | None:
        if key not in data:
            return None
        vals = values(key, data[key])
        if not all(is_real(v) for v in vals):
            raise ScenarioError(source, key, f"expected a list of numbers, got {data[key]!r}")
        return vals

    axes = shorthand_axes(numbers("latency_ms"), numbers("loss"))
    raw_axes = data.get("axes") or {}
    if isinstance(raw_axes, Mapping):
        items = [(str(k), values(f"axes.{k}", v)) for k, v in raw_axes.items()]
    elif isinstance(raw_axes, list):
        items = []
        for i, entry in enumerate(raw_axes):
            if not isinstance(entry, Mapping) or set(entry) != {"path", "values"}:
                raise ScenarioError(source, f"axes[{i}]", "expected {path: ..., values: [...]}")
            items.append((str(entry["path"]), values(f"axes[{i}].values", entry["values"])))
    else:
        raise ScenarioError(source, "axes", "expected a mapping of override path to list of values")
    axes += items
    fields: dict[str, Any] = {"axes": tuple(axes)}
    if "scenario" in data:
        scen = data["scenario"]
        if not isinstance(scen, str) or not scen:
            raise ScenarioError(source, "scenario", f"expected a scenario file path, got {scen!r}")
        fields["scenario"] = str(Path(source).parent / scen) if not os.path.isabs(scen) else scen
    for key in ("controllers", "seeds"):
        if key in data:
            fields[key] = values(key, data[key])
    for key in ("transport", "duration_s", "workers", "point_timeout_s", "engine"):
        if data.get(key) is not None:
            fields[key] = data[key]
    if "set" in data:
        if not isinstance(data["set"], Mapping):
            raise ScenarioError(source, "set", "expected a mapping of override path to value")
        fields["overrides"] = tuple((str(k), v) for k, v in data["set"].items())
    fields.update({k: v for k, v in replace.items() if v is not None})
    if "scenario" not in fields:
        raise ScenarioError(source, "scenario", "expected the scenario file (in the sweep file or on the command line)")
    try:
        spec = SweepSpec(**fields)
    except ScenarioError as exc:
        raise ScenarioError(source, exc.path, exc.problem) from None
    return spec


def _axis_column(path: str) -> str:
    """The ``sweep.csv`` column of an axis: its path, or ``axis.<path>`` if that names another column."""
    taken = set(_FIXED_COLUMNS) | set(_metrics(None)) | {"wall_time_s", "scenario", "overrides", "transport",
                                                          "engine", "out_dir", "replay"}
    return f"axis.{path}" if path in taken else path


# The rows of sweep.csv

_FIXED_COLUMNS = ("id", "controller", "seed", "status", "reason")


def _metrics(summary: Mapping[str, Any] | None) -> dict[str, Any]:
    row: dict[str, Any] = {}
    axes = (summary or {}).get("axes", {})
    errors = []
    for axis in AXES:
        a = axes.get(axis, {})
        row[f"rms_error_{axis}"] = a.get("rms_error")
        row[f"max_abs_error_{axis}"] = a.get("max_abs_error")
        row[f"rms_u_{axis}"] = a.get("rms_u")
        row[f"chatter_rms_hf_{axis}"] = a.get("chattering", {}).get("rms_hf")
        errors.append(a.get("rms_error"))
    row["mean_rms_error"] = (
        float(sum(errors) / len(errors)) if errors and all(isinstance(e, (int, float)) for e in errors) else None
    )
    row["diverged"] = None if summary is None else bool(summary.get("diverged"))
    row["passed"] = None if summary is None else summary.get("passed")
    # The run's verdict by the rules of sitl.verdict (a diverged run fails them too); empty with no result.
    row["verdict"] = None if summary is None else summary.get("verdict")
    row["verdict_reason"] = None if summary is None else summary.get("verdict_reason")
    return row


def csv_columns(spec: SweepSpec) -> list[str]:
    """The columns of ``sweep.csv``, in order."""
    cols = ["id", *(_axis_column(p) for p, _ in spec.axes), "controller", "seed", "status", "reason"]
    cols += list(_metrics(None))
    cols += ["wall_time_s", "scenario", "overrides", "transport", "engine", "out_dir", "replay"]
    return cols
