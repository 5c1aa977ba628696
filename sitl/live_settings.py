"""The flight model's settings that may change while it runs, published as MAVLink parameters.

A ground station reads them with the parameter protocol and may set them (MAVProxy ``param set
SIM_STALE_TMO 0.2``); the flight model applies a set at its next step boundary. Every value is a float
(``MAV_PARAM_TYPE_REAL32``); names follow the 16-character MAVLink limit.

==================  =========================================================  ===============
parameter           meaning                                                    set at run time
==================  =========================================================  ===============
SIM_STALE_POLICY    what the rotors do without a fresh command: 0 hold,        yes
                    1 hover, 2 cut (``--stale-policy``)
SIM_STALE_TMO       sim s without a fresh command before the policy acts       yes, >= 0
SIM_MAX_CMD_AGE     sim s: refuse a command answering an older sample          yes, > 0 (inf: no limit)
SIM_HOVER_DECAY     s, time constant of the ``hover`` policy's decay           yes, >= 0
SIM_RATE_HZ         the step and ATTITUDE rate                                 no
SIM_LOCKSTEP_TMO    wall s a lockstep step waits for its command               no
==================  =========================================================  ===============
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from mavlink_bridge.params import Param

from .core import STALE_POLICIES, CommandPolicy

__all__ = ["LiveSettings", "POLICY_CODES"]

POLICY_CODES = STALE_POLICIES  # SIM_STALE_POLICY value -> stale policy name (0 hold, 1 hover, 2 cut)


@dataclass
class LiveSettings:
    """The current values (SI units); :meth:`params` exposes them, each set re-validated here."""

    stale_policy: str
    stale_timeout_s: float
    max_command_age_s: float
    hover_decay_s: float
    rate_hz: float
    lockstep_timeout_s: float

    def params(self, on_change: Callable[[], None] = lambda: None) -> list[Param]:
        """The parameter list; ``on_change()`` is called after every accepted set."""

        def setter(attr: str, check: Callable[[float], object]) -> Callable[[float], float]:
            def apply(value: float) -> float:
                new = check(value)
                setattr(self, attr, new)
                on_change()
                return value

            return apply

        def policy(value: float) -> str:
            if value not in (0.0, 1.0, 2.0):
                raise ValueError(f"SIM_STALE_POLICY: expected 0 (hold), 1 (hover) or 2 (cut), got {value!r}")
            return POLICY_CODES[int(value)]

        def at_least_zero(name: str) -> Callable[[float], float]:
            def check(value: float) -> float:
                if not (math.isfinite(value) and value >= 0.0):
                    raise ValueError(f"{name}: expected a finite number >= 0, got {value!r}")
                return float(value)

            return check

        def positive(value: float) -> float:
            if not value > 0.0:
                raise ValueError(f"SIM_MAX_CMD_AGE: expected a number > 0 (inf: no limit), got {value!r}")
            return float(value)

        return [
            Param("SIM_STALE_POLICY", float(POLICY_CODES.index(self.stale_policy)), setter("stale_policy", policy),
                  "0 hold, 1 hover, 2 cut"),
            Param("SIM_STALE_TMO", self.stale_timeout_s, setter("stale_timeout_s", at_least_zero("SIM_STALE_TMO")),
                  "s of sim time"),
            Param("SIM_MAX_CMD_AGE", self.max_command_age_s, setter("max_command_age_s", positive), "s of sim time"),
            Param("SIM_HOVER_DECAY", self.hover_decay_s, setter("hover_decay_s", at_least_zero("SIM_HOVER_DECAY")),
                  "s"),
            Param("SIM_RATE_HZ", self.rate_hz, None, "Hz, read-only"),
            Param("SIM_LOCKSTEP_TMO", self.lockstep_timeout_s, None, "wall s, read-only"),
        ]

    def policy(self) -> CommandPolicy:
        """The command policy now in effect (:class:`sitl.core.CommandPolicy`)."""
        return CommandPolicy(self.stale_policy, self.stale_timeout_s, self.max_command_age_s, self.hover_decay_s)
