"""Conversions between the project's internal values and MAVLink fields: the only place they happen.

Internal conventions: FRD body, NED world, Z-Y-X Euler angles in rad, rates in rad/s, time in s (float),
rotor speeds in rpm in the rotor order of eq. (2) (1 front-right, 2 rear-left, 3 front-left, 4 rear-right).

On the wire (MAVLink 2, common dialect):

* ATTITUDE: ``time_boot_ms`` = simulated time in whole milliseconds; angles and rates as float32;
  yaw wrapped to (-pi, pi].
* ATTITUDE_QUATERNION: ``q`` scalar first (w, x, y, z), rotating NED into FRD, float32.
* SET_ACTUATOR_CONTROL_TARGET: ``time_usec`` = simulated time of the ATTITUDE sample the command was
  computed from, in microseconds; ``group_mlx`` = actuator group (0 by default); ``controls[0..3]`` = the
  four rotors in eq. (2) order, normalised linearly in speed,
  ``control = (w - rotor_min_rpm) / (rotor_max_rpm - rotor_min_rpm)`` in [0, 1]; ``controls[4..7]`` = 0.

:func:`wire_attitude` and :func:`wire_rotor_rpm` return exactly what the other side decodes, so an
in-process run can reproduce the MAVLink path's float32 rounding bit for bit.
"""

from __future__ import annotations

import math
import struct
from typing import Sequence

from controller.kinematics import wrap_pi
from controller.types import Attitude

_new_tuple = tuple.__new__  # builds a NamedTuple without going through its Python-level __new__
_PI = math.pi

__all__ = [
    "AUTOPILOT_COMPONENT",
    "COMPANION_COMPONENT",
    "DEFAULT_ROTOR_GROUP",
    "f32",
    "sim_time_ms",
    "ms_to_s",
    "usec_to_s",
    "s_to_usec",
    "attitude_fields",
    "attitude_from_fields",
    "wire_attitude",
    "quaternion_wxyz",
    "euler_from_quaternion_wxyz",
    "rpm_to_controls",
    "controls_to_rpm",
    "wire_rotor_rpm",
    "CommandRejected",
]

AUTOPILOT_COMPONENT = 1  # MAV_COMP_ID_AUTOPILOT1: standard clients treat it as the vehicle
COMPANION_COMPONENT = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
DEFAULT_ROTOR_GROUP = 0

_F32 = struct.Struct("<f")
_F32x6 = struct.Struct("<6f")
_F32x8 = struct.Struct("<8f")
_pack6, _unpack6, _pack8, _unpack8 = _F32x6.pack, _F32x6.unpack, _F32x8.pack, _F32x8.unpack


def f32(x: float) -> float:
    """``x`` rounded to float32 and back, as packing it into a MAVLink float field does."""
    return _F32.unpack(_F32.pack(x))[0]


def sim_time_ms(t_s: float) -> int:
    """Simulated time in whole milliseconds (ATTITUDE.time_boot_ms)."""
    return int(round(t_s * 1000.0))


def ms_to_s(ms: int) -> float:
    return ms / 1000.0


def s_to_usec(t_s: float) -> int:
    return int(round(t_s * 1e6))


def usec_to_s(usec: int) -> float:
    return usec / 1e6


def attitude_fields(t_s: float, meas: Attitude) -> tuple[int, float, float, float, float, float, float]:
    """Arguments of ``attitude_encode``: (time_boot_ms, roll, pitch, yaw wrapped, p, q, r)."""
    roll, pitch, yaw, p, q, r = meas
    # wrap_pi returns a yaw already in (-pi, pi] unchanged: skip the call then.
    return (round(t_s * 1000.0), roll, pitch, yaw if -_PI < yaw <= _PI else wrap_pi(yaw), p, q, r)


def attitude_from_fields(time_boot_ms: int, roll: float, pitch: float, yaw: float, p: float, q: float, r: float) -> tuple[float, Attitude]:
    """Decoded ATTITUDE fields -> (sample time s, Attitude)."""
    return ms_to_s(time_boot_ms), Attitude(roll, pitch, yaw, p, q, r)


def wire_attitude(t_s: float, meas: Attitude) -> tuple[float, Attitude]:
    """What a receiver decodes from the ATTITUDE sent for ``(t_s, meas)`` (float32 fields, ms time)."""
    roll, pitch, yaw, p, q, r = meas  # attitude_fields, inlined (once a control step)
    if not -_PI < yaw <= _PI:
        yaw = wrap_pi(yaw)
    return round(t_s * 1000.0) / 1000.0, _new_tuple(Attitude, _unpack6(_pack6(roll, pitch, yaw, p, q, r)))


def quaternion_wxyz(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Z-Y-X Euler angles (rad) -> unit quaternion (w, x, y, z), scalar first, NED to FRD."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_from_quaternion_wxyz(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Quaternion (w, x, y, z), scalar first, NED to FRD -> Z-Y-X Euler angles (roll, pitch, yaw), rad.

    The inverse of :func:`quaternion_wxyz` (SET_ATTITUDE_TARGET.q, ATTITUDE_QUATERNION.q). The quaternion
    is normalised first (float32 fields are not exactly unit); ``q`` and ``-q`` give the same angles.
    Roll and yaw are in (-pi, pi], pitch in [-pi/2, pi/2] (clamped at the gimbal-lock singularity).

    Raises ``ValueError`` for a non-finite or zero quaternion.
    """
    n2 = w * w + x * x + y * y + z * z
    if not (math.isfinite(n2) and n2 > 0.0):
        raise ValueError(f"quaternion (w, x, y, z) must be finite and non-zero, got {(w, x, y, z)!r}")
    inv = 1.0 / math.sqrt(n2)
    w, x, y, z = w * inv, x * inv, y * inv, z * inv
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    sin_pitch = 2.0 * (w * y - z * x)
    pitch = math.asin(1.0 if sin_pitch > 1.0 else -1.0 if sin_pitch < -1.0 else sin_pitch)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def rpm_to_controls(rotor_rpm: Sequence[float], rotor_min_rpm: float, rotor_max_rpm: float) -> list[float]:
    """Four rotor speeds (rpm) -> the eight ``controls`` of SET_ACTUATOR_CONTROL_TARGET."""
    span = rotor_max_rpm - rotor_min_rpm
    out = [(w - rotor_min_rpm) / span for w in rotor_rpm]
    return out + [0.0] * (8 - len(out))


class CommandRejected(ValueError):
    """A rotor command that must not be applied; ``reason`` is a short counter key."""

    def __init__(self, reason: str, detail: str):
        self.reason = reason
        super().__init__(f"{reason}: {detail}")


def controls_to_rpm(controls: Sequence[float], rotor_min_rpm: float, rotor_max_rpm: float) -> tuple[float, float, float, float]:
    """``controls[0..3]`` -> rotor speeds (rpm). Raises :class:`CommandRejected` for NaN/inf or outside [0, 1]."""
    if len(controls) >= 4:
        c0, c1, c2, c3 = controls[0], controls[1], controls[2], controls[3]
        if 0.0 <= c0 <= 1.0 and 0.0 <= c1 <= 1.0 and 0.0 <= c2 <= 1.0 and 0.0 <= c3 <= 1.0:  # NaN fails too
            span = rotor_max_rpm - rotor_min_rpm
            return rotor_min_rpm + c0 * span, rotor_min_rpm + c1 * span, rotor_min_rpm + c2 * span, rotor_min_rpm + c3 * span
    c = controls[:4]
    for i, v in enumerate(c):
        if not math.isfinite(v):
            raise CommandRejected("non_finite", f"controls[{i}] = {v!r}")
        if v < 0.0 or v > 1.0:
            raise CommandRejected("out_of_range", f"controls[{i}] = {v!r}, expected [0, 1]")
    span = rotor_max_rpm - rotor_min_rpm
    return (
        rotor_min_rpm + c[0] * span,
        rotor_min_rpm + c[1] * span,
        rotor_min_rpm + c[2] * span,
        rotor_min_rpm + c[3] * span,
    )


def wire_controls(rotor_rpm: Sequence[float], rotor_min_rpm: float, rotor_max_rpm: float) -> tuple[float, ...]:
    """The eight ``controls`` of SET_ACTUATOR_CONTROL_TARGET for ``rotor_rpm`` as the receiver decodes them
    (float32)."""
    if len(rotor_rpm) == 4:  # rpm_to_controls, inlined (once a control step)
        w1, w2, w3, w4 = rotor_rpm
        span = rotor_max_rpm - rotor_min_rpm
        return _unpack8(_pack8((w1 - rotor_min_rpm) / span, (w2 - rotor_min_rpm) / span, (w3 - rotor_min_rpm) / span,
                               (w4 - rotor_min_rpm) / span, 0.0, 0.0, 0.0, 0.0))
    return _unpack8(_pack8(*rpm_to_controls(rotor_rpm, rotor_min_rpm, rotor_max_rpm)))


def wire_rotor_rpm(rotor_rpm: Sequence[float], rotor_min_rpm: float, rotor_max_rpm: float) -> tuple[float, float, float, float]:
    """What the vehicle applies for ``rotor_rpm`` sent as float32 controls."""
    return controls_to_rpm(wire_controls(rotor_rpm, rotor_min_rpm, rotor_max_rpm), rotor_min_rpm, rotor_max_rpm)


def answer_usec(t_s: float) -> int:
    """The ``time_usec`` of a command answering the ATTITUDE sent at sim time ``t_s``: its ms, in us."""
    return s_to_usec(ms_to_s(sim_time_ms(t_s)))


def sample_of(usec: int, newest_k: int, rate_hz: float) -> int:
    """Index ``j <= newest_k`` of the sample (``t_j = j * (1 / rate_hz)``) whose ATTITUDE a command's
    ``time_usec`` answers; -1 if it answers none of them."""
    j = round(usec * 1e-6 * rate_hz)
    # answer_usec(t_j), inlined, with t_j = j * (1 / rate_hz) as the loops compute it
    if 0 <= j <= newest_k and round(round(j * (1.0 / rate_hz) * 1000.0) / 1000.0 * 1e6) == usec:
        return j
    return -1
