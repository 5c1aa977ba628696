"""Link impairment models: what a MAVLink link does to the messages offered to it, per direction.

Contract
--------
Pure: no sockets, no clock, no global random state. A :class:`LinkDirection` is fed the messages offered
to one direction of a link, each with the time it was offered (:meth:`LinkDirection.submit`), and hands
back the ones due by a given time (:meth:`LinkDirection.pop_due`). The caller owns the clock: the
flight-model process drives it in *simulated* time (lockstep runs are then reproducible bit for bit from
the seed), the wall-time relay drives it with ``time.monotonic()``. Times are seconds (floats) at the
interface and are quantised to whole **microseconds** on entry (``round(t_s * 1e6)``); every delay is
computed, compared and scheduled in integer microseconds, so two runs with the same seed and the same
offered sequence schedule every message at the same microsecond.

Configuration is data: :class:`~mavlink_bridge.link_spec.DirectionSpec` and
:class:`~mavlink_bridge.link_spec.LinkSpec` (:mod:`mavlink_bridge.link_spec`, with the presets).

What happens to one offered message (the pipeline, in this order)
----------------------------------------------------------------
The message's *channel* is ``spec.per_message[msg_type]`` when the type has an entry there, else the
direction's own spec; each channel has its own loss-chain state and its own in-order clock, and all the
channels of a direction share its one random stream and its one serial line.

1. **Random draws**, a pure function of (seed, stream, message ordinal, slot): the ``n``-th message
   offered to the direction (from 0, every message whatever its channel or fate) draws the uniforms
   :func:`mavlink_bridge.counter_rng.uniform_array` of the direction's seed (its seed and stream,
   ``STREAM_LINK_DOWN`` or ``STREAM_LINK_UP``) at counter ``n * LINK_WIDTH + slot``: slot 0 loss (if the
   channel's loss model is active), 1 jitter (if its jitter is active), 2 reorder (if ``reorder_p > 0``),
   3 duplicate (if ``duplicate_p > 0``), 4 the copy's jitter (if both duplication and jitter are active);
   5..7 are reserved. Always all of them, in this order, whatever the message's fate; a jitter variate is
   one uniform by inversion (uniform: ``u * width``; truncated normal: its quantile; Pareto:
   ``scale ((1 - u)^(-1/shape) - 1)``). This is the batched engine's layout (:mod:`sitl.batch.link`), so
   a batch vehicle and its scalar replay draw the same numbers. The fates depend only on the seed, the
   stream and the offered sequence (times, sizes, types); never on when or how often :meth:`pop_due` is
   called, nor on any other draw. The uniforms of 256 ordinals are drawn at once (one numpy call, about
   0.1 us a message; the same bits as one by one).
2. **Outage**: offered at ``t`` with ``t_start <= t < t_end`` for one of ``outages`` -> lost
   (``lost_outage``).
3. **Serial line** (``baud`` set): 8N1 framing, a message of ``n`` bytes occupies the line for
   ``10 n / baud`` s; one FIFO line per direction. A message offered while the line is busy waits; if
   ``queue_limit`` messages are already waiting it is dropped (``dropped_queue``). Within one busy period
   (started by a message offered to an idle line at ``t0``) the k-th message leaves the line at
   ``t0 + ceil(10e6 * (n_1 + ... + n_k) / baud)`` us: cumulative bytes, one rounding, no drift.
4. **Random loss** (after the line: the bytes were sent, the frame was lost on the way): Bernoulli
   (``lost_random``) or the Gilbert-Elliott two-state chain (``lost_burst``), see :class:`LossSpec`.
5. **Delay**: ``deliver = t_tx + latency + jitter`` (``t_tx`` = end of serialisation, or ``t``); with
   ``in_order`` the delivery is pushed back to no earlier than the previous in-order delivery of the
   channel (FIFO: messages never overtake each other; without it, as in Linux netem, a large jitter draw
   lets later messages overtake). Then **reorder**: with probability ``reorder_p`` the message is held a
   further ``reorder_delay_s`` (``reordered``; later messages overtake it, and it does not hold back the
   in-order clock).
6. **Duplicate**: with probability ``duplicate_p`` a second copy is delivered at
   ``t_tx + latency + its own jitter draw`` (not before the original's in-order time when ``in_order``),
   ``duplicated``.

:meth:`LinkDirection.pop_due` returns the copies due by ``t``, by delivery time, ties in submission
order. Delivery times are fixed at submit time, so :meth:`LinkDirection.fates` and
:meth:`LinkDirection.delays_s` are known for messages still in flight.

Performance: a direction whose spec is ideal (:attr:`DirectionSpec.is_ideal`) takes a pass-through path
(a deque, no heap, no draws): submit then pop_due at the same time returns the message at once, in
about a microsecond per call. A direction whose delivery times can never decrease from one offered message
to the next (no reordering, no duplicates, one fixed delay or in-order delivery; :func:`_fifo_delivery`)
keeps its copies in flight in a deque too, in submission order, which is then the delivery order (ties
included); any other direction needs the heap. A direction with one channel, no serial line and no
jitter, reordering, duplication or outage (latency and loss only, :func:`_delay_only`) takes a short
submit path: only slot 0 of each ordinal is ever read, so it draws just those counters (2048 ordinals a
numpy call) and runs them through the loss model a block at a time (the same fates, message by message).

Not thread-safe: one caller (the flight-model loop, or the relay's loop) per :class:`LinkDirection`.
"""

from __future__ import annotations

import heapq
import math
from array import array
from collections import deque
from typing import Any, Callable

import numpy as np

from .counter_rng import STREAM_LINK_DOWN, STREAM_LINK_UP, uniform_array
from .link_spec import (
    BITS_PER_BYTE,
    DirectionSpec,
    JitterSpec,
    _JITTER_PARAMS,
    _LOSS_PARAMS,
    _US_PER_S,
    _truncnorm_from_uniform,
    _us,
)

__all__ = ["LinkDirection", "direction_summary", "STAT_KEYS", "LINK_WIDTH", "LINK_STREAMS"]

#: Counters per offered message: slot 0 loss, 1 jitter, 2 reorder, 3 duplicate, 4 the copy's jitter, 5..7 reserved.
LINK_WIDTH = 8
_SLOT_JITTER, _SLOT_REORDER, _SLOT_DUPLICATE, _SLOT_COPY_JITTER = 1, 2, 3, 4  # loss: slot 0
#: The stream of each direction (vehicle -> companion is down, companion -> vehicle is up).
LINK_STREAMS = {"down": STREAM_LINK_DOWN, "up": STREAM_LINK_UP}
_BLOCK_MESSAGES = 256  # ordinals whose uniforms are drawn at once (about 0.1 us a message)
_LOSS_BLOCK = _BLOCK_MESSAGES * LINK_WIDTH  # ordinals whose loss draws a delay-only direction draws at once
_PARETO_MAX_US = 2.0**62  # the batch's bound on a Pareto draw (us): past it, 146 000 years

# --------------------------------------------------------------------------------------------------
# The running model

#: Counter names of :attr:`LinkDirection.stats`, per direction and per message type.
STAT_KEYS = (
    "offered",  # messages submitted
    "delivered",  # copies handed out by pop_due (a duplicated message counts twice)
    "lost_random",  # Bernoulli loss
    "lost_burst",  # Gilbert-Elliott loss
    "lost_outage",  # offered during an outage
    "dropped_queue",  # serial queue full
    "duplicated",  # extra copies scheduled
    "reordered",  # messages held back by reorder_p
)
_OFFERED, _DELIVERED, _LOST_RANDOM, _LOST_BURST, _LOST_OUTAGE, _DROPPED_QUEUE, _DUPLICATED, _REORDERED = range(8)
_LOST_KEYS = ("lost_random", "lost_burst", "lost_outage", "dropped_queue")
_LOSS_NONE, _LOSS_BERNOULLI, _LOSS_GE = 0, 1, 2


def _fifo_delivery(spec: DirectionSpec) -> bool:
    """True when no message of a direction can ever be due before one offered earlier, whatever the draws.

    Then the copies in flight, kept in submission order, are in delivery order (ties in submission order,
    as the heap breaks them), and a deque replaces the heap. That holds when no channel reorders or
    duplicates, and every message gets the same fixed delay after the serial line (whose departure times
    never decrease) or, with a single channel, jitter held in order by ``in_order`` (a running maximum).
    Outages and random loss only remove messages.
    """
    channels = (spec, *spec.per_message.values())
    if any(c.reorder_p > 0.0 or c.duplicate_p > 0.0 for c in channels):
        return False
    if not spec.per_message:
        return spec.jitter.is_none or spec.in_order
    return all(c.jitter.is_none for c in channels) and len({_us(c.latency_s) for c in channels}) == 1


def _delay_only(spec: DirectionSpec) -> bool:
    """True when a direction has one channel (no ``per_message``), no serial line and no jitter,
    reordering, duplication or outage: every message is lost or delivered ``latency`` after it was offered,
    so only the loss draw (slot 0) of each ordinal is ever read."""
    return (not spec.per_message and spec.baud is None and spec.jitter.is_none and spec.reorder_p == 0.0
            and spec.duplicate_p == 0.0 and not spec.outages)


def _jitter_sampler(jitter: JitterSpec) -> Callable[[float], int] | None:
    """A function of one uniform ``u`` in [0, 1) giving the extra delay in whole microseconds (by inversion,
    as the batch computes it), or None when inactive."""
    if jitter.is_none:
        return None
    if jitter.kind == "uniform":
        width_us = jitter.width_s * _US_PER_S
        return lambda u: round(u * width_us)
    if jitter.kind == "truncated_normal":
        mean, std = jitter.mean_s, jitter.std_s
        return lambda u: round(_truncnorm_from_uniform(mean, std, u) * _US_PER_S)
    scale_us, exponent = jitter.scale_s * _US_PER_S, -1.0 / jitter.shape
    power = np.power

    def pareto(u: float) -> int:
        # numpy's power on an array, as the batch: its vectorised pow may differ from libm's in the last bit.
        x = power(np.array([1.0 - u]), exponent)[0]
        return round(min(scale_us * (float(x) - 1.0), _PARETO_MAX_US))

    return pareto


class _Channel:
    """Run-time state of one spec of a direction (the direction's own, or a per_message entry's)."""

    __slots__ = (
        "latency_us", "jitter", "loss_kind", "rate", "p_gb", "p_bg", "bad", "started",
        "reorder_p", "reorder_us", "dup_p", "outages_us", "in_order", "last_us", "extras",
    )

    def __init__(self, spec: DirectionSpec):
        self.latency_us = _us(spec.latency_s)
        self.jitter = _jitter_sampler(spec.jitter)
        loss = spec.loss
        self.loss_kind = _LOSS_NONE if loss.is_none else (_LOSS_BERNOULLI if loss.kind == "bernoulli" else _LOSS_GE)
        self.rate = loss.rate
        self.p_gb = loss.p_good_to_bad if self.loss_kind == _LOSS_GE else 0.0
        self.p_bg = loss.p_bad_to_good
        self.bad = False
        self.started = False
        self.reorder_p = spec.reorder_p
        self.reorder_us = _us(spec.reorder_delay_s)
        self.dup_p = spec.duplicate_p
        self.outages_us = tuple((_us(o.t_start_s), _us(o.t_end_s)) for o in spec.outages)
        self.in_order = spec.in_order
        self.last_us = -(2**62)
        # Jitter, reordering, duplication or outages; without any, submit skips their draws and checks at once.
        self.extras = self.jitter is not None or self.reorder_p > 0.0 or self.dup_p > 0.0 or bool(self.outages_us)


class _SerialLine:
    """One FIFO serial line, 8N1 at ``baud``, with ``queue_limit`` waiting places."""

    __slots__ = ("num", "den", "queue_limit", "anchor_us", "bytes", "end_us", "waiting")

    def __init__(self, baud: float, queue_limit: int):
        # baud = num / den exactly (a float is a dyadic rational): occupancy in us is integer arithmetic.
        self.num, self.den = float(baud).as_integer_ratio()
        self.queue_limit = queue_limit
        self.anchor_us = 0  # start of the current busy period
        self.bytes = 0  # bytes sent since anchor_us
        self.end_us = -(2**62)  # when the line is free again
        self.waiting: deque[int] = deque()  # start times (us) of accepted messages not yet on the line

    def offer(self, t_us: int, size: int) -> int | None:
        """Time (us) the message's last bit leaves the line, or None if the queue is full."""
        waiting = self.waiting
        while waiting and waiting[0] <= t_us:
            waiting.popleft()
        if t_us >= self.end_us:  # idle: a new busy period starts now
            self.anchor_us, self.bytes = t_us, 0
            start_us = t_us
        else:
            if len(waiting) >= self.queue_limit:
                return None
            start_us = self.end_us
        self.bytes += size
        # ceil(anchor + 1e6 * BITS_PER_BYTE * bytes / baud), in integers.
        self.end_us = self.anchor_us - (-(self.bytes * BITS_PER_BYTE * _US_PER_S * self.den) // self.num)
        if start_us > t_us:
            waiting.append(start_us)
        return self.end_us


class _Folded:
    """What the per-message record said about the messages folded so far (one type, or all of them):
    the delays as a count per whole-microsecond value, and the runs of consecutive losses as their
    longest, total and number, with the run still open at the last folded message."""

    __slots__ = ("delays_us", "longest", "lost_in_runs", "runs", "open_run")

    def __init__(self) -> None:
        self.delays_us: dict[int, int] = {}
        self.longest = self.lost_in_runs = self.runs = self.open_run = 0

    def copy(self) -> _Folded:
        c = _Folded()
        c.delays_us = dict(self.delays_us)
        c.longest, c.lost_in_runs, c.runs, c.open_run = self.longest, self.lost_in_runs, self.runs, self.open_run
        return c

    def add(self, submit: Any, deliver: Any) -> None:
        """Fold the records ``submit``, ``deliver`` (int64 numpy arrays, us, submission order; deliver -1 =
        lost) that follow the ones folded before."""
        import numpy as np

        if not submit.size:
            return
        lost = deliver < 0
        ok = ~lost
        if ok.any():
            values, counts = np.unique(deliver[ok] - submit[ok], return_counts=True)
            delays = self.delays_us
            for us, n in zip(values.tolist(), counts.tolist()):
                delays[us] = delays.get(us, 0) + n
        edges = np.diff(np.concatenate(([False], lost, [False])).astype(np.int8))
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        lengths = (ends - starts).tolist()
        if self.open_run:  # the run open at the end of the previous fold goes on, or ended there
            if lengths and starts[0] == 0:
                lengths[0] += self.open_run
            else:
                lengths.insert(0, self.open_run)
            self.open_run = 0
        if lost[-1]:
            self.open_run = lengths.pop()
        if lengths:
            self.longest = max(self.longest, max(lengths))
            self.lost_in_runs += sum(lengths)
            self.runs += len(lengths)

    def observed(self) -> tuple[int, int, int, list[float]]:
        """(longest loss run, messages lost in runs, number of runs, delays in s sorted): what
        ``loss_runs`` and ``sorted(delays_s)`` would give, as :func:`direction_summary` uses them."""
        longest, lost, runs = self.longest, self.lost_in_runs, self.runs
        if self.open_run:
            longest, lost, runs = max(longest, self.open_run), lost + self.open_run, runs + 1
        delays: list[float] = []
        for us in sorted(self.delays_us):
            delays.extend([us / _US_PER_S] * self.delays_us[us])
        return longest, lost, runs, delays


class LinkDirection:
    """One direction of a link, running: submit offered messages, pop the ones due.

    Parameters
    ----------
    spec : DirectionSpec
        What the direction does (see the module docstring for the pipeline and the draw order).
    seed : int
        Seed of this direction's draws (the runner derives it: ``derived_seeds(seed)[2]`` for up, ``[3]``
        for down).
    stream : int, keyword-only
        The direction's counter-generator stream: ``LINK_STREAMS["down"]`` (vehicle -> companion) or
        ``LINK_STREAMS["up"]``; with the seed, it fixes every draw (see the module docstring).
    record : bool, keyword-only
        Keep the per-message record (submit and delivery time, type: 24 bytes a message) behind
        :meth:`fates`, :meth:`delays_s` and :meth:`loss_runs`. The counters of :attr:`stats` are always
        kept. A long wall-time relay may turn the record off.
    """

    def __init__(self, spec: DirectionSpec, seed: int, *, stream: int, record: bool = True):
        if not isinstance(spec, DirectionSpec):
            raise TypeError(f"spec must be a DirectionSpec, got {type(spec).__name__}")
        if stream not in LINK_STREAMS.values():
            raise ValueError(f"stream must be one of LINK_STREAMS {LINK_STREAMS}, got {stream!r}")
        self.spec = spec
        self.seed = seed
        self.stream = stream
        self._ordinal = 0  # messages offered so far: the next one's ordinal
        self._block0 = 0  # first ordinal of the block of uniforms drawn (none yet)
        self._u: list[float] = []  # the uniforms of _BLOCK_MESSAGES ordinals, LINK_WIDTH slots each
        self._ideal = spec.is_ideal
        self._record = record
        self._base = _Channel(spec)
        self._per_message = {name: _Channel(sub) for name, sub in spec.per_message.items()}
        self._line = _SerialLine(spec.baud, spec.queue_limit) if spec.baud is not None else None
        self._type_index: dict[str, int] = {}
        self._type_names: list[str] = []
        self._type_channel: list[_Channel] = []
        self._counts: list[list[int]] = []
        # Copies in flight: in a deque in submission order when that is the delivery order (the ideal
        # pass-through, or _fifo_delivery), else in a heap by (delivery time, submission sequence).
        self._fifo = self._ideal or _fifo_delivery(spec)
        self._ready: deque[tuple[int, bytes, int]] = deque()  # FIFO: (deliver_us, data, type index)
        self._heap: list[tuple[int, int, bytes, int]] = []  # (deliver_us, seq, data, type index)
        self._seq = 0
        self._last_submit_us = -(2**62)
        self._rec_submit = array("q")
        self._rec_deliver = array("q")  # first delivery of any copy, us; -1 = lost
        self._rec_type = array("q")
        self._folded: dict[int, _Folded] | None = None  # after fold_record(): type index (-1: all) -> _Folded
        if _delay_only(spec):
            # One channel that only delays by its fixed latency and may lose: the loss fates are drawn a
            # block at a time (slot 0 only: the other slots are never read) and submit is the short path.
            self._latency_us = self._base.latency_us
            self._lost: list[bool] = []  # the loss fate of ordinals _block0 .. _block0 + len - 1
            self._lost_code = _LOST_BURST if self._base.loss_kind == _LOSS_GE else _LOST_RANDOM
            self.submit = self._submit_delay_only  # type: ignore[method-assign]

    # ---------------------------------------------------------------------------------------------

    def _add_type(self, msg_type: str) -> int:
        index = len(self._type_names)
        self._type_index[msg_type] = index
        self._type_names.append(msg_type)
        self._type_channel.append(self._per_message.get(msg_type, self._base))
        self._counts.append([0] * len(STAT_KEYS))
        return index

    def _remember(self, t_us: int, deliver_us: int, index: int) -> None:
        if self._record:
            self._rec_submit.append(t_us)
            self._rec_deliver.append(deliver_us)
            self._rec_type.append(index)

    def _draw_losses(self, ordinal: int) -> None:
        """The loss fates of ordinals ``ordinal .. ordinal + _LOSS_BLOCK - 1`` of a delay-only direction:
        their slot-0 uniforms (one numpy call, the counters :meth:`_draw_block` would draw there) run
        through the channel's loss model exactly as :meth:`submit` runs them one by one."""
        channel = self._base
        self._block0 = ordinal
        kind = channel.loss_kind
        if kind == _LOSS_NONE:
            self._lost = [False] * _LOSS_BLOCK
            return
        start = ordinal * LINK_WIDTH
        ctr = np.arange(start, start + _LOSS_BLOCK * LINK_WIDTH, LINK_WIDTH, dtype=np.uint64)
        u = uniform_array(self.seed, self.stream, ctr)
        if kind == _LOSS_BERNOULLI:
            self._lost = (u < channel.rate).tolist()  # IEEE comparison: the same as Python's on each float
            return
        lost = []
        bad, started = channel.bad, channel.started
        rate, p_bg, p_gb = channel.rate, channel.p_bg, channel.p_gb
        for g in u.tolist():  # the Gilbert-Elliott chain, as in submit
            if not started:
                started = True
                bad = g < rate  # stationary start
            elif bad:
                bad = not (g < p_bg)
            else:
                bad = g < p_gb
            lost.append(bad)
        channel.bad, channel.started = bad, started
        self._lost = lost

    def _submit_delay_only(self, t_s: float, data: Any, msg_type: str, size: int = -1) -> float | None:
        """:meth:`submit` of a delay-only direction (:func:`_delay_only`): the same fates, counters and
        record, by a shorter path."""
        t_us = round(t_s * _US_PER_S)
        if t_us < self._last_submit_us:
            self._decreasing(t_s)
        self._last_submit_us = t_us
        index = self._type_index.get(msg_type)
        if index is None:
            index = self._add_type(msg_type)
        counts = self._counts[index]
        counts[_OFFERED] += 1
        ordinal = self._ordinal
        self._ordinal = ordinal + 1
        i = ordinal - self._block0
        lost = self._lost
        if i >= len(lost):
            self._draw_losses(ordinal)
            lost = self._lost
            i = 0
        if lost[i]:
            counts[self._lost_code] += 1
            deliver_us = -1
        else:
            # Fixed latency, times that never decrease: in submission order, and in order (in_order or not).
            deliver_us = t_us + self._latency_us
            self._ready.append((deliver_us, data, index))
        if self._record:
            self._rec_submit.append(t_us)
            self._rec_deliver.append(deliver_us)
            self._rec_type.append(index)
        return None if deliver_us < 0 else deliver_us / _US_PER_S

    def _decreasing(self, t_s: float) -> None:
        raise ValueError(
            f"t_s {t_s!r} is earlier than the previous submit ({self._last_submit_us / _US_PER_S!r} s); "
            "submit times must not decrease"
        )

    def _draw_block(self, ordinal: int) -> None:
        """The uniforms of ordinals ``ordinal .. ordinal + _BLOCK_MESSAGES - 1``, every slot (one numpy call)."""
        start = ordinal * LINK_WIDTH
        ctr = np.arange(start, start + _BLOCK_MESSAGES * LINK_WIDTH, dtype=np.uint64)
        self._u = uniform_array(self.seed, self.stream, ctr).tolist()
        self._block0 = ordinal

    def submit(self, t_s: float, data: Any, msg_type: str, size: int = -1) -> float | None:
        """Offer the message ``data`` (its MAVLink type name ``msg_type``) to the link at time ``t_s``.

        ``data`` is stored opaquely and handed back by :meth:`pop_due`; its size on the wire (serial line)
        is ``size`` bytes, or ``len(data)`` when ``size`` is negative (the default).

        Returns the message's fate, fixed here: the time (s, whole microseconds) its first copy will be
        due, or None if it is lost (the same as its entry in :meth:`fates`). Times must not decrease from
        one submit to the next (``ValueError`` otherwise): the serial line and the in-order clocks assume it.
        """
        t_us = round(t_s * _US_PER_S)
        if t_us < self._last_submit_us:
            self._decreasing(t_s)
        self._last_submit_us = t_us
        index = self._type_index.get(msg_type)
        if index is None:
            index = self._add_type(msg_type)
        counts = self._counts[index]
        counts[_OFFERED] += 1
        if self._ideal:
            self._ordinal += 1
            self._ready.append((t_us, data, index))
            if self._record:
                self._rec_submit.append(t_us)
                self._rec_deliver.append(t_us)
                self._rec_type.append(index)
            return t_us / _US_PER_S

        channel = self._type_channel[index]
        ordinal = self._ordinal
        self._ordinal = ordinal + 1
        i = (ordinal - self._block0) * LINK_WIDTH  # this message's slot 0 in the block
        if i >= len(self._u) and (channel.loss_kind != _LOSS_NONE or channel.extras):
            self._draw_block(ordinal)
            i = 0
        u = self._u
        # 1. All the draws, in the documented order and slots, whatever the fate.
        lost_code = -1
        kind = channel.loss_kind
        if kind == _LOSS_BERNOULLI:
            if u[i] < channel.rate:
                lost_code = _LOST_RANDOM
        elif kind == _LOSS_GE:
            g = u[i]
            if not channel.started:
                channel.started = True
                channel.bad = g < channel.rate  # stationary start
            elif channel.bad:
                channel.bad = not (g < channel.p_bg)
            else:
                channel.bad = g < channel.p_gb
            if channel.bad:
                lost_code = _LOST_BURST
        jitter_us = copy_jitter_us = 0
        reorder = duplicate = False
        if channel.extras:  # jitter, reorder, duplicate or outages: else their draws and checks are moot
            sampler = channel.jitter
            jitter_us = sampler(u[i + _SLOT_JITTER]) if sampler is not None else 0
            reorder = channel.reorder_p > 0.0 and u[i + _SLOT_REORDER] < channel.reorder_p
            if channel.dup_p > 0.0:
                duplicate = u[i + _SLOT_DUPLICATE] < channel.dup_p
                if sampler is not None:
                    copy_jitter_us = sampler(u[i + _SLOT_COPY_JITTER])

            # 2. Outage.
            for start_us, end_us in channel.outages_us:
                if start_us <= t_us < end_us:
                    counts[_LOST_OUTAGE] += 1
                    self._remember(t_us, -1, index)
                    return None
        # 3. Serial line, 4. random loss.
        tx_us = t_us
        if self._line is not None:
            sent = self._line.offer(t_us, len(data) if size < 0 else size)
            if sent is None:
                counts[_DROPPED_QUEUE] += 1
                self._remember(t_us, -1, index)
                return None
            tx_us = sent
        if lost_code >= 0:
            counts[lost_code] += 1
            self._remember(t_us, -1, index)
            return None

        # 5. Delay, in-order clock, reorder; 6. duplicate.
        base_us = tx_us + channel.latency_us + jitter_us
        if channel.in_order:
            if base_us < channel.last_us:
                base_us = channel.last_us
            channel.last_us = base_us
        if self._fifo:  # no reorder, no duplicate, and never due before the message offered before it
            self._ready.append((base_us, data, index))
            if self._record:
                self._rec_submit.append(t_us)
                self._rec_deliver.append(base_us)
                self._rec_type.append(index)
            return base_us / _US_PER_S
        deliver_us = base_us
        if reorder:
            deliver_us += channel.reorder_us
            counts[_REORDERED] += 1
        heap = self._heap
        heapq.heappush(heap, (deliver_us, self._seq, data, index))
        self._seq += 1
        first_us = deliver_us
        if duplicate:
            copy_us = tx_us + channel.latency_us + copy_jitter_us
            if channel.in_order and copy_us < base_us:
                copy_us = base_us
            heapq.heappush(heap, (copy_us, self._seq, data, index))
            self._seq += 1
            counts[_DUPLICATED] += 1
            if copy_us < first_us:
                first_us = copy_us
        if self._record:
            self._rec_submit.append(t_us)
            self._rec_deliver.append(first_us)
            self._rec_type.append(index)
        return first_us / _US_PER_S

    def pop_due(self, t_s: float) -> list[bytes]:
        """Every copy whose delivery time is <= ``t_s``, by delivery time (ties: submission order)."""
        t_us = round(t_s * _US_PER_S)
        if self._fifo:  # one copy a message: stats counts the delivered ones as offered - lost - in flight
            ready = self._ready
            if not ready or ready[0][0] > t_us:
                return []
            popleft = ready.popleft
            out = [popleft()[1]]
            while ready and ready[0][0] <= t_us:
                out.append(popleft()[1])
            return out
        heap = self._heap
        if not heap or heap[0][0] > t_us:
            return []
        counts = self._counts
        out = []
        while heap and heap[0][0] <= t_us:
            _, _, data, index = heapq.heappop(heap)
            counts[index][_DELIVERED] += 1
            out.append(data)
        return out

    def next_due_s(self) -> float | None:
        """Delivery time (s) of the next copy in flight, or None when nothing is in flight."""
        if self._fifo:
            return self._ready[0][0] / _US_PER_S if self._ready else None
        return self._heap[0][0] / _US_PER_S if self._heap else None

    @property
    def is_ideal(self) -> bool:
        """True when the pass-through path is in use (the spec is ideal)."""
        return self._ideal

    # ---------------------------------------------------------------------------------------------
    # What happened

    @property
    def stats(self) -> dict[str, Any]:
        """Counters: :data:`STAT_KEYS`, plus ``lost`` (all four kinds) and ``in_flight`` (copies not yet
        popped), for the whole direction and per message type under ``by_type``."""
        in_flight = [0] * len(self._type_names)
        for entry in self._ready if self._fifo else self._heap:
            in_flight[entry[-1]] += 1
        by_type: dict[str, dict[str, int]] = {}
        total = dict.fromkeys((*STAT_KEYS, "lost", "in_flight"), 0)
        for index, name in enumerate(self._type_names):
            row = dict(zip(STAT_KEYS, self._counts[index]))
            row["lost"] = sum(row[k] for k in _LOST_KEYS)
            row["in_flight"] = in_flight[index]
            if self._fifo:  # no duplicates: every message not lost is delivered or in flight (pop_due counts none)
                row["delivered"] = row["offered"] - row["lost"] - row["in_flight"]
            by_type[name] = row
            for key, value in row.items():
                total[key] += value
        return {**total, "by_type": by_type}

    @property
    def recorded(self) -> int:
        """Messages in the per-message record (since the last :meth:`fold_record`)."""
        return len(self._rec_submit)

    def fold_record(self) -> None:
        """Fold the per-message record into per-type aggregates and drop it: a long run's record stays
        small (the aggregates hold a count per distinct delay value, not 24 bytes a message).

        :func:`direction_summary` gives exactly what it gives without folding; :meth:`fates`,
        :meth:`delays_s` and :meth:`loss_runs` raise ``RuntimeError`` once the record was folded."""
        if not self._record:
            return
        if self._folded is None:
            self._folded = {}
        for key in (-1, *sorted(set(self._rec_type))):
            folded = self._folded.get(key)
            if folded is None:
                folded = self._folded[key] = _Folded()
            folded.add(*self._live(key))
        del self._rec_submit[:]
        del self._rec_deliver[:]
        del self._rec_type[:]

    def _live(self, key: int) -> tuple[Any, Any]:
        """The live record's submit and deliver times (int64 numpy arrays) of type index ``key`` (-1: all)."""
        import numpy as np

        submit = np.array(self._rec_submit, dtype=np.int64)
        deliver = np.array(self._rec_deliver, dtype=np.int64)
        if key < 0:
            return submit, deliver
        mask = np.array(self._rec_type, dtype=np.int64) == key
        return submit[mask], deliver[mask]

    def _folded_observed(self, msg_type: str | None) -> tuple[int, int, int, list[float]]:
        """:meth:`_Folded.observed` of the folded record (if any) and the live one together: what
        ``loss_runs`` and ``sorted(delays_s)`` give, folded or not."""
        key = -1 if msg_type is None else self._type_index.get(msg_type)
        if key is None:
            return _Folded().observed()
        folded = self._folded.get(key) if self._folded is not None else None
        agg = folded.copy() if folded is not None else _Folded()
        agg.add(*self._live(key))
        return agg.observed()

    def _records(self, msg_type: str | None) -> list[tuple[int, int]]:
        if not self._record:
            raise RuntimeError("this LinkDirection was made with record=False: no per-message record")
        if self._folded is not None:
            raise RuntimeError("this LinkDirection's record was folded (fold_record): no per-message record; "
                               "direction_summary still covers every message")
        if msg_type is None:
            return list(zip(self._rec_submit, self._rec_deliver))
        index = self._type_index.get(msg_type)
        if index is None:
            return []
        return [(s, d) for s, d, i in zip(self._rec_submit, self._rec_deliver, self._rec_type) if i == index]

    def fates(self, msg_type: str | None = None) -> list[tuple[float, float | None]]:
        """``(t_submit_s, t_deliver_s or None if lost)`` per offered message (of ``msg_type``, or all), in
        submission order. ``t_deliver_s`` is the first copy's delivery time, already fixed for a message
        still in flight."""
        return [(s / _US_PER_S, None if d < 0 else d / _US_PER_S) for s, d in self._records(msg_type)]

    def delays_s(self, msg_type: str | None = None) -> list[float]:
        """Delivery minus submit time (s, whole microseconds) of every message not lost, in submission order."""
        return [(d - s) / _US_PER_S for s, d in self._records(msg_type) if d >= 0]

    def sorted_delays_s(self, msg_type: str | None = None) -> list[float]:
        """The delays of :meth:`delays_s`, sorted; also after :meth:`fold_record` (from the folded counts)."""
        return self._folded_observed(msg_type)[3]

    def loss_runs(self, msg_type: str | None = None) -> list[int]:
        """Lengths of the runs of consecutive lost messages (any loss kind), in submission order."""
        runs: list[int] = []
        run = 0
        for _, d in self._records(msg_type):
            if d < 0:
                run += 1
            elif run:
                runs.append(run)
                run = 0
        if run:
            runs.append(run)
        return runs


# --------------------------------------------------------------------------------------------------
# Summary: configured vs observed


def _percentile(sorted_values: list[float], q: float) -> float:
    """Linear interpolation between closest ranks (numpy's default method)."""
    n = len(sorted_values)
    pos = q * (n - 1)
    lo = math.floor(pos)
    hi = min(lo + 1, n - 1)
    return sorted_values[lo] + (sorted_values[hi] - sorted_values[lo]) * (pos - lo)


def _finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None


def direction_summary(direction: LinkDirection, spec: DirectionSpec, msg_type: str | None) -> dict[str, Any]:
    """Configured against observed for one message type (or, with ``msg_type=None``, the whole direction).

    ``configured`` is the spec that applies to the type (its ``per_message`` entry or ``spec``): the
    parameters, the loss rate and mean burst it asks for, and the delay quantiles of latency + jitter
    alone (no serial queueing, in-order hold or reorder, which the observed figures include).
    ``observed`` comes from the direction's counters and record: counts, loss rate (all losses / offered),
    the longest and mean run of consecutive losses, and the delay median, p95, p99 and max (None when
    nothing was delivered). JSON-serialisable (an infinite configured mean is None).
    """
    effective = spec if msg_type is None else spec.for_message(msg_type)
    stats = direction.stats
    empty = dict.fromkeys((*STAT_KEYS, "lost", "in_flight"), 0)
    row = stats if msg_type is None else stats["by_type"].get(msg_type, empty)
    jitter = effective.jitter
    loss = effective.loss
    configured_rate = 0.0 if loss.is_none else loss.rate
    configured = {
        "latency_s": effective.latency_s,
        "jitter": {"kind": jitter.kind, **{k: getattr(jitter, k) for k in _JITTER_PARAMS[jitter.kind]}},
        "jitter_mean_s": _finite_or_none(jitter.expected_extra_s),
        "delay_s": {
            name: effective.latency_s + jitter.quantile_s(q)
            for name, q in (("median", 0.5), ("p95", 0.95), ("p99", 0.99))
        },
        "loss": {"kind": loss.kind, **{k: getattr(loss, k) for k in _LOSS_PARAMS[loss.kind]}},
        "loss_rate": configured_rate,
        "mean_burst": loss.mean_burst if loss.kind == "gilbert_elliott" else (1.0 if configured_rate else 0.0),
        "duplicate_p": effective.duplicate_p,
        "reorder_p": effective.reorder_p,
        "reorder_delay_s": effective.reorder_delay_s,
        "baud": effective.baud,
        "queue_limit": effective.queue_limit,
        "outages": [[o.t_start_s, o.t_end_s] for o in effective.outages],
        "in_order": effective.in_order,
    }
    observed: dict[str, Any] = {key: row[key] for key in (*STAT_KEYS, "lost", "in_flight")}
    offered = row["offered"]
    observed["loss_rate"] = row["lost"] / offered if offered else None
    if direction._record:
        longest, lost_in_runs, n_runs, delays = direction._folded_observed(msg_type)  # folded or not
        observed["longest_burst"] = longest
        observed["mean_burst"] = lost_in_runs / n_runs if n_runs else None
        observed["delay_s"] = (
            {
                "median": _percentile(delays, 0.5),
                "p95": _percentile(delays, 0.95),
                "p99": _percentile(delays, 0.99),
                "max": delays[-1],
                "mean": sum(delays) / len(delays),
            }
            if delays
            else None
        )
    return {"msg_type": msg_type, "configured": configured, "observed": observed}
