"""COMMAND_LONG / COMMAND_INT answered with COMMAND_ACK (mavlink_bridge.commands)."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as ml

from mavlink_bridge.commands import CommandHandler


def wire(msg, src=(255, 190)):
    mav = ml.MAVLink(None, *src)
    return mav.decode(bytearray(msg.pack(mav)))


def long(cmd, p1=0.0, p2=0.0, target=(1, 1)):
    return wire(ml.MAVLink_command_long_message(*target, cmd, 0, p1, p2, 0, 0, 0, 0, 0))


def handler(set_interval=None):
    version = ml.MAVLink_autopilot_version_message(2, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)
    return CommandHandler(1, 1, {ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION: lambda: version}, set_interval)


def test_request_message_is_accepted_and_followed_by_the_message():
    h = handler()
    ack, msg = h.handle(long(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    assert (ack.command, ack.result, ack.target_system, ack.target_component) == (
        ml.MAV_CMD_REQUEST_MESSAGE, ml.MAV_RESULT_ACCEPTED, 255, 190)
    assert msg.get_type() == "AUTOPILOT_VERSION"
    # DroneKit's older request, broadcast to system 0
    ack, msg = h.handle(long(ml.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1, target=(0, 0)))
    assert ack.result == ml.MAV_RESULT_ACCEPTED and msg.get_type() == "AUTOPILOT_VERSION"


def test_request_for_a_message_we_cannot_build_is_denied():
    (ack,) = handler().handle(long(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_HOME_POSITION))
    assert ack.result == ml.MAV_RESULT_DENIED


def test_set_message_interval_follows_the_clock_callback():
    asked = []
    h = handler(lambda msg_id, interval_us: asked.append((msg_id, interval_us)) or msg_id == 350)
    assert h.handle(long(ml.MAV_CMD_SET_MESSAGE_INTERVAL, 350, 200000))[0].result == ml.MAV_RESULT_ACCEPTED
    assert h.handle(long(ml.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 1000))[0].result == ml.MAV_RESULT_DENIED
    assert asked == [(350, 200000.0), (30, 1000.0)]
    assert handler().handle(long(ml.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 1000))[0].result == ml.MAV_RESULT_DENIED


def test_everything_else_is_unsupported_and_command_int_is_answered_too():
    h = handler()
    assert h.handle(long(ml.MAV_CMD_GET_HOME_POSITION))[0].result == ml.MAV_RESULT_UNSUPPORTED
    cmd_int = wire(ml.MAVLink_command_int_message(1, 1, 0, ml.MAV_CMD_DO_SET_MODE, 0, 0, 1, 0, 0, 0, 0, 0, 0))
    assert h.handle(cmd_int)[0].result == ml.MAV_RESULT_UNSUPPORTED
    assert h.summary()["unsupported"] == 2


def test_commands_for_another_component_get_no_reply():
    assert handler().handle(long(ml.MAV_CMD_GET_HOME_POSITION, target=(1, 191))) == []
    assert handler().handle(wire(ml.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))) == []


def test_fixed_intervals_accept_what_the_clock_already_does_and_deny_the_rest():
    from mavlink_bridge.commands import FixedIntervals

    h = handler(FixedIntervals({ml.MAVLINK_MSG_ID_ATTITUDE: 10_000.0}))
    for interval, result in ((10_000, ml.MAV_RESULT_ACCEPTED), (0, ml.MAV_RESULT_ACCEPTED),
                             (5_000, ml.MAV_RESULT_DENIED), (-1, ml.MAV_RESULT_DENIED)):
        assert h.handle(long(ml.MAV_CMD_SET_MESSAGE_INTERVAL, ml.MAVLINK_MSG_ID_ATTITUDE, interval))[0].result == result
    assert h.handle(long(ml.MAV_CMD_SET_MESSAGE_INTERVAL, ml.MAVLINK_MSG_ID_GPS_RAW_INT, 0))[0].result == ml.MAV_RESULT_DENIED
