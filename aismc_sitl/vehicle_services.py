"""What the flight model answers besides the loop (issue 13): its commanders, live settings and client services.

Contract: :class:`VehicleServices` holds who may command (:mod:`mavlink_bridge.commander`), the settings a
ground station may change (:mod:`sitl.live_settings`) and the microservices it asks for
(:mod:`mavlink_bridge.services`: SYS_STATUS and AUTOPILOT_VERSION on request, COMMAND_ACK, parameters,
mission, MAVLink FTP refused, routing behind a router). It sends the replies on the endpoint, never
through the emulated link (not part of the loop), and logs each committed setting as a ``param_set``
event. The flight model (:mod:`aismc_sitl.flight_model`) calls it from its message handler and at step
boundaries.
"""

from __future__ import annotations

from typing import Any, Callable

from mavlink_bridge.commander import CommanderPolicy
from mavlink_bridge.commands import FixedIntervals
from mavlink_bridge.endpoint import Endpoint
from mavlink_bridge.services import ComponentServices
from mavlink_bridge.vehicle_status import autopilot_version_message, package_version, sys_status_message
from sitl.core import CommandPolicy
from sitl.live_settings import LiveSettings

from .flight_logs import Logs

__all__ = ["VehicleServices"]

# Message ids SET_MESSAGE_INTERVAL may ask about: ATTITUDE 30 and ATTITUDE_QUATERNION 31 every step,
# HEARTBEAT 0, SYS_STATUS 1 and SYSTEM_TIME 2 at 1 Hz; on request AUTOPILOT_VERSION 148 and SYS_STATUS 1.
_MSG_AUTOPILOT_VERSION, _MSG_SYS_STATUS = 148, 1


class VehicleServices:
    """The commanders, live settings and client services of one served run (see the module docstring).

    ``sys_status_inputs()`` returns (motors fresh, bad datagrams, refused commands) for SYS_STATUS.
    """

    def __init__(self, endpoint: Endpoint, logs: Logs, system_id: int, component_id: int, rate_hz: float,
                 policy: CommandPolicy, lockstep_timeout_s: float,
                 allow: tuple[tuple[int, int], ...] | None, sys_status_inputs: Callable[[], tuple[bool, int, int]]):
        self.endpoint = endpoint
        self.logs = logs
        self._sys_status_inputs = sys_status_inputs
        self.commander = CommanderPolicy(allow)
        self.live = LiveSettings(policy.stale_policy, policy.stale_timeout_s, policy.max_command_age_s,
                                 policy.hover_decay_s, rate_hz, lockstep_timeout_s)
        step_us = 1e6 / rate_hz
        self.services = ComponentServices(
            system_id, component_id, self.live.params(), route=True, mission=True,
            messages={_MSG_AUTOPILOT_VERSION: lambda: autopilot_version_message(package_version()),
                      _MSG_SYS_STATUS: self.sys_status},
            set_interval=FixedIntervals({30: step_us, 31: step_us, 0: 1e6, _MSG_SYS_STATUS: 1e6, 2: 1e6}),
        )
        self.params = self.services.params  # ``params.pending``: parameter sets wait for the next step boundary

    def heard(self, system: int, component: int, mav_type: int) -> bool:
        """A HEARTBEAT from ``system``/``component``; True if that sender is (now) a commander."""
        self.services.heard(system, component, mav_type)
        return self.commander.heard(system, component, mav_type)

    def serve(self, m: Any) -> None:
        """Answer a client's message (parameters, commands, mission, FTP) and forward what is routed on."""
        handled = self.services.handle(m)
        ep = self.endpoint
        for reply in handled.replies:
            ep.send(reply)
        if handled.forward:
            ep.forward(m)

    def commit(self, t_s: float) -> CommandPolicy:
        """Apply the parameter sets queued since the last step boundary (acknowledged, each logged as a
        ``param_set`` event at ``t_s``); the command policy they give."""
        replies, changes = self.services.commit()
        for reply in replies:
            self.endpoint.send(reply)
        for c in changes:
            self.logs.event(t_s, "param_set", c.as_dict())
        return self.live.policy()

    def sys_status(self) -> Any:
        """SYS_STATUS now (sent at 1 Hz of sim time and on request)."""
        return sys_status_message(*self._sys_status_inputs())

    def summary(self) -> dict[str, Any]:
        """The commanders, who was heard, and the clients' use of the services (vehicle_summary.json)."""
        c = self.commander
        return {
            "commanders": [{"system": a, "component": b} for a, b in sorted(c.commanders)],
            "commanders_from": c.source,
            "heard": {f"{s}:{comp}": t for (s, comp), t in sorted(c.heard_ids.items())},
            "clients": self.services.summary(),
        }
