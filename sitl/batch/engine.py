"""The batched sim-time loop: N scenarios stepped together, every step what one in-process run does.

Contract: ``run_batch(specs)`` runs one :class:`~sitl.spec.ScenarioSpec` per vehicle and returns a
:class:`BatchResult` with, per vehicle, how the run ended (:data:`STATUS_NAMES`, the in-process
runner's :class:`~sitl.runner.ExitStatus` names), the steps run, the metrics of
:mod:`sitl.batch.metrics` and the verdict of its criteria; the time series only when ``series=True``.

Each step ``k`` (``t_k = k T``): measure (:class:`~sitl.batch.sensor.BatchSensor`); without a link the
controller runs on that sample (:func:`sitl.runner.run_inprocess`), with one (any vehicle's link not
ideal) the sample goes through :class:`~sitl.batch.link.BatchLink` and the controller runs on the newest
sample delivered, through the wire's rounding where the vehicle's link is not ideal
(:func:`sitl.runner.run_linked`, whose logged columns it follows: the reference at the whole ms, the
controller's values of the sample whose command is in effect); the mixer
turns the torque into rotor speeds (anti-windup fed back); the link's up direction and stale policy give
the speeds applied; one row is logged; the plant advances over ``T``; divergence is checked (the
runner's rule). A vehicle whose controller returns a non-finite torque stops before its row is logged.

The vehicles of one batch share the step structure and the reference: ``duration_s``,
``control_rate_hz``, ``physics_dt_s``, ``reference``, the controller's name and mode fields (a
different value is a ValueError naming the field). Everything else may differ per vehicle.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from controller.types import AXES

from ..core import CommandPolicy, divergence_message
from ..runner import CONTROL_COLUMNS, VEHICLE_COLUMNS, ExitStatus, reference_signal
from ..spec import ScenarioSpec
from .compact import take_vehicles
from .controllers import make_batch_controller
from .link import STATE_CODES, BatchLink
from .metrics import MetricAccumulator
from .verdict import VERDICT_RULES, BatchVerdict
from .mixer import BatchMixer
from .plant import BatchPlant
from .sensor import BatchSensor

__all__ = ["run_batch", "BatchResult", "STATUS_NAMES", "check_batch", "SERIES_COLUMNS"]

# How a vehicle's run ended: the in-process runner's ExitStatus names, by code 0, 1, 2.
STATUS_NAMES = tuple(s.name.lower() for s in (ExitStatus.COMPLETED, ExitStatus.DIVERGED, ExitStatus.CONTROLLER_FAULT))
_COMPLETED, _DIVERGED, _FAULT = 0, 1, 2
SERIES_COLUMNS = VEHICLE_COLUMNS + CONTROL_COLUMNS
_REFLY = 1024  # vehicles per batch when flying again those whose verdict needs their stop known
# The stopped vehicles are dropped from the stepped arrays (sitl.batch.compact) once they are this share of
# them and at least _COMPACT_MIN: a drop copies the state once, about the cost of a step.
_COMPACT_SHARE = 0.125
_COMPACT_MIN = 16
_LINK_COUNTS = ("state_steps", "down_lost", "up_lost", "too_old")  # the link's per-vehicle counts


@dataclass
class BatchResult:
    """Per-vehicle outcome of :func:`run_batch` (arrays indexed by vehicle)."""

    specs: Sequence[ScenarioSpec]
    status: np.ndarray  # index into STATUS_NAMES
    steps: np.ndarray  # logged rows
    metrics: dict[str, np.ndarray]  # name -> (3, N)
    passed: np.ndarray
    link: dict[str, np.ndarray] = field(default_factory=dict)
    series: dict[str, np.ndarray] | None = None  # column -> (n_steps, N); rows past ``steps`` are not logged
    wall_s: float = 0.0
    vehicle_steps: int = 0  # steps run times vehicles (the steps of the longest run)
    loop_s: float = 0.0  # wall time of the step loop alone (no set-up)
    loop_cpu_s: float = 0.0  # CPU time of this process in the step loop
    verdict_rules: str = VERDICT_RULES  # what ``passed`` applied ("" when run_batch judged nothing)
    verdicts: list[dict[str, Any]] = field(default_factory=list)  # per vehicle: BatchVerdict.outcome
    # per vehicle that diverged: sim time (s) and (roll, pitch) rad of the state that left the envelope
    stop_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    stop_roll_pitch: np.ndarray = field(default_factory=lambda: np.zeros((2, 0)))

    def message_of(self, i: int) -> str:
        """How vehicle ``i``'s run ended, in the scalar runner's words where it has them (divergence)."""
        code = int(self.status[i])
        if code == _DIVERGED:
            return divergence_message(float(self.stop_t_s[i]), *(float(v) for v in self.stop_roll_pitch[:, i]))
        if code == _FAULT:
            return f"controller {self.specs[i].controller.name} returned a non-finite torque"
        return ""

    @property
    def diverged(self) -> np.ndarray:
        return self.status != _COMPLETED

    def series_of(self, i: int) -> dict[str, np.ndarray]:
        """The time series of vehicle ``i`` as the in-process runner's columns (needs ``series=True``)."""
        if self.series is None:
            raise ValueError("run_batch(..., series=True) keeps the time series; this result has none")
        n = int(self.steps[i])
        return {c: self.series[c][:n, i].copy() for c in SERIES_COLUMNS}

    def summary_of(self, i: int) -> dict[str, Any]:
        """Vehicle ``i``'s metrics in the shape of the runner's ``summary.json`` (``axes``, ``passed``, ...)."""
        axes = {}
        for a, axis in enumerate(AXES):
            m = self.metrics
            axes[axis] = {
                "rms_u": float(m["rms_u"][a, i]),
                "rms_error": _none_if_nan(m["rms_error"][a, i]),
                "max_abs_error": _none_if_nan(m["max_abs_error"][a, i]),
                "chattering": {"rms_hf": float(m["rms_hf"][a, i]), "tv_per_s": float(m["tv_per_s"][a, i])},
            }
        return {
            "status": STATUS_NAMES[int(self.status[i])],
            "axes": axes,
            "diverged": bool(self.diverged[i]),
            "passed": bool(self.passed[i]),
            **({k: v for k, v in self.verdicts[i].items() if k != "passed"} if self.verdicts else {}),
            "saturated_fraction": {axis: float(self.metrics["saturated_fraction"][a, i]) for a, axis in enumerate(AXES)},
            "steps": int(self.steps[i]),
        }


def _none_if_nan(v: float) -> float | None:
    return None if np.isnan(v) else float(v)


def check_batch(specs: Sequence[ScenarioSpec]) -> None:
    """ValueError naming the first field that must be shared by the vehicles of a batch and is not."""
    if not specs:
        raise ValueError("a batch needs at least one scenario")
    first = specs[0]
    for s in specs:
        if s.clock != "lockstep":
            raise ValueError(f"clock: {s.clock!r} paces the MAVLink loop by the wall clock; the batched engine runs "
                             "in simulated time (lockstep): use the scalar engine with transport 'mavlink', or clock lockstep")
    for name in ("duration_s", "control_rate_hz", "physics_dt_s", "reference"):
        v0 = getattr(first, name)
        for s in specs[1:]:
            if getattr(s, name) != v0:
                raise ValueError(
                    f"{name} varies across the batch ({v0!r} vs {getattr(s, name)!r}); the batched engine steps every "
                    "vehicle together: split the study by it"
                )


def run_batch(
    specs: Sequence[ScenarioSpec],
    *,
    policy: CommandPolicy = CommandPolicy(),
    series: bool = False,
    progress: Callable[[float], None] | None = None,
    verdict: bool = True,
    _stop_rows: np.ndarray | None = None,
    _compact_min: int | None = None,
) -> BatchResult:
    """Run every scenario of ``specs`` as one batch; see the module docstring.

    ``policy``: what the vehicle does with late or missing commands (used where a vehicle has a link);
    ``series``: keep every vehicle's time series (memory N x steps x 22 floats: for a few vehicles);
    ``progress(fraction)`` is called about a hundred times; ``verdict=False`` judges nothing (``passed`` all
    False, ``verdicts`` empty: for flying again runs whose verdict is known, for their time series).
    The vehicles that stopped are dropped from the stepped arrays as they accumulate (the metrics and the
    verdict keep every vehicle); ``_compact_min`` (tests) overrides the least number dropped at once
    (a huge value: never)."""
    wall0 = time.perf_counter()
    check_batch(specs)
    policy.check()
    n = len(specs)
    spec0 = specs[0]
    period = spec0.control_period_s
    n_steps = int(round(spec0.duration_s * spec0.control_rate_hz))
    plant = BatchPlant(specs)
    sensor = BatchSensor(specs)
    ctrl = make_batch_controller(specs)
    mixer = BatchMixer(specs)
    use_link = not all(s.link.is_ideal for s in specs)
    link = BatchLink(specs, n_steps, period, policy, plant_hover(specs), np.array(
        [s.vehicle.rotor_min_rpm for s in specs])) if use_link else None
    signal = reference_signal(spec0)
    ref_table = np.array([[tuple(ax) for ax in signal.eval(k * period)] for k in range(n_steps)])  # (n, 3, 4)
    ref_table = np.ascontiguousarray(ref_table.transpose(2, 1, 0))  # (4, 3, n): angle..jerk, axis, step
    ref_wire = None
    if link is not None and link.any_wire:  # the reference at the whole ms the ATTITUDE carries
        ref_wire = np.array([[tuple(ax) for ax in signal.eval(round(k * period * 1000.0) / 1000.0)]
                             for k in range(n_steps)])
        ref_wire = np.ascontiguousarray(ref_wire.transpose(2, 1, 0))
        wire = link.wire
        if wire.all():  # every vehicle on the wire: one table
            ref_table, ref_wire = ref_wire, None
    limit = np.array([s.divergence_limit_rad for s in specs])
    acc = MetricAccumulator(n, period)
    tel_keys = set(ctrl.telemetry()) if hasattr(ctrl, "telemetry") else set()
    judge = BatchVerdict(specs, period, n_steps, telemetry=tel_keys if link is None else None,
                         stop_rows=_stop_rows) if verdict else None
    tel_used = sorted(judge.telemetry_columns) if judge is not None else []
    alive = np.ones(n, dtype=bool)  # of the vehicles stepped, ``ids`` (all of them until a drop)
    alive_all = alive  # of every vehicle (what the metrics and the verdict see)
    ids: np.ndarray | None = None  # the vehicles stepped, once some were dropped
    compact_min = _COMPACT_MIN if _compact_min is None else _compact_min
    if series:
        compact_min = n + 1  # the series are recorded for every vehicle: nothing is dropped
    link_counts = {c: getattr(link, c).copy() for c in _LINK_COUNTS} if link is not None else {}
    status = np.zeros(n, dtype=np.int64)
    held_torque = np.zeros((3, n))
    held_sat = np.zeros((3, n), dtype=bool)
    stop_t = np.full(n, np.nan)
    stop_rp = np.full((2, n), np.nan)
    cols: dict[str, np.ndarray] | None = None
    if series:
        cols = {c: np.full((n_steps, n), np.nan) for c in SERIES_COLUMNS}
    tick = max(1, n_steps // 100)
    k_done = 0
    loop0 = time.perf_counter()
    cpu0 = time.process_time()
    with np.errstate(all="ignore"):
        for k in range(n_steps):
            t = k * period
            x = plant.x
            rpm_now = plant.rpm
            meas = sensor.measure(x, k)
            m_now = alive.shape[0]  # vehicles stepped
            if link is None:
                active = alive
                t_sample = np.full(m_now, t)
                ref = ref_table[:, :, k:k + 1]
                j = None
                m = meas
            else:
                has, j = link.publish(k, meas, alive)
                active = has & alive
                m = link.sample(j, has)
                jj = np.where(has, j, 0)
                ref = np.take(ref_table, jj, axis=2)
                if ref_wire is not None:
                    ref = np.where(link.wire, np.take(ref_wire, jj, axis=2), ref)
                t_sample = link.sample_time(jj)
            torque = ctrl.update(t_sample, active, m, ref)
            bad = active & ~np.all(np.isfinite(torque), axis=0)
            if bad.any():
                stopped = bad if ids is None else ids[bad]
                status[stopped] = _FAULT
                alive = alive & ~bad
                alive_all = _without(alive_all, stopped)
                acc.finish(_mask(n, stopped))
                active = active & ~bad
            # idle vehicles' rows are not used: mixed as zero torque (feasible, so the saturation policy
            # runs only on the requests of vehicles that update, not on the stale ones of stopped vehicles)
            rpm, applied, sat = mixer.mix(torque if active.all() else np.where(active[None, :], torque, 0.0))
            ctrl.applied(applied, sat, active)
            ref_k = ref_table[0, :, k:k + 1]
            if link is None:
                cmd = rpm
                if active.all():
                    held_torque, held_sat = torque, sat
                else:
                    held_torque = np.where(active[None, :], torque, held_torque)
                    held_sat = np.where(active[None, :], sat, held_sat)
                logged_torque, logged_sat = held_torque, held_sat
            else:
                link.answer(k, rpm, j, active, torque, sat)
                cmd = link.command(k, alive)
                # logged: the controller's values of the sample whose command is in effect
                logged_torque, logged_sat = link.cmd_torque, link.cmd_sat
                if ref_wire is not None:
                    ref_k = np.where(link.wire, ref_wire[0, :, k:k + 1], ref_k)
            x_log = x
            tel_now = {c: v for c, v in ctrl.telemetry().items() if c in tel_used} if tel_used else {}
            if ids is not None:  # every vehicle's columns for the metrics and the verdict (stopped: unused)
                x_log, logged_torque, logged_sat = (_widen(a, ids, n) for a in (x, logged_torque, logged_sat))
                if ref_k.shape[-1] != 1:
                    ref_k = _widen(ref_k, ids, n)
                tel_now = {c: _widen(v, ids, n) for c, v in tel_now.items()}
            acc.add(k, alive_all, x_log, ref_k, logged_torque, logged_sat)
            if tel_used:
                assert judge is not None
                judge.add(k, alive_all, x_log, ref_k, logged_torque, logged_sat, tel_now)
            elif judge is not None:
                judge.add(k, alive_all, x_log, ref_k, logged_torque, logged_sat)
            if cols is not None:
                _record(cols, k, t, x, rpm_now, ref_k, logged_torque, logged_sat, alive)
            plant.advance(period, cmd)
            xn = plant.x
            ok = (np.abs(xn[0]) < limit) & (np.abs(xn[1]) < limit) & np.all(np.isfinite(xn[2:]), axis=0)
            div = alive & ~ok
            if div.any():
                stopped = div if ids is None else ids[div]
                status[stopped] = _DIVERGED
                stop_t[stopped] = t + period
                stop_rp[:, stopped] = xn[:2, div]
                alive = alive & ~div
                alive_all = _without(alive_all, stopped)
                acc.finish(_mask(n, stopped))
            k_done = k + 1
            if progress is not None and k % tick == 0:
                progress(k / n_steps)
            if not alive.any():
                break
            dropped = m_now - int(np.count_nonzero(alive))
            if dropped >= max(compact_min, _COMPACT_SHARE * m_now):
                keep = np.flatnonzero(alive)
                if link is not None:
                    _save_counts(link, link_counts, ids)
                for part in (plant, sensor, ctrl, mixer, link):
                    if part is not None:
                        take_vehicles(part, keep, m_now)
                ids = keep if ids is None else ids[keep]
                alive, limit = alive[keep], limit[keep]
                held_torque, held_sat = held_torque[:, keep], held_sat[:, keep]
    if link is not None:
        _save_counts(link, link_counts, ids)
    acc.finish(alive_all)
    loop_s = time.perf_counter() - loop0
    loop_cpu_s = time.process_time() - cpu0
    if progress is not None:
        progress(1.0)
    metrics = acc.metrics()
    verdicts: list[dict[str, Any]] = []
    again = np.zeros(0, dtype=np.int64)
    if judge is not None:
        judge.close(acc.rows, status == _COMPLETED)
        verdicts = judge.outcomes()
        if _stop_rows is None:
            again = np.flatnonzero(judge.unresolved)
    for a in range(0, len(again), _REFLY):  # flown again with their stop known (sitl.batch.verdict)
        part = again[a:a + _REFLY]
        redo = run_batch([specs[i] for i in part], policy=policy, _stop_rows=acc.rows[part])
        for j, i in enumerate(part.tolist()):
            verdicts[i] = redo.verdicts[j]
    passed = np.array([v["passed"] for v in verdicts], dtype=bool) if judge is not None else np.zeros(n, dtype=bool)
    link_stats: dict[str, np.ndarray] = {}
    if link is not None:
        for name, code in STATE_CODES.items():
            link_stats[f"{name}_s"] = link_counts["state_steps"][code] * period
        link_stats.update(down_lost=link_counts["down_lost"], up_lost=link_counts["up_lost"],
                          too_old=link_counts["too_old"])
    return BatchResult(specs, status, acc.rows.copy(), metrics, passed, link_stats, cols,
                       time.perf_counter() - wall0, int(k_done) * n, loop_s, loop_cpu_s, verdicts=verdicts,
                       verdict_rules=VERDICT_RULES if judge is not None else "", stop_t_s=stop_t, stop_roll_pitch=stop_rp)


def plant_hover(specs: Sequence[ScenarioSpec]) -> np.ndarray:
    """Hover speed of each scenario's nominal vehicle, rpm (the flight model's ``waiting`` and ``hover`` speed)."""
    return np.array([s.vehicle.hover_rpm for s in specs])


def _record(cols: dict[str, np.ndarray], k: int, t: float, x: np.ndarray, rpm: np.ndarray, ref: np.ndarray,
            torque: np.ndarray, sat: np.ndarray, alive: np.ndarray) -> None:
    n = x.shape[1]
    values = [np.full(n, t), *x, *rpm, *np.broadcast_to(ref, (3, n)), *torque, *sat]
    for c, v in zip(SERIES_COLUMNS, values):
        cols[c][k] = np.where(alive, v, np.nan)


def _mask(n: int, rows: np.ndarray) -> np.ndarray:
    """``(n,)`` bool: ``rows`` (a mask of all ``n`` vehicles, or indices) set."""
    if rows.dtype == bool:
        return rows
    out = np.zeros(n, dtype=bool)
    out[rows] = True
    return out


def _without(alive: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``alive`` with the vehicles ``rows`` (mask or indices) cleared, as a new array."""
    return alive & ~_mask(alive.shape[0], rows)


def _widen(a: np.ndarray, ids: np.ndarray, n: int) -> np.ndarray:
    """The columns of vehicles ``ids`` of ``a`` ``(..., len(ids))`` as ``(..., n)``; the others zero."""
    out = np.zeros(a.shape[:-1] + (n,), dtype=a.dtype)
    out[..., ids] = a
    return out


def _save_counts(link: BatchLink, counts: dict[str, np.ndarray], ids: np.ndarray | None) -> None:
    """The link's per-vehicle counts of the vehicles stepped (``ids``; None: all) into ``counts``."""
    for c in _LINK_COUNTS:
        if ids is None:
            counts[c] = getattr(link, c).copy()
        else:
            counts[c][..., ids] = getattr(link, c)
