"""The quad-X mixer of :mod:`controller.mixer` for N vehicles: torque ``(3, N)`` + thrust -> rotor speeds.

Contract: ``BatchMixer(specs).mix(torque)`` returns ``(rotor_rpm (4, N), applied (3, N), saturated (3, N))``
with the nominal ``b, d, l`` and rotor limits of each vehicle and the hover thrust as the collective,
exactly the scalar :meth:`controller.mixer.Mixer.mix`: the feasible request passes; an infeasible one is
reshaped by the yaw-first policy (scale yaw, else drop yaw and scale roll and pitch, else clip), with
the same closed-form feasible factors and the same tolerances. Requests must be finite (the engine stops
a vehicle whose controller returns a non-finite torque before it reaches the mixer).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from controller.mixer import _FEASIBLE_TOL, _SAT_ABS_NM, _SAT_REL

from ..spec import ScenarioSpec

__all__ = ["BatchMixer", "max_feasible_factor"]

_SQRT2 = math.sqrt(2.0)


def max_feasible_factor(base: Sequence[np.ndarray], delta: Sequence[np.ndarray], lo: np.ndarray,
                        hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``controller.mixer._max_feasible_factor`` on arrays: ``(k, feasible)`` per vehicle."""
    tol = _FEASIBLE_TOL * hi
    lo_tol = lo - tol
    hi_tol = hi + tol
    n = lo.shape[0]
    k_lo = np.zeros(n)
    k_hi = np.ones(n)
    k_hi_tol = np.ones(n)
    ok = np.ones(n, dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        for b_i, d_i in zip(base, delta):
            pos = d_i > 0.0
            act = pos | (d_i < 0.0)
            to_lo_tol = (lo_tol - b_i) / d_i  # each quotient once: low and high_tol take the same two
            to_hi_tol = (hi_tol - b_i) / d_i
            low = np.where(pos, to_lo_tol, to_hi_tol)
            high = np.where(pos, (hi - b_i) / d_i, (lo - b_i) / d_i)
            high_tol = np.where(pos, to_hi_tol, to_lo_tol)
            ok &= act | ((lo_tol <= b_i) & (b_i <= hi_tol))
            k_lo = np.where(act & (low > k_lo), low, k_lo)
            k_hi = np.where(act & (high < k_hi), high, k_hi)
            k_hi_tol = np.where(act & (high_tol < k_hi_tol), high_tol, k_hi_tol)
    ok &= ~(k_lo > k_hi_tol)
    return np.where(k_hi >= k_lo, k_hi, k_lo), ok


class BatchMixer:
    """Eq. (2) plus a thrust row with the yaw-first saturation policy, for N vehicles (nominal model)."""

    def __init__(self, specs: Sequence[ScenarioSpec]):
        v = [s.vehicle for s in specs]
        b = np.array([x.thrust_coeff_n_per_rpm2 for x in v])
        d = np.array([x.drag_coeff_nm_per_rpm2 for x in v])
        arm = np.array([x.arm_length_m for x in v])
        self._s = b * arm / _SQRT2
        self._d = d
        self._b = b
        self._qs = 1.0 / (4.0 * self._s)
        self._qd = 1.0 / (4.0 * self._d)
        self._qb = 1.0 / (4.0 * self._b)
        lo = np.array([x.rotor_min_rpm for x in v])
        hi = np.array([x.rotor_max_rpm for x in v])
        self._lo = lo * lo
        self._hi = hi * hi
        self.thrust_n = np.array([x.hover_thrust_n for x in v])
        self._e = self.thrust_n * self._qb

    def mix(self, torque: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(rotor_rpm (4, N), applied (3, N), saturated (3, N) bool)`` for the ``(3, N)`` torque request."""
        u_r, u_p, u_y = torque
        a = u_r * self._qs
        c = u_p * self._qs
        y = u_y * self._qd
        e = self._e
        w = np.stack((e - a + c - y, e + a - c - y, e + a + c + y, e - a - c + y))
        lo, hi = self._lo, self._hi
        feasible = np.all((w >= lo) & (w <= hi), axis=0)
        s = self._s
        if feasible.all():
            w1, w2, w3, w4 = w
            applied = np.stack((s * (w2 + w3 - w1 - w4), s * (w1 + w3 - w2 - w4), self._d * (w3 + w4 - w1 - w2)))
            return np.sqrt(w), applied, np.zeros((3, w.shape[1]), dtype=bool)
        out = np.flatnonzero(~feasible)  # the saturation policy on those columns only (elementwise: the same numbers)
        w[:, out] = self._saturated(a[out], c[out], y[out], e[out], out)
        w1, w2, w3, w4 = w
        applied = np.stack((s * (w2 + w3 - w1 - w4), s * (w1 + w3 - w2 - w4), self._d * (w3 + w4 - w1 - w2)))
        sat = np.abs(applied - torque) > _SAT_ABS_NM + _SAT_REL * np.abs(torque)
        sat &= ~feasible[None, :]
        return np.sqrt(w), applied, sat

    def _saturated(self, a: np.ndarray, c: np.ndarray, y: np.ndarray, e: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Squared speeds ``(4, M)`` by the saturation policy of vehicles ``cols`` (whose request is infeasible)."""
        lo, hi = self._lo[cols], self._hi[cols]
        r1 = c - a
        r3 = a + c
        base = (e + r1, e - r1, e + r3, e - r3)
        tol = _FEASIBLE_TOL * hi
        lo_tol, hi_tol = lo - tol, hi + tol
        w = np.stack((base[0] - y, base[1] - y, base[2] + y, base[3] + y))
        by_rounding = np.all((w >= lo_tol) & (w <= hi_tol), axis=0)
        k_y, ok_y = max_feasible_factor(base, (-y, -y, y, y), lo, hi)
        ky = k_y * y
        w_yaw = np.stack((base[0] - ky, base[1] - ky, base[2] + ky, base[3] + ky))
        out = np.where(by_rounding, w, np.where(ok_y, w_yaw, w))
        rest = np.flatnonzero(~by_rounding & ~ok_y)  # scaling yaw is not enough: roll and pitch (same numbers)
        if rest.size:
            e, r1, r3 = e[rest], r1[rest], r3[rest]
            k_rp, ok_rp = max_feasible_factor((e, e, e, e), (r1, -r1, r3, -r3), lo[rest], hi[rest])
            w_rp = np.stack((e + k_rp * r1, e - k_rp * r1, e + k_rp * r3, e - k_rp * r3))
            out[:, rest] = np.where(ok_rp, w_rp, w[:, rest])
        return np.minimum(np.maximum(out, lo), hi)
