"""Run metrics of N vehicles accumulated step by step, without keeping the time series.

Contract: ``MetricAccumulator(n, period_s)``; ``add(k, rows, x, ref_angle, torque, saturated)`` appends
logged row ``k`` for the vehicles in ``rows`` (``(N,)`` bool; each has logged rows ``0..k-1``); ``finish(rows)`` closes the vehicles that stop
(diverged, controller fault, end of run). ``metrics()`` then gives, per vehicle and axis, the numbers of
:func:`sitl.metrics.summarize` over the same rows: ``rms_u``, ``rms_error``, ``max_abs_error`` (NaN where
the scalar says None), ``chattering.rms_hf`` (the command minus its centred, edge-padded moving average
over :data:`sitl.metrics.CHATTER_WINDOW_S`, kept in a ring of one window) and ``chattering.tv_per_s``,
plus ``saturated_fraction``. They equal the scalar's up to rounding in the order of the sums (the moving average is a running sum: about 1e-12
relative). The verdict is :mod:`sitl.batch.verdict`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


from ..metrics import CHATTER_WINDOW_S

__all__ = ["MetricAccumulator", "wrap_error", "METRIC_NAMES"]

METRIC_NAMES = ("rms_u", "rms_error", "max_abs_error", "rms_hf", "tv_per_s", "saturated_fraction")


def wrap_error(a: np.ndarray) -> np.ndarray:
    """The yaw error wrap of :mod:`sitl.metrics` (floor remainder), on arrays."""
    return -np.remainder(-a + math.pi, 2.0 * math.pi) + math.pi


class MetricAccumulator:
    """Per-vehicle running sums of the run metrics; see the module docstring."""

    def __init__(self, n: int, period_s: float):
        self.n = n
        self.period = period_s
        w = max(1, int(round(CHATTER_WINDOW_S / period_s)))
        if w % 2 == 0:
            w += 1
        self.w = w
        self.h = w // 2
        self.rows = np.zeros(n, dtype=np.int64)
        self.sum_u2 = np.zeros((3, n))
        self.sum_e2 = np.zeros((3, n))
        self.n_finite = np.zeros((3, n), dtype=np.int64)
        self.max_e = np.full((3, n), -np.inf)
        self.sum_sat = np.zeros((3, n))
        self.tv = np.zeros((3, n))
        self.u_prev = np.zeros((3, n))
        self.ring = np.zeros((w, 3, n))  # the last w commands, positions before row 0 hold row 0 (edge pad)
        self.sum_hf2 = np.zeros((3, n))
        self.win_sum = np.zeros((3, n))
        self.closed = np.zeros(n, dtype=bool)

    def add(self, k: int, rows: np.ndarray, x: np.ndarray, ref_angle: np.ndarray, torque: np.ndarray,
            saturated: np.ndarray) -> None:
        """Row ``k`` for the vehicles in ``rows`` (every one of them has logged rows 0..k-1): true state
        ``(6, N)``, reference angles ``(3, 1)`` or ``(3, N)``, torque ``(3, N)`` and saturation flags."""
        every = bool(rows.all())
        m: Any = True if every else rows[None, :]  # True (every vehicle) or a (1, N) mask
        with np.errstate(invalid="ignore", over="ignore"):
            err = x[:3] - ref_angle
            err[2] = wrap_error(err[2])
            finite = np.isfinite(err) if every else np.isfinite(err) & m
            if finite.all():
                self.sum_e2 += err * err
                self.n_finite += 1
                np.maximum(self.max_e, np.abs(err), out=self.max_e)
            else:
                e_f = np.where(finite, err, 0.0)
                self.sum_e2 += e_f * e_f
                self.n_finite += finite
                self.max_e = np.where(finite, np.maximum(self.max_e, np.abs(e_f)), self.max_e)
            u = torque if every else np.where(m, torque, 0.0)
            self.sum_u2 += u * u
            self.sum_sat += saturated if every else saturated & m
            if k > 0:
                self.tv += np.abs(u - self.u_prev) if every else np.where(m, np.abs(u - self.u_prev), 0.0)
            self.u_prev = u if every else np.where(m, u, self.u_prev)
            # chattering: ring of the last w commands (edge-padded with row 0), running window sum
            w = self.w
            if k == 0:
                self.ring[:] = u[None] if every else np.where(m[None], u[None], self.ring)
                self.win_sum = np.sum(self.ring * (1.0 / w), axis=0)
            slot = k % w
            old = self.ring[slot]
            new = u if every else np.where(m, u, old)
            self.win_sum = self.win_sum + (new - old) * (1.0 / w) if k > 0 else self.win_sum
            self.ring[slot] = new
            if k >= self.h:
                d = self.ring[(k - self.h) % w] - self.win_sum
                self.sum_hf2 += d * d if every else np.where(m, d * d, 0.0)
        self.rows = self.rows + rows

    def finish(self, stop: np.ndarray) -> None:
        """Close the vehicles in ``stop``: their last ``h`` centres, padded with their last command (edge).

        Every vehicle in ``stop`` has the same number of rows (they stop at the same step)."""
        stop = stop & ~self.closed
        self.closed |= stop
        stop = stop & (self.rows > 0)
        if not stop.any():
            return
        idx = np.flatnonzero(stop)
        k = int(self.rows[idx[0]])  # the next row index, the same for every vehicle stopping now
        w = self.w
        ring = self.ring[:, :, idx]
        win = self.win_sum[:, idx]
        u_last = ring[(k - 1) % w]
        acc = np.zeros_like(win)
        for kk in range(k, k + self.h):
            slot = kk % w
            win = win + (u_last - ring[slot]) * (1.0 / w)
            ring[slot] = u_last
            if kk >= self.h:
                d = ring[(kk - self.h) % w] - win
                acc += d * d
        self.sum_hf2[:, idx] += acc

    def metrics(self) -> dict[str, np.ndarray]:
        """Per-axis ``(3, N)`` arrays of :data:`METRIC_NAMES` (NaN where the scalar has None)."""
        n_rows = self.rows.astype(float)
        with np.errstate(invalid="ignore", divide="ignore"):
            rms_u = np.where(n_rows > 0, np.sqrt(self.sum_u2 / n_rows), 0.0)
            rms_e = np.where(self.n_finite > 0, np.sqrt(self.sum_e2 / self.n_finite), np.nan)
            max_e = np.where(self.n_finite > 0, self.max_e, np.nan)
            two = n_rows >= 2
            duration = np.where(self.rows > 1, (self.rows - 1) * self.period, self.period)
            rms_hf = np.where(two, np.sqrt(self.sum_hf2 / n_rows), 0.0)
            tv = np.where(two, self.tv / duration, 0.0)
            sat = np.where(n_rows > 0, self.sum_sat / n_rows, 0.0)
        return {"rms_u": rms_u, "rms_error": rms_e, "max_abs_error": max_e, "rms_hf": rms_hf, "tv_per_s": tv,
                "saturated_fraction": sat}
