"""The controller's internal states as MAVLink telemetry any ground station can plot.

What: the controller's ``telemetry()`` values (AISMC: σ, s and Θ̂0..4 per axis; PID: the integrals; SMC:
s) followed by the commanded torque ``u_roll, u_pitch, u_yaw`` (N m), at ``rate_hz`` of **sample** time
(the companion's clock is the vehicle's ``time_boot_ms``), as either

* ``named``: one NAMED_VALUE_FLOAT per value (``time_boot_ms`` = the sample's), names of at most 10
  characters: ``sig_r``, ``s_p``, ``th3_y``, ``u_r`` (r, p, y = roll, pitch, yaw). MAVProxy:
  ``graph NAMED_VALUE_FLOAT[sig_r].value``; QGroundControl's MAVLink Inspector plots each name.
* ``array``: one DEBUG_FLOAT_ARRAY per instant, ``name`` the controller's (``aismc``), ``array_id`` 0,
  ``time_usec`` the sample's, ``data[i]`` the i-th value of :attr:`InternalsStream.keys` (the order is
  also in ``companion_summary.json``, ``internals.keys``). One message instead of 24.

Pure: :meth:`InternalsStream.messages` is given the time and the values and returns the messages to send.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

from pymavlink.dialects.v20 import common as _ml  # the dialect every Endpoint speaks (MAVLink 2, common)


__all__ = ["InternalsStream", "MODES", "short_name"]

MODES = ("named", "array")
_MSG_IDS = {"named": _ml.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, "array": _ml.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY}
_ARRAY_LEN = 58
_WORDS = {"sigma": "sig", "theta": "th", "integral": "int", "roll": "r", "pitch": "p", "yaw": "y"}


def short_name(key: str) -> str:
    """A telemetry key in NAMED_VALUE_FLOAT's 10 characters: ``sigma_roll`` -> ``sig_r``."""
    parts = key.split("_")
    out = []
    for part in parts:
        for word, short in _WORDS.items():
            if part.startswith(word):
                part = short + part[len(word):]
                break
        out.append(part)
    return "_".join(out)[:10]


class InternalsStream:
    """Which values to send, how, and when. ``rate_hz`` 0: off."""

    def __init__(self, controller_name: str, keys: Sequence[str], mode: str = "array", rate_hz: float = 0.0):
        if mode not in MODES:
            raise ValueError(f"internals mode: expected one of {', '.join(MODES)}, got {mode!r}")
        self.name = controller_name.encode("ascii")[:10]
        self.keys = tuple(keys) + ("u_roll", "u_pitch", "u_yaw")
        if len(self.keys) > _ARRAY_LEN:
            raise ValueError(f"internals: {len(self.keys)} values do not fit one DEBUG_FLOAT_ARRAY ({_ARRAY_LEN})")
        self.short = tuple(short_name(k) for k in self.keys)
        if len(set(self.short)) != len(self.short):
            raise ValueError(f"internals: the short names {self.short} are not unique")
        self.mode = mode
        self.rate_hz = 0.0
        self.next_t = math.inf  # sample time at or after which the next instant is sent
        self.sent = 0
        self.set_rate(rate_hz)

    @property
    def msg_id(self) -> int:
        return _MSG_IDS[self.mode]

    def set_rate(self, rate_hz: float, now_s: float | None = None) -> None:
        """Send at ``rate_hz`` of sample time from ``now_s`` on (the next sample when None); 0 stops."""
        if not (math.isfinite(rate_hz) and rate_hz >= 0.0):
            raise ValueError(f"internals rate: expected a finite number >= 0 Hz, got {rate_hz!r}")
        self.rate_hz = float(rate_hz)
        self.next_t = math.inf if rate_hz == 0.0 else (-math.inf if now_s is None else now_s)

    def set_interval_us(self, msg_id: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL for our message: -1 off, 0 default (keep), else 1e6 / interval Hz."""
        if msg_id != self.msg_id:
            return False
        if interval_us == -1:
            self.set_rate(0.0)
        elif interval_us > 0:
            self.set_rate(1e6 / interval_us)
        return interval_us >= -1

    def messages(self, t_s: float, values: Sequence[float]) -> list[Any]:
        """The messages for the instant ``t_s`` (``values`` in :attr:`keys` order); advances the schedule."""
        period = 1.0 / self.rate_hz
        nxt = self.next_t + period
        self.next_t = nxt if nxt > t_s else t_s + period  # no burst after a gap
        self.sent += 1
        if self.mode == "array":
            data = [float(v) for v in values] + [0.0] * (_ARRAY_LEN - len(values))
            return [_ml.MAVLink_debug_float_array_message(int(round(t_s * 1e6)), self.name, 0, data)]
        ms = int(round(t_s * 1000.0))
        return [_ml.MAVLink_named_value_float_message(ms, n.encode("ascii"), float(v)) for n, v in zip(self.short, values)]

    def summary(self) -> dict[str, Any]:
        return {"mode": self.mode, "rate_hz": self.rate_hz, "keys": list(self.keys),
                "names": list(self.short) if self.mode == "named" else None, "instants_sent": self.sent}
