"""HEARTBEAT modes, SYS_STATUS and AUTOPILOT_VERSION of the flight model (mavlink_bridge.vehicle_status)."""

from __future__ import annotations

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as ml

from mavlink_bridge.vehicle_status import autopilot_version_message, heartbeat_modes, sys_status_message


def test_heartbeat_has_no_custom_mode_flag_so_no_ardupilot_mode_name():
    for armed in (False, True):
        base, custom = heartbeat_modes(armed)
        hb = ml.MAVLink_heartbeat_message(ml.MAV_TYPE_QUADROTOR, ml.MAV_AUTOPILOT_GENERIC, base, custom, 4, 3)
        assert mavutil.mode_string_v10(hb) == f"Mode(0x{base:08x})"
        assert bool(base & ml.MAV_MODE_FLAG_SAFETY_ARMED) is armed


def test_sys_status_health_follows_fresh_commands_and_says_no_battery():
    fresh, stale = sys_status_message(True, 3, 7), sys_status_message(False, 0, 0)
    motors = ml.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    assert fresh.onboard_control_sensors_health & motors and not stale.onboard_control_sensors_health & motors
    assert fresh.onboard_control_sensors_present == stale.onboard_control_sensors_present
    assert fresh.onboard_control_sensors_health & ml.MAV_SYS_STATUS_GEOFENCE  # absent, so not failing
    assert (fresh.voltage_battery, fresh.current_battery, fresh.battery_remaining) == (65535, -1, -1)
    assert (fresh.errors_comm, fresh.errors_count1) == (3, 7)


def test_autopilot_version_says_mavlink2_float_params_and_the_release():
    v = autopilot_version_message("0.1.0")
    assert v.capabilities & ml.MAV_PROTOCOL_CAPABILITY_MAVLINK2 and v.capabilities & ml.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    assert v.flight_sw_version == (0 << 24 | 1 << 16 | 0 << 8 | 255)
