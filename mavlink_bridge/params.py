"""The MAVLink parameter protocol for one component: decoded messages in, PARAM_VALUE replies out.

Contract (https://mavlink.io/en/services/parameter.html), no sockets and no clock:

* ``PARAM_REQUEST_LIST`` addressed to our system (or to every system, 0) and to our component (or to
  every component, 0; the same for every request below): one
  PARAM_VALUE per parameter, in index order, each with ``param_count`` and ``param_index``.
* ``PARAM_REQUEST_READ``: by ``param_index`` (0..count-1), or by ``param_id`` when the index is -1; an
  unknown name or index gets no reply (as PX4 and ArduPilot do).
* ``PARAM_SET``: queued, and applied at the owner's next sample boundary by :meth:`ParamTable.commit`,
  which calls the parameter's ``apply`` callback (it may refuse with ValueError) and answers with a
  PARAM_VALUE carrying the value now in effect: the new one, or the old one if it was refused.
  An unknown name gets no reply.

Names are at most 16 characters (``param_id`` is ``char[16]``, not NUL-terminated at full length);
every value is a float, ``MAV_PARAM_TYPE_REAL32``. Replies are pymavlink message objects for the owner
to send (and to route: they are broadcast, no target).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

from pymavlink.dialects.v20 import common as _ml  # the dialect every Endpoint speaks (MAVLink 2, common)

__all__ = ["Param", "ParamTable", "ParamChange", "PARAM_ID_LEN", "MAV_PARAM_TYPE_REAL32"]

PARAM_ID_LEN = 16
MAV_PARAM_TYPE_REAL32 = _ml.MAV_PARAM_TYPE_REAL32
_MSG_REQUEST_LIST = _ml.MAVLINK_MSG_ID_PARAM_REQUEST_LIST
_MSG_REQUEST_READ = _ml.MAVLINK_MSG_ID_PARAM_REQUEST_READ
_MSG_SET = _ml.MAVLINK_MSG_ID_PARAM_SET
MESSAGE_IDS = frozenset({_MSG_REQUEST_LIST, _MSG_REQUEST_READ, _MSG_SET})


@dataclass
class Param:
    """One parameter. ``apply(value) -> value in effect`` changes what it controls (ValueError: refused)."""

    name: str
    value: float
    apply: Callable[[float], float] | None = None  # None: read-only (a PARAM_SET is answered with the value)
    doc: str = ""

    def __post_init__(self) -> None:
        if not (0 < len(self.name) <= PARAM_ID_LEN) or not self.name.isascii():
            raise ValueError(f"parameter name {self.name!r}: expected 1..{PARAM_ID_LEN} ASCII characters")


@dataclass
class ParamChange:
    """What one committed PARAM_SET did (an event for the logs)."""

    name: str
    requested: float
    old: float
    new: float
    by: tuple[int, int]  # the (system, component) that sent the PARAM_SET
    error: str | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"param": self.name, "requested": self.requested, "old": self.old, "new": self.new,
                "by": f"{self.by[0]}:{self.by[1]}", "accepted": self.error is None, "error": self.error}


@dataclass
class ParamTable:
    """The parameters of one component, in a fixed order (their indices)."""

    params: Sequence[Param]
    system_id: int
    component_id: int
    pending: list[tuple[str, float, tuple[int, int]]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.params = list(self.params)
        self._index = {p.name: i for i, p in enumerate(self.params)}
        if len(self._index) != len(self.params):
            raise ValueError("parameter names must be unique")

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def value(self, name: str) -> float:
        return self.params[self._index[name]].value

    def values(self) -> dict[str, float]:
        return {p.name: p.value for p in self.params}

    def _for_us(self, msg: Any) -> bool:
        comp, system = msg.target_component, msg.target_system
        return (system == self.system_id or system == 0) and (comp == self.component_id or comp == 0)

    def param_value(self, i: int) -> Any:
        p = self.params[i]
        return _ml.MAVLink_param_value_message(p.name.encode("ascii"), p.value, MAV_PARAM_TYPE_REAL32,
                                               len(self.params), i)

    def handle(self, msg: Any) -> list[Any]:
        """The immediate replies to one decoded message (PARAM_SET is queued: no reply until commit)."""
        mid = msg.get_msgId()
        if mid not in MESSAGE_IDS or not self._for_us(msg):
            return []
        if mid == _MSG_REQUEST_LIST:
            return [self.param_value(i) for i in range(len(self.params))]
        name = _param_id(msg.param_id)
        if mid == _MSG_REQUEST_READ:
            i = msg.param_index
            if i == -1:
                i = self._index.get(name, -1)
            return [self.param_value(i)] if 0 <= i < len(self.params) else []
        if name in self._index:  # PARAM_SET
            self.pending.append((name, float(msg.param_value), (msg.get_srcSystem(), msg.get_srcComponent())))
        return []

    def commit(self) -> tuple[list[Any], list[ParamChange]]:
        """Apply the queued PARAM_SETs in arrival order (call at a sample boundary): the PARAM_VALUE
        replies and what each set did."""
        replies, changes = [], []
        for name, requested, by in self.pending:
            i = self._index[name]
            p = self.params[i]
            old = p.value
            error = None
            if p.apply is None:
                error = "read-only"
            elif not math.isfinite(requested):
                error = f"not a finite number: {requested!r}"
            else:
                try:
                    p.value = float(p.apply(requested))
                except ValueError as exc:
                    error = str(exc)
            changes.append(ParamChange(name, requested, old, p.value, by, error))
            replies.append(self.param_value(i))
        self.pending.clear()
        return replies, changes


def _param_id(raw: Any) -> str:
    """``param_id`` as sent (pymavlink gives str or bytes, NUL-padded unless all 16 are used)."""
    if isinstance(raw, (bytes, bytearray)):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0]
