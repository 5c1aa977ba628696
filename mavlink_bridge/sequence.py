"""MAVLink sequence numbers of one source: duplicates, losses and late arrivals, from the 8-bit ``seq``.

A receiver's view of what a link did (:mod:`aismc_sitl.companion` keeps one tracker per
(system, component)); pure bookkeeping, no sockets.
"""

from __future__ import annotations

__all__ = ["SeqTracker", "NEW", "DUPLICATE", "LATE", "RESYNC_SILENCE_S"]

NEW, DUPLICATE, LATE = 0, 1, 2  # what check() says of an arriving sequence number

RESYNC_SILENCE_S = 0.25  # a source silent this long has no frames "in flight" to arrive late any more


class SeqTracker:
    """MAVLink sequence numbers of one (system, component): duplicates, losses, late arrivals.

    ``seen[s]`` says whether ``s`` arrived during the last lap of 256; a step forward of ``d`` (1..127)
    marks the ``d - 1`` numbers jumped over as lost and unseen, a step back finds the number either seen
    (a duplicate) or jumped over (a late message: no longer lost, counted reordered).

    After a silence of ``RESYNC_SILENCE_S`` or more (an outage, a frozen peer) a step "back" of 128..255 is
    not a late or repeated frame (a reordering window is milliseconds) but a jump forward over an unknown
    number of laps: it counts ``d - 1`` lost, a lower bound, and the lap starts afresh (``resyncs``). Rates
    cannot settle the laps: a lockstep vehicle is silent while it waits, without losing anything. ``t`` is
    the arrival time (monotonic s) of the newest frame.
    """

    __slots__ = ("last", "seen", "received", "lost", "duplicates", "reordered", "resyncs", "t")

    def __init__(self, seq: int, now: float = 0.0):
        self.last = seq
        self.seen = bytearray(256)
        self.seen[seq] = 1
        self.received = 1
        self.lost = self.duplicates = self.reordered = self.resyncs = 0
        self.t = now

    def check(self, seq: int, now: float = 0.0) -> int:
        self.received += 1
        d = (seq - self.last) & 255
        seen = self.seen
        silence = now - self.t
        self.t = now
        if d >= 128 and silence >= RESYNC_SILENCE_S:
            self.lost += d - 1
            self.resyncs += 1
            self.seen = bytearray(256)
            self.seen[seq] = 1
            self.last = seq
            return NEW
        if d == 1:
            seen[seq] = 1
            self.last = seq
            return NEW
        if d == 0:
            self.duplicates += 1
            return DUPLICATE
        if d < 128:
            self.lost += d - 1
            last = self.last
            for k in range(1, d):
                seen[(last + k) & 255] = 0
            seen[seq] = 1
            self.last = seq
            return NEW
        if seen[seq]:
            self.duplicates += 1
            return DUPLICATE
        seen[seq] = 1
        self.lost -= 1
        self.reordered += 1
        return LATE

    def as_dict(self) -> dict[str, int]:
        return {"received": self.received, "lost_by_seq": self.lost, "duplicates": self.duplicates,
                "reordered": self.reordered, "resyncs": self.resyncs}
