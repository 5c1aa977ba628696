"""The PX4-style cascade of :mod:`controller.px4` (angle P, body-rate PID with feed-forward, D and yaw
low-passes, directional anti-windup, output limit) for N vehicles, axes stacked as ``(3, N)``."""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from controller.px4 import PX4Gains

from .aismc import _wrap_row
from .base import SampleClock, stack_vec

__all__ = ["BatchPX4"]


class BatchPX4:
    """N PX4-style attitude controllers; the unit torque and the gains run (scaled from a reference
    airframe where the preset names one) are each scalar controller's."""

    name = "px4"

    def __init__(self, controllers: Sequence[Any], inertia: np.ndarray):
        gains: Sequence[PX4Gains] = [c.run_gains for c in controllers]
        n = len(gains)
        self.angle_p = stack_vec(gains, "angle_p")
        self.rate_max = np.radians(stack_vec(gains, "rate_max_deg_s"))
        self.rate_p = stack_vec(gains, "rate_p")
        self.rate_i = stack_vec(gains, "rate_i")
        self.rate_d = stack_vec(gains, "rate_d")
        self.rate_ff = stack_vec(gains, "rate_ff")
        self.rate_k = stack_vec(gains, "rate_k")
        self.int_lim = stack_vec(gains, "int_lim")
        self.att = np.array([math.radians(g.integrator_attenuation_deg_s) for g in gains])
        self.dgyro_wc = 2.0 * math.pi * stack_vec(gains, "dgyro_cutoff_hz")
        self.yaw_wc = 2.0 * math.pi * stack_vec(gains, "yaw_torque_cutoff_hz")  # (N,): one cut-off per vehicle
        self.yaw_on = stack_vec(gains, "yaw_torque_cutoff_hz") > 0.0
        self.tau = np.array([c.unit_torque_nm for c in controllers], dtype=float).T
        self.clock = SampleClock(n, stack_vec(gains, "max_dt_s"))
        self.integral = np.zeros((3, n))
        self.rate_sp = np.zeros((3, n))
        self.sat_pos = np.zeros((3, n), dtype=bool)
        self.sat_neg = np.zeros((3, n), dtype=bool)
        self.rate_prev = np.zeros((3, n))
        self.have_prev = np.zeros(n, dtype=bool)
        self.rate_dot = np.zeros((3, n))
        self.yaw_f = np.zeros(n)
        self.last = np.zeros((3, n))

    def update(self, t: np.ndarray, active: np.ndarray, meas: np.ndarray, ref: np.ndarray) -> np.ndarray:
        valid, first, dt = self.clock.step(t, active)
        roll, pitch, _yaw, p, q, r = meas
        e = ref[0] - meas[:3]
        e[2] = _wrap_row(e[2])
        roll_dot, pitch_dot, yaw_dot = self.angle_p * e + ref[1]
        s_phi, c_phi, c_theta = np.sin(roll), np.cos(roll), np.cos(pitch)
        sp = np.stack((roll_dot - yaw_dot * np.sin(pitch), pitch_dot * c_phi + yaw_dot * s_phi * c_theta,
                       -pitch_dot * s_phi + yaw_dot * c_phi * c_theta))  # controller.kinematics.body_rates
        rate_sp = np.minimum(np.maximum(sp, -self.rate_max), self.rate_max)
        rates = meas[3:]
        step = self.have_prev & (dt > 0.0)
        k = 1.0 - np.exp(-self.dgyro_wc * dt)
        with np.errstate(divide="ignore", invalid="ignore"):  # dt = 0 at the first sample: not used then
            raw = (rates - self.rate_prev) / dt
            rate_dot = np.where(step, self.rate_dot + k * (raw - self.rate_dot), self.rate_dot)
        err = rate_sp - rates
        kk = self.rate_k
        out = kk * (self.rate_p * err + self.integral - self.rate_d * rate_dot) + self.rate_ff * rate_sp
        err_i = np.where(self.sat_pos, np.minimum(err, 0.0), err)
        err_i = np.where(self.sat_neg, np.maximum(err_i, 0.0), err_i)
        i_factor = np.maximum(0.0, 1.0 - (err_i / self.att) ** 2)
        new = self.integral + i_factor * kk * self.rate_i * err_i * dt
        integral = np.minimum(np.maximum(new, -self.int_lim), self.int_lim)
        ky = 1.0 - np.exp(-self.yaw_wc * dt)
        yaw_f = np.where(self.yaw_on & (dt > 0.0), self.yaw_f + ky * (out[2] - self.yaw_f),
                         np.where(self.yaw_on, out[2], self.yaw_f))
        out[2] = np.where(self.yaw_on & (dt > 0.0), yaw_f, out[2])
        clamped = np.minimum(np.maximum(out, -1.0), 1.0)
        torque = clamped * self.tau
        vm = valid[None, :]
        self.rate_sp = np.where(vm, rate_sp, self.rate_sp)
        self.rate_dot = np.where(vm, rate_dot, self.rate_dot)
        self.rate_prev = np.where(vm, rates, self.rate_prev)
        self.have_prev = self.have_prev | valid
        self.integral = np.where(vm, integral, self.integral)
        self.yaw_f = np.where(valid, yaw_f, self.yaw_f)
        self.sat_pos = np.where(vm, out > 1.0, self.sat_pos)
        self.sat_neg = np.where(vm, out < -1.0, self.sat_neg)
        self.last = np.where(vm, torque, self.last)
        return torque

    def applied(self, applied: np.ndarray, saturated: np.ndarray, updated: np.ndarray) -> None:
        """Saturation flags with their direction, for the next integral step (PX4's allocator feedback)."""
        sat = saturated & updated[None, :]
        if sat.any():
            self.sat_pos = self.sat_pos | (sat & (self.last > applied))
            self.sat_neg = self.sat_neg | (sat & (self.last < applied))

    def telemetry(self) -> dict[str, np.ndarray]:
        out = {f"rate_sp_{c}": self.rate_sp[i] for i, c in enumerate("pqr")}
        out.update({f"integral_{axis}": self.integral[i] for i, axis in enumerate(("roll", "pitch", "yaw"))})
        return out
