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
  (absolute path), ``overrides`` (JSON, applied in this order), ``transport``, ``engine`` (``batch`` or
  ``scalar``) and ``replay``, the exact
  ``aismc-sitl run`` command line that reproduces the point's ``timeseries.csv`` byte for byte (in-process,
  or MAVLink in lockstep).
* ``sweep.json``: the spec and the same rows.
* With the ``plot`` extra, per controller, over the first two axes (other axes and seeds pooled):
  ``heatmap_error_<controller>.png`` (mean RMS tracking error of the completed points, log colour scale)
  and ``heatmap_diverged_<controller>.png`` (fraction of finished points that diverged). A ``:`` in the
  controller's name becomes ``-`` in the file name.

Engines: an in-process sweep (``engine: auto``, the default) flies the points the batched engine can run as
batches (:mod:`aismc_sitl.sweep_batch`; same rows as the scalar runs, no run folder) and the rest with
:func:`run_point`; the ``engine`` column and ``sweep.json``'s ``engine`` entry say which and why.

Modules: the spec, its points and the CSV row layout are :mod:`aismc_sitl.sweep_spec`, the heatmaps
:mod:`aismc_sitl.sweep_plots`, the progress line and ``aismc-sitl sweep`` :mod:`aismc_sitl.sweep_cli`;
this module runs points and grids.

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
import fcntl
import json
import math
import multiprocessing
import os
import shlex
import shutil
import signal
import socket
import tempfile
import time
import traceback
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import yaml


from sitl.errors import ScenarioError
from sitl.runner import ExitStatus
from sitl.scenario import parse_override

from .api import run_scenario
from .children import fork_is_safe
from .launcher import ChildFailed, LauncherOptions
from .plots import have_matplotlib
from .sweep_batch import BatchedPart, run_batched
from .sweep_plots import plot_heatmaps
from .sweep_spec import (  # the spec side, re-exported: a sweep is built and run from this module
    ENGINES,
    STATUSES,
    TRANSPORTS,
    LATENCY_PATH,
    LOSS_RATE_PATH,
    HARD_GRACE_S,
    Point,
    SweepSpec,
    _axis_column,
    _metrics,
    csv_columns,
    expand,
    load_sweep,
    point_overrides,
    shorthand_axes,
)


__all__ = [
    "LOSS_RATE_PATH",
    "LATENCY_PATH",
    "shorthand_axes",
    "SweepSpec",
    "Point",
    "SweepResult",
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
    "ENGINES",
    "HARD_GRACE_S",
]

_REASON_MAX_CHARS = 600
_POLL_S = 0.1
_SPAWN_ALLOWANCE_S = 30.0  # a point whose worker never reported its start: extra time for process start-up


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
    full: dict[str, Any] = {"id": point.id}
    for path, value in point.axis_values:
        full[_axis_column(path)] = value
    full.update(controller=point.controller_label, seed=point.seed, status="crashed", reason="")
    full.update(_metrics(None))
    full["wall_time_s"] = None
    full.update(row)
    batched = row.get("engine") == "batch"
    full.update(
        scenario=point.scenario,
        overrides=json.dumps(dict(point.overrides)),
        transport=point.transport,
        engine="batch" if batched else "scalar",
        out_dir="" if batched else point.out_dir or "",  # a batched point has no run folder (its replay writes one)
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
    engine: dict[str, Any] = field(default_factory=dict)  # points per engine and why a point is scalar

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
    n = workers or sweep.workers or os.cpu_count() or 1
    part = BatchedPart(scalar=list(points))
    try:
        why_scalar = _why_scalar(sweep, scheduler, point_fn)
        if why_scalar is None:
            part = run_batched(points, max(1, n), lambda p, row: on_row(_finish_row(row, p)))
        else:
            part.reasons = {p.id: why_scalar for p in points}
        rest = part.scalar
        if rest and scheduler:
            _run_dask(rest, scheduler, on_row, point_fn)
        elif rest:
            _run_local(rest, max(1, min(n, len(rest))), on_row, point_fn)
    except KeyboardInterrupt:
        interrupted = True
    ordered = [rows[p.id] for p in points if p.id in rows]
    result = SweepResult(sweep, points, ordered, out, out / "sweep.csv", out / "sweep.json", engine=part.summary())
    result.wall_time_s = time.perf_counter() - wall0
    _write_outputs(result, interrupted)
    if interrupted:
        raise KeyboardInterrupt
    if plots:
        if not result.rows:
            result.plot_note = "no finished points to plot"
        elif not sweep.axes:
            result.plot_note = "heatmaps skipped: the sweep has no axes"
        elif have_matplotlib():
            result.plots = plot_heatmaps(sweep, result.rows, out)
        else:
            result.plot_note = "heatmaps skipped: install the plot extra (pip install -e '.[plot]') for PNG figures"
    return result


def _why_scalar(sweep: SweepSpec, scheduler: str | None, point_fn: Callable[[Point], dict[str, Any]]) -> str | None:
    """Why every point of ``sweep`` runs on the scalar engine (None: the batched engine takes what it can)."""
    if sweep.transport != "inprocess":
        return f"transport {sweep.transport}: every point is its own SITL loop"
    if sweep.engine == "scalar":
        return "engine: scalar"
    if scheduler:
        return "a Dask scheduler runs the points one by one (the batched engine runs on the local workers)"
    if point_fn is not run_point:
        return "a custom point function runs each point"
    return None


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
        "engine": result.engine,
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
    context: multiprocessing.context.BaseContext = multiprocessing.get_context("fork" if fork_is_safe() else "spawn")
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
