"""The companion's tlog stamps in the vehicle's time base (mavlink_bridge.tlog_clock)."""

from __future__ import annotations

import time

from mavlink_bridge.tlog_clock import VehicleTimeClock


def test_wall_clock_until_the_vehicle_says_its_time_then_epoch_plus_sample_time_never_backwards():
    c = VehicleTimeClock()
    wall = c()
    assert abs(wall - time.time() * 1e6) < 5e6
    epoch = int(time.time() * 1e6) + 1_000_000  # a lockstep run started just now
    c.system_time(epoch + 3_000, 3)  # SYSTEM_TIME at t = 3 ms
    c.sample(250)
    assert c() == epoch + 250_000
    c.sample(100)  # an older sample (reordered): the stamp holds
    assert c() == epoch + 250_000
