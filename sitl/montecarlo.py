"""Monte Carlo studies on the batched engine: one scenario, distributions over its fields, many controllers.

Contract: :func:`montecarlo` runs a :class:`StudySpec` (scenario file, controllers, ``n`` samples,
``seed``, a :class:`Distribution` per varied field, fixed overrides) and returns a :class:`StudyResult`:
one row per (controller, sample) with the drawn values, per-axis metrics, the verdict (the single run's:
:mod:`sitl.batch.verdict` applies every rule of :func:`sitl.verdict.judge`, and each row names the
criterion that broke first and when) and the exact
``aismc-sitl run`` command that replays the sample with the scalar engine; per controller the
percentiles of every metric and the failure probability with its 95 % Wilson interval.

Sample ``i`` is a pure function of ``(seed, i)``: its drawn values come from
:mod:`mavlink_bridge.counter_rng` (stream ``STREAM_PARAMETERS``, counter ``i * 64 + parameter index``)
and its scenario seed from stream ``STREAM_SAMPLE_SEED``. Every controller flies the same samples
(common random numbers). The study is cut into chunks of consecutive samples, run in this process, in
local worker processes or on a Dask cluster; the rows are the same whatever the chunking (each vehicle of
a batch is stepped independently). Memory is bounded: a chunk keeps only its metrics; the full time
series are recomputed afterwards for the exemplars (best, median and worst per controller).

The fields :func:`sitl.batch.engine.check_batch` needs shared (duration, rates, reference) cannot vary.
"""

from __future__ import annotations

import math
import os
import shlex
import threading
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from controller.numbers import is_integer, is_real
from controller.types import AXES
from mavlink_bridge.counter_rng import (
    STREAM_PARAMETERS,
    STREAM_SAMPLE_SEED,
    hash64_array,
    normal_array,
    uniform_array,
)

from . import scenario as _scenario
from .batch import run_batch
from .catalog import resolve_scenario
from .batch.engine import STATUS_NAMES
from .batch.metrics import METRIC_NAMES
from .core import CommandPolicy
from .errors import ScenarioError
from .scenario import controller_spec, load_yaml
from .scenario_derive import ScenarioDeriver

__all__ = [
    "DIST_KINDS",
    "Distribution",
    "parse_distribution",
    "distribution_from_mapping",
    "StudySpec",
    "StudyResult",
    "study_from_mapping",
    "sample_seeds",
    "sample_values",
    "run_chunk",
    "montecarlo",
    "wilson_interval",
    "PERCENTILES",
    "TRACKING_METRIC",
    "MAX_CHUNK",
]

DIST_KINDS = ("uniform", "normal", "loguniform", "choice", "list")
PERCENTILES = (1, 5, 25, 50, 75, 95, 99)
TRACKING_METRIC = "rms_error_max"  # the largest of the three axes' RMS tracking errors, rad
_WIDTH = 64  # counters per sample in STREAM_PARAMETERS (at most 64 varied fields)
_Z95 = 1.959963984540054
_BUILD_LOCK = threading.Lock()
MAX_CHUNK = 10_000  # default samples per batch at most (memory: a few MB per thousand vehicles)


@dataclass(frozen=True)
class Distribution:
    """How one scenario field is drawn: ``uniform(lo, hi)``, ``normal(mean, std)``, ``loguniform(lo, hi)``,
    ``choice(values...)`` (each equally likely) or ``list(values...)`` (sample ``i`` takes ``values[i % len]``)."""

    kind: str
    params: tuple[Any, ...]

    def __post_init__(self) -> None:
        if self.kind not in DIST_KINDS:
            raise ValueError(f"distribution kind {self.kind!r}: expected one of {list(DIST_KINDS)}")
        p = self.params
        if self.kind in ("uniform", "normal", "loguniform"):
            if len(p) != 2 or not all(is_real(v) for v in p):
                raise ValueError(f"{self.kind}: expected two finite numbers, got {list(p)!r}")
            if self.kind == "normal" and not p[1] >= 0:
                raise ValueError(f"normal: expected a std >= 0, got {p[1]!r}")
            if self.kind in ("uniform", "loguniform") and not p[0] <= p[1]:
                raise ValueError(f"{self.kind}: expected lo <= hi, got {list(p)!r}")
            if self.kind == "loguniform" and not p[0] > 0:
                raise ValueError(f"loguniform: expected lo > 0, got {p[0]!r}")
        elif not p:
            raise ValueError(f"{self.kind}: expected at least one value")

    @property
    def numeric(self) -> bool:
        return self.kind in ("uniform", "normal", "loguniform") or all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in self.params)

    def draw(self, u: np.ndarray, z: np.ndarray, index: np.ndarray) -> list[Any]:
        """Values for uniforms ``u``, normals ``z`` and sample indices ``index`` (one per sample)."""
        p = self.params
        if self.kind == "uniform":
            return (p[0] + u * (p[1] - p[0])).tolist()
        if self.kind == "normal":
            return (p[0] + z * p[1]).tolist()
        if self.kind == "loguniform":
            lo, hi = math.log(p[0]), math.log(p[1])
            return np.exp(lo + u * (hi - lo)).tolist()
        if self.kind == "choice":
            return [p[int(k)] for k in np.minimum((u * len(p)).astype(np.int64), len(p) - 1)]
        return [p[int(i) % len(p)] for i in index]

    def __str__(self) -> str:
        return f"{self.kind}:" + ":".join(map(str, self.params)) if self.kind in ("uniform", "normal", "loguniform") \
            else f"{self.kind}:" + ",".join(map(str, self.params))


def parse_distribution(text: str) -> Distribution:
    """``uniform:0.02:0.08``, ``normal:1:0.1``, ``loguniform:1e-3:1e-1``, ``choice:a,b,c``, ``list:1,2,3``."""
    kind, sep, rest = text.partition(":")
    if not sep:
        raise ValueError(f"distribution {text!r}: expected KIND:ARGS, e.g. uniform:0.02:0.08 (kinds {list(DIST_KINDS)})")
    if kind in ("choice", "list"):
        values = tuple(_scalar(v) for v in rest.split(","))
    else:
        try:
            values = tuple(float(v) for v in rest.split(":"))
        except ValueError:
            raise ValueError(f"distribution {text!r}: expected numbers, e.g. {kind}:0.02:0.08") from None
    return Distribution(kind, values)


def _scalar(text: str) -> Any:
    import yaml

    return yaml.safe_load(text)


def distribution_from_mapping(value: Any, where: str) -> Distribution:
    """``{uniform: [lo, hi]}`` (one key, the kind) as written in a study file."""
    if isinstance(value, str):
        try:
            return parse_distribution(value)
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
    if not isinstance(value, Mapping) or len(value) != 1:
        raise ValueError(f"{where}: expected {{KIND: [ARGS]}} with KIND one of {list(DIST_KINDS)}, got {value!r}")
    (kind, args), = value.items()
    if not isinstance(args, (list, tuple)):
        raise ValueError(f"{where}.{kind}: expected a list of arguments, got {args!r}")
    try:
        return Distribution(str(kind), tuple(args))
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


@dataclass(frozen=True)
class StudySpec:
    """One Monte Carlo study; see the module docstring."""

    scenario: Path
    controllers: tuple[str, ...]
    n: int
    seed: int = 0
    vary: Mapping[str, Distribution] = field(default_factory=dict)
    fixed: Mapping[str, Any] = field(default_factory=dict)
    policy: CommandPolicy = CommandPolicy()

    def __post_init__(self) -> None:
        if not is_integer(self.n, 1):
            raise ValueError(f"n: expected a number of samples >= 1, got {self.n!r}")
        if not self.controllers:
            raise ValueError("controllers: expected at least one (NAME or NAME:PRESET)")
        if len(self.vary) > _WIDTH:
            raise ValueError(f"vary: at most {_WIDTH} fields, got {len(self.vary)}")
        for path in self.vary:
            if path in self.fixed:
                raise ValueError(f"{path}: both varied and fixed; give it once")


def study_from_mapping(data: Mapping[str, Any], source: str = "<study>") -> StudySpec:
    """A study file: ``scenario``, ``controllers``, ``n``, ``seed``, ``vary: {path: {kind: [args]}}``, ``set``."""
    known = {"scenario", "controllers", "n", "seed", "vary", "set"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"{source}: {unknown[0]}: unknown key; expected one of {sorted(known)}")
    vary = {str(k): distribution_from_mapping(v, f"vary.{k}") for k, v in (data.get("vary") or {}).items()}
    ctrl = data.get("controllers") or ()
    if isinstance(ctrl, str):
        ctrl = (ctrl,)
    if "scenario" not in data:
        raise ValueError(f"{source}: scenario: missing (the scenario file the study varies)")
    base = Path(source).parent if source != "<study>" else Path(".")
    # a path (relative to the study file) or a built-in name, as every subcommand reads it
    return StudySpec(scenario=resolve_scenario(str(data["scenario"]), base), controllers=tuple(ctrl), n=int(data.get("n", 1000)),
                     seed=int(data.get("seed", 0)), vary=vary, fixed=dict(data.get("set") or {}))


def sample_seeds(seed: int, index: np.ndarray) -> np.ndarray:
    """The scenario seed of each sample (31-bit, for ``--seed``)."""
    return (hash64_array(seed, STREAM_SAMPLE_SEED, index.astype(np.uint64)) >> np.uint64(33)).astype(np.int64)


def sample_values(study: StudySpec, index: np.ndarray) -> dict[str, list[Any]]:
    """The drawn value of every varied field for the samples ``index``."""
    out = {}
    for p, (path, dist) in enumerate(study.vary.items()):
        ctr = index.astype(np.uint64) * np.uint64(_WIDTH) + np.uint64(p)
        u = uniform_array(study.seed, STREAM_PARAMETERS, ctr)
        z = normal_array(study.seed, STREAM_PARAMETERS, ctr) if dist.kind == "normal" else u
        out[path] = dist.draw(u, z, index)
    return out


@contextmanager
def _yaml_cache() -> Iterator[None]:
    """Parse each YAML file (scenario, vehicle, gains) once while building a chunk's specs (half their cost)."""
    cache: dict[tuple[str, str | None], Any] = {}
    _BUILD_LOCK.acquire()  # one patch at a time (Dask may run chunks in threads of one process)
    original = _scenario.load_yaml

    def cached(path: Any, source: str | None = None) -> Any:
        key = (os.fspath(path), source)
        if key not in cache:
            cache[key] = original(path, source)
        return cache[key]

    _scenario.load_yaml = cached
    try:
        yield
    finally:
        _scenario.load_yaml = original
        _BUILD_LOCK.release()


def _controller_overrides(name_preset: str) -> dict[str, Any]:
    name, _, preset = name_preset.partition(":")
    return {"controller.name": name, "controller.preset": preset or "paper"}


def build_specs(study: StudySpec, index: np.ndarray, controller: str | None) -> list[Any]:
    """The scenario of each sample in ``index`` flown by ``controller`` (None: the scenario's own, unless a
    varied or fixed field is a controller's, which needs one); ScenarioError names a bad drawn value."""
    values = sample_values(study, index)
    seeds = sample_seeds(study.seed, index)
    path = Path(study.scenario)
    per_controller = controller is not None and _controller_fields(study)
    with _yaml_cache():
        data = load_yaml(path, os.fspath(path))
        ctrl = controller_spec(*_name_preset(controller)) if controller is not None and not per_controller else None
        fixed = (dict(study.fixed) if controller is None or not per_controller
                 else {**_controller_overrides(controller), **study.fixed})
        deriver = ScenarioDeriver(data, os.fspath(path), path.parent, fixed)  # validated once; each sample
        specs = []  # re-validates only the sections its drawn values touch (sitl.scenario_derive)
        for row in range(len(index)):
            spec = deriver.derive({k: v[row] for k, v in values.items()})
            if ctrl is not None:
                spec = replace(spec, controller=ctrl)
            specs.append(replace(spec, seed=int(seeds[row])))
    return specs


def _controller_fields(study: StudySpec) -> bool:
    return any(k.startswith("controller.") for k in (*study.vary, *study.fixed))


def _name_preset(controller: str) -> tuple[str, str]:
    name, _, preset = controller.partition(":")
    return name, preset or "paper"


def run_chunk(study: StudySpec, start: int, stop: int) -> dict[str, dict[str, np.ndarray]]:
    """Every controller on samples ``start..stop-1``: per controller the per-sample columns (see :func:`_columns`)."""
    index = np.arange(start, stop)
    out = {}
    shared = None if _controller_fields(study) else build_specs(study, index, None)  # one build for all controllers
    for controller in study.controllers:
        if shared is None:
            specs = build_specs(study, index, controller)
        else:
            ctrl = controller_spec(*_name_preset(controller))
            specs = [replace(s, controller=ctrl) for s in shared]
        out[controller] = _columns(run_batch(specs, policy=study.policy), index)
    return out


def _columns(result: Any, index: np.ndarray) -> dict[str, np.ndarray]:
    cols: dict[str, np.ndarray] = {"sample": index, "status": result.status, "passed": result.passed,
                                   "steps": result.steps}
    # the criterion that broke first (sitl.verdict.judge's reason) and when; "" and NaN for a passed flight
    cols["verdict_criterion"] = np.array([v["verdict_criterion"] or "" for v in result.verdicts], dtype=object)
    cols["first_broken_s"] = np.array([math.nan if v["first_broken_s"] is None else v["first_broken_s"]
                                       for v in result.verdicts], dtype=float)
    for name in METRIC_NAMES:
        for a, axis in enumerate(AXES):
            cols[f"{name}_{axis}"] = result.metrics[name][a]
    cols[TRACKING_METRIC] = np.max(np.where(np.isnan(result.metrics["rms_error"]), np.inf, result.metrics["rms_error"]), axis=0)
    for key, value in result.link.items():
        cols[f"link_{key}"] = value
    return cols


def wilson_interval(failures: int, n: int, z: float = _Z95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion ``failures / n`` (95 % for the default ``z``)."""
    if n == 0:
        return (0.0, 1.0)
    p = failures / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


@dataclass
class StudyResult:
    """The rows (per controller, one entry per sample, in sample order) and the per-controller summary."""

    study: StudySpec
    rows: dict[str, dict[str, np.ndarray]]
    values: dict[str, list[Any]]
    seeds: np.ndarray
    summary: dict[str, Any]
    wall_s: float = 0.0

    def replay_command(self, controller: str, i: int) -> str:
        """The ``aismc-sitl run`` command that replays sample ``i`` with the scalar engine."""
        return replay_command(self.study, controller, int(self.seeds[i]), {k: v[i] for k, v in self.values.items()})

    def table(self) -> list[dict[str, Any]]:
        """One dict per (controller, sample): drawn values, verdict, metrics, replay command."""
        return list(self.iter_rows())

    def iter_rows(self) -> Iterator[dict[str, Any]]:
        """:meth:`table` one row at a time (a file writer need not hold them all)."""
        for controller, cols in self.rows.items():
            for r in range(len(cols["sample"])):
                i = int(cols["sample"][r])
                row: dict[str, Any] = {"controller": controller, "sample": i, "seed": int(self.seeds[i])}
                row.update({k: v[i] for k, v in self.values.items()})
                row["status"] = STATUS_NAMES[int(cols["status"][r])]
                row["passed"] = bool(cols["passed"][r])
                for key, col in cols.items():
                    if key not in ("sample", "status", "passed"):
                        row[key] = col[r] if col.dtype == object else col[r].item()
                row["replay"] = self.replay_command(controller, i)
                yield row


def replay_command(study: StudySpec, controller: str, seed: int, values: Mapping[str, Any]) -> str:
    parts = ["aismc-sitl", "run", os.fspath(study.scenario), "--controller", controller, "--seed", str(seed)]
    for key, value in {**study.fixed, **values}.items():
        parts += ["--set", f"{key}={_yaml_value(value)}"]
    return shlex.join(parts)


def _yaml_value(value: Any) -> str:
    """A value as YAML that parses back to exactly it (floats as their shortest repr, with a dot)."""
    if isinstance(value, float):
        text = repr(value)
        mantissa, e, exp = text.partition("e")
        if e and "." not in mantissa:
            text = f"{mantissa}.0e{exp}"
        return text
    if isinstance(value, bool) or value is None:  # YAML's spelling, as yaml.safe_dump writes them
        return {True: "true", False: "false", None: "null"}[value]
    if isinstance(value, int):
        return str(value)
    import json

    return json.dumps(value)


def _chunks(n: int, size: int) -> list[tuple[int, int]]:
    return [(a, min(n, a + size)) for a in range(0, n, size)]


def _summarise(study: StudySpec, rows: Mapping[str, Mapping[str, np.ndarray]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for controller, cols in rows.items():
        n = len(cols["sample"])
        failures = int(np.sum(~cols["passed"].astype(bool)))
        lo, hi = wilson_interval(failures, n)
        pct = {}
        for key, col in cols.items():
            if key in ("sample", "status", "passed") or col.dtype in (bool, object):
                continue
            vals = np.asarray(col, dtype=float)
            vals = vals[np.isfinite(vals)]
            pct[key] = {f"p{q}": (float(np.percentile(vals, q)) if vals.size else None) for q in PERCENTILES}
        out[controller] = {
            "n": n,
            "failures": failures,
            "failure_probability": failures / n if n else None,
            "failure_ci95": [lo, hi],
            "diverged": int(np.sum(cols["status"] != 0)),
            "failed_first_by": _failed_by(cols),
            "percentiles": pct,
            "exemplars": _exemplars(cols),
        }
    return out


def _failed_by(cols: Mapping[str, np.ndarray]) -> dict[str, int]:
    """How many failed flights each criterion broke first (the verdict's reason), most first."""
    names, counts = np.unique(cols["verdict_criterion"][~cols["passed"].astype(bool)].astype(str), return_counts=True)
    order = np.argsort(-counts, kind="stable")
    return {str(names[i]): int(counts[i]) for i in order}


def _exemplars(cols: Mapping[str, np.ndarray]) -> dict[str, int]:
    """Sample index of the best, median and worst run by the tracking metric (a failed run ranks worst)."""
    key = np.where(cols["passed"].astype(bool), cols[TRACKING_METRIC], np.inf)
    order = np.lexsort((cols[TRACKING_METRIC], key))
    return {"best": int(cols["sample"][order[0]]), "median": int(cols["sample"][order[len(order) // 2]]),
            "worst": int(cols["sample"][order[-1]])}


def montecarlo(
    study: StudySpec,
    *,
    chunk_size: int | None = None,
    workers: int = 1,
    scheduler: str | None = None,
    progress: Callable[[int, int, int], None] | None = None,
) -> StudyResult:
    """Run ``study``; ``progress(samples done, total, failed)`` after every chunk. See the module docstring.

    ``chunk_size`` (samples per batch): by default one chunk per worker (``n / workers``, rounded up), at
    most :data:`MAX_CHUNK` (1000 on a Dask scheduler); a batch's step costs little more for more vehicles, so large chunks are cheaper
    per flight, and as many chunks as workers keep every worker busy to the end."""
    import time

    wall0 = time.perf_counter()
    if chunk_size is None:  # a Dask cluster's workers are not counted here: chunks of 1000 spread over them
        chunk_size = 1000 if scheduler else min(MAX_CHUNK, -(-study.n // max(1, workers)))
    if chunk_size < 1:
        raise ValueError(f"chunk_size: expected >= 1, got {chunk_size!r}")
    build_specs(study, np.arange(1), study.controllers[0])  # a bad scenario or value fails here, once
    chunks = _chunks(study.n, chunk_size)
    parts: dict[tuple[int, int], dict[str, dict[str, np.ndarray]]] = {}
    total = study.n * len(study.controllers)
    done = failed = 0

    def collect(key: tuple[int, int], part: dict[str, dict[str, np.ndarray]]) -> None:
        nonlocal done, failed
        parts[key] = part
        for cols in part.values():
            done += len(cols["sample"])
            failed += int(np.sum(~cols["passed"].astype(bool)))
        if progress is not None:
            progress(done, total, failed)

    if scheduler:
        _run_dask(study, chunks, scheduler, collect)
    elif workers > 1 and len(chunks) > 1:
        _run_pool(study, chunks, workers, collect)
    else:
        for a, b in chunks:
            collect((a, b), run_chunk(study, a, b))
    rows = {c: {k: np.concatenate([parts[ch][c][k] for ch in chunks]) for k in parts[chunks[0]][c]}
            for c in study.controllers}
    index = np.arange(study.n)
    result = StudyResult(study, rows, sample_values(study, index), sample_seeds(study.seed, index),
                         _summarise(study, rows), time.perf_counter() - wall0)
    for controller, s in result.summary.items():
        s["exemplar_replay"] = {k: result.replay_command(controller, i) for k, i in s["exemplars"].items()}
    return result


def _run_pool(study: StudySpec, chunks: Sequence[tuple[int, int]], workers: int,
              collect: Callable[[tuple[int, int], Any], None]) -> None:
    import concurrent.futures as cf
    import multiprocessing

    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context(method)) as pool:
        futures = {pool.submit(run_chunk, study, a, b): (a, b) for a, b in chunks}
        for fut in cf.as_completed(futures):
            collect(futures[fut], fut.result())


def _run_dask(study: StudySpec, chunks: Sequence[tuple[int, int]], address: str,
              collect: Callable[[tuple[int, int], Any], None]) -> None:
    """The chunks on an existing Dask distributed scheduler (the ``cluster`` extra; imported only here)."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ScenarioError("--scheduler", address, "running on a Dask scheduler needs the cluster extra: "
                            "pip install 'aismc-sitl[cluster]'") from None
    try:
        client = Client(address, timeout=10)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ScenarioError("--scheduler", address, f"cannot reach the Dask scheduler: {exc}") from None
    with client:
        futures = {client.submit(run_chunk, study, a, b, pure=False): (a, b) for a, b in chunks}
        for fut in as_completed(list(futures)):
            collect(futures[fut], fut.result())


def exemplar_series(result: StudyResult) -> dict[str, dict[str, dict[str, np.ndarray]]]:
    """The full time series of each controller's exemplars (re-run as one small batch): controller -> which -> columns."""
    out: dict[str, dict[str, dict[str, np.ndarray]]] = {}
    for controller, s in result.summary.items():
        which = s["exemplars"]
        index = np.array([which[k] for k in ("best", "median", "worst")])
        batch = run_batch(build_specs(result.study, index, controller), policy=result.study.policy,
                          series=True, verdict=False)  # their verdicts are the rows'
        out[controller] = {k: batch.series_of(j) for j, k in enumerate(("best", "median", "worst"))}
    return out
