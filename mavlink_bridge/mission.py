"""The mission protocol, answered as a vehicle with no mission, fence or rally points (no sockets).

Why: QGroundControl and MAVProxy download the mission, fence and rally items when they connect
(https://mavlink.io/en/services/mission.html) and retry while nothing answers. Our vehicle flies an
attitude reference, never waypoints, so every MISSION_REQUEST_LIST addressed to us is answered with
MISSION_COUNT 0 of the same ``mission_type``, which ends the download at once. Uploads
(MISSION_COUNT from a client) are refused with MISSION_ACK ``MAV_MISSION_UNSUPPORTED``.
"""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import common as _ml

__all__ = ["mission_reply", "MESSAGE_IDS"]

MESSAGE_IDS = frozenset({_ml.MAVLINK_MSG_ID_MISSION_REQUEST_LIST, _ml.MAVLINK_MSG_ID_MISSION_COUNT})


def mission_reply(msg: Any, system_id: int, component_id: int) -> Any | None:
    """The reply to a mission message addressed to us; None for anything else."""
    mid = msg.get_msgId()
    if mid not in MESSAGE_IDS:
        return None
    comp, system = msg.target_component, msg.target_system
    if (system != system_id and system != 0) or (comp != component_id and comp != 0):
        return None
    src = msg.get_srcSystem(), msg.get_srcComponent()
    mission_type = getattr(msg, "mission_type", 0)
    if mid == _ml.MAVLINK_MSG_ID_MISSION_REQUEST_LIST:
        return _ml.MAVLink_mission_count_message(*src, 0, mission_type)
    return _ml.MAVLink_mission_ack_message(*src, _ml.MAV_MISSION_UNSUPPORTED, mission_type)
