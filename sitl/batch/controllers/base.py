"""What every batched controller shares: the sample-time rule and the Euler-rate map on arrays.

Contract of a batched controller (one class per module of this package, registered in
:data:`sitl.batch.controllers.BATCHED`): ``Cls(controllers, inertia)`` with ``controllers`` the N
vehicles' scalar controllers (fresh, as the runner builds them: the batched class reads their gains
and derived parameters) and ``inertia`` the nominal ``(3, N)`` kg m^2;
``update(t, active, meas, ref) -> torque`` with ``t`` ``(N,)`` the sample times (s), ``active`` ``(N,)``
the vehicles that process a sample now, ``meas`` ``(6, N)`` and ``ref`` ``(4, 3, N)`` (angle, rate, accel,
jerk per axis), returning the ``(3, N)`` torque request (N m; meaningful where the vehicle updated);
``applied(applied, saturated, updated)`` as the scalar ``applied`` (anti-windup), for the vehicles that
updated. The states of a vehicle that does not update are left exactly as they were, as the scalar
controller's when it is not called.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

__all__ = ["SampleClock", "euler_rates_array", "uniform_field", "stack_vec", "gains_of"]


def euler_rates_array(roll: np.ndarray, pitch: np.ndarray, p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """:func:`controller.kinematics.euler_rates` on ``(N,)`` arrays, as ``(3, N)``, in the same arithmetic order."""
    s_phi = np.sin(roll)
    c_phi = np.cos(roll)
    sec_theta = 1.0 / np.cos(pitch)
    a = q * s_phi
    a += r * c_phi
    out = np.empty((3,) + np.shape(a))  # written in place: the same products and sums, no stack
    o = out[0]
    np.sin(pitch, out=o)
    o *= a
    o *= sec_theta
    o += p
    np.multiply(q, c_phi, out=out[1])
    s_phi *= r
    out[1] -= s_phi
    np.multiply(a, sec_theta, out=out[2])
    return out


class SampleClock:
    """The shared irregular-sample rule: first sample dt = 0; dt <= 0 does nothing; dt capped at max_dt."""

    def __init__(self, n: int, max_dt_s: np.ndarray | None):
        self.t_prev = np.full(n, np.nan)
        self.max_dt = max_dt_s

    def step(self, t: np.ndarray, active: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(valid, first, dt)``: who updates now, who for the first time, and the dt (s) each integrates."""
        first = np.isnan(self.t_prev)
        raw = t - np.where(first, t, self.t_prev)
        valid = active & (first | (raw > 0.0))
        dt = np.where(first, 0.0, raw)
        if self.max_dt is not None:
            dt = np.where(dt > self.max_dt, self.max_dt, dt)
        self.t_prev = np.where(valid, t, self.t_prev)
        return valid, first & valid, dt


def uniform_field(name: str, controller: str, gains: Sequence[Any], field: str) -> Any:
    """The value of a mode field that must be the same for every vehicle of a batch, else ValueError."""
    values = {getattr(g, field) for g in gains}
    if len(values) != 1:
        raise ValueError(
            f"controller.gains.{field} of {controller} varies across the batch ({sorted(map(str, values))}); "
            f"the batched engine runs one {field} per batch: split the study by {field}"
        )
    return values.pop()


def stack_vec(gains: Sequence[Any], field: str) -> np.ndarray:
    """A per-vehicle gains field as an array: a triple -> ``(3, N)``, a 5-vector -> ``(5, N)``, a float -> ``(N,)``."""
    return np.array([getattr(g, field) for g in gains], dtype=float).T


def gains_of(controllers: Sequence[Any]) -> list[Any]:
    """The gains dataclass of each scalar controller."""
    return [c.gains for c in controllers]
