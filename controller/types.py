"""Plain value types shared by every attitude controller.

Conventions (used everywhere inside the project; converted only at the MAVLink edge):

* Body frame FRD (x forward, y right, z down); world frame NED.
* Attitude as Z-Y-X Euler angles: roll ``phi``, pitch ``theta``, yaw ``psi`` in rad.
  Positive roll is right side down, positive pitch nose up, positive yaw nose right.
* Body rates ``p, q, r`` in rad/s about the FRD axes.
* Torques in N m about the FRD axes.

These are ``NamedTuple`` s rather than dataclasses: the in-process loop creates a few of them per
control step, and tuple construction is several times cheaper than a frozen dataclass.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol, runtime_checkable

__all__ = [
    "Attitude",
    "AxisReference",
    "AttitudeReference",
    "Torque",
    "AttitudeController",
    "AXES",
]

AXES = ("roll", "pitch", "yaw")


class Attitude(NamedTuple):
    """Measured attitude: Euler angles (rad) and FRD body rates (rad/s)."""

    roll: float
    pitch: float
    yaw: float
    p: float
    q: float
    r: float


class AxisReference(NamedTuple):
    """Reference of one Euler angle with its first three time derivatives."""

    angle: float  # rad
    rate: float  # rad/s
    accel: float  # rad/s^2
    jerk: float  # rad/s^3


class AttitudeReference(NamedTuple):
    """Reference for the three Euler angles (yaw is the *unwrapped* reference)."""

    roll: AxisReference
    pitch: AxisReference
    yaw: AxisReference


class Torque(NamedTuple):
    """Body torques about the FRD axes, N m."""

    roll: float
    pitch: float
    yaw: float


ZERO_TORQUE = Torque(0.0, 0.0, 0.0)


@runtime_checkable
class AttitudeController(Protocol):
    """The one interface every attitude controller implements.

    A controller is pure maths: it reads no clock, does no I/O and prints nothing. The caller passes the
    sample time ``t_s`` (s) with every update; the controller takes its step ``dt`` from consecutive
    timestamps and never assumes a fixed period.

    Irregular samples (documented per controller, shared rule):

    * ``dt <= 0`` (a repeated or out-of-order sample): the states are not advanced; the previous command
      is returned unchanged.
    * ``dt > max_dt_s`` (samples were lost): integration uses ``max_dt_s``, so one late sample cannot
      inject a huge integral increment.

    Logging fast path: every controller of the project (AISMC, PID, SMC) also has
    ``telemetry_values() -> tuple[float, ...]``, the values of :meth:`telemetry` in its key order
    (``tuple(telemetry().values())`` without building the dict). The in-process runner logs it once per
    step and reads the keys once from ``telemetry()``. It is not part of the runtime check: a controller
    without it still works (the runner then falls back to ``telemetry()``).
    """

    name: str

    def reset(self) -> None:
        """Return every internal state (integrators, adaptive estimates, filters) to its initial value."""

    def set_gains(self, gains: Any) -> None:
        """Use ``gains`` (the controller's gains dataclass) from the next update on, keeping every state:
        live tuning at a sample boundary."""

    def update(self, t_s: float, meas: Attitude, ref: AttitudeReference) -> Torque:
        """Compute the torque command (N m) from the attitude measured at time ``t_s`` (s)."""

    def applied(self, torque: Torque, saturated: tuple[bool, bool, bool]) -> None:
        """Tell the controller what the mixer actually applied after saturation.

        Called after every ``update``. On a saturated axis the controller must not wind up: the AISMC
        resets its integrated torque to the applied value and freezes adaptation, the PID undoes the
        last integral increment.
        """

    def telemetry(self) -> dict[str, float]:
        """Named internal states for logging (adaptive estimates, integrals, sliding variables)."""
