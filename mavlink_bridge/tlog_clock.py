"""The one time base of every tlog of a run: the vehicle's clock (no sockets).

Every tlog entry is stamped with a Unix time in microseconds (the format mavlogdump and MAVExplorer read).
The stamp is **the vehicle's clock**, what its SYSTEM_TIME says: in lockstep and freerun the run's epoch
(the wall clock at step 0) plus the simulated time, in realtime the wall clock. The flight model stamps
``telemetry.tlog`` with it directly. The companion, which has no clock of the vehicle's, uses
:class:`VehicleTimeClock`: the epoch from the vehicle's latest SYSTEM_TIME (``time_unix_usec -
time_boot_ms``) plus the time of the newest sample it has received, never going back; before the first
SYSTEM_TIME, the wall clock (which is earlier than any vehicle stamp of the run). So the two tlogs of
one run can be read side by side and each one's time runs forward.
"""

from __future__ import annotations

import time

__all__ = ["VehicleTimeClock"]


class VehicleTimeClock:
    """``clock()`` -> the tlog stamp (us). Feed it :meth:`system_time` and :meth:`sample`."""

    __slots__ = ("epoch_us", "sample_us", "last_us")

    def __init__(self) -> None:
        self.epoch_us: int | None = None
        self.sample_us = 0
        self.last_us = 0

    def system_time(self, time_unix_usec: int, time_boot_ms: int) -> None:
        self.epoch_us = time_unix_usec - time_boot_ms * 1000

    def sample(self, time_boot_ms: int) -> None:
        self.sample_us = time_boot_ms * 1000

    def __call__(self) -> int:
        now = int(time.time() * 1e6) if self.epoch_us is None else self.epoch_us + self.sample_us
        if now < self.last_us:
            return self.last_us
        self.last_us = now
        return now
