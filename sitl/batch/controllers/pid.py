"""The PID of :mod:`controller.pid` for N vehicles, axes stacked as ``(3, N)``, in the scalar's order."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from controller.pid import PIDGains

from .aismc import _wrap_row
from .base import SampleClock, euler_rates_array, gains_of, stack_vec

__all__ = ["BatchPID"]


class BatchPID:
    """N three-axis PIDs (trapezoid integral, clamp, conditional integration on saturation)."""

    name = "pid"
    telemetry_keys = ("integral",)

    def __init__(self, controllers: Sequence[Any], inertia: np.ndarray):
        gains: Sequence[PIDGains] = gains_of(controllers)
        n = len(gains)
        self.kp = stack_vec(gains, "kp")
        self.ki = stack_vec(gains, "ki")
        self.kd = stack_vec(gains, "kd")
        self.lim = stack_vec(gains, "integral_limit")
        self.clock = SampleClock(n, stack_vec(gains, "max_dt_s"))
        self.integral = np.zeros((3, n))
        self.e_prev = np.zeros((3, n))
        self.last_inc = np.zeros((3, n))

    def update(self, t: np.ndarray, active: np.ndarray, meas: np.ndarray, ref: np.ndarray) -> np.ndarray:
        valid, first, dt = self.clock.step(t, active)
        roll, pitch, _yaw, p, q, r = meas
        rates = euler_rates_array(roll, pitch, p, q, r)
        e = ref[0] - meas[:3]
        e = np.concatenate((e[:2], _wrap_row(e[2:3])))
        e_dot = ref[1] - rates
        inc = np.where(first[None, :], 0.0, 0.5 * (e + self.e_prev) * dt)
        lim = self.lim
        new = np.minimum(np.maximum(self.integral + inc, -lim), lim)
        vmask = valid[None, :]
        self.last_inc = np.where(vmask, new - self.integral, self.last_inc)
        self.integral = np.where(vmask, new, self.integral)
        self.e_prev = np.where(vmask, e, self.e_prev)
        return self.kp * e + self.ki * self.integral + self.kd * e_dot

    def applied(self, applied: np.ndarray, saturated: np.ndarray, updated: np.ndarray) -> None:
        sat = saturated & updated[None, :]
        if sat.any():
            self.integral = np.where(sat, self.integral - self.last_inc, self.integral)
            self.last_inc = np.where(sat, 0.0, self.last_inc)

    def telemetry(self) -> dict[str, np.ndarray]:
        return {f"integral_{axis}": self.integral[i] for i, axis in enumerate(("roll", "pitch", "yaw"))}
