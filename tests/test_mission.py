"""The mission protocol answered as a vehicle with no mission (mavlink_bridge.mission)."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as ml

from mavlink_bridge.mission import mission_reply


def test_mission_downloads_get_an_empty_mission_and_uploads_are_refused():
    mav = ml.MAVLink(None, 255, 190)

    def wire(msg):
        return mav.decode(bytearray(msg.pack(mav)))

    count = mission_reply(wire(ml.MAVLink_mission_request_list_message(1, 0, ml.MAV_MISSION_TYPE_FENCE)), 1, 1)
    assert (count.count, count.mission_type, count.target_system, count.target_component) == (
        0, ml.MAV_MISSION_TYPE_FENCE, 255, 190)
    ack = mission_reply(wire(ml.MAVLink_mission_count_message(1, 1, 3, 0)), 1, 1)
    assert ack.type == ml.MAV_MISSION_UNSUPPORTED
    assert mission_reply(wire(ml.MAVLink_mission_request_list_message(1, 191, 0)), 1, 1) is None
