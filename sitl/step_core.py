"""The one sim-time step of every transport: measure, publish through the link, take the command, apply, advance.

Contract: :class:`StepCore` runs the steps ``k = 0 .. n-1`` (``t_k = k / rate``) of a plant and sensor
with no sockets and no wall clock of its own. Per step, in this order:

1. measure the plant (``sensor.measure(plant.state)``);
2. ``source.publish(k, t, meas)`` offers the step's messages to the ``down`` link direction (or sends
   them itself when the link is not emulated, or, in process over an ideal link, answers the sample at
   once through :meth:`StepCore.take_now`) and returns whether its ATTITUDE will be delivered (1.0/0.0);
3. with a link, what ``down`` has due at ``t`` goes to ``source.deliver(k, t, due)`` (the peer: a
   socket, or the companion's control stack, which may offer answers to ``up``);
4. ``clock.obtain(k, t)``: the clock's wait for the command (lockstep, freerun, realtime; in process the
   answer is already there);
5. with a link, each command ``up`` has due at ``t`` goes to ``source.arrived(payload)``, which checks
   what only it knows (the addressing) and calls :meth:`StepCore.accept`: the controls, the
   command-age limit; the newest accepted command drives the rotors under the stale policy
   (:class:`~sitl.core.CommandHold`);
6. ``source.row(t, x, rpm_now, cmd_age_s, state, delivered)`` logs the step;
7. ``plant.advance(period, rpm)``, then the divergence rule (:func:`~sitl.core.within_limits`);
8. ``clock.end_step(k)``: True ends the run (a signal, or a flush and the realtime pacing before it).

A source may raise :class:`StopRun` (a controller fault) to end the run before the step's row. Two
plug-ins make a transport: the command source (in process the control stack, answering each sample at
once over an ideal link or behind the companion's sample policy over an emulated one,
:func:`sitl.runner.run_inprocess`; in the flight-model process the MAVLink endpoint,
:mod:`aismc_sitl.flight_model`) and the clock.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Protocol, Sequence

from mavlink_bridge.link import LinkDirection
from mavlink_bridge.wire import CommandRejected, controls_to_rpm, sample_of, usec_to_s

from .core import CommandHold, CommandPolicy, ExitStatus, StaleState, divergence_message, too_old, within_limits
from .plant import Plant
from .sensors import Sensor

__all__ = ["StepCore", "StopRun", "CommandSource", "Clock", "SimClock"]


class StopRun(Exception):
    """Raised by a command source to end the run now (no row for the step): ``status`` and ``message``."""

    def __init__(self, status: ExitStatus, message: str):
        super().__init__(message)
        self.status = status
        self.message = message


class CommandSource(Protocol):
    """Where the measurement goes and the rotor command comes from (see the module docstring)."""

    def publish(self, k: int, t: float, meas: Any) -> float: ...
    def deliver(self, k: int, t: float, due: list[Any]) -> None: ...
    def arrived(self, payload: Any) -> None: ...
    def row(self, t: float, x: Any, rpm_now: Sequence[float], age_s: float, state: StaleState, delivered: float) -> None: ...


class Clock(Protocol):
    """How the steps are paced: ``obtain(k, t)`` waits for the step's command, ``end_step(k)`` may end the
    run; either may be None (nothing to do at that phase: the core skips it, deciding once per run)."""

    @property
    def obtain(self) -> Callable[[int, float], None] | None: ...
    @property
    def end_step(self) -> Callable[[int], bool] | None: ...


class SimClock:
    """Simulated time only (in process): nothing to wait for; ``progress(fraction)`` about 100 times a run."""

    obtain = None  # the answer is there already

    def __init__(self, n_steps: int, progress: Callable[[float], None] | None = None):
        self._tick = max(1, n_steps // 100)
        self._n = n_steps
        self._progress = progress
        self.end_step = self._report if progress is not None else None

    def _report(self, k: int) -> bool:
        if k % self._tick == 0:
            self._progress(k / self._n)  # type: ignore[misc]  # set when this is bound
        return False


class StepCore:
    """The step loop and the command bookkeeping of one run (see the module docstring).

    ``down`` / ``up``: the link directions emulated in simulated time, or None when the link is not
    emulated (ideal, or a wall-time relay does it). The newest accepted command: ``cmd_rpm``,
    ``cmd_sample`` (the step index of the sample it answers, -1 if not one of ours), ``cmd_sample_t``
    (that sample's sim time, s), ``cmd_time_s`` (its ``time_usec`` in s); ``answer_sample``: the newest
    sample any command answered, accepted or not (a lockstep clock's resume rule).
    """

    __slots__ = ("plant", "sensor", "rate_hz", "period_s", "n_steps", "limit_rad", "rpm_lo", "rpm_hi", "down", "up",
                 "hold", "max_age_s", "k", "steps_done", "status", "message", "accepted", "applied", "cmd_rpm",
                 "cmd_new", "cmd_sample", "cmd_sample_t", "cmd_time_s", "answer_sample")

    def __init__(self, plant: Plant, sensor: Sensor, policy: CommandPolicy, rate_hz: float, n_steps: int,
                 limit_rad: float, hover_rpm: float, rpm_lo: float, rpm_hi: float,
                 down: LinkDirection | None = None, up: LinkDirection | None = None):
        policy.check()
        self.plant, self.sensor = plant, sensor
        self.rate_hz = rate_hz
        self.period_s = 1.0 / rate_hz
        self.n_steps = n_steps
        self.limit_rad = limit_rad
        self.rpm_lo, self.rpm_hi = rpm_lo, rpm_hi
        self.down, self.up = down, up
        self.hold = CommandHold(policy, rate_hz, hover_rpm, rpm_lo)
        self.max_age_s = policy.max_command_age_s
        self.k = 0  # the step in progress (after the run: the number of steps done)
        self.steps_done = 0
        self.status = ExitStatus.COMPLETED
        self.message = ""
        self.accepted = 0
        self.applied = 0
        self.cmd_rpm: Sequence[float] | None = None
        self.cmd_new = False  # an accepted command arrived since the last step chose its rotor speeds
        self.cmd_sample = -1
        self.cmd_sample_t = math.nan
        self.cmd_time_s = math.nan
        self.answer_sample = -1

    def set_policy(self, policy: CommandPolicy) -> None:
        """Use ``policy`` (stale policy, command-age limit) from this step on (a change at a step boundary)."""
        self.hold.set_policy(policy, self.rate_hz)
        self.max_age_s = policy.max_command_age_s

    def accept(self, usec: int, controls: Sequence[float], current: bool) -> tuple[str, str] | None:
        """Validate a rotor command reaching the vehicle now: its controls (normalised, [0, 1]) and, unless
        ``current`` (it answers this step's own sample), the command-age limit. Accepted: it becomes the
        newest command and None is returned; refused: (reason, detail), nothing changes but
        ``answer_sample``. ``usec``: the ``time_usec`` of the sample it answers."""
        try:
            rpm = controls_to_rpm(controls, self.rpm_lo, self.rpm_hi)
        except CommandRejected as exc:
            return exc.reason, str(exc)
        k = self.k
        j = k if current else sample_of(usec, k, self.rate_hz)
        if j > self.answer_sample:
            self.answer_sample = j
        period = self.period_s
        sample_t = j * period if j >= 0 else usec_to_s(usec)
        if not current and too_old(k * period, sample_t, self.max_age_s):
            return "too_old", (f"answers the sample of t={sample_t:.6f} s at t={k * period:.6f} s "
                               f"(max_command_age_s {self.max_age_s:g})")
        self.accepted += 1
        self.cmd_rpm = rpm
        self.cmd_new = True
        self.cmd_sample = j
        self.cmd_sample_t = sample_t
        self.cmd_time_s = usec_to_s(usec)
        return None

    def take_now(self, t: float, rpm: Sequence[float]) -> None:
        """A rotor command (rpm) answering this step's own sample at sim time ``t`` with no wire and no link
        in between (in process, ideal link): it becomes the newest command, fresh by construction (no
        controls to validate, age 0)."""
        self.accepted += 1
        self.cmd_rpm = rpm
        self.cmd_new = True
        self.cmd_sample = self.answer_sample = self.k
        self.cmd_sample_t = self.cmd_time_s = t

    def run(self, source: CommandSource, clock: Clock) -> None:
        """Run the steps (module docstring); the outcome is ``status``, ``message``, ``steps_done``.

        ``source.transition(t, old, new, arrival_k)`` (optional) is told of each change of stale state,
        ``source.diverged(t_end, x)`` (optional) of a divergence."""
        plant = self.plant
        measure = self.sensor.measure
        advance = plant.advance
        publish, deliver, arrived, row = source.publish, source.deliver, source.arrived, source.row
        transition = getattr(source, "transition", None)
        obtain, end_step = clock.obtain, clock.end_step
        down_pop = self.down.pop_due if self.down is not None else None
        up_pop = self.up.pop_due if self.up is not None else None
        hold = self.hold
        select, take = hold.select, hold.take
        period = self.period_s
        limit = self.limit_rad
        x = plant.state  # then the state read for the divergence check of the step before
        try:
            for k in range(self.n_steps):
                t = k * period
                self.k = k
                rpm_now = plant.rotor_rpm
                meas = measure(x)
                delivered = publish(k, t, meas)
                if down_pop is not None:
                    due = down_pop(t)
                    if due:
                        deliver(k, t, due)
                if obtain is not None:
                    obtain(k, t)
                if up_pop is not None:
                    for payload in up_pop(t):
                        arrived(payload)
                state = hold.state
                if self.cmd_new:
                    self.cmd_new = False
                    self.applied += 1
                    rpm = take(k, self.cmd_rpm)  # type: ignore[arg-type]  # set with cmd_new; fresh at this step
                else:
                    rpm = select(k, t)
                new_state = hold.state
                if new_state is not state and transition is not None:
                    transition(t, state, new_state, hold.arrival_k)
                j = self.cmd_sample  # age: a whole number of periods when the command answers one of our samples
                row(t, x, rpm_now, (k - j) * period if j >= 0 else t - self.cmd_sample_t, new_state, delivered)
                advance(period, rpm)
                self.steps_done = k + 1
                x = plant.state
                if not within_limits(*x, limit):
                    self.status = ExitStatus.DIVERGED
                    t_end = (k + 1) * period
                    self.message = divergence_message(t_end, x.roll, x.pitch)
                    on_diverged = getattr(source, "diverged", None)
                    if on_diverged is not None:
                        on_diverged(t_end, x)
                    break
                if end_step is not None and end_step(k):
                    break
        except StopRun as exc:
            self.status, self.message = exc.status, exc.message
        self.k = self.steps_done
