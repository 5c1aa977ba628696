"""The AISMC of :mod:`controller.aismc` (every preset: corrected/printed law, sign/sat, model/derivative
acceleration, dead zone, projection, leakage, anti-windup) for N vehicles, axes stacked as ``(3, N)``.

The law, its discretisation and its operation order are the scalar ``_Axis.step``'s, line for line; the
test ``tests/test_batch_controllers.py`` drives both step for step and holds them together. Mode fields
(``switching``, ``law``, ``accel_estimate``) are one per batch; every number may differ per vehicle.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from controller.aismc import AISMC, AISMCGains

from .base import SampleClock, euler_rates_array, gains_of, stack_vec, uniform_field

__all__ = ["BatchAISMC"]

_PI = math.pi
_TWO_PI = 2.0 * math.pi


def _wrap_row(e: np.ndarray) -> np.ndarray:
    """wrap_pi of the values outside (-pi, pi] (the others are returned unchanged, as the scalar does)."""
    out = ~((e > -_PI) & (e <= _PI)) & np.isfinite(e)
    if not out.any():
        return e
    r = np.fmod(e, _TWO_PI)
    r = np.where(r > _PI, r - _TWO_PI, np.where(r < -_PI, r + _TWO_PI, r))
    r = np.where(r <= -_PI, _PI, r)
    return np.where(out, r, e)


class BatchAISMC:
    """N three-axis AISMCs; see the module docstring."""

    name = "aismc"
    telemetry_keys = ("sigma", "s", "theta0", "theta1", "theta2", "theta3", "theta4")

    def __init__(self, controllers: Sequence[AISMC], inertia: np.ndarray):
        gains: Sequence[AISMCGains] = gains_of(controllers)
        n = len(gains)
        self.switching = uniform_field("switching", "aismc", gains, "switching")
        self.law = uniform_field("law", "aismc", gains, "law")
        self.accel_estimate = uniform_field("accel_estimate", "aismc", gains, "accel_estimate")
        # Per axis and vehicle, what each scalar axis runs with (explicit gains and 'auto' values derived
        # by controller.aismc_derive): the scalar controller's axis_params.
        params = [c.axis_params for c in controllers]  # N x 3 AxisParams
        bounded = {p.theta_min is not None for ps in params for p in ps}
        if len(bounded) != 1:
            raise ValueError("controller.gains.theta_min of aismc is null for some vehicles of the batch and set for others")

        def per_axis(field: str) -> np.ndarray:  # (5, 3, N) or (3, N)
            return np.array([[getattr(p, field) for p in ps] for ps in params], dtype=float).transpose(
                *((2, 1, 0) if np.ndim(getattr(params[0][0], field)) else (1, 0)))

        self.l1 = stack_vec(gains, "lambda1")
        self.l2 = stack_vec(gains, "lambda2")
        self.c = stack_vec(gains, "c")
        self.K = stack_vec(gains, "K")
        self.a = self.l1 + self.c
        self.beta_e_dot = self.l2 + self.c * self.l1
        self.beta_e = self.c * self.l2
        gamma = per_axis("gamma")  # (5, 3, N)
        self.g0, self.g1, self.g2 = gamma[0], gamma[1], gamma[2]
        self.g3_a = gamma[3] * self.a
        self.g4_a = gamma[4] * self.a
        self._g14 = np.stack((self.g1, self.g2, self.g3_a, self.g4_a))
        self._neg_a = -self.a
        self._neg_g0 = -self.g0
        self._r = np.empty((5, 3, n))  # the adaptation rates of a step (a work buffer)
        self.period_hint: float | None = None  # the usual sample step, s (set from the first update)
        self.theta_init = per_axis("theta_init")  # (5, 3, N)
        self.eps = per_axis("boundary_layer")
        self.dz = per_axis("dead_zone")
        self.bounded = bounded.pop()
        if self.bounded:
            self.tmin = per_axis("theta_min")
            self.tmax = per_axis("theta_max")
        self.leak = per_axis("leakage")  # (3, N): given, or derived per axis
        self.any_leak = bool(np.any(self.leak))
        self.accel_wc = 2.0 * math.pi * stack_vec(gains, "accel_filter_hz")[None, :]
        self.inertia = np.asarray(inertia, dtype=float)
        self.clock = SampleClock(n, stack_vec(gains, "max_dt_s"))
        self.n = n
        self.u = np.zeros((3, n))
        self.v = np.zeros((3, n))
        self.theta = self.theta_init.copy()  # (5, 3, N)
        self.int_e = np.zeros((3, n))
        self.e0 = np.zeros((3, n))
        self.e_prev = np.zeros((3, n))
        self.started = np.zeros(n, dtype=bool)
        self.sigma = np.zeros((3, n))
        self.s = np.zeros((3, n))
        self.rate_prev = np.zeros((3, n))
        self.accel_f = np.zeros((3, n))
        self.last_dtheta = np.zeros((5, 3, n))
        self.freeze = np.zeros((3, n), dtype=bool)

    def _decay(self, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``exp(-a dt)`` and ``(1 - exp(-a dt)) / a`` per axis and vehicle (one exp per element: the same
        numbers as the scalar's, and cheaper than finding the few vehicles whose step differs)."""
        alpha = np.multiply(self._neg_a, dt)
        np.exp(alpha, out=alpha)
        v_gain = np.subtract(1.0, alpha)
        v_gain /= self.a
        return alpha, v_gain

    def update(self, t: np.ndarray, active: np.ndarray, meas: np.ndarray, ref: np.ndarray) -> np.ndarray:
        valid, _first, dt = self.clock.step(t, active)
        # Every vehicle is computed as if it updated; those that did not get their states back at the end
        # (cheaper than masking each state when most vehicles update, as they do).
        if self.period_hint is None:
            stepped = np.flatnonzero(valid & (dt > 0.0))
            if stepped.size:
                self.period_hint = float(dt[stepped[0]])
        idle = np.flatnonzero(~valid)
        if idle.size:
            dt = dt.copy()
            dt[idle] = self.period_hint or 0.0  # any step will do: their results are discarded
        roll, pitch, yaw, p, q, r = meas
        rates = euler_rates_array(roll, pitch, p, q, r)
        jx, jy, jz = self.inertia
        f_gyro = np.stack(((jy - jz) * q * r, (jz - jx) * p * r, (jx - jy) * p * q))
        angle = meas[:3]
        x_d, x_d_dot, x_d_ddot, x_d_dddot = ref
        printed = self.law == "printed"
        if printed:
            e = x_d - angle
            e_dot = x_d_dot - rates
        else:
            e = angle - x_d
            e_dot = rates - x_d_dot
        e[2] = _wrap_row(e[2])
        a = self.a
        started = self.started
        all_started = bool(started.all())
        positive = dt > 0.0
        alpha, v_gain = self._decay(dt)
        old = (self.u, self.int_e, self.accel_f, self.e0, self.theta, self.last_dtheta, self.freeze, self.e_prev,
               self.rate_prev, self.v, self.sigma, self.s)
        u = alpha * self.u + v_gain * self.v
        int_e = self.int_e + 0.5 * (e + self.e_prev) * dt
        integ = None
        if not (all_started and positive.all()):
            integ = (started & positive)[None, :]
            u = np.where(integ, u, self.u)
            int_e = np.where(integ, int_e, self.int_e)
        model = self.accel_estimate == "model"
        if not model:
            with np.errstate(divide="ignore", invalid="ignore"):
                raw = (rates - self.rate_prev) / dt
            k = 1.0 - np.exp(-self.accel_wc * dt)
            accel_f = self.accel_f + k * (raw - self.accel_f)
            self.accel_f = accel_f if integ is None else np.where(integ, accel_f, self.accel_f)
        e0 = self.e0 if all_started else np.where(~started[None, :], e, self.e0)
        accel = (f_gyro + u) / self.inertia if model else self.accel_f
        l1, l2, c = self.l1, self.l2, self.c
        e_ddot = x_d_ddot - accel if printed else accel - x_d_ddot
        s = e_dot + l1 * (e - e0) + l2 * int_e
        s_dot = e_ddot + l1 * e_dot + l2 * e
        sigma = s_dot + c * s
        th = self.theta
        th0, th1, th2, th3, th4 = th
        abs_s = np.abs(sigma)
        g = self._g14  # (4, 3, N): gamma_1, gamma_2, gamma_3 a, gamma_4 a
        if printed:
            beta = x_d_ddot + l1 * x_d_dot - l2 * x_d + c * (x_d_ddot - l1 * x_d_dot - l2 * x_d)
            sg = np.sign(sigma)
            v = -sg * (th1 + th2 + a * (th3 + th4) - th0 * beta) - self.K * abs_s
            r = np.concatenate(((-self.g0 * beta * abs_s)[None], g * abs_s))
        else:
            beta = x_d_dddot + a * x_d_ddot - self.beta_e_dot * e_dot - self.beta_e * e
            if self.switching == "sat":
                sw = np.clip(sigma / self.eps, -1.0, 1.0)
            else:
                sw = np.sign(sigma)
            gain = self.K + th1 + th2 + a * (th3 + th4)
            v = th0 * beta - gain * sw
            adapt = (abs_s > self.dz) & ~self.freeze
            r = self._r  # rows: -gamma_0 beta sigma, then gamma_1..4 (a) |sigma|; written in place
            np.multiply(self._neg_g0, beta, out=r[0])
            r[0] *= sigma
            np.multiply(g, abs_s, out=r[1:])
            if not adapt.all():
                np.copyto(r, 0.0, where=~adapt[None])
            if self.any_leak:  # sigma-modification toward theta_init (a zero leak subtracts exactly 0)
                pull = np.subtract(th[1:], self.theta_init[1:])
                pull *= self.leak
                r[1:] -= pull
        new = r * dt
        new += th  # th + r dt
        if self.bounded:
            np.maximum(new, self.tmin, out=new)  # in place (np.clip is slow with array bounds)
            np.minimum(new, self.tmax, out=new)
        if positive.all():
            self.last_dtheta = new - th
            self.theta = new
        else:
            adapt_dt = positive[None, None, :]
            self.last_dtheta = np.where(adapt_dt, new - th, self.last_dtheta)
            self.theta = np.where(adapt_dt, new, th)
        self.freeze = np.zeros_like(self.freeze)
        self.u, self.int_e, self.e0 = u, int_e, e0
        self.e_prev, self.rate_prev, self.v, self.sigma, self.s = e, rates, v, sigma, s
        if idle.size:
            names = ("u", "int_e", "accel_f", "e0", "theta", "last_dtheta", "freeze", "e_prev", "rate_prev",
                     "v", "sigma", "s")
            keep = ~valid
            for name, before in zip(names, old):
                now = getattr(self, name)
                if now is before:
                    continue
                np.copyto(now, before, where=keep)  # broadcast over the leading axes
        self.started = started | valid
        return u

    def applied(self, applied: np.ndarray, saturated: np.ndarray, updated: np.ndarray) -> None:
        """Anti-windup on the saturated axes of the vehicles that updated: u := applied, undo the adaptation."""
        sat = saturated & updated[None, :]
        if not sat.any():
            return
        idx = np.flatnonzero(sat.any(axis=0))
        if 4 * idx.size > self.n:  # many saturated: whole arrays (the same values, no gather and scatter)
            self.u = np.where(sat, applied, self.u)  # a new array: update's return value is the caller's
            self.theta = np.where(sat[None], self.theta - self.last_dtheta, self.theta)
            self.last_dtheta = np.where(sat[None], 0.0, self.last_dtheta)
            self.freeze = self.freeze | sat
            return
        s = sat[:, idx]  # the few vehicles that saturated
        u = self.u.copy()  # the array update returned is the caller's torque request: not changed here
        u[:, idx] = np.where(s, applied[:, idx], u[:, idx])
        self.u = u
        th, d = self.theta[:, :, idx], self.last_dtheta[:, :, idx]
        self.theta[:, :, idx] = np.where(s[None], th - d, th)
        self.last_dtheta[:, :, idx] = np.where(s[None], 0.0, d)
        self.freeze[:, idx] |= s

    def telemetry(self) -> dict[str, np.ndarray]:
        """Named states per axis, as the scalar telemetry keys (``sigma_roll``, ``theta0_yaw``, ...)."""
        out: dict[str, np.ndarray] = {}
        for i, axis in enumerate(("roll", "pitch", "yaw")):
            out[f"sigma_{axis}"] = self.sigma[i]
            out[f"s_{axis}"] = self.s[i]
            for j in range(5):
                out[f"theta{j}_{axis}"] = self.theta[j, i]
        return out
