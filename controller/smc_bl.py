"""Boundary-layer sliding-mode attitude controller: the SMC with ``sat(s / phi)`` in place of ``sign``.

Per axis, ``e = angle_ref - angle`` (yaw wrapped), ``s = e_dot + C e``:

    u = J (x_d'' + C e_dot) - f + K sat(s / phi)

with ``f`` the gyroscopic term of eq. (4) at the nominal inertia ``J``. The true plant is
``J_true x'' = f + u + d``, so ``J s_dot = -K sat(s / phi) - d`` (nominal J): outside the layer
``s s_dot <= -(K - |d|) |s| / J`` reaches it in finite time when ``K > |d|``; inside, ``|s| <= phi |d| / K``
in steady state, so ``|e| <= phi |d| / (K C)``.

Tuning (``scenarios/gains/smc_bl.yaml`` states the numbers; ``tests/test_smc_bl.py`` recomputes them):
``K = D + eta J`` with ``D`` the disturbance bound (N m) and ``eta`` the reaching acceleration (rad/s^2);
``phi = 2 K dt / J``: inside the layer the sampled ``s`` obeys ``s+ = (1 - K dt / (phi J)) s``, so this
``phi`` puts the pole at 0.5 (half way to dead-beat, never oscillating).
"""

from __future__ import annotations

from dataclasses import dataclass

from .numbers import is_real
from .sliding import surface_terms
from .types import Attitude, AttitudeReference, Torque, ZERO_TORQUE

__all__ = ["SMCBLGains", "SMCBL"]

Vec3 = tuple[float, float, float]
_TELEMETRY_KEYS = ("s_roll", "s_pitch", "s_yaw")


@dataclass(frozen=True)
class SMCBLGains:
    """Gains per axis (roll, pitch, yaw). Values live in ``scenarios/gains/smc_bl.yaml``."""

    C: Vec3  # 1/s, surface slope
    K: Vec3  # N m, switching gain
    phi: Vec3  # rad/s, boundary layer of s

    def __post_init__(self) -> None:
        for name in ("C", "K", "phi"):
            v = getattr(self, name)
            if not isinstance(v, tuple) or len(v) != 3 or any(
                not is_real(x, gt=0.0) for x in v
            ):
                raise ValueError(f"{name}: expected 3 finite positive numbers, got {v!r}")


class SMCBL:
    """Three boundary-layer sliding-mode controllers with model feedforward (static law)."""

    name = "smc_bl"

    def __init__(self, gains: SMCBLGains, inertia_kg_m2: Vec3, vehicle: object = None):
        self.gains = gains
        self.inertia = tuple(float(j) for j in inertia_kg_m2)
        self.reset()

    def set_gains(self, gains: SMCBLGains) -> None:
        """Use ``gains`` from the next update on (live tuning); the states carry over."""
        self.gains = gains

    def reset(self) -> None:
        self._t_prev: float | None = None
        self._last = ZERO_TORQUE
        self.s = [0.0, 0.0, 0.0]

    def update(self, t_s: float, meas: Attitude, ref: AttitudeReference) -> Torque:
        if self._t_prev is not None and t_s - self._t_prev <= 0.0:
            return self._last  # repeated or out-of-order sample
        self._t_prev = t_s
        g = self.gains
        s_all, a_ff, f = surface_terms(meas, ref, self.inertia, g.C)
        self.s = list(s_all)
        u = [0.0, 0.0, 0.0]
        for i, s in enumerate(s_all):
            sw = min(max(s / g.phi[i], -1.0), 1.0)
            u[i] = self.inertia[i] * a_ff[i] - f[i] + g.K[i] * sw
        self._last = Torque(*u)
        return self._last

    def applied(self, torque: Torque, saturated: tuple[bool, bool, bool]) -> None:
        """Static law: nothing to wind up."""

    def telemetry(self) -> dict[str, float]:
        return dict(zip(_TELEMETRY_KEYS, self.s))

    def telemetry_values(self) -> tuple[float, ...]:
        """The values of :meth:`telemetry` as a tuple, in its key order (the runner logs one per step)."""
        return tuple(self.s)
