"""Adaptive chattering-free integral sliding-mode controller (AISMC) of the paper, corrected.

Per axis (roll shown; pitch and yaw are the same with their own inertia and gyroscopic term), with the
tracking error taken as measured minus reference, ``e = x1 - x1_d`` (the opposite of the paper's eq. (5);
see docs/aismc-derivation.md for why and for every other departure from the printed text):

    s     = e_dot + lambda1 (e - e(0)) + lambda2 int(e)                         (6)
    sigma = s_dot + c s,   s_dot = e_ddot + lambda1 e_dot + lambda2 e           (8)
    beta  = x_d''' + a x_d'' - (lambda2 + c lambda1) e_dot - c lambda2 e,   a = lambda1 + c
    u_dot = -a u + Theta0_hat beta - (K + Theta1_hat + Theta2_hat + a (Theta3_hat + Theta4_hat)) sw(sigma)
    Theta0_hat_dot = -gamma0 beta sigma;  Theta{1,2}_hat_dot = gamma{1,2} |sigma|;
    Theta{3,4}_hat_dot = gamma{3,4} a |sigma|

which gives V_dot <= -K |sigma| for V = Theta0 sigma^2 / 2 + sum(Theta_tilde_i^2 / (2 gamma_i)):
``sw`` is ``sign`` (preset ``paper``) or ``sat(sigma / eps)`` (preset ``robust``). V_dot <= -K |sigma|
is only negative semi-definite in the estimates (the estimates need not converge), and it holds only
outside the boundary layer and the dead zone, and without leakage.

Preset ``robust`` gives ``theta_init``, ``gamma``, ``boundary_layer``, ``adaptation_dead_zone``,
``theta_min``, ``theta_max`` and ``leakage`` as ``'auto'``: they are derived per axis from the vehicle's torque
authority, the nominal inertia, the sensor noise as it reaches sigma and the control period
(:mod:`controller.aismc_derive`, whose docstring has the derivation; ``vehicle=`` is then required).
Numbers given for a field are used as given.

Discretisation: between samples the switching term ``v`` is held and ``u`` is integrated exactly,
``u <- exp(-a dt) u + (1 - exp(-a dt)) / a * v``. Forward Euler would multiply ``u`` by ``1 - a dt``,
which is ``-0.05`` at the paper's 100 Hz (a dt = 1.05): stable, but a sign-alternating factor that is not
the continuous filter's ``exp(-a dt) = 0.35``. Adaptation uses forward Euler
(its rates are small). The command for the interval after sample k is the integrated state ``u_k``;
``v_k`` takes effect from the next sample (a continuous-time law sampled and held).

sigma needs the angular acceleration, which an ATTITUDE message does not carry. ``accel_estimate``:
``model`` (default) takes it from the nominal model and the torque applied over the last interval,
``(f + u) / J`` with ``f`` the gyroscopic term of eq. (4); ``derivative`` differentiates the measured
Euler rate through a first-order low-pass filter of cut-off ``accel_filter_hz``.

The ``printed`` law (``law: printed``) implements eqs. (5), (15), (17) and the printed ``beta`` literally,
for the test and the docs that show it diverges; do not fly it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .numbers import is_real
from .aismc_derive import AUTO, AUTO_FIELDS, AxisParams, axis_params
from .authority import VehicleInfo
from .kinematics import euler_rates, wrap_pi
from .types import Attitude, AttitudeReference, AxisReference, Torque, ZERO_TORQUE

__all__ = ["AISMCGains", "AISMC", "AxisParams", "AUTO", "AUTO_FIELDS"]

Vec3 = tuple[float, float, float]
_new_tuple = tuple.__new__  # builds a NamedTuple without going through its Python-level __new__
_PI = math.pi
Vec5 = tuple[float, float, float, float, float]


@dataclass(frozen=True)
class AISMCGains:
    """Every knob of the AISMC (per-axis triples are roll, pitch, yaw).

    Values live in ``scenarios/gains/aismc.yaml`` (presets ``paper`` and ``robust``).
    """

    lambda1: Vec3  # 1/s, integral sliding surface (6)
    lambda2: Vec3  # 1/s^2
    c: Vec3  # 1/s, manifold (8)
    K: Vec3  # reaching gain of V_dot <= -K |sigma|
    theta_init: Vec5 | str  # initial Theta_hat_0..4 (same on every axis); or 'auto'
    gamma: Vec5 | str  # adaptation gains gamma_0..4 (the paper gives none); or 'auto'
    switching: str  # 'sign' | 'sat'
    boundary_layer: Vec3 | str  # eps of sat(sigma/eps), rad/s^2 (only for switching = 'sat'); or 'auto'
    adaptation_dead_zone: Vec3 | str  # adapt only while |sigma| > this, rad/s^2 (0 = always); or 'auto'
    theta_min: Vec5 | None | str  # projection bounds on Theta_hat_0..4 (None = unbounded); or 'auto'
    theta_max: Vec5 | None | str
    leakage: float | str  # sigma-modification rate on Theta_hat_1..4 toward theta_init, 1/s (0 = none); or 'auto'
    accel_estimate: str  # 'model' | 'derivative'
    accel_filter_hz: float  # cut-off of the 'derivative' estimate
    law: str  # 'corrected' | 'printed'
    max_dt_s: float  # longer sample gaps are integrated as this long
    adaptation_time_s: float  # T of the 'auto' adaptation gains (controller.aismc_derive); unused otherwise

    def __post_init__(self) -> None:
        for name in ("lambda1", "lambda2", "c", "K", "boundary_layer", "adaptation_dead_zone"):
            if getattr(self, name) != AUTO:
                _check_vec(name, getattr(self, name), 3, allow_zero=name in ("adaptation_dead_zone", "K"))
        for name in ("theta_init", "gamma"):
            if getattr(self, name) != AUTO:
                _check_vec(name, getattr(self, name), 5, allow_zero=True)
        if (self.theta_min == AUTO) != (self.theta_max == AUTO):
            raise ValueError("theta_min and theta_max: both 'auto' or neither")
        if (self.theta_min is None) != (self.theta_max is None):
            raise ValueError("theta_min and theta_max: give both or neither")
        if not is_real(self.adaptation_time_s, gt=0.0):
            raise ValueError(f"adaptation_time_s: expected a positive number, got {self.adaptation_time_s!r}")
        for name in AUTO_FIELDS:
            value = getattr(self, name)
            if isinstance(value, str) and value != AUTO:
                raise ValueError(f"{name}: expected numbers or 'auto', got {value!r}")
        tmin, tmax = self.theta_min, self.theta_max
        if tmin is not None and tmax is not None and not isinstance(tmin, str) and not isinstance(tmax, str):
            _check_vec("theta_min", tmin, 5, allow_zero=True, allow_negative=True)
            _check_vec("theta_max", tmax, 5, allow_zero=True)
            if any(lo > hi for lo, hi in zip(tmin, tmax)):
                raise ValueError(f"theta_min must not exceed theta_max, got {self.theta_min} > {self.theta_max}")
        if self.switching not in ("sign", "sat"):
            raise ValueError(f"switching: expected 'sign' or 'sat', got {self.switching!r}")
        if self.accel_estimate not in ("model", "derivative"):
            raise ValueError(f"accel_estimate: expected 'model' or 'derivative', got {self.accel_estimate!r}")
        if self.law not in ("corrected", "printed"):
            raise ValueError(f"law: expected 'corrected' or 'printed', got {self.law!r}")
        if self.leakage != AUTO and not is_real(self.leakage, ge=0.0):
            raise ValueError(f"leakage: expected a finite number >= 0, got {self.leakage!r}")
        if not is_real(self.accel_filter_hz, gt=0.0):
            raise ValueError(f"accel_filter_hz: expected a positive number, got {self.accel_filter_hz!r}")
        if not is_real(self.max_dt_s, gt=0.0):
            raise ValueError(f"max_dt_s: expected a positive number, got {self.max_dt_s!r}")


def _check_vec(name: str, value: object, n: int, allow_zero: bool, allow_negative: bool = False) -> None:
    if not isinstance(value, tuple) or len(value) != n:
        raise ValueError(f"{name}: expected {n} numbers, got {value!r}")
    for v in value:
        if not is_real(v):
            raise ValueError(f"{name}: expected finite numbers, got {value!r}")
        if (v < 0 and not allow_negative) or (v == 0 and not allow_zero):
            raise ValueError(f"{name}: expected {'non-negative' if allow_zero else 'positive'} numbers, got {value!r}")


class _Axis:
    """State and law of one channel. Attributes are the named states that ``telemetry`` exposes."""

    __slots__ = (
        "l1", "l2", "c", "a", "K", "inertia", "eps", "dz", "gamma", "theta_init", "bounds", "leak",
        "use_sat", "printed", "wrap", "model_accel", "accel_wc",
        "beta_e_dot", "beta_e", "gamma3_a", "gamma4_a",
        "u", "v", "theta", "int_e", "e0", "e_prev", "started", "sigma", "s", "rate_prev", "accel_f",
        "last_dtheta", "freeze",
        "_exp_dt", "_alpha", "_v_gain",
    )

    def __init__(self, g: AISMCGains, i: int, inertia: float, wrap: bool, p: AxisParams):
        self.inertia = inertia
        self.wrap = wrap
        self.configure(g, i, p)
        self.reset()

    def configure(self, g: AISMCGains, i: int, p: AxisParams) -> None:
        """Take the gains of axis ``i`` from ``g`` and ``p``; the states (integrals, estimates) are kept."""
        self.l1, self.l2, self.c, self.K = g.lambda1[i], g.lambda2[i], g.c[i], g.K[i]
        self.a = self.l1 + self.c
        # Constant products of the law, formed once (the same products, so the same bits, as inline):
        self.beta_e_dot = self.l2 + self.c * self.l1  # beta = ... - (lambda2 + c lambda1) e_dot - c lambda2 e
        self.beta_e = self.c * self.l2
        self.gamma3_a = p.gamma[3] * self.a  # Theta{3,4}_hat_dot = gamma{3,4} a |sigma|
        self.gamma4_a = p.gamma[4] * self.a
        self.eps = p.boundary_layer
        self.dz = p.dead_zone
        self.gamma = p.gamma
        self.theta_init = p.theta_init
        # projection bounds (Theta_min, Theta_max), or None: unbounded
        self.bounds = None if p.theta_min is None or p.theta_max is None else (p.theta_min, p.theta_max)
        self.leak = p.leakage
        self.use_sat = g.switching == "sat"
        self.printed = g.law == "printed"
        self.model_accel = g.accel_estimate == "model"
        self.accel_wc = 2.0 * math.pi * g.accel_filter_hz
        self._exp_dt = 0.0  # the cached exp(-a dt) products depend on a: recomputed at the next step

    def reset(self) -> None:
        self.u = 0.0  # integrated torque, N m
        self.v = 0.0  # held u_dot drive term, N m/s
        self.theta = list(self.theta_init)
        self.int_e = 0.0
        self.e0 = 0.0
        self.e_prev = 0.0
        self.started = False
        self.sigma = 0.0
        self.s = 0.0
        self.rate_prev = 0.0
        self.accel_f = 0.0
        self.last_dtheta = (0.0, 0.0, 0.0, 0.0, 0.0)
        self.freeze = False
        # exp(-a dt) and (1 - exp(-a dt)) / a of the last dt (see step); 0.0 = none yet (dt is always > 0).
        self._exp_dt = 0.0
        self._alpha = 0.0
        self._v_gain = 0.0

    def step(self, dt: float, angle: float, rate: float, f_gyro: float, ref: AxisReference) -> float:
        """Advance over the elapsed ``dt`` (s) and decide the next switching term; returns u (N m)."""
        # Speed (this runs three times per control step): attributes are read once into locals, and the
        # reference is unpacked instead of read field by field. The arithmetic, and its order, is the law's.
        x_d, x_d_dot, x_d_ddot, x_d_dddot = ref  # angle, rate, accel, jerk of the reference
        printed = self.printed
        if printed:
            e = x_d - angle  # eq. (5) as printed
            e_dot = x_d_dot - rate
        else:
            e = angle - x_d
            e_dot = rate - x_d_dot
        if self.wrap and not -_PI < e <= _PI:  # wrap_pi returns an angle already in (-pi, pi] unchanged
            e = wrap_pi(e)
        a = self.a
        u = self.u

        # Integrate the elapsed interval: u with v held (exact), then the error integral (trapezoid).
        if self.started:
            if dt > 0.0:
                if dt != self._exp_dt:  # the same dt as last time (often, in a periodic loop): no new exp
                    alpha = math.exp(-a * dt)
                    self._alpha = alpha
                    self._v_gain = (1.0 - alpha) / a
                    self._exp_dt = dt
                u = self._alpha * u + self._v_gain * self.v  # u <- exp(-a dt) u + (1 - exp(-a dt)) / a * v
                self.u = u
                self.int_e += 0.5 * (e + self.e_prev) * dt
                if not self.model_accel:
                    raw = (rate - self.rate_prev) / dt
                    k = 1.0 - math.exp(-self.accel_wc * dt)
                    self.accel_f += k * (raw - self.accel_f)
        else:
            self.e0 = e
            self.started = True
        self.e_prev = e
        self.rate_prev = rate

        # Angular acceleration estimate of this axis, rad/s^2.
        accel = (f_gyro + u) / self.inertia if self.model_accel else self.accel_f
        l1, l2, c = self.l1, self.l2, self.c
        if printed:
            e_ddot = x_d_ddot - accel
        else:
            e_ddot = accel - x_d_ddot
        s = e_dot + l1 * (e - self.e0) + l2 * self.int_e
        s_dot = e_ddot + l1 * e_dot + l2 * e
        sigma = s_dot + c * s
        self.s = s
        self.sigma = sigma
        th = self.theta
        th0, th1, th2, th3, th4 = th
        g0, g1, g2, _, _ = self.gamma  # gamma_3 and gamma_4 enter as gamma3_a, gamma4_a
        g3_a, g4_a = self.gamma3_a, self.gamma4_a
        abs_s = abs(sigma)

        # The switching term v and the adaptation rates r0..r4 of Theta_hat_0..4.
        if printed:
            # beta under (13) and law (15) exactly as printed.
            beta = x_d_ddot + l1 * x_d_dot - l2 * x_d + c * (x_d_ddot - l1 * x_d_dot - l2 * x_d)
            sg = 1.0 if sigma > 0.0 else (-1.0 if sigma < 0.0 else 0.0)
            self.v = -sg * (th1 + th2 + a * (th3 + th4) - th0 * beta) - self.K * abs_s
            # (15) also has -a u: kept inside the exact u filter (same as the corrected law).
            r0 = -g0 * beta * abs_s
            r1 = g1 * abs_s
            r2 = g2 * abs_s
            r3 = g3_a * abs_s
            r4 = g4_a * abs_s
        else:
            beta = x_d_dddot + a * x_d_ddot - self.beta_e_dot * e_dot - self.beta_e * e
            if self.use_sat:
                sw = sigma / self.eps
                sw = 1.0 if sw > 1.0 else (-1.0 if sw < -1.0 else sw)
            else:
                sw = 1.0 if sigma > 0.0 else (-1.0 if sigma < 0.0 else 0.0)
            gain = self.K + th1 + th2 + a * (th3 + th4)
            self.v = th0 * beta - gain * sw
            if abs_s > self.dz and not self.freeze:
                r0 = -g0 * beta * sigma
                r1 = g1 * abs_s
                r2 = g2 * abs_s
                r3 = g3_a * abs_s
                r4 = g4_a * abs_s
            else:
                r0 = r1 = r2 = r3 = r4 = 0.0
            leak = self.leak
            if leak:  # sigma-modification toward theta_init (Theta_hat_1..4)
                ti = self.theta_init
                r1 = r1 - leak * (th1 - ti[1])
                r2 = r2 - leak * (th2 - ti[2])
                r3 = r3 - leak * (th3 - ti[3])
                r4 = r4 - leak * (th4 - ti[4])
        self.freeze = False

        # Adaptation over the elapsed interval (forward Euler), then projection.
        if dt > 0.0:
            n0 = th0 + r0 * dt
            n1 = th1 + r1 * dt
            n2 = th2 + r2 * dt
            n3 = th3 + r3 * dt
            n4 = th4 + r4 * dt
            bounds = self.bounds
            if bounds is not None:
                lo, hi = bounds
                n0 = lo[0] if n0 < lo[0] else hi[0] if n0 > hi[0] else n0
                n1 = lo[1] if n1 < lo[1] else hi[1] if n1 > hi[1] else n1
                n2 = lo[2] if n2 < lo[2] else hi[2] if n2 > hi[2] else n2
                n3 = lo[3] if n3 < lo[3] else hi[3] if n3 > hi[3] else n3
                n4 = lo[4] if n4 < lo[4] else hi[4] if n4 > hi[4] else n4
            th[0] = n0
            th[1] = n1
            th[2] = n2
            th[3] = n3
            th[4] = n4
            # What actually changed (after projection), so that saturated() undoes exactly this step.
            self.last_dtheta = (n0 - th0, n1 - th1, n2 - th2, n3 - th3, n4 - th4)
        return u

    def saturated(self, applied: float) -> None:
        """Anti-windup: the integrated torque becomes what was applied; adaptation pauses one step."""
        self.u = applied
        th, d = self.theta, self.last_dtheta
        for j in range(5):
            th[j] -= d[j]
        self.last_dtheta = (0.0, 0.0, 0.0, 0.0, 0.0)
        self.freeze = True


class AISMC:
    """The paper's AISMC on three axes. ``inertia_kg_m2`` is the controller's nominal (Jx, Jy, Jz).

    ``vehicle`` (a :class:`~controller.authority.VehicleInfo`) is needed only when a gains field is
    ``'auto'``; those fields are then derived per axis by :func:`controller.aismc_derive.axis_params`, and
    ``derived`` records every derived value (field -> per-axis values); it is empty otherwise.
    """

    name = "aismc"

    def __init__(self, gains: AISMCGains, inertia_kg_m2: Vec3, vehicle: VehicleInfo | None = None):
        self.gains = gains
        self.inertia: Vec3 = (float(inertia_kg_m2[0]), float(inertia_kg_m2[1]), float(inertia_kg_m2[2]))
        self._max_dt = gains.max_dt_s
        self._vehicle = vehicle  # kept for set_gains: 'auto' fields are derived from it
        params, self.derived = axis_params(gains, self.inertia, vehicle)
        self.axis_params = params  # what each axis runs with (explicit gains and derived values)
        self._axes = (
            _Axis(gains, 0, self.inertia[0], wrap=False, p=params[0]),
            _Axis(gains, 1, self.inertia[1], wrap=False, p=params[1]),
            _Axis(gains, 2, self.inertia[2], wrap=True, p=params[2]),
        )
        self._tel_keys = tuple(
            f"{name}_{axis}" for axis in ("roll", "pitch", "yaw")
            for name in ("sigma", "s", "theta0", "theta1", "theta2", "theta3", "theta4")
        )
        self.reset()

    def set_gains(self, gains: AISMCGains) -> None:
        """Use ``gains`` from the next update on (live tuning; ``'auto'`` fields derived again); the states
        and estimates carry over."""
        params, derived = axis_params(gains, self.inertia, self._vehicle)
        self.gains, self.axis_params, self.derived = gains, params, derived
        self._max_dt = gains.max_dt_s
        for i, ax in enumerate(self._axes):
            ax.configure(gains, i, params[i])

    def reset(self) -> None:
        for ax in self._axes:
            ax.reset()
        self._t_prev: float | None = None
        self._last = ZERO_TORQUE

    def update(self, t_s: float, meas: Attitude, ref: AttitudeReference) -> Torque:
        if self._t_prev is None:
            dt = 0.0
        else:
            dt = t_s - self._t_prev
            if dt <= 0.0:
                return self._last  # repeated or out-of-order sample: nothing advances
            if dt > self._max_dt:
                dt = self._max_dt
        self._t_prev = t_s
        roll, pitch, yaw, p, q, r = meas
        roll_dot, pitch_dot, yaw_dot = euler_rates(roll, pitch, p, q, r)
        jx, jy, jz = self.inertia
        ax_r, ax_p, ax_y = self._axes
        ref_r, ref_p, ref_y = ref
        u_r = ax_r.step(dt, roll, roll_dot, (jy - jz) * q * r, ref_r)
        u_p = ax_p.step(dt, pitch, pitch_dot, (jz - jx) * p * r, ref_p)
        u_y = ax_y.step(dt, yaw, yaw_dot, (jx - jy) * p * q, ref_y)
        self._last = _new_tuple(Torque, (u_r, u_p, u_y))
        return self._last

    def applied(self, torque: Torque, saturated: tuple[bool, bool, bool]) -> None:
        if not (saturated[0] or saturated[1] or saturated[2]):
            return  # the common case: nothing was clipped
        for ax, applied, sat in zip(self._axes, torque, saturated):
            if sat:
                ax.saturated(applied)
        self._last = Torque(*(ax.u for ax in self._axes))

    def telemetry(self) -> dict[str, float]:
        return dict(zip(self._tel_keys, self.telemetry_values()))

    def telemetry_values(self) -> tuple[float, ...]:
        """The values of :meth:`telemetry` as a tuple, in its key order (the runner logs one per step)."""
        r, p, y = self._axes
        return (r.sigma, r.s, *r.theta, p.sigma, p.s, *p.theta, y.sigma, y.s, *y.theta)
