"""In-process sweep points on the batched engine (:mod:`sitl.batch`), with the scalar engine where it refuses.

Contract: :func:`run_batched(points, workers, on_row) <run_batched>` flies the in-process points that the
batched engine can run, as batches of vehicles, and hands one ``sweep.csv`` row per point to ``on_row``,
with the same status, reason, metrics and verdict as :func:`aismc_sitl.sweep.run_point` gives the point
with the scalar engine (the batch is pinned to it: tests/test_sweep_batch.py). It returns the points left
for the scalar engine and why, in a :class:`BatchedPart`; nothing is dropped silently.

Points are grouped by what a batch shares (controller, duration, rates, time step, reference;
:func:`sitl.batch.engine.check_batch`); a group the batch refuses as a whole (a field that must be shared,
or a feature it lacks: a serial line, duplication, reordering, an estimate check with a link, ...) is
tried point by point, and a point it refuses goes to the scalar engine with the batch's one-line reason.
A point whose overrides do not load is left to the scalar path too (it records ``crashed: bad input``).
Each group is cut into one chunk per worker (results do not depend on the chunking); a chunk may take
the sum of its points' timeouts of wall time, after which its points are ``timeout`` rows.

A batched point writes no run folder (``out_dir`` is empty); its ``replay`` command re-flies it with the
scalar engine, which writes one. ``wall_time_s`` is the point's share of its chunk's wall time.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import math
import multiprocessing
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

from sitl.batch import run_batch
from sitl.batch.engine import STATUS_NAMES, BatchResult
from sitl.runner import resolve_spec
from sitl.spec import ScenarioSpec

from .children import fork_is_safe
from .sweep_spec import Point, _metrics

__all__ = ["BatchedPart", "run_batched"]


@dataclass
class BatchedPart:
    """What :func:`run_batched` did: the points it ran and those left for the scalar engine, with reasons."""

    batched: list[str] = field(default_factory=list)  # point ids
    scalar: list[Point] = field(default_factory=list)
    reasons: dict[str, str] = field(default_factory=dict)  # point id -> why the scalar engine runs it

    def summary(self) -> dict[str, Any]:
        """The ``engine`` entry of ``sweep.json``: points per engine and each distinct fallback reason."""
        why: dict[str, list[str]] = {}
        for pid, reason in self.reasons.items():
            why.setdefault(reason, []).append(pid)
        return {"batch": len(self.batched), "scalar": len(self.scalar),
                "scalar_because": [{"reason": r, "points": ids} for r, ids in why.items()]}


class _ChunkTimeout(Exception):
    pass


def _group_key(spec: ScenarioSpec) -> tuple[Any, ...]:
    return (spec.controller.label, spec.duration_s, spec.control_rate_hz, spec.physics_dt_s, repr(spec.reference),
            spec.clock)


def _chunk(specs: Sequence[ScenarioSpec], budget_s: float) -> BatchResult:
    """One batch (runs in a worker, or here): stops with :class:`_ChunkTimeout` past ``budget_s`` of wall time."""
    deadline = time.monotonic() + budget_s

    def check(fraction: float) -> None:
        if time.monotonic() > deadline:
            raise _ChunkTimeout(f"no result within {budget_s:g} s of wall time for its batch of {len(specs)} "
                                f"(stopped at {100 * fraction:.0f} % of the run)")

    return run_batch(specs, progress=check)


def _row(result: BatchResult, i: int, point: Point, wall_s: float) -> dict[str, Any]:
    """Vehicle ``i``'s row, as :func:`aismc_sitl.sweep.run_point` writes the scalar run's."""
    s = result.summary_of(i)
    row = _metrics(s)
    row["seed"] = result.specs[i].seed
    status = STATUS_NAMES[int(result.status[i])]
    if status == "completed":
        row["status"] = "completed"
    elif status == "diverged":
        row.update(status="diverged", reason=result.message_of(i))
    else:
        row.update(status="diverged", reason=f"{status}: {result.message_of(i)}")
    row["wall_time_s"] = wall_s
    row["engine"] = "batch"
    return row


def run_batched(points: Sequence[Point], workers: int,
                on_row: Callable[[Point, dict[str, Any]], None]) -> BatchedPart:
    """Fly ``points`` (in-process) on the batched engine where it can; see the module docstring.

    ``on_row(point, row)`` gets each batched point's row (without the fields :func:`_finish_row` adds).
    """
    part = BatchedPart()
    groups: dict[tuple[Any, ...], list[tuple[Point, ScenarioSpec]]] = {}
    for p in points:
        try:
            spec = resolve_spec(p.scenario, p.controller, p.seed, dict(p.overrides) or None)
        except Exception:  # noqa: BLE001 - the scalar path records it (crashed: bad input)
            part.scalar.append(p)
            part.reasons[p.id] = "its overrides do not load (recorded by the scalar path)"
            continue
        groups.setdefault(_group_key(spec), []).append((p, spec))
    jobs: list[list[tuple[Point, ScenarioSpec]]] = []
    for members in groups.values():
        refusal = _refusal([s for _, s in members])
        if refusal is None:
            jobs.append(members)
            continue
        for p, s in members:  # refused as a group: point by point
            alone = _refusal([s])
            if alone is None:
                jobs.append([(p, s)])
            else:
                part.scalar.append(p)
                part.reasons[p.id] = f"the batched engine refuses it: {alone}"
    chunks: list[list[tuple[Point, ScenarioSpec]]] = []
    for members in jobs:
        n = min(workers, len(members))
        size = math.ceil(len(members) / n)
        chunks += [members[a:a + size] for a in range(0, len(members), size)]
    _fly(chunks, workers, on_row, part)
    return part


def _refusal(specs: Sequence[ScenarioSpec]) -> str | None:
    """The batched engine's one-line refusal of ``specs`` as one batch (None: it runs them), found by building
    the batch on a zero-length copy (set-up only, no steps)."""
    try:
        run_batch([_zero_length(s) for s in specs])
    except ValueError as exc:
        return str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return None


def _zero_length(spec: ScenarioSpec) -> ScenarioSpec:
    """``spec`` with one control step: what the batch's set-up refuses is independent of the duration."""
    return dataclasses.replace(spec, duration_s=spec.control_period_s)


def _fly(chunks: list[list[tuple[Point, ScenarioSpec]]], workers: int,
         on_row: Callable[[Point, dict[str, Any]], None], part: BatchedPart) -> None:
    if not chunks:
        return

    def budget(members: list[tuple[Point, ScenarioSpec]]) -> float:
        return sum(p.timeout_s for p, _ in members)  # never longer than its points one after another

    def deliver(members: list[tuple[Point, ScenarioSpec]], result: BatchResult | None, wall_s: float,
                error: str | None) -> None:
        for i, (p, _) in enumerate(members):
            part.batched.append(p.id)
            if result is None:
                status = "timeout" if error and error.startswith("no result") else "crashed"
                on_row(p, {"status": status, "reason": error or "", "engine": "batch"})
            else:
                on_row(p, _row(result, i, p, wall_s / len(members)))

    if workers <= 1 or len(chunks) == 1:
        for members in chunks:
            t0 = time.perf_counter()
            try:
                result = _chunk([s for _, s in members], budget(members))
            except _ChunkTimeout as exc:
                deliver(members, None, 0.0, str(exc))
                continue
            deliver(members, result, time.perf_counter() - t0, None)
        return
    context = multiprocessing.get_context("fork" if fork_is_safe() else "spawn")
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        started = {pool.submit(_timed_chunk, [s for _, s in m], budget(m)): m for m in chunks}
        for fut in cf.as_completed(started):
            members = started[fut]
            try:
                result, wall = fut.result()
            except _ChunkTimeout as exc:
                deliver(members, None, 0.0, str(exc))
                continue
            except Exception as exc:  # noqa: BLE001 - a chunk that fails is recorded, the sweep goes on
                deliver(members, None, 0.0, f"{type(exc).__name__} in the batched engine: {exc}")
                continue
            deliver(members, result, wall, None)


def _timed_chunk(specs: Sequence[ScenarioSpec], budget_s: float) -> tuple[BatchResult, float]:
    t0 = time.perf_counter()
    result = _chunk(specs, budget_s)
    return result, time.perf_counter() - t0
