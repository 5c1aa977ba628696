"""The MAVLink services a component offers clients besides its loop: parameters, commands, FTP (a NAK),
the mission protocol (no mission; a vehicle only), routing.

One :class:`ComponentServices` per process (the flight model's component 1, the companion's 191). The
process hands it every received message that is not part of its loop (:meth:`handle`) and sends what it
returns; it commits queued parameter sets at its sample boundaries (:meth:`commit`). No sockets and no
clock: the owner sends, and says when a boundary is.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

from .commands import MESSAGE_IDS as _COMMAND_IDS
from .commands import CommandHandler
from .ftp import MESSAGE_ID as _FTP_ID
from .ftp import ftp_reply
from .mission import MESSAGE_IDS as _MISSION_IDS
from .mission import mission_reply
from .params import MESSAGE_IDS as _PARAM_IDS
from .params import Param, ParamChange, ParamTable
from .routing import SharedLinkRouter

__all__ = ["ComponentServices", "Handled"]


@dataclass
class Handled:
    """What to do with one received message: send ``replies``; send the message on if ``forward``."""

    replies: list[Any] = field(default_factory=list)
    forward: bool = False


class ComponentServices:
    """Parameters (:mod:`.params`), commands (:mod:`.commands`) and, with ``route``, the shared-link
    routing (:mod:`.routing`) of one component."""

    def __init__(self, system_id: int, component_id: int, params: Sequence[Param],
                 messages: Mapping[int, Callable[[], Any]], set_interval: Callable[[int, float], bool] | None = None,
                 route: bool = False, mission: bool = False):
        self.params = ParamTable(params, system_id, component_id)
        self.commands = CommandHandler(system_id, component_id, messages, set_interval)
        self.router = SharedLinkRouter(system_id, component_id) if route else None
        self.mission = mission  # a vehicle: answer the mission protocol (no mission)
        self.changes: list[ParamChange] = []

    def heard(self, system: int, component: int, mav_type: int) -> None:
        """A HEARTBEAT (the router learns who is behind the link)."""
        if self.router is not None:
            self.router.heard(system, component, mav_type)

    def handle(self, msg: Any) -> Handled:
        out = Handled()
        mid = msg.get_msgId()
        if mid in _PARAM_IDS:
            out.replies = self.params.handle(msg)
        elif mid in _COMMAND_IDS:
            out.replies = self.commands.handle(msg)
        elif mid == _FTP_ID:
            reply = ftp_reply(msg, self.params.system_id, self.params.component_id)
            out.replies = [] if reply is None else [reply]
        elif mid in _MISSION_IDS and self.mission:
            reply = mission_reply(msg, self.params.system_id, self.params.component_id)
            out.replies = [] if reply is None else [reply]
        if self.router is not None:
            out.forward = self.router.route(msg)
        return out

    @property
    def pending(self) -> bool:
        return bool(self.params.pending)

    def commit(self) -> tuple[list[Any], list[ParamChange]]:
        """Apply the queued parameter sets now (a sample boundary): the PARAM_VALUE replies, the changes."""
        replies, changes = self.params.commit()
        self.changes.extend(changes)
        return replies, changes

    def summary(self) -> dict[str, Any]:
        return {
            "params": self.params.values(),
            "param_changes": [c.as_dict() for c in self.changes],
            "commands": self.commands.summary(),
            "forwarded": None if self.router is None else self.router.forwarded,
            "heard": None if self.router is None else sorted(f"{s}:{c}" for s, c in self.router.types),
        }
