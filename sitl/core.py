"""The sim-time step semantics every transport shares: command policy, stale states, divergence.

Contract: pure bookkeeping over simulated time, no sockets and no clocks. The step core every transport runs
(:class:`sitl.step_core.StepCore`: the flight-model process and every in-process run) decides
with these objects, per step ``k`` (``t_k = k / rate``):

* which rotor speeds a step applies (:class:`CommandHold`: the newest accepted command while it is
  fresh, else the stale policy; ``WAITING`` at hover speed before the first one);
* whether a command is too old to apply (:func:`too_old`, the command-age limit);
* whether the vehicle left the flight envelope (:func:`within_limits`, the divergence rule).

The stale-state codes and the policy names are defined here once (``stale_state`` column of the logs).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Sequence

__all__ = [
    "ExitStatus",
    "StaleState",
    "STALE_POLICIES",
    "CommandPolicy",
    "CommandHold",
    "too_old",
    "within_limits",
    "divergence_message",
    "AGE_SLACK_S",
]

STALE_POLICIES = ("hold", "hover", "cut")
AGE_SLACK_S = 1e-9  # float slack of the command-age comparison (ages are whole periods)


class ExitStatus(enum.Enum):
    """How a run ended; the value is a sentence for people."""

    COMPLETED = "completed: ran to the end of the scenario"
    DIVERGED = "diverged: |roll| or |pitch| passed the divergence limit, or the state became non-finite"
    CONTROLLER_FAULT = "stopped: the controller returned a non-finite torque"
    STOPPED = "stopped: the run ended early (interrupted, or a process of the MAVLink loop failed)"
    UNCOMMANDED = "uncommanded: the flight model accepted no rotor command (every one refused, or none sent)"


class StaleState(enum.IntEnum):
    """Per-step command state; the value is the ``stale_state`` column code."""

    FRESH = 0
    HOLD = 1
    HOVER = 2
    CUT = 3
    WAITING = 4


_POLICY_STATE = {"hold": StaleState.HOLD, "hover": StaleState.HOVER, "cut": StaleState.CUT}
# The members as module constants for the per-step code: reading ``StaleState.FRESH`` goes through the
# enum class's attribute machinery each time (hundreds of ns on CPython 3.11), a global is a dict read.
_FRESH, _HOLD, _CUT, _WAITING = StaleState.FRESH, StaleState.HOLD, StaleState.CUT, StaleState.WAITING


@dataclass(frozen=True)
class CommandPolicy:
    """What the vehicle does with rotor commands, in sim time; the one definition of these defaults.

    ``stale_timeout_s``: a command stays fresh this long after the step it arrived at; then
    ``stale_policy`` acts (``hold`` the last command, decay to ``hover`` with time constant
    ``hover_decay_s``, or ``cut`` to the minimum speed). ``max_command_age_s``: a command answering a
    sample older than this when it arrives is refused as ``too_old`` (``math.inf``: no limit).
    """

    stale_policy: str = "hover"
    stale_timeout_s: float = 0.1
    max_command_age_s: float = 0.5
    hover_decay_s: float = 0.5

    def check(self) -> None:
        """ValueError naming the first invalid field."""
        if self.stale_policy not in STALE_POLICIES:
            raise ValueError(f"stale_policy: expected one of {', '.join(STALE_POLICIES)}, got {self.stale_policy!r}")
        if not (self.max_command_age_s > 0.0):  # NaN too
            raise ValueError(f"max_command_age_s: expected a number > 0 (inf: no limit), got {self.max_command_age_s!r}")
        for name in ("stale_timeout_s", "hover_decay_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name}: expected a finite number >= 0, got {v!r}")


def too_old(step_t_s: float, sample_t_s: float, max_age_s: float) -> bool:
    """A command answering the sample of ``sample_t_s`` arrives at ``step_t_s``: past the age limit?"""
    return step_t_s - sample_t_s > max_age_s + AGE_SLACK_S


def within_limits(roll: float, pitch: float, yaw: float, p: float, q: float, r: float, limit_rad: float) -> bool:
    """|roll| and |pitch| below ``limit_rad`` and every other state finite: the divergence rule.

    A NaN or infinite roll or pitch fails the comparison; a finite sum means finite terms, and a
    non-finite sum may be an overflow, so then each term is checked.
    """
    return (-limit_rad < roll < limit_rad and -limit_rad < pitch < limit_rad
            and (math.isfinite(yaw + p + q + r)
                 or (math.isfinite(yaw) and math.isfinite(p) and math.isfinite(q) and math.isfinite(r))))


def divergence_message(t_s: float, roll_rad: float, pitch_rad: float) -> str:
    """What a run that left the envelope at sim time ``t_s`` says (the one wording of every loop)."""
    return f"diverged at t={t_s:.3f} s: roll={roll_rad:.3f} rad, pitch={pitch_rad:.3f} rad"


class CommandHold:
    """The rotor speeds each step applies, from the newest accepted command and the stale policy.

    Call :meth:`arrived` at the step a new accepted command takes effect, then :meth:`select` once per
    step; ``state`` is the step's :class:`StaleState` afterwards, and ``state_steps`` counts steps per
    state. Rotor speeds in rpm.
    """

    __slots__ = ("rpm", "arrival_k", "state", "stale_since_s", "state_steps", "_limit", "_policy_state",
                 "_decay_s", "_hover", "_hover4", "_cut4")

    def __init__(self, policy: CommandPolicy, rate_hz: float, hover_rpm: float, min_rpm: float):
        self.rpm: Sequence[float] | None = None  # the newest accepted command
        self.arrival_k = -1  # the step it took effect at
        self.state = StaleState.WAITING
        self.stale_since_s = 0.0
        self.state_steps = [0] * len(StaleState)
        self.set_policy(policy, rate_hz)
        self._hover = hover_rpm
        self._hover4 = (hover_rpm,) * 4
        self._cut4 = (min_rpm,) * 4

    def set_policy(self, policy: CommandPolicy, rate_hz: float) -> None:
        """Use ``policy`` from the next :meth:`select` on (a setting changed at a step boundary); the command
        in effect and the stale state carry over."""
        self._limit = int(math.floor(policy.stale_timeout_s * rate_hz + 1e-9))  # steps a command stays fresh
        self._policy_state = _POLICY_STATE[policy.stale_policy]
        self._decay_s = policy.hover_decay_s

    def arrived(self, k: int, rpm: Sequence[float]) -> None:
        """A new accepted command (rotor speeds, rpm) takes effect at step ``k``."""
        self.rpm = rpm
        self.arrival_k = k

    def take(self, k: int, rpm: Sequence[float]) -> Sequence[float]:
        """:meth:`arrived` then :meth:`select` for step ``k`` in one call (the step loops' common case): a
        command is fresh at the step it takes effect (the fresh window is >= 0 steps), so this is ``rpm``."""
        self.rpm = rpm
        self.arrival_k = k
        self.state = _FRESH
        self.state_steps[_FRESH] += 1
        return rpm

    def select(self, k: int, t_s: float) -> Sequence[float]:
        """Rotor speeds (rpm) for step ``k`` at sim time ``t_s``; updates ``state``."""
        arrival_k = self.arrival_k
        if arrival_k < 0:
            new = _WAITING
            rpm: Sequence[float] = self._hover4
        elif k - arrival_k <= self._limit:
            new = _FRESH
            rpm = self.rpm  # type: ignore[assignment]
        else:
            new = self._policy_state
            if self.state is _FRESH:
                self.stale_since_s = t_s
            if new is _HOLD:
                rpm = self.rpm  # type: ignore[assignment]
            elif new is _CUT:
                rpm = self._cut4
            else:
                c = self.rpm
                hover = self._hover
                f = math.exp(-(t_s - self.stale_since_s) / self._decay_s) if self._decay_s > 0.0 else 0.0
                rpm = (hover + (c[0] - hover) * f, hover + (c[1] - hover) * f,  # type: ignore[index]
                       hover + (c[2] - hover) * f, hover + (c[3] - hover) * f)  # type: ignore[index]
        self.state = new
        self.state_steps[new] += 1
        return rpm
