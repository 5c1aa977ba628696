"""Super-twisting sliding-mode attitude controller (Levant's second-order sliding mode).

Per axis, ``e = angle_ref - angle`` (yaw wrapped), ``s = e_dot + C e``, nominal inertia ``J``:

    u = J (x_d'' + C e_dot + k1 |s|^(1/2) sign(s) + z) - f,    z_dot = k2 sign(s)

With the true plant ``J_true x'' = f + u + d`` and ``J_true = J / g`` this gives the standard form
``s_dot = -g (k1 |s|^(1/2) sign(s) + z) + rho``; with ``w = -g z + rho``: ``w_dot = -g k2 sign(s) + rho_dot``.
Sufficient condition (Levant 1993, "Sliding order and sliding accuracy in sliding mode control", for the
input gain ``g in [G_m, G_M]`` and ``|rho_dot| <= L``)::

    k2 > L / G_m,      k1^2 >= 4 L G_M (k2 + L) / (G_m^3 (k2 - L))

then ``s = s_dot = 0`` is reached in finite time; the control is continuous (z integrates the switching),
so the torque has no relay. Sampled, the law is discretised implicitly (:meth:`STSMC._implicit`): the
explicit form chatters at 0.3 N m RMS at 100 Hz with these gains. ``L`` bounds the derivative of the lumped disturbance per unit inertia,
rad/s^3. Tuning in ``scenarios/gains/stsmc.yaml``; ``tests/test_stsmc.py`` recomputes it.
``applied`` stops ``z`` on a saturated axis (the integral of the switching must not wind up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .numbers import is_real
from .sliding import surface_terms
from .types import Attitude, AttitudeReference, Torque, ZERO_TORQUE

__all__ = ["STSMCGains", "STSMC", "sufficient_k1"]

Vec3 = tuple[float, float, float]
_TELEMETRY_KEYS = ("s_roll", "s_pitch", "s_yaw", "z_roll", "z_pitch", "z_yaw")


def sufficient_k1(lipschitz: float, k2: float, gain_min: float, gain_max: float) -> float:
    """Smallest ``k1`` of Levant's sufficient condition (module docstring) for ``k2 > L / G_m``."""
    if not k2 > lipschitz / gain_min:
        raise ValueError(f"k2={k2!r} must exceed L / G_m = {lipschitz / gain_min!r}")
    return math.sqrt(4.0 * lipschitz * gain_max * (k2 + lipschitz) / (gain_min ** 3 * (k2 - lipschitz)))


@dataclass(frozen=True)
class STSMCGains:
    """Gains per axis (roll, pitch, yaw). Values live in ``scenarios/gains/stsmc.yaml``."""

    C: Vec3  # 1/s, surface slope
    k1: Vec3  # rad^(1/2) / s^(3/2), proportional (square-root) term
    k2: Vec3  # rad/s^3, integral term
    max_dt_s: float  # longer sample gaps are integrated as this long

    def __post_init__(self) -> None:
        for name in ("C", "k1", "k2"):
            v = getattr(self, name)
            if not isinstance(v, tuple) or len(v) != 3 or any(
                not is_real(x, gt=0.0) for x in v
            ):
                raise ValueError(f"{name}: expected 3 finite positive numbers, got {v!r}")
        if not is_real(self.max_dt_s, gt=0.0):
            raise ValueError(f"max_dt_s: expected a positive number, got {self.max_dt_s!r}")


class STSMC:
    """Three super-twisting controllers with model feedforward."""

    name = "stsmc"

    def __init__(self, gains: STSMCGains, inertia_kg_m2: Vec3, vehicle: object = None):
        self.gains = gains
        self.inertia = tuple(float(j) for j in inertia_kg_m2)
        self.reset()

    def set_gains(self, gains: STSMCGains) -> None:
        """Use ``gains`` from the next update on (live tuning); the states carry over."""
        self.gains = gains

    def reset(self) -> None:
        self._t_prev: float | None = None
        self._last = ZERO_TORQUE
        self.s = [0.0, 0.0, 0.0]
        self.z = [0.0, 0.0, 0.0]  # rad/s^2
        self._dz = [0.0, 0.0, 0.0]

    def update(self, t_s: float, meas: Attitude, ref: AttitudeReference) -> Torque:
        if self._t_prev is None:
            dt = 0.0
        else:
            dt = t_s - self._t_prev
            if dt <= 0.0:
                return self._last
            dt = min(dt, self.gains.max_dt_s)
        self._t_prev = t_s
        s_all, a_ff, f = surface_terms(meas, ref, self.inertia, self.gains.C)
        self.s = list(s_all)
        u = [0.0, 0.0, 0.0]
        for i, s in enumerate(s_all):
            w = self._implicit(i, s, dt)
            u[i] = self.inertia[i] * (a_ff[i] + w) - f[i]
        self._last = Torque(*u)
        return self._last

    def _implicit(self, i: int, s: float, h: float) -> float:
        """Implicit step of the law (Brogliato, Polyakov and Efimov 2020): returns ``w``, rad/s^2.

        With ``s_dot = -w`` over the next interval ``h``, ``w = k1 |x|^(1/2) sign(x) + z+`` and
        ``z+ = z + h k2 sign(x)`` are evaluated at the predicted ``x = s(t + h)``, which solves
        ``x + h k1 |x|^(1/2) sign(x) + h^2 k2 sign(x) = s - h z``. If ``|s - h z| <= h^2 k2`` then
        ``x = 0`` and ``sign(x)`` is the value in [-1, 1] that satisfies it; otherwise
        ``|x|^(1/2)`` is the positive root of a quadratic. Unlike explicit Euler this has no
        numerical chattering. The price: a constant disturbance ``d`` leaves ``s = h d / J`` (the step
        predicts s with z, which lags the disturbance by one sample), i.e. ``|e| = h d / (J C)``.
        """
        g = self.gains
        k1, k2 = g.k1[i], g.k2[i]
        z = self.z[i]
        s_hat = s - h * z
        h2k2 = h * h * k2
        if h > 0.0 and abs(s_hat) <= h2k2:
            x, sg = 0.0, s_hat / h2k2
        else:
            y = 0.5 * (-h * k1 + math.sqrt(h * h * k1 * k1 + 4.0 * (abs(s_hat) - h2k2)))
            sg = 1.0 if s_hat > 0.0 else (-1.0 if s_hat < 0.0 else 0.0)
            x = sg * y * y
        self._dz[i] = h * k2 * sg
        self.z[i] = z + self._dz[i]
        return k1 * math.sqrt(abs(x)) * (1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)) + self.z[i]

    def applied(self, torque: Torque, saturated: tuple[bool, bool, bool]) -> None:
        for i in range(3):
            if saturated[i]:
                self.z[i] -= self._dz[i]
                self._dz[i] = 0.0

    def telemetry(self) -> dict[str, float]:
        return dict(zip(_TELEMETRY_KEYS, self.telemetry_values()))

    def telemetry_values(self) -> tuple[float, ...]:
        """The values of :meth:`telemetry` as a tuple, in its key order (the runner logs one per step)."""
        return (*self.s, *self.z)
