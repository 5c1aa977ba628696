"""What the flight model says about itself to ground stations: HEARTBEAT modes, SYS_STATUS, AUTOPILOT_VERSION.

Pure builders (pymavlink message objects from plain values; no sockets, no clock).

* HEARTBEAT ``base_mode``: ``MAV_MODE_FLAG_SAFETY_ARMED`` while the rotors run (``system_status``
  ACTIVE), else 0; ``custom_mode`` 0 and **no** ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED``: we have no flight
  modes, and a custom-mode flag with mode 0 is ArduCopter's STABILIZE to MAVProxy (it now shows
  ``Mode(0x00000080)``). (DroneKit maps ``custom_mode`` through ArduCopter's table whatever the flags say,
  so it still names it STABILIZE.)
* SYS_STATUS, 1 Hz of sim time: present and enabled = the gyro and the attitude estimate (the sensor
  model publishes attitude and rates) and the motor outputs; the motor outputs are healthy while a fresh
  rotor command is in effect; the health bits of what we do not have are set (nothing of it fails: a
  clear bit makes ground stations raise alarms, MAVProxy says "fence breach" for the geofence's). No battery (voltage UINT16_MAX, current -1, remaining -1, as the spec says
  for unknown). ``errors_comm`` = garbage frames received; ``errors_count1`` = rotor commands refused.
  ``load`` and ``drop_rate_comm`` 0 (not measured).
* AUTOPILOT_VERSION on request: MAVLink 2, float parameters, COMMAND_INT; ``flight_sw_version`` is the
  package version as ``major << 24 | minor << 16 | patch << 8 | 255`` (255: a release).
"""

from __future__ import annotations

import importlib.metadata
from typing import Any

from pymavlink.dialects.v20 import common as _ml  # the dialect every Endpoint speaks (MAVLink 2, common)


__all__ = ["heartbeat_modes", "sys_status_message", "autopilot_version_message", "SENSORS", "CAPABILITIES"]

SENSORS = _ml.MAV_SYS_STATUS_SENSOR_3D_GYRO | _ml.MAV_SYS_STATUS_AHRS | _ml.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
CAPABILITIES = (_ml.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | _ml.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | _ml.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
_UNKNOWN_VOLTAGE = 65535
_ALL_BITS = 0xFFFFFFFF  # health: a sensor we do not have is not failing


def heartbeat_modes(armed: bool) -> tuple[int, int]:
    """(base_mode, custom_mode) of our HEARTBEAT."""
    return (_ml.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0), 0


def sys_status_message(motors_healthy: bool, garbage_frames: int, refused_commands: int) -> Any:
    health = _ALL_BITS if motors_healthy else _ALL_BITS & ~_ml.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    return _ml.MAVLink_sys_status_message(SENSORS, SENSORS, health, 0, _UNKNOWN_VOLTAGE, -1, -1, 0,
                                          min(garbage_frames, 65535), min(refused_commands, 65535), 0, 0, 0)


def _version_word(version: str) -> int:
    parts = [int(p) if p.isdigit() else 0 for p in (version.split(".") + ["0", "0"])[:3]]
    return (parts[0] & 255) << 24 | (parts[1] & 255) << 16 | (parts[2] & 255) << 8 | 255


def autopilot_version_message(version: str, uid: int = 0) -> Any:
    return _ml.MAVLink_autopilot_version_message(CAPABILITIES, _version_word(version), 0, 0, 0, [0] * 8, [0] * 8,
                                                 [0] * 8, 0, 0, uid)


def package_version() -> str:
    """The installed aismc-sitl version ("0.0.0" when run from a source tree without metadata)."""
    try:
        return importlib.metadata.version("aismc-sitl")
    except Exception:  # PackageNotFoundError, or broken metadata
        return "0.0.0"
