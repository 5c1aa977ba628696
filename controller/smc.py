"""Classical sliding-mode attitude controller, the paper's baseline after its ref. [17].

The law of Tripathi, Behera and Verma (2015) could not be retrieved here, so this is the standard
first-order SMC the issue prescribes, per axis with ``e = angle_ref - angle`` (yaw wrapped):

    s = e_dot + C e
    u = J (x_d'' + C e_dot - f / J) + K1 sign(s) + K2 s

where ``f`` is the gyroscopic term of eq. (4) with the nominal inertia, so that the nominal closed loop is
``J s_dot = -K1 sign(s) - K2 s``. ``sign`` is not smoothed: the chattering is the baseline's point.
"""

from __future__ import annotations

from dataclasses import dataclass

from .numbers import is_real
from .sliding import surface_terms
from .types import Attitude, AttitudeReference, Torque, ZERO_TORQUE

__all__ = ["SMCGains", "SMC"]

Vec3 = tuple[float, float, float]
_TELEMETRY_KEYS = ("s_roll", "s_pitch", "s_yaw")


@dataclass(frozen=True)
class SMCGains:
    """Gains per axis (roll, pitch, yaw). Values live in ``scenarios/gains/smc.yaml``."""

    C: Vec3  # 1/s, surface slope
    K1: Vec3  # N m, switching gain
    K2: Vec3  # N m s / rad, proportional reaching gain

    def __post_init__(self) -> None:
        for name in ("C", "K1", "K2"):
            v = getattr(self, name)
            if not isinstance(v, tuple) or len(v) != 3 or any(
                not is_real(x, ge=0.0) for x in v
            ):
                raise ValueError(f"{name}: expected 3 finite non-negative numbers, got {v!r}")


class SMC:
    """Three first-order sliding-mode controllers with model feedforward."""

    name = "smc"

    def __init__(self, gains: SMCGains, inertia_kg_m2: Vec3, vehicle: object = None):
        self.gains = gains
        self.inertia = tuple(float(j) for j in inertia_kg_m2)
        self.reset()

    def set_gains(self, gains: SMCGains) -> None:
        """Use ``gains`` from the next update on (live tuning)."""
        self.gains = gains

    def reset(self) -> None:
        self._t_prev: float | None = None
        self._last = ZERO_TORQUE
        self.s = [0.0, 0.0, 0.0]

    def update(self, t_s: float, meas: Attitude, ref: AttitudeReference) -> Torque:
        if self._t_prev is not None and t_s - self._t_prev <= 0.0:
            return self._last  # repeated or out-of-order sample (the law itself is static)
        self._t_prev = t_s
        g = self.gains
        s_all, a_ff, f = surface_terms(meas, ref, self.inertia, g.C)
        self.s = list(s_all)
        u = [0.0, 0.0, 0.0]
        for i, s in enumerate(s_all):
            sg = 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)
            u[i] = self.inertia[i] * a_ff[i] - f[i] + g.K1[i] * sg + g.K2[i] * s
        self._last = Torque(*u)
        return self._last

    def applied(self, torque: Torque, saturated: tuple[bool, bool, bool]) -> None:
        """Static law: nothing to wind up."""

    def telemetry(self) -> dict[str, float]:
        return dict(zip(_TELEMETRY_KEYS, self.s))

    def telemetry_values(self) -> tuple[float, ...]:
        """The values of :meth:`telemetry` as a tuple, in its key order (the runner logs one per step)."""
        return tuple(self.s)
