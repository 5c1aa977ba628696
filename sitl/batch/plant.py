"""N true vehicles at once: the model of :mod:`sitl.plant` and :mod:`sitl.dynamics` on numpy arrays.

Contract: ``BatchPlant(specs)`` holds one vehicle per :class:`~sitl.spec.ScenarioSpec` (its true
parameters: the vehicle scaled by the scenario's uncertainty, its faults, its disturbance with the gusts
drawn by :class:`~sitl.disturbances.DisturbanceModel` from the same seed). ``advance(duration_s,
rotor_cmd_rpm)`` integrates every vehicle over ``duration_s`` with its four commands ``(4, N)`` rpm held,
in the same equal RK4 sub-steps as :meth:`sitl.plant.Plant.advance`, in the same arithmetic order
(faults evaluated at each sub-step start, every form of :func:`sitl.plant.fault_state`: thrust and drag
losses apart, a gradual onset ``ramp_s``, a fault that clears at ``end_s``, stuck rotors; rotor lag solved
exactly at the RK4 stage times; the disturbance at the start, middle and end of each sub-step). ``x`` is ``(6, N)``: roll, pitch, yaw
(unwrapped), p, q, r in rad and rad/s. A vehicle whose integration breaks down gets a non-finite state,
as the scalar plant's NaN: the engine calls that divergence.

All vehicles of one batch share ``physics_dt_s`` and whether the rotors have a lag (the engine checks).
"""

from __future__ import annotations

import functools
import math
from bisect import bisect_right
from typing import Sequence

import numpy as np

from ..disturbances import DisturbanceModel
from ..runner import derived_seeds
from ..spec import DisturbanceSpec, LossOfEffectiveness, ScenarioSpec, StuckRotor, UncertaintySpec
from ..vehicle import VehicleParams

__all__ = ["BatchPlant", "BatchDisturbance", "seeds_of"]

# derived_seeds per scenario seed, computed once per seed (the plant, the sensor and the link all need them)
seeds_of = functools.lru_cache(maxsize=1 << 17)(derived_seeds)

_SQRT2 = math.sqrt(2.0)


@functools.lru_cache(maxsize=1 << 12)
def _shared_model(spec: DisturbanceSpec, duration_s: float) -> DisturbanceModel:
    return DisturbanceModel(spec, 0, duration_s)


def _disturbance_model(s: ScenarioSpec) -> DisturbanceModel:
    """The scenario's :class:`DisturbanceModel`; one shared model (read only) for the vehicles whose
    disturbance draws no gusts, since the seed seeds the gust draws and nothing else."""
    gusts = s.disturbance.gusts
    if gusts is None or gusts.rate_per_s == 0.0:
        try:
            return _shared_model(s.disturbance, s.duration_s)
        except TypeError:  # an unhashable spec: built per vehicle
            pass
    return DisturbanceModel(s.disturbance, seeds_of(s.seed)[0], s.duration_s)


@functools.lru_cache(maxsize=1 << 12)
def _true_vehicle(vehicle: VehicleParams, u: UncertaintySpec) -> VehicleParams:
    """The vehicle scaled by the scenario's uncertainty (the true plant), computed once per distinct pair."""
    return vehicle.scaled(u.inertia_scale, u.thrust_coeff_scale, u.drag_coeff_scale)


class BatchDisturbance:
    """External torques ``(3, N)`` N m of :class:`~sitl.disturbances.DisturbanceModel`, per vehicle.

    ``torque(t_s)`` must be called with non-decreasing ``t_s`` (the plant's stage times are): the gust
    window moves forward only.
    """

    VEHICLE_AXIS = {"step_t": 1, "step_sum": 1, "g_start": 0, "g_peak": 1, "_rows": 0}  # (sitl.batch.compact)
    ROW_INDEX = frozenset({"_rows"})

    def __init__(self, specs: Sequence[ScenarioSpec]):
        n = len(specs)
        models = [_disturbance_model(s) for s in specs]
        self.constant = np.zeros((3, n))
        self.amp = np.zeros((3, n))
        self.omega = np.zeros((3, n))
        self.phase = np.zeros((3, n))
        n_steps = max((len(ax.step_t) for m in models for ax in m._axes), default=0)
        self.step_t = np.full((3, n, max(n_steps, 1)), np.inf)
        self.step_sum = np.zeros((3, n, max(n_steps, 1) + 1))
        for i, m in enumerate(models):
            for a, ax in enumerate(m._axes):
                self.constant[a, i] = ax.constant
                self.amp[a, i] = ax.amp
                self.omega[a, i] = ax.omega
                self.phase[a, i] = ax.phase
                k = len(ax.step_t)
                self.step_t[a, i, :k] = ax.step_t
                self.step_sum[a, i, : k + 1] = ax.step_sum
                self.step_sum[a, i, k + 1:] = ax.step_sum[-1]
        self.has_sine = bool(np.any(self.amp != 0.0))
        self.has_steps = n_steps > 0
        self.is_zero = all(m.is_zero for m in models)
        # Gusts: per vehicle, sorted starts and peaks, padded with +inf starts; a window of ``width`` gusts
        # from ``lo`` covers every gust that can be active at once.
        gusts = [m.gusts for m in models]
        g_max = max((len(g) for g in gusts), default=0)
        self.has_gusts = g_max > 0
        if self.has_gusts:
            d = {m._gust_d for m in models if m.gusts}
            if len(d) != 1:
                raise ValueError("disturbance.gusts.duration_s varies across the batch; the batched engine needs one")
            self.gust_d = d.pop()
            self.gust_w = 2.0 * math.pi / self.gust_d
            width = 1
            self.g_start = np.full((n, g_max + 1), np.inf)
            self.g_peak = np.zeros((3, n, g_max + 1))
            for i, g in enumerate(gusts):
                if not g:
                    continue
                starts = np.array([x[0] for x in g])
                self.g_start[i, : len(g)] = starts
                self.g_peak[:, i, : len(g)] = np.array([x[1:] for x in g]).T
                # most gusts whose starts lie within one gust duration (plus a sub-step of margin)
                ends = np.searchsorted(starts, starts + self.gust_d + 1.0, side="right")
                width = max(width, int(np.max(ends - np.arange(len(g)))))
            self.g_width = width
            self.g_lo = np.zeros(n, dtype=np.int64)
            self._rows = np.arange(n)[:, None]

    def torque(self, t_s: float) -> np.ndarray | None:
        """External torque at ``t_s`` as ``(3, N)`` N m; None when it is zero for every vehicle."""
        if self.is_zero:
            return None
        d = self.constant.copy()
        if self.has_sine:
            d += self.amp * np.sin(self.omega * t_s + self.phase)
        if self.has_steps:
            idx = np.sum(self.step_t <= t_s, axis=2)  # bisect_right
            d += np.take_along_axis(self.step_sum, idx[..., None], axis=2)[..., 0]
        if self.has_gusts:
            lo = self.g_lo
            start = self.g_start
            # move each window forward past the gusts that ended before t - D
            while True:
                behind = start[self._rows[:, 0], lo] < t_s - self.gust_d
                if not behind.any():
                    break
                lo = lo + behind
            self.g_lo = lo
            cols = lo[:, None] + np.arange(self.g_width)[None, :]
            cols = np.minimum(cols, start.shape[1] - 1)
            s = start[self._rows, cols]
            active = (s >= t_s - self.gust_d) & (s <= t_s)
            half = np.where(active, 0.5 * (1.0 - np.cos(self.gust_w * (t_s - np.where(active, s, t_s)))), 0.0)
            for a in range(3):
                peak = self.g_peak[a][self._rows, cols]
                contrib = half * peak
                for j in range(self.g_width):  # in gust order, as the scalar sum
                    d[a] += contrib[:, j]
        return d


class BatchPlant:
    """The true attitude dynamics of N vehicles; see the module docstring."""

    def __init__(self, specs: Sequence[ScenarioSpec]):
        n = len(specs)
        if n == 0:
            raise ValueError("a batch needs at least one vehicle")
        dts = {s.physics_dt_s for s in specs}
        if len(dts) != 1:
            raise ValueError("physics_dt_s varies across the batch; the batched engine steps every vehicle together")
        self.physics_dt_s = dts.pop()
        # one true vehicle per distinct (vehicle, uncertainty) object pair (specs made by replace share them)
        which: dict[tuple[int, int], int] = {}
        trues: list[VehicleParams] = []
        inverse = np.empty(n, dtype=np.int64)
        for i, s in enumerate(specs):
            key = (id(s.vehicle), id(s.uncertainty))
            u = which.get(key)
            if u is None:
                u = which[key] = len(trues)
                trues.append(_true_vehicle(s.vehicle, s.uncertainty))
            inverse[i] = u
        taus = [v.motor_time_constant_s for v in trues]
        if any(t is None for t in taus) and not all(t is None for t in taus):
            raise ValueError("vehicle.motor_time_constant is set for some vehicles of the batch and null for others")
        self.lag = taus[0] is not None

        def per_vehicle(values: list[float]) -> np.ndarray:
            return np.array(values, dtype=float)[inverse]

        jx = per_vehicle([v.jx_kg_m2 for v in trues])
        jy = per_vehicle([v.jy_kg_m2 for v in trues])
        jz = per_vehicle([v.jz_kg_m2 for v in trues])
        # rk4_coefficients, the same expressions
        self.ax, self.ay, self.az = (jy - jz) / jx, (jz - jx) / jy, (jx - jy) / jz
        self.ix, self.iy, self.iz = 1.0 / jx, 1.0 / jy, 1.0 / jz
        self.s = per_vehicle([v.thrust_coeff_n_per_rpm2 * v.arm_length_m / _SQRT2 for v in trues])
        self.d = per_vehicle([v.drag_coeff_nm_per_rpm2 for v in trues])
        self.lo = per_vehicle([v.rotor_min_rpm for v in trues])
        self.hi = per_vehicle([v.rotor_max_rpm for v in trues])
        self.tau = per_vehicle(taus) if self.lag else None  # type: ignore[arg-type]
        self.hover = per_vehicle([v.hover_rpm for v in trues])
        self.disturbance = BatchDisturbance(specs)
        self._faults(specs)
        self.n = n
        self.x = np.zeros((6, n))
        self.rpm = np.tile(self.hover, (4, 1))
        self.t_s = 0.0  # accumulated as the scalar plant does (t + duration per advance), not k * T

    def _faults(self, specs: Sequence[ScenarioSpec]) -> None:
        """Faults as padded slots sorted by start time per vehicle (the scalar plant's order), with the times at
        which any vehicle's fault state jumps and the intervals in which one ramps (:func:`sitl.plant.fault_state`
        is constant between those, so it is recomputed only there)."""
        faults = [sorted(s.faults, key=lambda f: f.t_s) for s in specs]
        m = max((len(f) for f in faults), default=0)
        n = len(specs)
        self.n_faults = m
        self.f_t = np.full((m, n), np.inf)
        self.f_end = np.full((m, n), np.inf)  # end_s; +inf: to the end of the run
        self.f_ramp = np.zeros((m, n))  # ramp_s of a LossOfEffectiveness
        self.f_rotor = np.zeros((m, n), dtype=np.int64)
        self.f_b_loss = np.zeros((m, n))  # LossOfEffectiveness: thrust_loss
        self.f_d_loss = np.zeros((m, n))  # LossOfEffectiveness: drag_loss
        self.f_stuck = np.zeros((m, n), dtype=bool)
        self.f_speed = np.zeros((m, n))
        times: set[float] = set()
        ramps: set[tuple[float, float]] = set()
        for i, fs in enumerate(faults):
            for j, f in enumerate(fs):
                if isinstance(f, LossOfEffectiveness):
                    self.f_b_loss[j, i] = f.thrust_loss
                    self.f_d_loss[j, i] = f.drag_loss
                    self.f_ramp[j, i] = f.ramp_s
                    if f.ramp_s > 0.0:
                        ramps.add((f.t_s, f.t_s + f.ramp_s))
                        times.add(f.t_s + f.ramp_s)
                elif isinstance(f, StuckRotor):
                    self.f_stuck[j, i] = True
                    self.f_speed[j, i] = float(f.speed_rpm)
                else:
                    raise TypeError(f"faults[{j}]: expected LossOfEffectiveness or StuckRotor, got {type(f).__name__}")
                self.f_t[j, i] = f.t_s
                times.add(f.t_s)
                if f.end_s is not None:
                    self.f_end[j, i] = f.end_s
                    times.add(f.end_s)
                self.f_rotor[j, i] = f.rotor - 1
        self._fault_times = tuple(sorted(times))
        self._ramps = tuple(sorted(ramps))
        self._fault_idx = 0  # fault state changes passed at the cached state (none: no fault yet)
        self._cached: tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None] = (None, None, None)

    def _fault_state(self, t_s: float) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
        """Per rotor ``(4, N)`` at ``t_s``: thrust effectiveness, drag effectiveness and stuck speed (NaN = not
        stuck), each None where it is whole (free) for every vehicle; :func:`sitl.plant.fault_state` on arrays."""
        if self.n_faults == 0:
            return self._cached
        idx = bisect_right(self._fault_times, t_s)
        if idx == self._fault_idx and not any(t0 <= t_s < t1 for t0, t1 in self._ramps):
            return self._cached
        self._fault_idx = idx
        on = (self.f_t <= t_s) & (t_s < self.f_end)
        if not on.any():
            self._cached = (None, None, None)
            return self._cached
        b_eff = np.ones((4, self.n))
        d_eff = np.ones((4, self.n))
        stuck = np.full((4, self.n), np.nan)
        with np.errstate(all="ignore"):  # fraction_at: (t - t_s) / ramp_s inside the ramp, else 1
            frac = np.where((self.f_ramp > 0.0) & (t_s < self.f_t + self.f_ramp),
                            (t_s - self.f_t) / self.f_ramp, 1.0)
        for j in range(self.n_faults):
            if not on[j].any():
                continue
            for r in range(4):
                here = on[j] & (self.f_rotor[j] == r)
                if not here.any():
                    continue
                loe = here & ~self.f_stuck[j]
                b_eff[r] = np.where(loe, b_eff[r] * (1.0 - frac[j] * self.f_b_loss[j]), b_eff[r])
                d_eff[r] = np.where(loe, d_eff[r] * (1.0 - frac[j] * self.f_d_loss[j]), d_eff[r])
                stuck[r] = np.where(here & self.f_stuck[j], self.f_speed[j], stuck[r])
        self._cached = (None if (b_eff == 1.0).all() else b_eff, None if (d_eff == 1.0).all() else d_eff,
                        None if np.isnan(stuck).all() else stuck)
        return self._cached

    def _rotor_torque(self, b_eff: np.ndarray | None, d_eff: np.ndarray | None,
                      w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Eq. (2) of the speeds ``w`` ``(4, N)`` rpm: thrust (roll, pitch) from ``b_eff * w^2``, drag (yaw) from
        ``d_eff * w^2``, in the scalar plant's order of operations."""
        q1, q2, q3, q4 = w[0] * w[0], w[1] * w[1], w[2] * w[2], w[3] * w[3]
        s, d = self.s, self.d
        if b_eff is None:
            ur, up = s * (q2 + q3 - q1 - q4), s * (q1 + q3 - q2 - q4)
        else:
            t1, t2, t3, t4 = b_eff[0] * q1, b_eff[1] * q2, b_eff[2] * q3, b_eff[3] * q4
            ur, up = s * (t2 + t3 - t1 - t4), s * (t1 + t3 - t2 - t4)
        if d_eff is None:
            uy = d * (q3 + q4 - q1 - q2)
        else:
            uy = d * (d_eff[2] * q3 + d_eff[3] * q4 - d_eff[0] * q1 - d_eff[1] * q2)
        return ur, up, uy

    def advance(self, duration_s: float, rotor_cmd_rpm: np.ndarray) -> None:
        """Integrate from :attr:`t_s` over ``duration_s`` (s) with ``rotor_cmd_rpm`` ``(4, N)`` held."""
        t_s = self.t_s
        n_sub = math.ceil(duration_s / self.physics_dt_s - 1e-9)
        if n_sub <= 0:
            if duration_s == 0.0:
                return
            n_sub = 1
        h = duration_s / n_sub
        cmd = np.minimum(np.maximum(rotor_cmd_rpm, self.lo), self.hi)
        dist = self.disturbance
        with np.errstate(all="ignore"):
            for i in range(n_sub):
                t = t_s + i * h
                b_eff, d_eff, stuck = self._fault_state(t)
                c = cmd if stuck is None else np.where(np.isnan(stuck), cmd, stuck)
                if not self.lag:
                    u = self._rotor_torque(b_eff, d_eff, c)
                    d0 = dist.torque(t)
                    if d0 is None:
                        u0 = um = u1 = u
                    else:
                        dm = dist.torque(t + 0.5 * h)
                        d1 = dist.torque(t + h)
                        assert dm is not None and d1 is not None  # a disturbance acts at every time or none
                        u0 = (u[0] + d0[0], u[1] + d0[1], u[2] + d0[2])
                        um = (u[0] + dm[0], u[1] + dm[1], u[2] + dm[2])
                        u1 = (u[0] + d1[0], u[1] + d1[1], u[2] + d1[2])
                    self._rk4(u0, um, u1, h)
                    self.rpm = c
                else:
                    w = self.rpm if stuck is None else np.where(np.isnan(stuck), self.rpm, c)
                    tau = self.tau
                    assert tau is not None  # set whenever the rotors lag
                    decay_end = np.exp(-h / tau)
                    decay_mid = np.exp(-0.5 * h / tau)
                    wm = c + (w - c) * decay_mid
                    w1 = c + (w - c) * decay_end
                    u0 = self._rotor_torque(b_eff, d_eff, w)
                    um = self._rotor_torque(b_eff, d_eff, wm)
                    u1 = self._rotor_torque(b_eff, d_eff, w1)
                    d0 = dist.torque(t)
                    if d0 is not None:
                        dm = dist.torque(t + 0.5 * h)
                        d1 = dist.torque(t + h)
                        assert dm is not None and d1 is not None
                        u0 = (u0[0] + d0[0], u0[1] + d0[1], u0[2] + d0[2])
                        um = (um[0] + dm[0], um[1] + dm[1], um[2] + dm[2])
                        u1 = (u1[0] + d1[0], u1[1] + d1[1], u1[2] + d1[2])
                    self.rpm = w1
                    self._rk4(u0, um, u1, h)
        self.t_s = t_s + duration_s

    def _rk4(self, u0: Sequence[np.ndarray], um: Sequence[np.ndarray], u1: Sequence[np.ndarray], h: float) -> None:
        """:func:`sitl.dynamics.rk4_step_coeffs` on arrays, stage for stage."""
        phi, theta, psi, p, q, r = self.x
        ax, ay, az, ix, iy, iz = self.ax, self.ay, self.az, self.ix, self.iy, self.iz
        hh = 0.5 * h
        wr0, wp0, wy0 = u0[0] * ix, u0[1] * iy, u0[2] * iz
        if um is u0:
            wrm, wpm, wym = wr0, wp0, wy0
        else:
            wrm, wpm, wym = um[0] * ix, um[1] * iy, um[2] * iz
        if u1 is u0:
            wr1, wp1, wy1 = wr0, wp0, wy0
        else:
            wr1, wp1, wy1 = u1[0] * ix, u1[1] * iy, u1[2] * iz
        sin, cos = np.sin, np.cos

        sp, cp = sin(phi), cos(phi)
        k = q * sp + r * cp
        ct = cos(theta)
        a1 = p + k * sin(theta) / ct
        b1 = q * cp - r * sp
        c1 = k / ct
        d1 = ax * q * r + wr0
        e1 = ay * p * r + wp0
        f1 = az * p * q + wy0

        f_phi, f_th = phi + hh * a1, theta + hh * b1
        fp, fq, fr = p + hh * d1, q + hh * e1, r + hh * f1
        sp, cp = sin(f_phi), cos(f_phi)
        k = fq * sp + fr * cp
        ct = cos(f_th)
        a2 = fp + k * sin(f_th) / ct
        b2 = fq * cp - fr * sp
        c2 = k / ct
        d2 = ax * fq * fr + wrm
        e2 = ay * fp * fr + wpm
        f2 = az * fp * fq + wym

        f_phi, f_th = phi + hh * a2, theta + hh * b2
        fp, fq, fr = p + hh * d2, q + hh * e2, r + hh * f2
        sp, cp = sin(f_phi), cos(f_phi)
        k = fq * sp + fr * cp
        ct = cos(f_th)
        a3 = fp + k * sin(f_th) / ct
        b3 = fq * cp - fr * sp
        c3 = k / ct
        d3 = ax * fq * fr + wrm
        e3 = ay * fp * fr + wpm
        f3 = az * fp * fq + wym

        f_phi, f_th = phi + h * a3, theta + h * b3
        fp, fq, fr = p + h * d3, q + h * e3, r + h * f3
        sp, cp = sin(f_phi), cos(f_phi)
        k = fq * sp + fr * cp
        ct = cos(f_th)
        a4 = fp + k * sin(f_th) / ct
        b4 = fq * cp - fr * sp
        c4 = k / ct
        d4 = ax * fq * fr + wr1
        e4 = ay * fp * fr + wp1
        f4 = az * fp * fq + wy1

        h6 = h / 6.0
        self.x = np.stack((
            phi + h6 * (a1 + 2.0 * (a2 + a3) + a4),
            theta + h6 * (b1 + 2.0 * (b2 + b3) + b4),
            psi + h6 * (c1 + 2.0 * (c2 + c3) + c4),
            p + h6 * (d1 + 2.0 * (d2 + d3) + d4),
            q + h6 * (e1 + 2.0 * (e2 + e3) + e4),
            r + h6 * (f1 + 2.0 * (f2 + f3) + f4),
        ))

