"""The verdict of :func:`sitl.verdict.judge` for N vehicles, accumulated step by step without the time series.

Contract: ``BatchVerdict(specs, period_s, n_steps, telemetry)`` builds, per vehicle, the criteria ``judge``
applies in its order: ``must_not_diverge``, the default verdict (peak and sliding-RMS roll/pitch error after
``settle_s``, max tilt), the whole-run bounds and every ``criteria.checks`` entry over its window (anchors
resolved per vehicle by :func:`sitl.verdict.window_bounds`, so a drawn fault time moves the window).
``add(k, rows, x, ref_k, torque, saturated, tel)`` takes logged row ``k`` of the vehicles in ``rows``;
``close(steps, completed)`` ends the run; ``verdict(i)`` is then ``judge``'s dict for vehicle ``i``
(``verdict``, ``verdict_reason``, ``passed``, ``criteria``), assembled by :func:`sitl.verdict.conclude`.

Memory: a few numbers per vehicle and criterion, plus a ring of ``sustained_window_s`` steps (the sliding
RMS) and one of :data:`sitl.metrics.CHATTER_WINDOW_S` (the high-frequency chattering) per vehicle.

Exactness. The sums are taken in the scalar's order (sequential cumulative sums), so a bound is crossed
at the same sample; the chattering's moving average is a running sum (about 1e-12 relative from the
scalar's convolution). One rule depends on the run's length: an RMS, a fraction or a high-frequency RMS
over a window is broken at the first sample by which its sum exceeds what the window's *logged* samples
allow. For a run that stops inside such a window the allowance is known only at the stop; such a vehicle
is marked in :attr:`BatchVerdict.unresolved` and the engine flies it again with its stop known
(``stop_rows``), which gives the exact time. Estimate checks read the controller's logged estimates; with
a link (the scalar logs the estimates of the command in effect) they are an error naming the criterion.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from controller.types import AXES

from ..metrics import CHATTER_WINDOW_S
from ..spec import (
    ChatteringCriterion,
    EstimateCriterion,
    SaturationCriterion,
    ScenarioSpec,
    SettlingCriterion,
    TrackingCriterion,
)
from ..verdict import (
    FAILED,
    NOT_APPLICABLE,
    TILT_AXES,
    check_name,
    conclude,
    empty_window_entry,
    entry,
    holding_tilt_rad,
    tilt_rad,
    window_bounds,
)
from .metrics import wrap_error

__all__ = ["BatchVerdict", "UnsupportedCriterion", "VERDICT_RULES", "reason_entry"]

#: What the batched engine's verdict applies (said in every study summary): the single run's rules.
VERDICT_RULES = ("the single run's verdict (sitl.verdict.judge): must_not_diverge, the default verdict, the whole-run "
                 "bounds and every criteria.checks window")

_TOL = 1e-9  # the window mask's tolerance in sitl.verdict (t >= t0 - 1e-9, t <= t1 + 1e-9)


class UnsupportedCriterion(ValueError):
    """A criterion the batched engine cannot judge as the scalar does (the message names it)."""


class _Signals:
    """The per-step signals every rule reads, computed once per row."""

    __slots__ = ("err", "abs_err", "tilt", "u", "sat", "tel")

    def __init__(self, x: np.ndarray, ref_k: np.ndarray, torque: np.ndarray, sat: np.ndarray,
                 tel: Mapping[str, np.ndarray] | None):
        err = x[:3] - ref_k
        err[2] = wrap_error(err[2])
        self.err = err
        self.abs_err = np.abs(err)
        self.tilt = tilt_rad(x[0], x[1])
        self.u = torque
        self.sat = sat
        self.tel = tel


def _inf(x: np.ndarray) -> np.ndarray:
    """``x`` with every non-finite sample infinite (as :mod:`sitl.verdict` counts it)."""
    return x if np.isfinite(x).all() else np.where(np.isfinite(x), x, np.inf)


def _mark(first: np.ndarray, hit: np.ndarray, k: int | np.ndarray) -> np.ndarray:
    """``first`` with row ``k`` where ``hit`` and nothing was marked yet."""
    if not hit.any():
        return first
    return np.where(hit & (first < 0), k, first)


class _Rule:
    """One criterion entry over a window, for the vehicles ``idx`` of one criteria group.

    ``r0``, ``r1``: first and last row of each vehicle's window (inclusive; the scalar's mask on ``t = k T``)."""

    first: np.ndarray  # per vehicle the row at which the rule broke, -1 while it holds (set by each rule)

    def __init__(self, name: str, idx: np.ndarray, windows: np.ndarray, period: float, n_steps: int,
                 stop_rows: np.ndarray | None, n_vehicles: int):
        self.name, self.idx, self.windows, self.period = name, idx, windows, period
        times = np.arange(n_steps) * period
        self.r0 = np.searchsorted(times, windows[:, 0] - _TOL, side="left")
        self.r1 = np.searchsorted(times, windows[:, 1] + _TOL, side="right") - 1
        last = np.full(len(idx), n_steps - 1) if stop_rows is None else stop_rows[idx] - 1
        self.plan = np.maximum(0, np.minimum(self.r1, last) - self.r0 + 1)  # rows the window will hold
        self.count = np.zeros(len(idx), dtype=np.int64)
        whole = len(idx) > 0 and np.array_equal(idx, np.arange(len(idx))) and int(idx[-1]) == n_vehicles - 1
        self.sel: Any = slice(None) if whole else idx  # a view, not a copy, when the group is every vehicle
        self.k_lo = int(self.r0.min()) if len(idx) else 0
        self.k_hi = int(self.r1.max()) if len(idx) else -1
        self.every = False  # the last mask held every vehicle of the rule
        self.same_start = bool(len(idx) and np.all(self.r0 == self.r0[0]))  # one local row for all: scalar slots

    def take(self, a: np.ndarray) -> np.ndarray:
        return a[..., self.sel]

    def mask(self, k: int, rows: np.ndarray) -> np.ndarray | None:
        """The vehicles for which row ``k`` is in the window (counted), or None when none is."""
        if k < self.k_lo or k > self.k_hi:
            return None
        m = rows[self.sel] & (self.r0 <= k) & (k <= self.r1)
        self.every = bool(m.all())
        if self.every:
            self.count += 1
        elif not m.any():
            return None
        else:
            self.count += m
        return m

    def broken(self) -> np.ndarray:
        """Per vehicle of the rule: its entry may be FAILED (the entry is then built to know)."""
        return self.first >= 0

    def time(self, rows: np.ndarray) -> list[float | None]:
        return [None if r < 0 else float(r * self.period) for r in rows.tolist()]


class _Max(_Rule):
    """``x <= bound`` at every sample (a non-finite sample is infinite): max and first row above."""

    def __init__(self, name, idx, windows, period, n_steps, stop_rows, n_vehicles, pick, bound, unit):
        super().__init__(name, idx, windows, period, n_steps, stop_rows, n_vehicles)
        self.pick, self.bound, self.unit = pick, bound, unit
        self.value = np.full(len(idx), -np.inf)
        self.first = np.full(len(idx), -1, dtype=np.int64)

    def add(self, k: int, rows: np.ndarray, s: _Signals) -> None:
        m = self.mask(k, rows)
        if m is None:
            return
        x = _inf(self.take(self.pick(s)))
        if self.every:
            np.maximum(self.value, x, out=self.value)
            self.first = _mark(self.first, x > self.bound, k)
        else:
            self.value = np.where(m, np.maximum(self.value, x), self.value)
            self.first = _mark(self.first, m & (x > self.bound), k)

    def entries(self, j: int, completed: bool) -> list[dict[str, Any]]:
        b = None if self.first[j] < 0 else float(self.first[j] * self.period)
        return [entry(self.name, tuple(self.windows[j]), self.bound, float(self.value[j]), self.unit, b)]


class _Mean(_Rule):
    """The mean of ``x >= 0`` over the window's logged samples ``<= bound``; broken at the first sample by
    which the sequential sum exceeds ``bound`` times their number (see the module doc for a stopped run)."""

    def __init__(self, name, idx, windows, period, n_steps, stop_rows, n_vehicles, pick, bound, unit, shown_bound, root):
        super().__init__(name, idx, windows, period, n_steps, stop_rows, n_vehicles)
        self.pick, self.bound, self.unit, self.shown, self.root = pick, bound, unit, shown_bound, root
        self.sum = np.zeros(len(idx))
        self.first = np.full(len(idx), -1, dtype=np.int64)
        self.allow = bound * self.plan

    def add(self, k: int, rows: np.ndarray, s: _Signals) -> None:
        m = self.mask(k, rows)
        if m is not None:
            self.feed(k, m, _inf(self.take(self.pick(s))), self.every)

    def feed(self, k: int | np.ndarray, m: np.ndarray, x: np.ndarray, every: bool = False) -> None:
        if every:
            self.sum += x
            self.first = _mark(self.first, self.sum > self.allow, k)
        else:
            self.sum = np.where(m, self.sum + x, self.sum)
            self.first = _mark(self.first, m & (self.sum > self.allow), k)

    def unresolved(self) -> np.ndarray:
        """Vehicles whose window was cut by a stop and whose sum exceeds the cut window's allowance."""
        return (self.count < self.plan) & (self.sum > self.bound * self.count)

    def entries(self, j: int, completed: bool) -> list[dict[str, Any]]:
        n = int(self.count[j])
        mean = float(self.sum[j] / n) if n else math.nan
        value = math.sqrt(mean) if self.root else mean
        b = None if self.first[j] < 0 else float(self.first[j] * self.period)
        return [entry(self.name, tuple(self.windows[j]), self.shown, value, self.unit, b)]


class _HighFrequency(_Mean):
    """RMS of the command minus its centred moving average over the window (edge-padded at both ends, as
    :func:`sitl.metrics.moving_average` pads the window's samples); the hf sample of row ``j`` is known ``h``
    rows later (or at the stop)."""

    def __init__(self, name, idx, windows, period, n_steps, stop_rows, n_vehicles, axis, bound):
        super().__init__(name, idx, windows, period, n_steps, stop_rows, n_vehicles, None, bound * bound, "N m", bound, True)
        self.axis = axis
        w = max(1, int(round(CHATTER_WINDOW_S / period)))
        if w % 2 == 0:
            w += 1
        self.w, self.h = w, w // 2
        n = len(idx)
        self.ring = np.zeros((w, n))
        self.win = np.zeros(n)
        self.cols = np.arange(n)
        self.tv = np.zeros(n)
        self.u_prev = np.zeros(n)
        self.closed = np.zeros(n, dtype=bool)

    def add(self, k: int, rows: np.ndarray, s: _Signals) -> None:
        m = self.mask(k, rows)
        if m is None:
            return
        u = self.take(s.u[self.axis])
        w = self.w
        if self.every and self.same_start:  # every vehicle at the same local row: scalar slots
            j = int(self.count[0]) - 1
            if j == 0:
                self.ring[:] = u[None]
                self.win = np.sum(self.ring * (1.0 / w), axis=0)
            else:
                slot = j % w
                self.win = self.win + (u - self.ring[slot]) * (1.0 / w)
                self.ring[slot] = u
                self.tv += np.abs(u - self.u_prev)
            self.u_prev = u
            if j >= self.h:
                d = self.ring[(j - self.h) % w] - self.win
                self.feed(k - self.h, None, d * d, True)
            return
        j = self.count - 1  # the local row of this sample
        first = m & (j == 0)
        if first.any():  # edge pad before the window's first sample
            self.ring[:, first] = u[first][None]
            self.win = np.where(first, np.sum(self.ring * (1.0 / w), axis=0), self.win)
        slot = np.where(m, j % w, 0)
        old = self.ring[slot, self.cols]
        new = np.where(m, u, old)
        self.win = np.where(m & (j > 0), self.win + (new - old) * (1.0 / w), self.win)
        self.ring[slot, self.cols] = new
        self.tv = np.where(m & (j > 0), self.tv + np.abs(u - self.u_prev), self.tv)
        self.u_prev = np.where(m, u, self.u_prev)
        ready = m & (j >= self.h)
        if ready.any():
            c = np.where(ready, (j - self.h) % w, 0)
            d = self.ring[c, self.cols] - self.win
            self.feed(k - self.h, ready, d * d, bool(ready.all()))

    def close(self) -> None:
        """The last ``h`` centres of every vehicle, padded with its last command (edge)."""
        n = self.count
        live = (n >= 2) & ~self.closed
        self.closed |= n > 0
        if not live.any():
            self.sum = np.where(n < 2, 0.0, self.sum)  # one sample: the average is the sample itself
            return
        ring, win = self.ring.copy(), self.win.copy()
        last = ring[(n - 1) % self.w, self.cols]
        for step in range(self.h):
            kk = n + step  # local row of the padded sample
            slot = kk % self.w
            win = np.where(live, win + (last - ring[slot, self.cols]) * (1.0 / self.w), win)
            ring[slot, self.cols] = np.where(live, last, ring[slot, self.cols])
            centre = kk - self.h
            ok = live & (centre >= 0) & (centre >= n - self.h)  # centres not fed while running
            if ok.any():
                d = ring[centre % self.w, self.cols] - win
                self.feed(self.r0 + centre, ok, d * d)
        self.sum = np.where(n < 2, 0.0, self.sum)
        self.first = np.where(n < 2, -1, self.first)


class _TotalVariation(_Rule):
    """Total variation per second of the command over the window; broken at the first sample by which the
    accumulated variation exceeds ``bound`` times the window's length."""

    def __init__(self, name, idx, windows, period, n_steps, stop_rows, n_vehicles, axis, bound):
        super().__init__(name, idx, windows, period, n_steps, stop_rows, n_vehicles)
        self.axis, self.bound = axis, bound
        self.allow = bound * (windows[:, 1] - windows[:, 0])
        n = len(idx)
        self.sum = np.zeros(n)
        self.u_prev = np.zeros(n)
        self.first = np.full(n, -1, dtype=np.int64)
        self.k_first = np.full(n, -1, dtype=np.int64)
        self.k_last = np.full(n, -1, dtype=np.int64)

    def add(self, k: int, rows: np.ndarray, s: _Signals) -> None:
        m = self.mask(k, rows)
        if m is None:
            return
        u = self.take(s.u[self.axis])
        start = m & (self.count == 1)
        du = np.where(start, 0.0, np.abs(u - self.u_prev))
        self.sum = np.where(m, self.sum + du, self.sum)
        self.first = np.where(m & (self.sum > self.allow) & (self.first < 0), k, self.first)
        self.u_prev = np.where(m, u, self.u_prev)
        self.k_first = np.where(start, k, self.k_first)
        self.k_last = np.where(m, k, self.k_last)

    def entries(self, j: int, completed: bool) -> list[dict[str, Any]]:
        if self.count[j] < 2:
            value = 0.0
        else:
            duration = float(self.k_last[j] * self.period - self.k_first[j] * self.period) or self.period
            value = float(self.sum[j] / duration)
        b = None if self.first[j] < 0 else float(self.first[j] * self.period)
        return [entry(self.name, tuple(self.windows[j]), self.bound, value, "N m/s", b)]


class _SlidingRms(_Rule):
    """Largest RMS over ``n`` consecutive samples (fewer when the window holds fewer), from a ring of the
    cumulative sum: the scalar's ``c[n:] - c[:-n]`` on the same sequential sums."""

    def __init__(self, name, idx, windows, period, n_steps, stop_rows, n_vehicles, axis, n_win, bound, unit):
        super().__init__(name, idx, windows, period, n_steps, stop_rows, n_vehicles)
        self.axis, self.n, self.bound, self.unit = axis, n_win, bound, unit
        n = len(idx)
        self.ring = np.zeros((n_win + 1, n))  # c_0 .. c_n of the last n samples
        self.cum = np.zeros(n)
        self.value = np.full(n, -np.inf)
        self.first = np.full(n, -1, dtype=np.int64)
        self.cols = np.arange(n)
        self.k_last = np.full(n, -1, dtype=np.int64)

    def add(self, k: int, rows: np.ndarray, s: _Signals) -> None:
        m = self.mask(k, rows)
        if m is None:
            return
        e = self.take(s.err[self.axis])
        e2 = _inf(e * e)
        c = self.count  # samples so far: c_{count} is this one
        if self.every and self.same_start:
            self.cum += e2
            cc = int(c[0])
            self.ring[cc % (self.n + 1)] = self.cum
            self.k_last[:] = k
            if cc >= self.n:
                rms = np.sqrt(np.maximum(self.cum - self.ring[(cc - self.n) % (self.n + 1)], 0.0) / self.n)
                np.maximum(self.value, rms, out=self.value)
                self.first = _mark(self.first, rms > self.bound, k)
            return
        self.cum = np.where(m, self.cum + e2, self.cum)
        slot = np.where(m, c % (self.n + 1), 0)
        self.ring[slot, self.cols] = np.where(m, self.cum, self.ring[slot, self.cols])
        self.k_last = np.where(m, k, self.k_last)
        full = m & (c >= self.n)
        if full.any():
            old = self.ring[np.where(full, (c - self.n) % (self.n + 1), 0), self.cols]
            rms = np.sqrt(np.maximum(self.cum - old, 0.0) / self.n)
            self.value = np.where(full, np.maximum(self.value, rms), self.value)
            self.first = _mark(self.first, full & (rms > self.bound), k)

    def broken(self) -> np.ndarray:
        short = (self.count > 0) & (self.count < self.n)  # the whole window is one shorter sliding window
        if not short.any():
            return self.first >= 0
        with np.errstate(all="ignore"):
            value = np.sqrt(np.maximum(self.cum, 0.0) / np.maximum(self.count, 1))
        return np.where(short, ~(value <= self.bound), self.first >= 0)  # as entries; NaN: built to know

    def entries(self, j: int, completed: bool) -> list[dict[str, Any]]:
        cnt = int(self.count[j])
        value, first = float(self.value[j]), int(self.first[j])
        if 0 < cnt < self.n:  # the whole window is one shorter sliding window
            value = math.sqrt(max(float(self.cum[j]), 0.0) / cnt)
            first = int(self.k_last[j]) if value > self.bound else -1
        b = None if first < 0 else float(first * self.period)
        return [entry(self.name, tuple(self.windows[j]), self.bound, value, self.unit, b)]


class _Settling(_Rule):
    """Settling to within ``band`` after the window's start: last row out of band, first out after the allowance."""

    def __init__(self, name, idx, windows, period, n_steps, stop_rows, n_vehicles, axis, band, within_s):
        super().__init__(name, idx, windows, period, n_steps, stop_rows, n_vehicles)
        self.axis, self.band, self.within = axis, band, within_s
        n = len(idx)
        self.last_out = np.full(n, -1, dtype=np.int64)
        self.first = np.full(n, -1, dtype=np.int64)
        self.k_last = np.full(n, -1, dtype=np.int64)

    def add(self, k: int, rows: np.ndarray, s: _Signals) -> None:
        m = self.mask(k, rows)
        if m is None:
            return
        e = self.take(s.err[self.axis])
        out = m & ~(np.abs(e) <= self.band)
        late = (k * self.period) > self.windows[:, 0] + self.within
        self.last_out = np.where(out, k, self.last_out)
        self.first = np.where(out & late & (self.first < 0), k, self.first)
        self.k_last = np.where(m, k, self.k_last)

    def entries(self, j: int, completed: bool) -> list[dict[str, Any]]:
        t0 = float(self.windows[j, 0])
        if self.last_out[j] < 0:
            settled: float | None = 0.0
        elif self.last_out[j] == self.k_last[j]:
            settled = None
        else:
            settled = float((self.last_out[j] + 1) * self.period - t0)
        b = None if self.first[j] < 0 else float(self.first[j] * self.period)
        return [entry(self.name, tuple(self.windows[j]), self.within, settled, f"s to within {self.band:g} rad", b)]


class _Range(_Rule):
    """A logged estimate within ``[lo, hi]`` at every finite sample: its range and the first row outside."""

    def __init__(self, name, idx, windows, period, n_steps, stop_rows, n_vehicles, column, lo, hi):
        super().__init__(name, idx, windows, period, n_steps, stop_rows, n_vehicles)
        self.column, self.lo, self.hi = column, lo, hi
        n = len(idx)
        self.vmin = np.full(n, np.inf)
        self.vmax = np.full(n, -np.inf)
        self.first = np.full(n, -1, dtype=np.int64)

    def add(self, k: int, rows: np.ndarray, s: _Signals) -> None:
        m = self.mask(k, rows)
        if m is None:
            return
        assert s.tel is not None  # the engine passes the estimate columns whenever a range rule exists
        x = self.take(s.tel[self.column])
        fin = m & np.isfinite(x)
        self.vmin = np.where(fin, np.minimum(self.vmin, x), self.vmin)
        self.vmax = np.where(fin, np.maximum(self.vmax, x), self.vmax)
        self.first = np.where(fin & ((x < self.lo) | (x > self.hi)) & (self.first < 0), k, self.first)

    def entries(self, j: int, completed: bool) -> list[dict[str, Any]]:
        value = [float(self.vmin[j]), float(self.vmax[j])] if self.vmin[j] <= self.vmax[j] else None
        b = None if self.first[j] < 0 else float(self.first[j] * self.period)
        return [entry(self.name, tuple(self.windows[j]), [self.lo, self.hi], value, "", b)]


class _Fixed:
    """An entry that does not depend on the flight (not applicable, or a column the controller lacks)."""

    def __init__(self, make):
        self.make = make


class _Check:
    """One ``criteria.checks`` entry: its rules, or the empty-window entry of :mod:`sitl.verdict`."""

    def __init__(self, name: str, windows: np.ndarray, duration_s: float, parts: list[Any]):
        self.name, self.windows, self.duration, self.parts = name, windows, duration_s, parts


def _err(a: int):
    return lambda s: s.abs_err[a]


def _err2(a: int):
    return lambda s: s.err[a] * s.err[a]


def _sat(a: int):
    return lambda s: (s.sat[a] != 0).astype(float)


class BatchVerdict:
    """Per-vehicle accumulators of every criterion of :func:`sitl.verdict.judge`; see the module docstring."""

    def __init__(self, specs: Sequence[ScenarioSpec], period_s: float, n_steps: int, *,
                 telemetry: set[str] | None, stop_rows: np.ndarray | None = None):
        self.specs, self.period, self.n_steps = specs, period_s, n_steps
        self.times = np.arange(n_steps) * period_s
        self.n = len(specs)
        self.rules: list[Any] = []
        self.plan: list[tuple[np.ndarray, list[Any]]] = []  # per criteria group: vehicles, ordered parts
        self.tel_columns: set[str] = set()
        self._group_rules: list[list[Any]] = []  # per criteria group: its rules
        groups: dict[str, list[int]] = {}
        texts: dict[int, str] = {}  # repr of each distinct criteria object (specs made by replace share one)
        for i, s in enumerate(specs):
            c = s.criteria
            text = texts.get(id(c))
            if text is None:
                text = texts[id(c)] = repr(c)
            groups.setdefault(text, []).append(i)
        for members in groups.values():
            idx = np.array(members, dtype=np.int64)
            first_rule = len(self.rules)
            self.plan.append((idx, self._build(idx, telemetry, stop_rows)))
            self._group_rules.append(self.rules[first_rule:])
        self.steps = np.zeros(self.n, dtype=np.int64)
        self.completed = np.zeros(self.n, dtype=bool)
        self._where: dict[int, tuple[int, int]] = {}
        for g, (idx, _parts) in enumerate(self.plan):
            for j, i in enumerate(idx.tolist()):
                self._where[i] = (g, j)

    def _rule(self, cls, name, idx, windows, stop_rows, *args):
        r = cls(name, idx, windows, self.period, self.n_steps, stop_rows, self.n, *args)
        self.rules.append(r)
        return r

    def _build(self, idx: np.ndarray, telemetry: set[str] | None, stop_rows: np.ndarray | None) -> list[Any]:
        spec = self.specs[int(idx[0])]
        crit, d, end = spec.criteria, spec.criteria.default, spec.duration_s
        n = len(idx)
        parts: list[Any] = [("diverge", crit.must_not_diverge, crit.loosened_because)]
        whole = np.tile([0.0, end], (n, 1))
        if d.settle_s < end:
            win = np.tile([d.settle_s, end], (n, 1))
            n_win = max(1, int(round(d.sustained_window_s / self.period)))
            rules = []
            for axis in TILT_AXES:
                a = AXES.index(axis)
                rules.append(self._rule(_Max, f"default.peak_error.{axis}", idx, win, stop_rows, _err(a),
                                        d.peak_error_rad, "rad"))
                rules.append(self._rule(_SlidingRms, f"default.sustained_error.{axis}", idx, win, stop_rows, a, n_win,
                                        d.sustained_error_rad, f"rad RMS over {d.sustained_window_s:g} s"))
            parts.append(("default", win, rules))
        else:
            parts.append(("fixed", entry("default.error", None, None, None, "rad", None, NOT_APPLICABLE,
                                         note=f"the run ({end:g} s) is not longer than settle_s ({d.settle_s:g} s)")))
        bound = d.max_tilt_rad if d.max_tilt_rad is not None else holding_tilt_rad(spec.vehicle)
        parts.append(("tilt", self._rule(_Max, "default.max_tilt", idx, whole, stop_rows, lambda s: s.tilt, bound, "rad")))
        for axis, b in crit.max_rms_error_rad.items():
            a = AXES.index(axis)
            parts.append(("rule", self._rule(_Mean, f"max_rms_error_rad.{axis}", idx, whole, stop_rows, _err2(a),
                                             b * b, "rad", b, True)))
        for axis, b in crit.max_abs_error_rad.items():
            parts.append(("rule", self._rule(_Max, f"max_abs_error_rad.{axis}", idx, whole, stop_rows,
                                             _err(AXES.index(axis)), b, "rad")))
        for i, check in enumerate(crit.checks):
            name = check_name(check, i)
            windows = self._windows(idx, check.window)
            parts.append(("check", _Check(name, windows, end, self._check_parts(
                check, name, idx, windows, spec, telemetry, stop_rows))))
        return parts

    def _windows(self, idx: np.ndarray, window: Any) -> np.ndarray:
        """``window_bounds`` of each vehicle of ``idx``, ``(len, 2)`` s; computed once per distinct (faults,
        reference, duration) object triple, the fields an anchor reads (specs made by replace share them)."""
        done: dict[tuple[int, int, float], tuple[float, float]] = {}
        rows = []
        for v in idx.tolist():
            s = self.specs[v]
            key = (id(s.faults), id(s.reference), s.duration_s)
            w = done.get(key)
            if w is None:
                w = done[key] = window_bounds(s, window)
            rows.append(w)
        return np.array(rows, dtype=float).reshape(len(rows), 2)

    def _check_parts(self, c: Any, name: str, idx, windows, spec, telemetry, stop_rows) -> list[Any]:
        p = f"{name}."
        out: list[Any] = []
        if isinstance(c, TrackingCriterion):
            for axis, b in c.max_rms_error_rad.items():
                out.append(self._rule(_Mean, f"{p}rms_error.{axis}", idx, windows, stop_rows, _err2(AXES.index(axis)),
                                      b * b, "rad", b, True))
            for axis, b in c.max_abs_error_rad.items():
                out.append(self._rule(_Max, f"{p}abs_error.{axis}", idx, windows, stop_rows, _err(AXES.index(axis)),
                                      b, "rad"))
        elif isinstance(c, SettlingCriterion):
            for axis, band in c.band_rad.items():
                out.append(self._rule(_Settling, f"{p}settling.{axis}", idx, windows, stop_rows, AXES.index(axis),
                                      band, c.within_s))
        elif isinstance(c, ChatteringCriterion):
            for a, axis in enumerate(AXES):
                if axis in c.max_rms_hf_nm:
                    out.append(self._rule(_HighFrequency, f"{p}rms_hf.{axis}", idx, windows, stop_rows, a,
                                          c.max_rms_hf_nm[axis]))
                if axis in c.max_tv_per_s_nm:
                    out.append(self._rule(_TotalVariation, f"{p}tv_per_s.{axis}", idx, windows, stop_rows, a,
                                          c.max_tv_per_s_nm[axis]))
        elif isinstance(c, SaturationCriterion):
            for axis, b in c.max_fraction.items():
                out.append(self._rule(_Mean, f"{p}saturated_fraction.{axis}", idx, windows, stop_rows,
                                      _sat(AXES.index(axis)), b, "", b, False))
        elif isinstance(c, EstimateCriterion):
            running = spec.controller.name
            for column, (lo, hi) in c.ranges.items():
                cname = f"{p}estimate.{column}"
                if running != c.controller:
                    out.append(_Fixed(lambda w, cname=cname, lo=lo, hi=hi, running=running: entry(
                        cname, w, [lo, hi], None, "", None, NOT_APPLICABLE,
                        note=f"for controller {c.controller}; this run is {running}")))
                    continue
                if telemetry is None:
                    raise UnsupportedCriterion(
                        f"{cname}: the batched engine with a link does not log the estimates of the command in "
                        "effect, as the scalar run does; judge this scenario with the scalar engine (aismc-sitl run)")
                if column not in telemetry:
                    out.append(_Fixed(lambda w, cname=cname, lo=lo, hi=hi, running=running, column=column: entry(
                        cname, w, [lo, hi], None, "", float(w[0]), FAILED,
                        note=f"controller {running} logs no column {column!r}")))
                    continue
                out.append(("column", column, self._rule(_Range, cname, idx, windows, stop_rows, column, lo, hi)))
        else:  # pragma: no cover - the loader knows every type
            raise UnsupportedCriterion(f"{name}: criterion type {type(c).__name__} is not judged by the batched engine")
        return out

    @property
    def telemetry_columns(self) -> set[str]:
        """The controller columns the estimate checks read (the engine passes them to :meth:`add`)."""
        return {r.column for r in self.rules if isinstance(r, _Range)}

    def add(self, k: int, rows: np.ndarray, x: np.ndarray, ref_k: np.ndarray, torque: np.ndarray,
            saturated: np.ndarray, tel: Mapping[str, np.ndarray] | None = None) -> None:
        """Logged row ``k`` of the vehicles in ``rows``: true state ``(6, N)``, reference angles, logged torque
        and saturation flags ``(3, N)``, the controller's logged columns (only those of :attr:`telemetry_columns`)."""
        if not self.rules:
            return
        s = _Signals(x, ref_k, torque, saturated, tel)
        for r in self.rules:
            r.add(k, rows, s)

    def close(self, steps: np.ndarray, completed: np.ndarray) -> None:
        """The run is over: logged rows and whether each vehicle reached its end."""
        self.steps = np.asarray(steps, dtype=np.int64)
        self.completed = np.asarray(completed, dtype=bool)
        for r in self.rules:
            if isinstance(r, _HighFrequency):
                r.close()

    @property
    def unresolved(self) -> np.ndarray:
        """Vehicles whose first-broken time of a length-dependent rule needs the run's stop known (module doc)."""
        out = np.zeros(self.n, dtype=bool)
        for r in self.rules:
            if isinstance(r, _Mean):
                out[r.idx[r.unresolved()]] = True
        return out

    def verdict(self, i: int) -> dict[str, Any]:
        """:func:`sitl.verdict.judge`'s dict for vehicle ``i`` (after :meth:`close`)."""
        g, j = self._where[i]
        _idx, parts = self.plan[g]
        completed, steps = bool(self.completed[i]), int(self.steps[i])
        entries: list[dict[str, Any]] = []
        for part in parts:
            kind = part[0]
            if kind == "diverge":
                _k, must, because = part
                if must:
                    entries.append(entry("must_not_diverge", None, False, not completed, "",
                                         None if completed else (float((steps - 1) * self.period) if steps else 0.0),
                                         note="" if completed else "the run did not reach its end"))
                else:
                    entries.append(entry("must_not_diverge", None, False, not completed, "", None, NOT_APPLICABLE,
                                         note=f"loosened: {because}"))
            elif kind == "default":
                _k, win, rules = part
                if rules[0].count[j] > 0:
                    for r in rules:
                        entries += r.entries(j, completed)
                else:
                    entries.append(entry("default.error", tuple(win[j]), None, None, "rad", None, NOT_APPLICABLE,
                                         note="no samples after settle_s (the run ended first)"))
            elif kind == "fixed":
                entries.append(dict(part[1]))
            elif kind == "tilt":
                if steps:
                    entries += part[1].entries(j, completed)
            elif kind == "rule":
                entries += part[1].entries(j, completed)
            else:  # a check
                check: _Check = part[1]
                window = (float(check.windows[j, 0]), float(check.windows[j, 1]))
                has_rows = window[0] < window[1] and self._rows_in(window, steps)
                empty = empty_window_entry(check.name, window, check.duration, has_rows, completed)
                if empty is not None:
                    entries.append(empty)
                    continue
                for q in check.parts:
                    if isinstance(q, _Fixed):
                        entries.append(q.make(window))
                    elif isinstance(q, tuple):
                        entries += q[2].entries(j, completed)
                    else:
                        entries += q.entries(j, completed)
        return conclude(entries)

    def outcome(self, i: int) -> dict[str, Any]:
        """Vehicle ``i``'s verdict without the criterion list (bounded memory): ``verdict``, ``verdict_reason``,
        ``passed``, ``verdict_criterion`` and ``first_broken_s`` of the criterion that broke first (None: passed)."""
        v = self.verdict(i)
        first = reason_entry(v["criteria"])
        return {"verdict": v["verdict"], "verdict_reason": v["verdict_reason"], "passed": v["passed"],
                "verdict_criterion": None if first is None else first["criterion"],
                "first_broken_s": None if first is None else first["first_broken_s"]}

    def outcomes(self) -> list[dict[str, Any]]:
        """:meth:`outcome` of every vehicle. A vehicle none of whose rules broke has the outcome of any other
        such vehicle of its criteria group with the same stop (completed, logged rows) and check windows: the
        entries that can then fail or be not applicable depend on nothing else. One is built per such class."""
        out: list[dict[str, Any] | None] = [None] * self.n
        for g, (idx, parts) in enumerate(self.plan):
            broken = np.zeros(len(idx), dtype=bool)
            for r in self._group_rules[g]:
                broken |= r.broken()
            windows = [q[1].windows for q in parts if q[0] == "check"]
            key = np.column_stack([self.completed[idx], self.steps[idx], *windows]).astype(float)
            calm = np.flatnonzero(~broken)
            if len(calm):
                _u, first, inverse = np.unique(key[calm], axis=0, return_index=True, return_inverse=True)
                made = [self.outcome(int(idx[calm[f]])) for f in first.tolist()]
                for c, u in zip(calm.tolist(), inverse.reshape(-1).tolist()):
                    out[int(idx[c])] = dict(made[u])
            for j in np.flatnonzero(broken).tolist():
                out[int(idx[j])] = self.outcome(int(idx[j]))
        return out  # type: ignore[return-value]

    def _rows_in(self, window: tuple[float, float], steps: int) -> bool:
        t = self.times[:steps]
        r0 = int(np.searchsorted(t, window[0] - _TOL, side="left"))
        r1 = int(np.searchsorted(t, window[1] + _TOL, side="right")) - 1
        return r0 <= r1


def reason_entry(entries: Sequence[Mapping[str, Any]]) -> Mapping[str, Any] | None:
    """The entry :func:`sitl.verdict.conclude` names as the reason (the earliest to break), None if none failed."""
    failed = [e for e in entries if e["outcome"] == FAILED]
    if not failed:
        return None
    return min(failed, key=lambda e: math.inf if e["first_broken_s"] is None else e["first_broken_s"])
