"""MAVLink routing on a link that several components share behind a router (no sockets, no clock).

Why: the flight model has one link. With MAVProxy as the router between it and the companion
(``mavproxy.py --master FLIGHT_MODEL --out COMPANION --out GCS``), everything the flight model sends
reaches every ``--out``, but what an ``--out`` or MAVProxy's own console sends goes only to the master:
MAVProxy does not forward from one ``--out`` to another, nor process what an ``--out`` sends. So a
``param set`` for the companion's gains, a SET_ATTITUDE_TARGET for it, or the companion's PARAM_VALUE
replies and controller telemetry for the ground station would all stop at the flight model.

Rule (MAVLink's routing rules, https://mavlink.io/en/guide/routing.html, applied to the components
seen behind our one link instead of to separate links): a message from source S, a component whose
HEARTBEAT has been heard, is sent back on the link when another such component T (not S, not us) has
been heard there, and the message is

* addressed to T (``target_system``/``target_component``; component 0 = every component of that
  system; system 0 = broadcast), and not to us; or
* broadcast (no target), and S is not a ground station: a companion's HEARTBEAT, PARAM_VALUE and
  telemetry reach the GCS, while a GCS's own broadcasts (its HEARTBEAT) are not echoed back to it.

A message is forwarded as received (its sender's ids, sequence number and signature untouched). With the
companion connected straight to the flight model (the launcher's layout) nobody else is heard on the
link and nothing is forwarded. Only components that send HEARTBEATs are routed (every real one does, at
1 Hz), so a flood of forged ids is not reflected; and the loop's own messages (rotor commands, ATTITUDE)
are never forwarded, so nothing but the vehicle's own samples ever reach the companion.
"""

from __future__ import annotations

from typing import Any

from .commander import MAV_TYPE_GCS

__all__ = ["SharedLinkRouter"]

# the loop's own messages: commands are consumed, and the companion must only ever see our own samples
_NEVER = frozenset({"SET_ACTUATOR_CONTROL_TARGET", "ATTITUDE", "ATTITUDE_QUATERNION", "BAD_DATA"})


class SharedLinkRouter:
    """Decides which received messages the flight model sends back on its link (see the module docstring)."""

    __slots__ = ("own", "types", "forwarded")

    def __init__(self, system_id: int, component_id: int):
        self.own = (system_id, component_id)
        self.types: dict[tuple[int, int], int] = {}  # components whose HEARTBEAT was heard -> MAV_TYPE
        self.forwarded = 0

    def heard(self, system: int, component: int, mav_type: int) -> None:
        """A HEARTBEAT from ``system``/``component``."""
        key = (system, component)
        if key != self.own:
            self.types[key] = mav_type

    def route(self, msg: Any) -> bool:
        """True if ``msg`` should be sent back on the link."""
        h = msg._header
        src = (h.srcSystem, h.srcComponent)
        if src not in self.types or len(self.types) < 2 or msg.get_type() in _NEVER:
            return False
        ts = getattr(msg, "target_system", None)
        if ts is None or ts == 0:
            go = self.types.get(src) != MAV_TYPE_GCS
        else:
            tc = getattr(msg, "target_component", 0)
            if (ts, tc) == self.own:
                return False
            if tc == 0:
                go = any(k != src and k[0] == ts for k in self.types)
            else:
                go = (ts, tc) != src and (ts, tc) in self.types
        if go:
            self.forwarded += 1
        return go
