"""The lockstep loop's link in simulated time, for N vehicles: down (ATTITUDE), up (rotor command), stale policy.

Contract: ``BatchLink(specs, n_steps, period_s, policy)`` follows, per vehicle, what the lockstep flight
model with an emulated link does, as :func:`sitl.runner.run_linked` runs it in one process (the
companion answering every sample it is given), with the command policy ``policy``
(:class:`sitl.core.CommandPolicy`):

* **Down.** At step ``k`` (time ``t_k = k T``) the flight model offers, in this order: the STATUSTEXT
  (step 0 only), ATTITUDE, ATTITUDE_QUATERNION, and at every whole second of sim time HEARTBEAT and
  SYSTEM_TIME (:func:`down_schedule`). Every offered message takes its draws and steps the loss chain
  (so the Gilbert-Elliott state and the in-order clock see what the flight model's direction sees);
  only the ATTITUDE's fate is used. A message is delivered at the first step whose time in whole
  microseconds, ``round(t_k * 1e6)``, is at or after its delivery time (the link's quantisation).
* **Newest-sample rule** (the companion's, and the lockstep wait's): at each step the companion answers
  the newest ATTITUDE delivered then, if it is newer than every one it answered before; its controller
  runs on that sample with the sample's time.
* **Up.** The answer is offered to the up direction at the step it was computed and, on delivery, is
  validated: one answering a sample more than ``max_command_age_s`` old is refused (``too_old``). Of the
  commands delivered at one step the last (latest delivery time, then latest offered) is the one in effect.
* **Stale policy** (``hold`` / ``hover`` / ``cut``) after ``stale_timeout_s`` without a new command, and
  hover speed before the first one (:data:`STATE_CODES`: :class:`sitl.core.StaleState`).
* **Wire rounding** where the vehicle's link is not ideal: the companion sees the float32 fields and the
  whole-ms sample time, the vehicle the float32 controls (as ``run_linked``); an ideal link is
  :func:`sitl.runner.run_inprocess` (no rounding).

Each message's draws are :func:`mavlink_bridge.counter_rng.uniform_array` of the direction's seed
(``derived_seeds(seed)[3]`` down, ``[2]`` up, as the flight model seeds them), its stream, and counter
``ordinal * LINK_WIDTH + slot`` (slot 0 loss, 1 jitter): a pure function of the message's ordinal in
its direction. The scalar link (:mod:`mavlink_bridge.link`) draws the same counters, so a batch sample and
its scalar replay draw the same numbers.

Not modelled here (a clear :class:`UnsupportedLink` naming the field; the scalar engine models them):
a serial line (``baud``), ``per_message`` entries, ``duplicate_p`` and ``reorder_p``.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from mavlink_bridge.counter_rng import STREAM_LINK_DOWN, STREAM_LINK_UP, uniform_array
from mavlink_bridge.link import DirectionSpec, _truncnorm_from_uniform

from ..core import AGE_SLACK_S, CommandPolicy, StaleState

from ..spec import ScenarioSpec
from .seeds import derived_seeds_array

__all__ = [
    "wire_controls",
    "BatchLink",
    "UnsupportedLink",
    "LINK_WIDTH",
    "STATE_CODES",
    "down_schedule",
    "check_direction",
]

LINK_WIDTH = 8  # counters per message: slot 0 loss, 1 jitter (2..7 reserved: reorder, duplicate, copy jitter)
STATE_CODES = {state.name.lower(): int(state) for state in StaleState}
_US = 1_000_000
_MAX_RING_BYTES = 512 * 2**20
_U_MAX = 1.0 - 2.0**-53  # the largest uniform the generator returns
_J_NONE, _J_UNIFORM, _J_TRUNCNORM, _J_PARETO = 0, 1, 2, 3
_L_NONE, _L_BERNOULLI, _L_GE = 0, 1, 2


class UnsupportedLink(ValueError):
    """A link setting the batched engine does not model; the message names the field."""


def wire_controls(rpm: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """What the vehicle applies for ``rpm`` ``(4, N)`` sent as float32 controls (:func:`mavlink_bridge.wire.wire_rotor_rpm`)."""
    span = hi - lo
    controls = ((rpm - lo) / span).astype(np.float32).astype(np.float64)
    return lo + controls * span


def down_schedule(k: int, steps_per_s: int) -> tuple[int, int, int]:
    """``(first ordinal, number of messages, index of the ATTITUDE among them)`` offered down at step ``k``."""
    first = 1 + 2 * k + 2 * (-(-k // steps_per_s))  # STATUSTEXT, then 2 a step plus 2 every whole second
    count = 2 + (2 if k % steps_per_s == 0 else 0)
    if k == 0:
        return 0, count + 1, 1
    return first, count, 0


def check_direction(name: str, spec: DirectionSpec) -> None:
    """Raise :class:`UnsupportedLink` naming ``link.<name>.<field>`` for what the batch does not model."""
    where = f"link.{name}"
    scalar = "run this scenario with the scalar engine (aismc-sitl run / sweep)"
    if spec.baud is not None:
        raise UnsupportedLink(f"{where}.baud: the batched engine does not model a serial line's bandwidth; {scalar}")
    if spec.per_message:
        raise UnsupportedLink(f"{where}.per_message: the batched engine has one channel per direction; {scalar}")
    if spec.duplicate_p > 0.0:
        raise UnsupportedLink(f"{where}.duplicate_p: the batched engine does not duplicate messages; {scalar}")
    if spec.reorder_p > 0.0:
        raise UnsupportedLink(f"{where}.reorder_p: the batched engine does not reorder messages; {scalar}")


def _jitter_bound_us(spec: DirectionSpec) -> float:
    j = spec.jitter
    if j.is_none:
        return 0.0
    return math.ceil(j.quantile_s(_U_MAX) * _US) + 1.0


def truncnorm_from_uniform_array(mean: np.ndarray, std: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``mavlink_bridge.link._truncnorm_from_uniform`` element by element (the scalar function, vectorised)."""
    f = np.vectorize(_truncnorm_from_uniform, otypes=[float])
    return f(mean, std, u)


class _Direction:
    """Per-vehicle state of one direction (loss chain, in-order clock) and its parameters."""

    def __init__(self, specs: Sequence[DirectionSpec], seeds: np.ndarray, stream: int):
        n = len(specs)
        self.seeds = seeds
        self.stream = stream
        self.latency_us = np.array([round(s.latency_s * _US) for s in specs], dtype=np.int64)
        jk = {"none": _J_NONE, "uniform": _J_UNIFORM, "truncated_normal": _J_TRUNCNORM, "pareto": _J_PARETO}
        self.j_kind = np.array([_J_NONE if s.jitter.is_none else jk[s.jitter.kind] for s in specs])
        self.j_width_us = np.array([s.jitter.width_s * _US for s in specs])
        self.j_mean = np.array([s.jitter.mean_s for s in specs])
        self.j_std = np.array([s.jitter.std_s for s in specs])
        self.j_scale_us = np.array([s.jitter.scale_s * _US for s in specs])
        self.j_shape = np.array([s.jitter.shape for s in specs])
        self.kinds = set(self.j_kind.tolist()) - {_J_NONE}
        lk = {"bernoulli": _L_BERNOULLI, "gilbert_elliott": _L_GE}
        self.l_kind = np.array([_L_NONE if s.loss.is_none else lk[s.loss.kind] for s in specs])
        self.rate = np.array([s.loss.rate for s in specs])
        self.p_gb = np.array([s.loss.p_good_to_bad if s.loss.kind == "gilbert_elliott" else 0.0 for s in specs])
        self.p_bg = np.array([s.loss.p_bad_to_good for s in specs])
        self.any_loss = bool(np.any(self.l_kind != _L_NONE))
        self.any_ge = bool(np.any(self.l_kind == _L_GE))
        n_out = max((len(s.outages) for s in specs), default=0)
        self.out_start = np.full((max(n_out, 1), n), np.iinfo(np.int64).max, dtype=np.int64)
        self.out_end = np.full((max(n_out, 1), n), np.iinfo(np.int64).max, dtype=np.int64)
        for i, s in enumerate(specs):
            for o, outage in enumerate(s.outages):
                self.out_start[o, i] = round(outage.t_start_s * _US)
                self.out_end[o, i] = round(outage.t_end_s * _US)
        self.any_outage = n_out > 0
        self.in_order = np.array([s.in_order for s in specs])
        self.any_in_order = bool(np.any(self.in_order & (self.j_kind != _J_NONE)))
        self.bad = np.zeros(n, dtype=bool)
        self.started = np.zeros(n, dtype=bool)
        self.last_us = np.full(n, -(2**62), dtype=np.int64)
        self.max_delay_us = max(
            (round(s.latency_s * _US) + _jitter_bound_us(s) for s in specs), default=0.0
        )
        self.ideal = all(s.is_ideal for s in specs)

    @property
    def stateful(self) -> bool:
        """True when messages other than the loop's own change later fates (loss chain, in-order clock)."""
        return self.any_ge or self.any_in_order

    def offer(self, ordinal: np.ndarray | int, t_us: int, offered: np.ndarray | None = None) -> np.ndarray:
        """Fates of one message per vehicle offered at ``t_us``: delivery time (us), or -1 when lost."""
        base = np.uint64(LINK_WIDTH) * np.asarray(ordinal, dtype=np.uint64)
        lost = np.zeros(self.seeds.shape[0], dtype=bool)
        if self.any_loss:
            u = uniform_array(self.seeds, self.stream, base)
            if self.any_ge:
                first = ~self.started
                bad = np.where(first, u < self.rate, np.where(self.bad, ~(u < self.p_bg), u < self.p_gb))
                ge = self.l_kind == _L_GE
                if offered is not None:
                    ge = ge & offered
                self.bad = np.where(ge, bad, self.bad)
                self.started = self.started | ge
                lost |= ge & self.bad
            lost |= (self.l_kind == _L_BERNOULLI) & (u < self.rate)
        jitter = np.zeros(self.seeds.shape[0], dtype=np.int64)
        if self.kinds:
            u = uniform_array(self.seeds, self.stream, base + np.uint64(1))
            if _J_UNIFORM in self.kinds:
                jitter = np.where(self.j_kind == _J_UNIFORM, np.rint(u * self.j_width_us).astype(np.int64), jitter)
            if _J_TRUNCNORM in self.kinds:
                sel = self.j_kind == _J_TRUNCNORM
                tn = np.zeros_like(u)
                tn[sel] = truncnorm_from_uniform_array(self.j_mean[sel], self.j_std[sel], u[sel])
                jitter = np.where(sel, np.rint(tn * _US).astype(np.int64), jitter)
            if _J_PARETO in self.kinds:
                with np.errstate(over="ignore"):
                    x = (1.0 - u) ** (-1.0 / self.j_shape)
                    pa = np.rint(np.minimum(self.j_scale_us * (x - 1.0), 2.0**62))
                jitter = np.where(self.j_kind == _J_PARETO, pa.astype(np.int64), jitter)
        if self.any_outage:
            lost |= np.any((self.out_start <= t_us) & (t_us < self.out_end), axis=0)
        deliver = t_us + self.latency_us + jitter
        if self.any_in_order:
            keep = ~lost if offered is None else (~lost & offered)
            io = self.in_order & keep
            deliver = np.where(io, np.maximum(deliver, self.last_us), deliver)
            self.last_us = np.where(io, deliver, self.last_us)
        deliver = np.where(lost, -1, deliver)
        if offered is not None:
            deliver = np.where(offered, deliver, -1)
        return deliver


class BatchLink:
    """Down link, companion sample rule, up link and stale policy of N vehicles; see the module docstring."""

    SHARED = frozenset({"t_us"})  # step times, not per vehicle (sitl.batch.compact)
    ROW_INDEX = frozenset({"_rows"})

    def __init__(self, specs: Sequence[ScenarioSpec], n_steps: int, period_s: float, options: CommandPolicy,
                 hover_rpm: np.ndarray, rotor_min_rpm: np.ndarray):
        options.check()
        for s in specs:
            check_direction("down", s.link.down)
            check_direction("up", s.link.up)
        n = len(specs)
        # Vehicles whose link is not ideal go through the wire's rounding (float32 fields, whole-ms sample
        # times, float32 controls), as the in-process loop with a link does; an ideal link is the plain loop.
        self.wire = np.array([not s.link.is_ideal for s in specs])
        self.any_wire = bool(self.wire.any())
        self.rpm_lo = np.array([s.vehicle.rotor_min_rpm for s in specs])
        self.rpm_hi = np.array([s.vehicle.rotor_max_rpm for s in specs])
        self.n = n
        self.n_steps = n_steps
        self.period = period_s
        self.o = options
        seeds = derived_seeds_array([s.seed for s in specs])
        self.down = _Direction([s.link.down for s in specs], seeds[:, 3].copy(), STREAM_LINK_DOWN)
        self.up = _Direction([s.link.up for s in specs], seeds[:, 2].copy(), STREAM_LINK_UP)
        self.steps_per_s = max(1, int(round(1.0 / period_s)))
        # Step times in whole microseconds (as the link quantises them), with a sentinel past the end.
        self.t_us = np.rint(np.arange(n_steps + 1) * period_s * 1e6).astype(np.int64)
        self.t_us[-1] = np.iinfo(np.int64).max
        self._inv_period_us = 1.0 / (period_s * _US)
        self.stale_limit = int(math.floor(options.stale_timeout_s * (1.0 / period_s) + 1e-9))
        # Ring buffers indexed by step modulo their length: long enough for the longest delay that can matter.
        down_steps = int(math.ceil(self.down.max_delay_us / (period_s * _US))) + 2
        age_steps = int(math.floor(options.max_command_age_s / period_s + 1e-9)) + 2 if math.isfinite(
            options.max_command_age_s) else n_steps + 1
        up_steps = min(int(math.ceil(self.up.max_delay_us / (period_s * _US))) + 2, age_steps)
        self.r_down = min(down_steps, n_steps + 1)
        self.r_up = min(up_steps, n_steps + 1)
        ring_bytes = self.r_down * n * 8 * 7
        if ring_bytes > _MAX_RING_BYTES:
            raise UnsupportedLink(
                f"link.down: its longest delay ({self.down.max_delay_us / 1e6:g} s, from latency_s and the jitter's "
                f"tail) needs {ring_bytes / 2**20:.0f} MB of samples in flight for {n} vehicles; use smaller chunks"
            )
        self.meas_ring = np.zeros((self.r_down, 6, n))
        self.down_best = np.full((self.r_down, n), -1, dtype=np.int64)
        self.newest = np.full(n, -1, dtype=np.int64)
        self.up_ordinal = np.zeros(n, dtype=np.uint64)
        # Commands in flight, by delivery step (slot = step modulo r_up), per vehicle: delivery time (us,
        # -1 = none), the sample answered, rpm, the controller's torque and saturation flags.
        self.up_deliver = np.full((self.r_up, n), -1, dtype=np.int64)
        self.up_sample = np.zeros((self.r_up, n), dtype=np.int64)
        self.up_rpm = np.zeros((self.r_up, 4, n))
        self.up_torque = np.zeros((self.r_up, 3, n))
        self.up_sat = np.zeros((self.r_up, 3, n), dtype=bool)
        self.cmd_torque = np.zeros((3, n))  # the controller's torque and saturation flags of the sample whose
        self.cmd_sat = np.zeros((3, n), dtype=bool)  # command is in effect (0 before the first), as logged
        self.cmd_rpm = np.zeros((4, n))
        self.cmd_sample = np.full(n, -1, dtype=np.int64)
        self.arrival_k = np.full(n, -1, dtype=np.int64)
        self.state = np.full(n, STATE_CODES["waiting"], dtype=np.int64)
        self.stale_since = np.zeros(n)
        self.hover = hover_rpm
        self.cut = rotor_min_rpm
        self.state_steps = np.zeros((len(STATE_CODES), n), dtype=np.int64)
        self.down_lost = np.zeros(n, dtype=np.int64)
        self.up_lost = np.zeros(n, dtype=np.int64)
        self.too_old = np.zeros(n, dtype=np.int64)
        self._rows = np.arange(n)

    def _delivery_step(self, deliver_us: np.ndarray) -> np.ndarray:
        """First step whose time (us) is at or after ``deliver_us``; ``n_steps`` if none (or lost).

        An estimate from the period, corrected against the step times (a binary search costs more)."""
        n = self.n_steps
        t_us = self.t_us
        est = np.ceil(deliver_us * self._inv_period_us).astype(np.int64)
        k = np.clip(est, 0, n)
        down = (k > 0) & (t_us[np.maximum(k - 1, 0)] >= deliver_us)
        while down.any():
            k = k - down
            down = (k > 0) & (t_us[np.maximum(k - 1, 0)] >= deliver_us)
        up = (k < n) & (t_us[k] < deliver_us)
        while up.any():
            k = k + up
            up = (k < n) & (t_us[k] < deliver_us)
        return np.where(deliver_us < 0, n, k)

    def publish(self, k: int, meas: np.ndarray, alive: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Offer step ``k``'s messages down; return ``(has, j)``: who answers a sample now, and which one.

        Lost samples are counted for the vehicles still flying (``alive``)."""
        t_us = int(self.t_us[k])
        first, count, att = down_schedule(k, self.steps_per_s)
        d = self.down
        deliver = None
        for i in range(count):
            if i == att:
                deliver = d.offer(first + i, t_us)
            elif d.stateful:
                d.offer(first + i, t_us)
        assert deliver is not None
        self.down_lost += (deliver < 0) & alive
        if self.any_wire:
            meas = np.where(self.wire, meas.astype(np.float32).astype(np.float64), meas)
        self.meas_ring[k % self.r_down] = meas
        kk = self._delivery_step(deliver)
        ok = kk < self.n_steps
        if ok.any():
            rows = self._rows[ok]
            self.down_best[kk[ok] % self.r_down, rows] = k
        slot = k % self.r_down
        best = self.down_best[slot].copy()
        self.down_best[slot] = -1
        has = best > self.newest
        self.newest = np.where(has, best, self.newest)
        return has, best

    def sample(self, j: np.ndarray, has: np.ndarray) -> np.ndarray:
        """The ``(6, N)`` measurements of samples ``j`` (those of ``has``; zeros elsewhere)."""
        jj = np.where(has, j, 0) % self.r_down
        if self.r_down > 8:
            return self.meas_ring[jj, :, self._rows].T
        out = self.meas_ring[0].copy()  # a few slots: one masked copy per slot (no gather)
        for r in range(1, self.r_down):
            np.copyto(out, self.meas_ring[r], where=jj == r)
        return out

    def sample_time(self, j: np.ndarray) -> np.ndarray:
        """Sample times (s) as the companion sees them: whole ms on the wire, ``j T`` on an ideal link."""
        t = j * self.period
        if self.any_wire:
            t = np.where(self.wire, np.rint(t * 1000.0) / 1000.0, t)
        return t

    def answer(self, k: int, rpm: np.ndarray, j: np.ndarray, has: np.ndarray, torque: np.ndarray,
               sat: np.ndarray) -> None:
        """The companion's answers ``rpm`` ``(4, N)`` to samples ``j`` (where ``has``) offered up at step ``k``,
        with the controller's ``torque`` and ``sat`` flags (logged while the command is in effect)."""
        if not has.any():
            return
        if self.any_wire:
            rpm = np.where(self.wire, wire_controls(rpm, self.rpm_lo, self.rpm_hi), rpm)
        u = self.up
        deliver = u.offer(self.up_ordinal, int(self.t_us[k]), has)
        self.up_ordinal = self.up_ordinal + has.astype(np.uint64)
        self.up_lost += has & (deliver < 0)
        kk = self._delivery_step(deliver)
        T = self.period
        age = kk * T - j * T
        old = (kk < self.n_steps) & (j != kk) & (age > self.o.max_command_age_s + AGE_SLACK_S)
        self.too_old += has & old
        ok = has & (kk < self.n_steps) & ~old
        if not ok.any():
            return
        k_first = int(np.min(kk, where=ok, initial=self.n_steps))
        if k_first == int(np.max(kk, where=ok, initial=-1)):  # one delivery step (no jitter): masked copies
            slot = k_first % self.r_up
            w = ok & (deliver >= self.up_deliver[slot])
            np.copyto(self.up_deliver[slot], deliver, where=w)
            np.copyto(self.up_sample[slot], j, where=w)
            np.copyto(self.up_rpm[slot], rpm, where=w)
            np.copyto(self.up_torque[slot], torque, where=w)
            np.copyto(self.up_sat[slot], sat, where=w)
            return
        rows = self._rows[ok]
        slots = kk[ok] % self.r_up
        later = deliver[ok] >= self.up_deliver[slots, rows]
        rows, slots = rows[later], slots[later]
        self.up_deliver[slots, rows] = deliver[rows]
        self.up_sample[slots, rows] = j[rows]
        self.up_rpm[slots, :, rows] = rpm[:, rows].T
        self.up_torque[slots, :, rows] = torque[:, rows].T
        self.up_sat[slots, :, rows] = sat[:, rows].T

    def command(self, k: int, alive: np.ndarray) -> np.ndarray:
        """The rotor speeds ``(4, N)`` applied over step ``k``: the newest command, or the stale policy's.

        Steps per state are counted for the vehicles still flying (``alive``)."""
        slot = k % self.r_up
        new = self.up_deliver[slot] >= 0
        if new.any():
            self.cmd_rpm = np.where(new, self.up_rpm[slot], self.cmd_rpm)
            self.cmd_sample = np.where(new, self.up_sample[slot], self.cmd_sample)
            self.cmd_torque = np.where(new, self.up_torque[slot], self.cmd_torque)
            self.cmd_sat = np.where(new, self.up_sat[slot], self.cmd_sat)
            self.arrival_k = np.where(new, k, self.arrival_k)
            self.up_deliver[slot] = -1
        t = k * self.period
        waiting = self.arrival_k < 0
        fresh = ~waiting & (k - self.arrival_k <= self.stale_limit)
        stale = ~waiting & ~fresh
        o = self.o
        code = np.where(waiting, STATE_CODES["waiting"], np.where(fresh, STATE_CODES["fresh"], STATE_CODES[o.stale_policy]))
        if stale.any():
            self.stale_since = np.where(stale & (self.state == STATE_CODES["fresh"]), t, self.stale_since)
            if o.stale_policy == "hold":
                policy = self.cmd_rpm
            elif o.stale_policy == "cut":
                policy = np.broadcast_to(self.cut, self.cmd_rpm.shape)
            else:
                f = np.exp(-(t - self.stale_since) / o.hover_decay_s) if o.hover_decay_s > 0.0 else np.zeros(self.n)
                policy = self.hover + (self.cmd_rpm - self.hover) * f
            rpm = np.where(fresh, self.cmd_rpm, policy)
        else:
            rpm = self.cmd_rpm
        rpm = np.where(waiting, self.hover, rpm)
        self.state = code
        for c in range(self.state_steps.shape[0]):
            self.state_steps[c] += (code == c) & alive
        return rpm
