"""Parameter sweeps: one scenario over a grid of overrides x controllers x seeds, run in parallel.

Contract
--------
In: a :class:`SweepSpec` (built in Python, from ``aismc-sitl sweep`` options, or from a sweep YAML file,
:func:`load_sweep`). :func:`expand` turns it into the cartesian product of its axes, controllers and
seeds, one :class:`Point` each, in a fixed order (controller outermost, then the axes in order, seeds
innermost). :func:`run_point` runs one point, ``run_scenario(scenario, controller=, seed=, overrides=,
transport=, out_dir=OUT/points/<id>/)``, and returns its CSV row; it catches everything and never raises.

Out (:func:`run_sweep`, in ``OUT``):

* ``points/<id>/``: each point's run folder (``timeseries.csv``, ``summary.json``, ...), plus
  ``point.json`` (the point, the worker's pid and start time) and, when the point failed, ``error.txt``.
* ``sweep.csv``: one row per point (:func:`csv_columns`): the axis values, controller, seed, ``status``
  (``completed``, ``diverged``, ``crashed``, ``timeout``) and ``reason``; per axis ``rms_error``,
  ``max_abs_error`` (rad), ``rms_u`` and ``chatter_rms_hf`` (N m); ``mean_rms_error`` (rad, mean over the
  three axes), ``diverged``, ``passed``, ``verdict`` (``passed`` or ``failed``, :func:`sitl.verdict.judge`,
  the same rules as ``aismc-sitl run``) and ``verdict_reason``, ``wall_time_s``; and what replays the point: ``scenario``
  (absolute path), ``overrides`` (JSON, applied in this order), ``transport`` and ``replay``, the exact
  ``aismc-sitl run`` command line that reproduces the point's ``timeseries.csv`` byte for byte (in-process,
  or MAVLink in lockstep).
* ``sweep.json``: the spec and the same rows.
* With the ``plot`` extra, per controller, over the first two axes (other axes and seeds pooled):
  ``heatmap_error_<controller>.png`` (mean RMS tracking error of the completed points, log colour scale)
  and ``heatmap_diverged_<controller>.png`` (fraction of finished points that diverged). A ``:`` in the
  controller's name becomes ``-`` in the file name.

Parallelism: by default a :class:`concurrent.futures.ProcessPoolExecutor` (``fork`` context where that is
safe, else ``spawn``; the SITL children of a point are forks of its worker, :mod:`aismc_sitl.children`) over the
local cores, at most ``workers`` points in flight, each in a numbered slot; with ``transport="mavlink"``
slot ``i`` pins both processes of its SITL loop to the i-th usable CPU (modulo their count), so parallel
lockstep loops do not share a core. With ``scheduler="tcp://HOST:PORT"`` the same :func:`run_point` calls
go to an existing Dask distributed scheduler instead (the ``cluster`` extra); ``OUT`` must then be a
folder the workers can write (a shared file system) for the run folders to land beside ``sweep.csv``.

Timeouts and crashes (a point never stops the sweep):

* ``point_timeout_s`` is the wall time one point may take. In-process, the run checks it at each 1 % of
  its progress and stops itself; over MAVLink it is the launcher's ``run_timeout_s``. Either way the row
  says ``timeout``. A point that still has not returned ``HARD_GRACE_S`` later (a hang the checks cannot
  see) is stopped from outside: its local worker gets SIGTERM (its SITL children are stopped), then
  SIGKILL, the pool is re-created and the other points that were in flight run again. A Dask task cannot
  be interrupted: it is cancelled and recorded as ``timeout``, and its worker thread stays busy until it
  returns.
* A worker process that dies (``BrokenProcessPool``) takes every point in flight with it. Those points
  run again one at a time; one that kills its worker while running alone is recorded ``crashed``.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import csv
import dataclasses
import itertools
import json
import math
import multiprocessing
import os
import shlex
import shutil
import signal
import socket
import sys
import time
import traceback
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence

import yaml

from controller.types import AXES

from sitl.errors import ScenarioError
from sitl.runner import ExitStatus
from sitl.catalog import resolve_scenario
from sitl.scenario import load_scenario, load_yaml, parse_override
from sitl.verdict import FAILED

from .api import run_scenario
from .children import fork_is_safe
from .launcher import ChildFailed, LauncherOptions

__all__ = [
    "SweepSpec",
    "Point",
    "SweepResult",
    "SweepProgress",
    "expand",
    "run_point",
    "run_sweep",
    "load_sweep",
    "point_overrides",
    "replay_argv",
    "csv_columns",
    "plot_heatmaps",
    "STATUSES",
    "TRANSPORTS",
    "HARD_GRACE_S",
    "add_parser",
]

STATUSES = ("completed", "diverged", "crashed", "timeout")
TRANSPORTS = ("mavlink", "inprocess")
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
_REASON_MAX_CHARS = 600
_POLL_S = 0.1
_SPAWN_ALLOWANCE_S = 30.0  # a point whose worker never reported its start: extra time for process start-up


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
        }


def _validate_spec(s: SweepSpec, source: str = "<sweep>") -> None:
    def bad(path: str, problem: str) -> ScenarioError:
        return ScenarioError(source, path, problem)

    if not s.scenario:
        raise bad("scenario", "expected a scenario YAML file")
    if s.transport not in TRANSPORTS:
        raise bad("transport", f"expected one of {', '.join(TRANSPORTS)}, got {s.transport!r}")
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
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
            raise bad(f"seeds[{i}]", f"expected an integer >= 0, got {seed!r}")
    if len(set(s.seeds)) != len(s.seeds):
        raise bad("seeds", f"expected distinct seeds, got {list(s.seeds)}")
    for name in ("duration_s", "point_timeout_s"):
        v = getattr(s, name)
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0):
            raise bad(name, f"expected a number > 0, got {v!r}")
    if s.workers is not None and (isinstance(s.workers, bool) or not isinstance(s.workers, int) or s.workers < 1):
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
            numeric = isinstance(value, (int, float)) and not isinstance(value, bool)
            if kind not in given and numeric and value > 0:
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
# One point (runs in a worker)


class _PointTimeout(Exception):
    """Raised from the in-process run's progress callback when the point's wall time is up."""


class _Terminated(BaseException):
    """SIGTERM arrived in a local worker while it ran a point (the sweep stops it, or the pool broke)."""


_BUSY = False  # a local worker is running a point (read by the SIGTERM handler)


def _worker_init() -> None:
    """Pool worker initializer: SIGTERM during a point unwinds it (its SITL children are stopped), and
    what a point's children run is imported with this module (the launcher imports the processes), so
    that they start as cheap forks of the worker (:mod:`aismc_sitl.children`) instead of each importing
    numpy and pymavlink again."""
    signal.signal(signal.SIGTERM, _on_sigterm)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle


def _on_sigterm(signum: int, frame: Any) -> None:
    if _BUSY:
        raise _Terminated()
    os._exit(128 + signum)


def _yaml_text(value: Any) -> str:
    """``value`` as ``--set`` parses it back (YAML, one line); checked to read back equal."""

    text = yaml.safe_dump(value, default_flow_style=True, width=10**9, allow_unicode=True).strip()
    if text.endswith("\n..."):
        text = text[: -len("\n...")].strip()
    back = parse_override(f"k={text}")[1]
    same = back == value or (isinstance(value, float) and isinstance(back, float) and math.isnan(value) and math.isnan(back))
    if not same or type(back) is not type(value):
        raise ValueError(f"override value {value!r} does not survive the command line (reads back as {back!r})")
    return text


def replay_argv(point: Point, out_dir: str | Path | None = None) -> list[str]:
    """``aismc-sitl run`` arguments that reproduce ``point`` (its time series, bit for bit, when
    deterministic: in-process, or MAVLink in lockstep). ``out_dir`` default: ``<point dir>/replay``."""
    if out_dir is None and point.out_dir is not None:
        out_dir = Path(point.out_dir) / "replay"
    argv = ["aismc-sitl", "run", point.scenario]
    if point.controller is not None:
        argv += ["--controller", point.controller]
    if point.seed is not None:
        argv += ["--seed", str(point.seed)]
    for path, value in point.overrides:
        argv += ["--set", f"{path}={_yaml_text(value)}"]
    argv += ["--transport", point.transport]
    if out_dir is not None:
        argv += ["--out", str(out_dir)]
    return argv


def _one_line(text: str) -> str:
    text = " | ".join(line.strip() for line in str(text).splitlines() if line.strip())
    return text if len(text) <= _REASON_MAX_CHARS else text[: _REASON_MAX_CHARS - 3] + "..."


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


@contextlib.contextmanager
def _claimed_cpu(preferred: int | None, index: int) -> Iterator[int | None]:
    """The CPU to pin a MAVLink loop to: ``preferred``, else the first usable CPU no other point on this
    machine holds (an exclusive ``flock`` on a lock file per CPU, released when the point ends or its
    process dies), else ``index`` modulo the CPU count. None where pinning is not available."""
    if not hasattr(os, "sched_getaffinity"):
        yield None
        return
    if preferred is not None:
        yield preferred
        return
    import fcntl
    import tempfile

    cpus = sorted(os.sched_getaffinity(0))
    for cpu in cpus:
        fh = open(Path(tempfile.gettempdir()) / f"aismc-sitl-cpu-{cpu}.lock", "a")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        try:
            yield cpu
        finally:
            fh.close()
        return
    yield cpus[index % len(cpus)]


@contextlib.contextmanager
def _worker_on(cpu: int | None) -> Iterator[None]:
    """This worker on ``cpu`` too while its point runs: the point's launcher (start-up, supervision, the
    merge of its logs) then shares the core of its own loop instead of taking turns on another point's."""
    if cpu is None or not hasattr(os, "sched_setaffinity"):
        yield
        return
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {cpu})
    try:
        yield
    finally:
        os.sched_setaffinity(0, before)


def _prepare(point: Point) -> None:
    """Empty the point's folder (no file of an earlier attempt survives) and write ``point.json``: the
    point, this attempt, this process's pid and the start time, which the sweep's watchdog reads."""
    if not point.out_dir:
        return
    out = Path(point.out_dir)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    marker = {"point": _point_dict(point), "attempt": point.attempt, "pid": os.getpid(),
              "host": socket.gethostname(), "started_unix": time.time()}
    tmp = out / "point.json.tmp"
    tmp.write_text(json.dumps(marker, indent=2) + "\n")
    tmp.replace(out / "point.json")  # atomic: the watchdog never reads half a file


def _call(point_fn: Callable[[Point], dict[str, Any]], point: Point) -> dict[str, Any]:
    """What a worker runs: prepare the point's folder, then ``point_fn(point)``."""
    global _BUSY
    _prepare(point)
    _BUSY = True
    try:
        return point_fn(point)
    except _Terminated:
        os._exit(128 + signal.SIGTERM)
    finally:
        _BUSY = False


def run_point(point: Point) -> dict[str, Any]:
    """Run one point and return its ``sweep.csv`` row. Never raises: every failure is a row with
    ``status`` ``crashed`` (``reason``: ``bad input: ...``, ``child process failed: ...``, or the exception)
    or ``timeout``; the traceback is kept in ``<out_dir>/error.txt``."""
    global _BUSY

    wall0 = time.perf_counter()
    row: dict[str, Any] = {}
    out = Path(point.out_dir) if point.out_dir else None
    detail = ""
    _BUSY = True
    try:
        marker = _read_marker(point)
        if marker is None or marker.get("pid") != os.getpid():
            _prepare(point)
        overrides = dict(point.overrides)
        pinning = _claimed_cpu(point.cpu, point.index) if point.transport == "mavlink" else contextlib.nullcontext()
        with pinning as cpu, _worker_on(cpu):
            if point.transport == "mavlink":
                opts = LauncherOptions(pin_cpu=cpu is not None, cpu=cpu or 0, run_timeout_s=point.timeout_s)
                kwargs: dict[str, Any] = {"options": opts}
            else:
                deadline = time.monotonic() + point.timeout_s

                def check_time(fraction: float) -> None:
                    if time.monotonic() > deadline:
                        raise _PointTimeout(f"no result within {point.timeout_s:g} s of wall time "
                                            f"(stopped at {100 * fraction:.0f} % of the run)")

                kwargs = {"progress": check_time}
            result = run_scenario(point.scenario, controller=point.controller, seed=point.seed,
                                  overrides=overrides, out_dir=out, transport=point.transport, **kwargs)
        s = result.summary
        row.update(_metrics(s))
        row["seed"] = s.get("seed", point.seed)
        if result.status is ExitStatus.COMPLETED:
            row["status"] = "completed"
        elif result.status is ExitStatus.DIVERGED:
            row.update(status="diverged", reason=_one_line(result.message))
        else:
            row.update(status="diverged", reason=_one_line(f"{result.status.name.lower()}: {result.message}"))
    except _Terminated:
        # Stopped from outside (the sweep's hard timeout, or the pool broke): the finally blocks above
        # have stopped any SITL children; end this worker, the parent records the point.
        os._exit(128 + signal.SIGTERM)
    except _PointTimeout as exc:
        row.update(status="timeout", reason=str(exc))
    except ScenarioError as exc:
        row.update(status="crashed", reason=_one_line(f"bad input: {exc}"))
    except ChildFailed as exc:
        if exc.result is not None:
            row.update(_metrics(exc.result.summary))
        if "did not end within" in str(exc):
            row.update(status="timeout", reason=_one_line(f"no result within {point.timeout_s:g} s of wall time: {exc}"))
        else:
            row.update(status="crashed", reason=_one_line(f"child process failed: {exc}"))
        detail = str(exc)
    except BaseException as exc:  # noqa: BLE001 - the contract: one point never stops the sweep
        row.update(status="crashed", reason=_one_line(f"{type(exc).__name__}: {exc}"))
        detail = traceback.format_exc()
    finally:
        _BUSY = False
    row["wall_time_s"] = time.perf_counter() - wall0
    if detail and out is not None:
        with contextlib.suppress(OSError):
            (out / "error.txt").write_text(detail + "\n")
    return _finish_row(row, point)


def _finish_row(row: dict[str, Any], point: Point) -> dict[str, Any]:
    """Complete ``row`` to every column of ``sweep.csv`` (metrics None where unknown) and the replay fields."""
    full = {"id": point.id}
    for path, value in point.axis_values:
        full[_axis_column(path)] = value
    full.update(controller=point.controller_label, seed=point.seed, status="crashed", reason="")
    full.update(_metrics(None))
    full["wall_time_s"] = None
    full.update(row)
    full.update(
        scenario=point.scenario,
        overrides=json.dumps(dict(point.overrides)),
        transport=point.transport,
        out_dir=point.out_dir or "",
    )
    try:
        full["replay"] = shlex.join(replay_argv(point))
    except ValueError as exc:
        full["replay"] = f"(not reproducible from the command line: {exc})"
    return full


def _point_dict(point: Point) -> dict[str, Any]:
    d = dataclasses.asdict(point)
    d["axis_values"] = dict(point.axis_values)
    d["overrides"] = dict(point.overrides)
    return d


_FIXED_COLUMNS = ("id", "controller", "seed", "status", "reason")


def _axis_column(path: str) -> str:
    """The ``sweep.csv`` column of an axis: its path, or ``axis.<path>`` if that names another column."""
    taken = set(_FIXED_COLUMNS) | set(_metrics(None)) | {"wall_time_s", "scenario", "overrides", "transport",
                                                          "out_dir", "replay"}
    return f"axis.{path}" if path in taken else path


def csv_columns(spec: SweepSpec) -> list[str]:
    """The columns of ``sweep.csv``, in order."""
    cols = ["id", *(_axis_column(p) for p, _ in spec.axes), "controller", "seed", "status", "reason"]
    cols += list(_metrics(None))
    cols += ["wall_time_s", "scenario", "overrides", "transport", "out_dir", "replay"]
    return cols


# --------------------------------------------------------------------------------------------------
# Running the grid


@dataclass
class SweepResult:
    """A finished sweep: the rows of ``sweep.csv`` (in point order) and the files written."""

    spec: SweepSpec
    points: list[Point]
    rows: list[dict[str, Any]]
    out_dir: Path
    csv_path: Path
    json_path: Path
    plots: list[Path] = field(default_factory=list)
    plot_note: str = ""
    wall_time_s: float = 0.0

    @property
    def counts(self) -> dict[str, int]:
        """Points per status."""
        out = {s: 0 for s in STATUSES}
        for r in self.rows:
            out[r["status"]] = out.get(r["status"], 0) + 1
        return out

    def row(self, point_id: str) -> dict[str, Any]:
        return next(r for r in self.rows if r["id"] == point_id)


ProgressFn = Callable[[Mapping[str, int], int], None]


def run_sweep(
    sweep: SweepSpec,
    out_dir: str | Path,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: ProgressFn | None = None,
    *,
    plots: bool = True,
    point_fn: Callable[[Point], dict[str, Any]] = run_point,
) -> SweepResult:
    """Run every point of ``sweep`` and write ``out_dir`` (see the module docstring).

    ``workers``: local worker processes (default ``sweep.workers``, else ``os.cpu_count()``).
    ``scheduler``: address of a Dask distributed scheduler (``tcp://HOST:PORT``) to run the points on
    instead. ``progress(counts, total)`` is called after each point with the points per status so far.
    ``point_fn`` runs one point (default :func:`run_point`); it must be a picklable top-level function.
    Raises :class:`~sitl.errors.ScenarioError` if the scenario itself is invalid (before any point runs);
    on Ctrl-C the points finished so far are written, then ``KeyboardInterrupt`` propagates.
    """
    wall0 = time.perf_counter()
    out = Path(out_dir)
    points = expand(sweep, out)
    out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, dict[str, Any]] = {}
    counts = {s: 0 for s in STATUSES}

    def on_row(row: dict[str, Any]) -> None:
        rows[row["id"]] = row
        counts[row["status"]] = counts.get(row["status"], 0) + 1
        if progress is not None:
            progress(dict(counts), len(points))

    if progress is not None:
        progress(dict(counts), len(points))
    interrupted = False
    try:
        if scheduler:
            _run_dask(points, scheduler, on_row, point_fn)
        else:
            n = workers or sweep.workers or os.cpu_count() or 1
            _run_local(points, max(1, min(n, len(points))), on_row, point_fn)
    except KeyboardInterrupt:
        interrupted = True
    ordered = [rows[p.id] for p in points if p.id in rows]
    result = SweepResult(sweep, points, ordered, out, out / "sweep.csv", out / "sweep.json")
    result.wall_time_s = time.perf_counter() - wall0
    _write_outputs(result, interrupted)
    if interrupted:
        raise KeyboardInterrupt
    if plots:
        from .plots import have_matplotlib

        if not result.rows:
            result.plot_note = "no finished points to plot"
        elif not sweep.axes:
            result.plot_note = "heatmaps skipped: the sweep has no axes"
        elif have_matplotlib():
            result.plots = plot_heatmaps(sweep, result.rows, out)
        else:
            result.plot_note = "heatmaps skipped: install the plot extra (pip install -e '.[plot]') for PNG figures"
    return result


def _write_outputs(result: SweepResult, interrupted: bool) -> None:
    cols = csv_columns(result.spec)
    with open(result.csv_path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(result.rows)
    doc = {
        "spec": result.spec.to_dict(),
        "points": len(result.points),
        "finished": len(result.rows),
        "interrupted": interrupted,
        "counts": result.counts,
        "wall_time_s": result.wall_time_s,
        "columns": cols,
        "rows": result.rows,
    }
    result.json_path.write_text(json.dumps(doc, indent=2, default=str) + "\n")


def _broken_row(point: Point, reason: str) -> dict[str, Any]:
    return _finish_row({"status": "crashed", "reason": _one_line(reason)}, point)


def _timeout_row(point: Point, reason: str) -> dict[str, Any]:
    return _finish_row({"status": "timeout", "reason": _one_line(reason)}, point)


def _usable_cpus() -> list[int]:
    if hasattr(os, "sched_getaffinity"):
        return sorted(os.sched_getaffinity(0))
    return list(range(os.cpu_count() or 1))


def _read_marker(point: Point) -> dict[str, Any] | None:
    """The worker's start report of this attempt of ``point`` (None until it has started)."""
    if not point.out_dir:
        return None
    try:
        marker = json.loads((Path(point.out_dir) / "point.json").read_text())
    except (OSError, ValueError):
        return None
    return marker if marker.get("attempt") == point.attempt else None


@dataclass
class _Flight:
    point: Point
    slot: int
    submitted: float  # time.time()
    started: float | None = None
    pid: int | None = None
    suspect: bool = False  # runs alone: it was in flight when a worker died
    killed_at: float | None = None  # time.time() we sent SIGTERM (hard timeout)
    sigkilled: bool = False


def _deadline(f: _Flight) -> float:
    hard = f.point.timeout_s + HARD_GRACE_S.get(f.point.transport, 2.0) + 0.1 * f.point.timeout_s
    return (f.started + hard) if f.started is not None else (f.submitted + hard + _SPAWN_ALLOWANCE_S)


def _new_pool(workers: int) -> cf.ProcessPoolExecutor:
    """Workers forked from this process where that is safe (:func:`aismc_sitl.children.fork_is_safe`: they start
    in milliseconds with everything imported), else spawned (a fresh interpreter each)."""
    if fork_is_safe():
        context = multiprocessing.get_context("fork")
    else:
        context = multiprocessing.get_context("spawn")
    return cf.ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_worker_init)


def _describe_exit(code: int | None) -> str:
    if code is None:
        return "exit status unknown"
    if code < 0:
        try:
            return f"killed by signal {-code} ({signal.Signals(-code).name})"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


class _LocalRun:
    """The points on a local process pool; see the module docstring for timeouts and crashes."""

    def __init__(self, points: Sequence[Point], workers: int, on_row: Callable[[dict[str, Any]], None],
                 point_fn: Callable[[Point], dict[str, Any]]):
        self.workers = workers
        self.on_row = on_row
        self.point_fn = point_fn
        self.cpus = _usable_cpus()
        self.queue: deque[Point] = deque(points)
        self.suspects: deque[Point] = deque()  # in flight when a worker died: each runs again alone
        self.flights: dict[cf.Future, _Flight] = {}
        self.free = list(range(workers))
        self.pool = _new_pool(workers)

    def run(self) -> None:
        try:
            while self.queue or self.suspects or self.flights:
                self._fill()
                done, _ = cf.wait(list(self.flights), timeout=_POLL_S, return_when=cf.FIRST_COMPLETED)
                broken = False
                for fut in done:
                    broken |= self._collect(fut)
                if broken or (not self.flights and getattr(self.pool, "_broken", False)):
                    self._recover()
                    continue
                _watch_deadlines(self.flights)
        except BaseException:
            # Ctrl-C (or a bug): stop the points in flight (they unwind, SITL children are stopped).
            for fut, f in self.flights.items():
                fut.cancel()
                _learn_start(f)
                if f.pid is not None:
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(f.pid, signal.SIGTERM)
            self.pool.shutdown(wait=True, cancel_futures=True)
            raise
        self.pool.shutdown(wait=True)

    def _fill(self) -> None:
        """Submit into free slots. A suspect runs alone, so that a second worker death names its cause."""
        if any(f.suspect for f in self.flights.values()):
            return
        try:
            while self.free:
                if self.suspects:
                    if not self.flights:
                        self._submit(self.suspects.popleft(), suspect=True)
                    return
                if not self.queue:
                    return
                self._submit(self.queue.popleft())
        except cf.process.BrokenProcessPool:
            pass  # a worker died while idle: the next round re-creates the pool

    def _submit(self, point: Point, suspect: bool = False) -> None:
        slot = self.free.pop(0)
        if point.transport == "mavlink" and hasattr(os, "sched_getaffinity"):
            point = dataclasses.replace(point, cpu=self.cpus[slot % len(self.cpus)])
        try:
            fut = self.pool.submit(_call, self.point_fn, point)
        except BaseException:
            self.free.insert(0, slot)
            (self.suspects if suspect else self.queue).appendleft(point)
            raise
        self.flights[fut] = _Flight(point, slot, time.time(), suspect=suspect)

    def _collect(self, fut: cf.Future) -> bool:
        """Record a finished future's row; True if it failed because the pool broke (handled by _recover)."""
        f = self.flights[fut]
        try:
            row = fut.result()
        except cf.process.BrokenProcessPool:
            return True
        except BaseException as exc:  # noqa: BLE001 - e.g. a point that cannot be pickled
            row = _broken_row(f.point, f"{type(exc).__name__} in the pool: {exc}")
        del self.flights[fut]
        self.free.append(f.slot)
        self.free.sort()
        self.on_row(row)
        return False

    def _recover(self) -> None:
        """The pool broke (a worker died): record or re-queue every point it had in flight; a new pool."""
        flights = self.flights
        cf.wait(list(flights), timeout=30.0)  # the executor fails every pending future at once
        for f in flights.values():
            _learn_start(f)
        procs = dict(getattr(self.pool, "_processes", None) or {})  # private, stable since 3.2: names how a worker died
        self.pool.shutdown(wait=True, cancel_futures=True)
        codes = {pid: p.exitcode for pid, p in procs.items()}
        killed = any(f.killed_at is not None for f in flights.values())
        alone = len(flights) == 1
        for fut, f in list(flights.items()):
            if fut.done() and not fut.cancelled() and fut.exception() is None:
                self.on_row(fut.result())  # finished just before the break
            elif f.killed_at is not None:
                self.on_row(_timeout_row(f.point, _hard_timeout_reason(f.point, "the worker running it was stopped")))
            elif killed:  # a victim of our own kill: runs again as usual
                self.queue.appendleft(dataclasses.replace(f.point, attempt=f.point.attempt + 1))
            elif alone:
                how = _describe_exit(codes.get(f.pid)) if f.pid is not None else "before it reported its start"
                note = " (running alone, after an earlier worker death with other points in flight)" if f.suspect else ""
                self.on_row(_broken_row(f.point, f"the worker process died while running this point{note}: {how}"))
            else:
                self.suspects.append(dataclasses.replace(f.point, attempt=f.point.attempt + 1))
        flights.clear()
        self.free[:] = list(range(self.workers))
        self.pool = _new_pool(self.workers)


def _run_local(points: Sequence[Point], workers: int, on_row: Callable[[dict[str, Any]], None],
               point_fn: Callable[[Point], dict[str, Any]]) -> None:
    _LocalRun(points, workers, on_row, point_fn).run()


def _hard_timeout_reason(point: Point, action: str) -> str:
    grace = HARD_GRACE_S.get(point.transport, 2.0) + 0.1 * point.timeout_s
    return f"no result within {point.timeout_s:g} s of wall time (+{grace:g} s grace): {action}"


def _learn_start(f: _Flight) -> None:
    if f.started is None:
        marker = _read_marker(f.point)
        if marker is not None:
            f.started, f.pid = float(marker["started_unix"]), int(marker["pid"])


def _watch_deadlines(flights: Mapping[cf.Future, _Flight]) -> None:
    """Learn when each in-flight point started; stop the worker of a point past its hard deadline
    (SIGTERM: the point unwinds and its worker exits; SIGKILL 10 s later if it is still there)."""
    now = time.time()
    for f in flights.values():
        _learn_start(f)
        if f.killed_at is None:
            if now > _deadline(f) and f.pid is not None:
                f.killed_at = now
                with contextlib.suppress(ProcessLookupError):
                    os.kill(f.pid, signal.SIGTERM)
        elif not f.sigkilled and now > f.killed_at + 10.0:
            f.sigkilled = True
            with contextlib.suppress(ProcessLookupError):
                os.kill(f.pid, signal.SIGKILL)  # type: ignore[arg-type]


def _run_dask(points: Sequence[Point], address: str, on_row: Callable[[dict[str, Any]], None],
              point_fn: Callable[[Point], dict[str, Any]]) -> None:
    """The points on an existing Dask distributed scheduler at ``address`` (the ``cluster`` extra)."""
    try:
        from distributed import Client, wait
    except ImportError:
        raise ScenarioError(
            "--scheduler", address,
            "running on a Dask scheduler needs the cluster extra: pip install 'aismc-sitl[cluster]' "
            "(or pip install 'distributed>=2024.1')",
        ) from None
    token = f"{os.getpid()}-{time.time_ns()}"
    try:
        client = Client(address, timeout=10)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ScenarioError("--scheduler", address, f"cannot reach the Dask scheduler: {exc}") from None
    with client:
        futures = {client.submit(_call, point_fn, p, key=f"aismc-sitl-{token}-{p.id}", pure=False): p for p in points}
        started: dict[str, float] = {}
        try:
            while futures:
                try:
                    done, _ = wait(list(futures), timeout=_POLL_S * 5, return_when="FIRST_COMPLETED")
                except TimeoutError:  # distributed's wait raises when none finished in the time: check the timeouts
                    done = set()
                for fut in done:
                    point = futures.pop(fut)
                    try:
                        row = fut.result()
                    except BaseException as exc:  # noqa: BLE001 - e.g. KilledWorker after repeated worker deaths
                        row = _broken_row(point, f"{type(exc).__name__} on the Dask cluster: {exc}")
                    on_row(row)
                now = time.time()
                for fut, point in list(futures.items()):
                    if point.id not in started:
                        marker = _read_marker(point)
                        if marker is None:
                            continue
                        started[point.id] = float(marker["started_unix"])
                    hard = point.timeout_s + HARD_GRACE_S.get(point.transport, 2.0) + 0.1 * point.timeout_s
                    if now > started[point.id] + hard:
                        fut.cancel()
                        del futures[fut]
                        on_row(_timeout_row(point, _hard_timeout_reason(
                            point, "the Dask task was cancelled (its worker thread stays busy until it returns)")))
        except BaseException:
            client.cancel(list(futures))
            raise


# --------------------------------------------------------------------------------------------------
# Heatmaps


def _cell_label(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _safe_name(label: str) -> str:
    return "".join(c if c.isalnum() or c in "._-" else "-" for c in label)


def plot_heatmaps(spec: SweepSpec, rows: Sequence[Mapping[str, Any]], out_dir: str | Path) -> list[Path]:
    """Per controller: mean RMS tracking error and divergence fraction over the first two axes.

    Error cells average ``mean_rms_error`` over the completed points of the cell (seeds and further axes
    pooled), shown in mrad on a log colour scale; a cell with no completed point is hatched and says
    ``diverged`` (all its finished points diverged) or ``n/a`` (crashed or timed out). Divergence cells
    are ``diverged / (completed + diverged)``, annotated with both counts; ``n/a`` when none finished.
    """
    import numpy as np
    from matplotlib.colors import LogNorm, Normalize
    from matplotlib.patches import Rectangle

    from .plots import _pyplot

    plt = _pyplot()
    out = Path(out_dir)
    x_path, x_values = spec.axes[0]
    y_path, y_values = spec.axes[1] if len(spec.axes) > 1 else ("", ("",))
    x_col = _axis_column(x_path)
    y_col = _axis_column(y_path) if y_path else None
    written: list[Path] = []
    labels = list(dict.fromkeys(r["controller"] for r in rows))
    for label in labels:
        mine = [r for r in rows if r["controller"] == label]
        shape = (len(y_values), len(x_values))
        err = np.full(shape, np.nan)
        div = np.full(shape, np.nan)
        text_err = [["" for _ in x_values] for _ in y_values]
        text_div = [["" for _ in x_values] for _ in y_values]
        for iy, yv in enumerate(y_values):
            for ix, xv in enumerate(x_values):
                cell = [r for r in mine if _same(r.get(x_col), xv) and (y_col is None or _same(r.get(y_col), yv))]
                ok = [r["mean_rms_error"] for r in cell if r["status"] == "completed"
                      and isinstance(r["mean_rms_error"], (int, float)) and math.isfinite(r["mean_rms_error"])]
                n_div = sum(r["status"] == "diverged" for r in cell)
                n_fin = n_div + sum(r["status"] == "completed" for r in cell)
                if ok:
                    err[iy, ix] = float(np.mean(ok))
                    text_err[iy][ix] = f"{1e3 * err[iy, ix]:.3g}" + (f"\n({n_div}/{n_fin} div.)" if n_div else "")
                else:
                    text_err[iy][ix] = "diverged" if n_fin and n_div == n_fin else "n/a"
                if n_fin:
                    div[iy, ix] = n_div / n_fin
                    text_div[iy][ix] = f"{div[iy, ix]:.2f}\n({n_div}/{n_fin})"
                else:
                    text_div[iy][ix] = "n/a"
        finite = err[np.isfinite(err) & (err > 0)]
        if finite.size:
            lo, hi = float(finite.min()), float(finite.max())
            if hi <= lo * 1.0001:
                lo, hi = lo / 1.5, hi * 1.5
            norm_err: Any = LogNorm(vmin=1e3 * lo, vmax=1e3 * hi)
        else:
            norm_err = LogNorm(vmin=1e-3, vmax=1.0)
        for kind, data, texts, norm, cmap, bar in (
            ("error", 1e3 * err, text_err, norm_err, "viridis", "mean RMS tracking error (mrad, log scale)"),
            ("diverged", div, text_div, Normalize(0.0, 1.0), "Reds", "fraction of runs that diverged"),
        ):
            fig, ax = plt.subplots(figsize=(1.3 * len(x_values) + 3.0, 0.9 * len(y_values) + 2.2))
            ax.set_facecolor("#d9d9d9")
            masked = np.ma.masked_invalid(data)
            im = ax.imshow(masked, origin="lower", aspect="auto", cmap=cmap, norm=norm)
            fig.colorbar(im, ax=ax, label=bar)
            for iy in range(len(y_values)):
                for ix in range(len(x_values)):
                    nan = not np.isfinite(data[iy, ix])
                    if nan:
                        ax.add_patch(Rectangle((ix - 0.5, iy - 0.5), 1, 1, fill=False, hatch="xx",
                                               edgecolor="#7f0000", lw=0.0))
                    shade = 0.0 if nan else norm(data[iy, ix])
                    dark = (kind == "error" and shade < 0.5) or (kind == "diverged" and shade > 0.6)
                    ax.text(ix, iy, texts[iy][ix], ha="center", va="center", fontsize=8,
                            color="#7f0000" if nan else ("white" if dark else "black"),
                            fontweight="bold" if nan else "normal",
                            bbox=dict(facecolor="white", alpha=0.9, edgecolor="none", pad=1.5) if nan else None)
            ax.set_xticks(range(len(x_values)), [_cell_label(v) for v in x_values])
            ax.set_xlabel(x_path)
            if y_path:
                ax.set_yticks(range(len(y_values)), [_cell_label(v) for v in y_values])
                ax.set_ylabel(y_path)
            else:
                ax.set_yticks([])
            title = "tracking error" if kind == "error" else "divergence"
            ax.set_title(f"{Path(spec.scenario).stem} / {label}: {title}", fontsize=10)
            pooled = "seeds" + (" and further axes" if len(spec.axes) > 2 else "")
            note = (f"completed runs only, {pooled} pooled; hatched: no completed run "
                    "(diverged, or n/a = crashed / timed out)" if kind == "error"
                    else f"diverged / (completed + diverged), {pooled} pooled; hatched n/a: none finished")
            fig.text(0.01, 0.01, note, fontsize=7, color="#444444")
            fig.tight_layout(rect=(0, 0.03, 1, 1))
            path = out / f"heatmap_{kind}_{_safe_name(label)}.png"
            fig.savefig(path, dpi=110)
            plt.close(fig)
            written.append(path)
    return written


def _same(a: Any, b: Any) -> bool:
    """A row's axis value is the grid's value (same type too: ``True`` is not the axis value ``1``)."""
    return type(a) is type(b) and a == b


# --------------------------------------------------------------------------------------------------
# Sweep files


_SWEEP_KEYS = ("scenario", "axes", "latency_ms", "loss", "controllers", "seeds", "transport", "duration_s",
               "set", "workers", "point_timeout_s")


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
        if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in vals):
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
    for key in ("transport", "duration_s", "workers", "point_timeout_s"):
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


# --------------------------------------------------------------------------------------------------
# Progress display


class SweepProgress:
    """``progress`` for :func:`run_sweep`: on a terminal one line updated in place (points done, failed,
    total, estimated time left); otherwise a plain line at most every ``interval_s`` and at the end."""

    def __init__(self, stream: Any = None, interval_s: float = 5.0, clock: Callable[[], float] = time.monotonic):
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval_s = 0.2 if self.tty else interval_s
        self.clock = clock
        self._t0 = clock()
        self._last = -math.inf

    def line(self, counts: Mapping[str, int], total: int) -> str:
        done = sum(counts.values())
        failed = counts.get("crashed", 0) + counts.get("timeout", 0)
        elapsed = self.clock() - self._t0
        eta = elapsed * (total - done) / done if done else math.nan
        left = "?" if not math.isfinite(eta) else _fmt_duration(eta)
        width = 24
        filled = int(width * done / total) if total else width
        return (f"sweep [{'#' * filled}{'.' * (width - filled)}] {done}/{total} points, "
                f"{counts.get('diverged', 0)} diverged, {failed} failed, {_fmt_duration(elapsed)} elapsed, ~{left} left")

    def __call__(self, counts: Mapping[str, int], total: int) -> None:
        now = self.clock()
        done = sum(counts.values())
        final = done >= total
        if not final and now - self._last < self.interval_s:
            return
        if not self.tty and done == 0:
            return
        self._last = now
        text = self.line(counts, total)
        if self.tty:
            self.stream.write("\r" + text + "\x1b[K" + ("\n" if final else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


def _fmt_duration(s: float) -> str:
    s = max(0.0, s)
    if s < 60:
        return f"{s:.0f} s"
    if s < 3600:
        return f"{int(s // 60)} min {int(s % 60):02d} s"
    return f"{int(s // 3600)} h {int(s % 3600 // 60):02d} min"


# --------------------------------------------------------------------------------------------------
# Command line


def _split_values(raw: str) -> list[str]:
    """``0,0.1,[1, 2],{a: 1}`` -> its top-level comma-separated items (brackets and quotes kept whole)."""
    items, depth, quote, cur = [], 0, "", ""
    for ch in raw:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append(cur)
            cur = ""
            continue
        cur += ch
    items.append(cur)
    return [i.strip() for i in items]


def parse_axis(text: str) -> tuple[str, tuple[Any, ...]]:
    """``--axis PATH=V1,V2,...`` -> ``(PATH, (V1, V2, ...))``, each value parsed as YAML like ``--set``."""

    path, sep, raw = text.partition("=")
    items = _split_values(raw) if sep else []
    if not sep or not path.strip() or not items or any(not i for i in items):
        raise ScenarioError("<command line>", f"--axis {text}", "expected PATH=V1,V2,... e.g. sensor_noise.angle_std_rad=0,0.001")
    return path.strip(), tuple(parse_override(f"{path}={item}")[1] for item in items)


def spec_from_args(args: Any) -> SweepSpec:
    """The :class:`SweepSpec` of ``aismc-sitl sweep`` arguments (a sweep file, then the options over it)."""

    def arg(name: str) -> Any:
        return getattr(args, name, None)  # options not given are absent (argparse.SUPPRESS)

    cli_axes = shorthand_axes(arg("latency_ms"), arg("loss")) + [parse_axis(a) for a in arg("axis") or ()]
    overrides = tuple(parse_override(item) for item in arg("set") or ())
    fields: dict[str, Any] = {
        "scenario": arg("scenario"),
        "controllers": tuple(arg("controllers")) if arg("controllers") else None,
        "seeds": tuple(arg("seeds")) if arg("seeds") else None,
        "transport": arg("transport"),
        "duration_s": arg("duration"),
        "workers": arg("workers"),
        "point_timeout_s": arg("point_timeout"),
    }
    if arg("sweep"):
        base = load_sweep(arg("sweep"), **fields)
        axes = dict(base.axes)
        axes.update(dict(cli_axes))  # an option replaces the file's axis of the same path
        return dataclasses.replace(base, axes=tuple(axes.items()), overrides=base.overrides + overrides)
    if not arg("scenario"):
        raise ScenarioError("<command line>", "SCENARIO", "expected a scenario file, or --sweep FILE naming one")
    fields = {k: v for k, v in fields.items() if v is not None}
    fields.setdefault("transport", "mavlink")
    return SweepSpec(axes=tuple(cli_axes), overrides=overrides, **fields)


def add_parser(subparsers: Any) -> None:
    """Register ``sweep`` on the ``aismc-sitl`` subparsers."""
    import argparse

    unset = argparse.SUPPRESS  # "not given": the sweep file's value, else the default the help names
    p = subparsers.add_parser(
        "sweep", help="run a scenario over a grid of link impairments, parameters, controllers and seeds",
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("scenario", nargs="?", default=unset, help="scenario YAML file (or give it in --sweep FILE)")
    p.add_argument("--sweep", default=unset, metavar="FILE", help="sweep YAML file; the options below replace its values")
    p.add_argument("--latency-ms", default=unset, type=float, nargs="+", metavar="MS",
                   help=f"one-way link latency axis in ms (override {LATENCY_PATH}, in s)")
    p.add_argument("--loss", default=unset, type=float, nargs="+", metavar="RATE",
                   help=f"packet loss axis (override {LOSS_RATE_PATH}; "
                        f"with link.both.loss.kind={LOSS_KIND_FOR_RATE} where > 0)")
    p.add_argument("--axis", default=unset, action="append", metavar="PATH=V1,V2,...",
                   help="an axis over any scenario field, values as YAML, e.g. sensor_noise.angle_std_rad=0,0.001; repeatable")
    p.add_argument("--controllers", default=unset, nargs="+", metavar="NAME[:PRESET]", help="default: the scenario's controller")
    p.add_argument("--seeds", default=unset, type=int, nargs="+", metavar="N", help="default: the scenario's seed")
    p.add_argument("--set", default=unset, action="append", metavar="PATH=VALUE", help="override a field for every point; repeatable")
    p.add_argument("--duration", default=unset, type=float, metavar="S", help="replace the scenario's duration_s")
    p.add_argument("--transport", choices=TRANSPORTS, default=unset,
                   help="mavlink: every point its own two-process SITL loop; inprocess: one process (default: mavlink)")
    p.add_argument("--workers", default=unset, type=int, metavar="N", help=f"local worker processes (default: os.cpu_count() = {os.cpu_count()})")
    p.add_argument("--scheduler", default=unset, metavar="tcp://HOST:PORT", help="run the points on this Dask distributed scheduler (cluster extra)")
    p.add_argument("--point-timeout", default=unset, type=float, metavar="S",
                   help=f"wall time one point may take (default: max({DEFAULT_TIMEOUT_MIN_S:g}, {DEFAULT_TIMEOUT_PER_SIM_S:g} x duration))")
    p.add_argument("--out", default=unset, help="output folder (default: runs/sweep-<scenario file stem>)")
    p.add_argument("--no-plots", action="store_true", help="do not write the heatmap PNGs")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.set_defaults(func=cmd_sweep)


def cmd_sweep(args: Any) -> int:
    """``aismc-sitl sweep``: exit 0 when every point completed or diverged (a result), 1 when a point
    crashed or timed out, 2 on bad input (ScenarioError, handled by :func:`aismc_sitl.cli.main`)."""
    spec = spec_from_args(args)
    out_arg, workers, scheduler = (getattr(args, k, None) for k in ("out", "workers", "scheduler"))
    out = Path(out_arg) if out_arg else Path("runs") / f"sweep-{Path(spec.scenario).stem}"
    n = len(expand(spec))
    where = f"on {scheduler}" if scheduler else f"on {min(n, workers or spec.workers or os.cpu_count() or 1)} local workers"
    print(f"sweep: {n} point{'' if n == 1 else 's'} ({spec.transport}) {where}, writing {out}", flush=True)
    result = run_sweep(spec, out, workers=workers, scheduler=scheduler,
                       progress=None if args.quiet else SweepProgress(), plots=not args.no_plots)
    c = result.counts
    failed = sum(r.get("verdict") == FAILED for r in result.rows)
    print(f"sweep: {c['completed']} completed, {c['diverged']} diverged, {c['crashed']} crashed, "
          f"{c['timeout']} timed out in {_fmt_duration(result.wall_time_s)}; "
          f"verdict: {failed} of {c['completed'] + c['diverged']} finished points failed their criteria")
    print(f"wrote {result.csv_path} and {result.json_path}")
    if result.plots:
        print(f"heatmaps: {', '.join(p.name for p in result.plots)}")
    elif result.plot_note and not args.no_plots:
        print(result.plot_note)
    return 0 if c["crashed"] == 0 and c["timeout"] == 0 else 1
