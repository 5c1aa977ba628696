"""The flight model's clocks: how the wall clock paces the shared sim-time step (:mod:`sitl.step_core`).

Contract: each clock is the ``clock`` plug-in of :class:`sitl.step_core.StepCore` for the flight-model
process (:mod:`aismc_sitl.flight_model`, whose server it reads and whose endpoint it polls).
``obtain(k, t)`` takes the messages that have arrived before the step's command is chosen;
``end_step(k)`` flushes the logs every ``flush_interval_s`` of wall time and ends the run on a signal.

* :class:`Freerun`: one poll per step, no waiting, no pacing.
* :class:`Realtime`: one poll per step; step ``k + 1`` is released at wall ``t0 + (k + 1) * period / speedup``
  (sleeping in ``Endpoint.wait``, handling messages meanwhile); a late step runs at once and a release
  more than one period late is an overrun.
* :class:`Lockstep`: waits for the command answering the sample the peer was sent, up to the lockstep
  timeout; then free-runs until the peer answers again (the missing-command rule, ``docs/flight-model.md``).
"""

from __future__ import annotations

import os
import time
from typing import Any

__all__ = ["Freerun", "Realtime", "Lockstep", "MAX_WAIT_SLICE_S", "POLL_BURST"]

MAX_WAIT_SLICE_S = 0.1  # longest single block, so a signal or a due heartbeat is handled promptly
# Most datagrams read in one go: a sender that keeps the socket full (a flood) must not hold a wait inside
# one read forever, past its heartbeats, its deadline and the peer it is waiting for.
POLL_BURST = 256
_MAV_STATE_ACTIVE = 4


class Freerun:
    """No waiting and no pacing: one non-blocking poll per step."""

    def __init__(self, server: Any, flush_interval_s: float):
        self.s = server
        self._handle = server._handle
        self._poll = server.endpoint.poll
        self._flush_interval_s = flush_interval_s
        self._next_flush = time.monotonic() + flush_interval_s

    def obtain(self, k: int, t: float) -> None:
        self._handle(self._poll())

    def end_step(self, k: int) -> bool:
        now = time.monotonic()
        if now >= self._next_flush:
            self._next_flush = now + self._flush_interval_s
            self.s._flush(running=True)
        return self.s.signal is not None


class Realtime(Freerun):
    """Freerun's poll, and each step released at its wall time ``t0 + t_k / speedup``."""

    def __init__(self, server: Any, flush_interval_s: float, t0: float, pace_s: float):
        super().__init__(server, flush_interval_s)
        self._t0, self._pace_s = t0, pace_s

    def end_step(self, k: int) -> bool:
        if super().end_step(k):
            return True
        s = self.s
        ep = s.endpoint
        release = self._t0 + (k + 1) * self._pace_s
        while True:
            now = time.monotonic()
            left = release - now
            if left <= 0.0:
                s.lateness_s.append(-left)
                if -left > self._pace_s:
                    s.overruns += 1
                return False
            if now >= s._hb_wall_next:
                s._heartbeat(_MAV_STATE_ACTIVE)
            if ep.wait(min(left, MAX_WAIT_SLICE_S)):
                self._handle(ep.poll(True, POLL_BURST))
            if s.signal is not None:
                return True


class Lockstep(Freerun):
    """Wait for the answer to the sample the peer was sent (``server.want``: its ms, -1 for none this
    step); on a timeout free-run until a commander answers a sample sent since (then wait again)."""

    def __init__(self, server: Any, flush_interval_s: float, timeout_s: float):
        super().__init__(server, flush_interval_s)
        self._timeout_s = timeout_s
        self._link = server.down is not None
        self._yield = getattr(os, "sched_yield", lambda: None)
        self.free = False  # after a timeout, until the peer answers again
        self.timeout_k = 0  # the sample whose wait timed out

    def obtain(self, k: int, t: float) -> None:
        s = self.s
        handle, poll = self._handle, self._poll
        want = s.want
        s.want_usec = want * 1000  # == answer_usec(t): the ATTITUDE's ms, echoed in us
        s.matched = False
        period = s.period_s
        if self.free:
            self._yield()  # a peer pinned to this core gets to answer (else it waits for our time slice)
            handle(poll())
            if self._link:  # a command reached the socket since the step before, for a sample since the timeout
                resumed = s.rx_new and s._sample_of(s.rx_usec) >= self.timeout_k
            else:  # issue 13: any commander answer since, even one refused as too old
                resumed = s.core.answer_sample >= self.timeout_k
            if resumed:
                self.free = False
                s.lockstep_resumes += 1
                answered_k = s._sample_of(s.rx_usec) if self._link else s.core.answer_sample
                s.logs.event(t, "lockstep_resumed", {"answered_t_s": answered_k * period})
            else:
                s.free_steps += 1
        if want < 0:
            if not self.free:
                handle(poll())
        elif not self.free and not s.matched:
            self._wait(t)

    def _wait(self, t: float) -> None:
        s = self.s
        ep = s.endpoint
        timeout_s = self._timeout_s
        deadline = time.monotonic() + timeout_s
        left = timeout_s
        while True:
            if ep.wait(left if left < MAX_WAIT_SLICE_S else MAX_WAIT_SLICE_S):
                self._handle(ep.poll(True, POLL_BURST))  # readable: read at once
                if s.matched:
                    return
            if s.signal is not None:
                return
            now = time.monotonic()
            left = deadline - now
            if left <= 0.0:
                self.free = True
                self.timeout_k = s._sample_of(s.want_usec)
                s.lockstep_timeouts += 1
                s.logs.event(t, "lockstep_timeout", {"sample_t_s": self.timeout_k * s.period_s, "waited_s": timeout_s})
                return
            if now >= s._hb_wall_next:
                s._heartbeat(_MAV_STATE_ACTIVE)
