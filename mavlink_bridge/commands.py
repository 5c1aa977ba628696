"""The MAVLink command protocol for one component: COMMAND_LONG / COMMAND_INT in, COMMAND_ACK out.

Contract (https://mavlink.io/en/services/command.html), no sockets and no clock. A command addressed to
our system (or every system, 0: DroneKit sends its requests so) and to our component (or every
component, 0) is answered with one COMMAND_ACK
(``target_system``/``target_component`` = the sender):

* ``MAV_CMD_REQUEST_MESSAGE`` (512, ``param1`` = message id) and the older
  ``MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES`` (520, which DroneKit sends): ACCEPTED, followed by the
  message, if the component can build it (``messages``); DENIED otherwise.
* ``MAV_CMD_SET_MESSAGE_INTERVAL`` (511, ``param1`` = id, ``param2`` = interval in us, 0 = default,
  -1 = off): ACCEPTED if the component's ``set_interval(id, interval_us)`` callback returns True (its
  clock allows it), DENIED if it returns False; a component without the callback does the same as one
  that refuses every change except asking for what it already does.
* every other command: UNSUPPORTED.

A command for another component is none of our business (the router forwards it); nothing is replied.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

from pymavlink.dialects.v20 import common as _ml  # the dialect every Endpoint speaks (MAVLink 2, common)


__all__ = ["CommandHandler", "FixedIntervals", "REQUEST_MESSAGE", "SET_MESSAGE_INTERVAL",
           "REQUEST_AUTOPILOT_CAPABILITIES"]

REQUEST_MESSAGE = _ml.MAV_CMD_REQUEST_MESSAGE
SET_MESSAGE_INTERVAL = _ml.MAV_CMD_SET_MESSAGE_INTERVAL
REQUEST_AUTOPILOT_CAPABILITIES = _ml.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
_MSG_COMMAND_LONG = _ml.MAVLINK_MSG_ID_COMMAND_LONG
_MSG_COMMAND_INT = _ml.MAVLINK_MSG_ID_COMMAND_INT
_MSG_AUTOPILOT_VERSION = _ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION
MESSAGE_IDS = frozenset({_MSG_COMMAND_LONG, _MSG_COMMAND_INT})


class CommandHandler:
    """Answers the commands of one component.

    ``messages``: message id -> a function building that message now (for REQUEST_MESSAGE).
    ``set_interval``: ``(message id, interval_us) -> bool``, or None. ``counts`` holds how many of each
    result were sent, by name (``accepted``, ``denied``, ``unsupported``), for the summary.
    """

    def __init__(self, system_id: int, component_id: int, messages: Mapping[int, Callable[[], Any]],
                 set_interval: Callable[[int, float], bool] | None = None):
        self.system_id = system_id
        self.component_id = component_id
        self.messages = dict(messages)
        self.set_interval = set_interval
        self.counts = {"accepted": 0, "denied": 0, "unsupported": 0}
        self.by_command: dict[int, int] = {}

    def handle(self, msg: Any) -> list[Any]:
        """The replies to one decoded message: [COMMAND_ACK, and the requested message if any]; [] if the
        message is not a command for us."""
        if msg.get_msgId() not in MESSAGE_IDS:
            return []
        comp, system = msg.target_component, msg.target_system
        if (system != self.system_id and system != 0) or (comp != self.component_id and comp != 0):
            return []
        cmd = msg.command
        self.by_command[cmd] = self.by_command.get(cmd, 0) + 1
        extra: list[Any] = []
        if cmd == REQUEST_MESSAGE or cmd == REQUEST_AUTOPILOT_CAPABILITIES:
            msg_id = _AUTOPILOT_VERSION_ID if cmd == REQUEST_AUTOPILOT_CAPABILITIES else _as_id(msg.param1)
            build = self.messages.get(msg_id)
            if build is None:
                result = _ml.MAV_RESULT_DENIED
            else:
                result = _ml.MAV_RESULT_ACCEPTED
                extra.append(build())
        elif cmd == SET_MESSAGE_INTERVAL:
            ok = self.set_interval is not None and self.set_interval(_as_id(msg.param1), float(msg.param2))
            result = _ml.MAV_RESULT_ACCEPTED if ok else _ml.MAV_RESULT_DENIED
        else:
            result = _ml.MAV_RESULT_UNSUPPORTED
        self.counts[_RESULT_NAMES[result]] += 1
        ack = _ml.MAVLink_command_ack_message(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        return [ack, *extra]

    def summary(self) -> dict[str, Any]:
        return {**self.counts, "by_command": {str(k): v for k, v in sorted(self.by_command.items())}}


class FixedIntervals:
    """A ``set_interval`` for a component whose clock fixes its message rates (the flight model: ATTITUDE
    is the step, HEARTBEAT, SYSTEM_TIME and SYS_STATUS 1 Hz of sim time): asking for the interval a message
    already has, or for the default (0), is accepted; any other interval, or a message not listed, is
    denied. ``intervals_us``: message id -> its interval, us."""

    def __init__(self, intervals_us: Mapping[int, float]):
        self.intervals_us = dict(intervals_us)

    def __call__(self, msg_id: int, interval_us: float) -> bool:
        have = self.intervals_us.get(msg_id)
        return have is not None and (interval_us == 0 or abs(interval_us - have) < 1.0)


_AUTOPILOT_VERSION_ID = _MSG_AUTOPILOT_VERSION
_RESULT_NAMES = {_ml.MAV_RESULT_ACCEPTED: "accepted", _ml.MAV_RESULT_DENIED: "denied",
                 _ml.MAV_RESULT_UNSUPPORTED: "unsupported"}


def _as_id(param: float) -> int:
    """A message id carried in a float parameter (-1 if it is not a whole number >= 0)."""
    return int(param) if param == param and param >= 0 and float(param).is_integer() else -1
