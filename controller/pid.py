"""PID attitude controller with the paper's Section IV gains.

Per axis ``u = Kp e + Ki int(e) + Kd e_dot`` with ``e = angle_ref - angle`` (yaw error wrapped to
(-pi, pi]) and ``e_dot = rate_ref - euler_rate``. No feedforward: the paper's PID has none.
The integral uses the trapezoid rule over the elapsed sample time; ``applied`` undoes the last increment
on a saturated axis (conditional integration), and the integral is also clamped to ``integral_limit``.
"""

from __future__ import annotations

from dataclasses import dataclass

from .numbers import is_real
from .kinematics import euler_rates, wrap_pi
from .types import Attitude, AttitudeReference, Torque, ZERO_TORQUE

__all__ = ["PIDGains", "PID"]

Vec3 = tuple[float, float, float]
_TELEMETRY_KEYS = ("integral_roll", "integral_pitch", "integral_yaw")


@dataclass(frozen=True)
class PIDGains:
    """Gains per axis (roll, pitch, yaw). Values live in ``scenarios/gains/pid.yaml``."""

    kp: Vec3  # N m / rad
    ki: Vec3  # N m / (rad s)
    kd: Vec3  # N m s / rad
    integral_limit: Vec3  # |int(e)| bound, rad s
    max_dt_s: float

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "integral_limit"):
            v = getattr(self, name)
            if not isinstance(v, tuple) or len(v) != 3 or any(
                not is_real(x, ge=0.0) for x in v
            ):
                raise ValueError(f"{name}: expected 3 finite non-negative numbers, got {v!r}")
        if not is_real(self.max_dt_s, gt=0.0):
            raise ValueError(f"max_dt_s: expected a positive number, got {self.max_dt_s!r}")


class PID:
    """Three independent PIDs. ``components`` holds the last P, I and D torques per axis (for plots)."""

    name = "pid"

    def __init__(self, gains: PIDGains, inertia_kg_m2: Vec3 | None = None, vehicle: object = None):
        self.gains = gains
        self.reset()

    def set_gains(self, gains: PIDGains) -> None:
        """Use ``gains`` from the next update on (live tuning); the integral carries over."""
        self.gains = gains

    def reset(self) -> None:
        self.integral = [0.0, 0.0, 0.0]  # rad s
        self._e_prev = [0.0, 0.0, 0.0]
        self._last_inc = [0.0, 0.0, 0.0]
        self._t_prev: float | None = None
        self._last = ZERO_TORQUE
        self.components = {"p": (0.0, 0.0, 0.0), "i": (0.0, 0.0, 0.0), "d": (0.0, 0.0, 0.0)}

    def update(self, t_s: float, meas: Attitude, ref: AttitudeReference) -> Torque:
        if self._t_prev is None:
            dt = 0.0
        else:
            dt = t_s - self._t_prev
            if dt <= 0.0:
                return self._last
            dt = min(dt, self.gains.max_dt_s)
        first = self._t_prev is None
        self._t_prev = t_s
        roll, pitch, yaw, p, q, r = meas
        rates = euler_rates(roll, pitch, p, q, r)
        g = self.gains
        out_p, out_i, out_d, u = [0.0] * 3, [0.0] * 3, [0.0] * 3, [0.0] * 3
        for i, (angle, axref) in enumerate(zip((roll, pitch, yaw), ref)):
            e = axref.angle - angle
            if i == 2:
                e = wrap_pi(e)
            e_dot = axref.rate - rates[i]
            inc = 0.0 if first else 0.5 * (e + self._e_prev[i]) * dt
            lim = g.integral_limit[i]
            new = min(max(self.integral[i] + inc, -lim), lim)
            self._last_inc[i] = new - self.integral[i]
            self.integral[i] = new
            self._e_prev[i] = e
            out_p[i] = g.kp[i] * e
            out_i[i] = g.ki[i] * self.integral[i]
            out_d[i] = g.kd[i] * e_dot
            u[i] = out_p[i] + out_i[i] + out_d[i]
        self.components = {"p": (out_p[0], out_p[1], out_p[2]), "i": (out_i[0], out_i[1], out_i[2]),
                           "d": (out_d[0], out_d[1], out_d[2])}
        self._last = Torque(*u)
        return self._last

    def applied(self, torque: Torque, saturated: tuple[bool, bool, bool]) -> None:
        for i in range(3):
            if saturated[i]:
                self.integral[i] -= self._last_inc[i]
                self._last_inc[i] = 0.0

    def telemetry(self) -> dict[str, float]:
        return dict(zip(_TELEMETRY_KEYS, self.integral))

    def telemetry_values(self) -> tuple[float, ...]:
        """The values of :meth:`telemetry` as a tuple, in its key order (the runner logs one per step)."""
        return tuple(self.integral)
