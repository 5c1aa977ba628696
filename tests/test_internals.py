"""Controller internals as NAMED_VALUE_FLOAT / DEBUG_FLOAT_ARRAY (mavlink_bridge.internals)."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as ml

from mavlink_bridge.internals import InternalsStream, short_name

KEYS = tuple(f"{n}_{a}" for a in ("roll", "pitch", "yaw") for n in ("sigma", "s", "theta0", "theta1", "theta2",
                                                                     "theta3", "theta4"))


def test_short_names_fit_named_value_float_and_stay_unique():
    assert [short_name(k) for k in ("sigma_roll", "s_pitch", "theta3_yaw", "integral_roll", "u_yaw")] == [
        "sig_r", "s_p", "th3_y", "int_r", "u_y"]
    s = InternalsStream("aismc", KEYS, "named", 10.0)
    assert len(s.short) == 24 and all(len(n) <= 10 for n in s.short)


def test_the_rate_is_in_sample_time_and_a_gap_does_not_burst():
    s = InternalsStream("aismc", KEYS, "array", 10.0)
    sent = []
    for k in range(100):  # 1 s at 100 Hz
        t = k * 0.01
        if t >= s.next_t:
            sent.append(round(t, 6))
            s.messages(t, [0.0] * 24)
    assert len(sent) == 10 and sent[:3] == [0.0, 0.1, 0.2]
    s.messages(5.0, [0.0] * 24)  # after a gap: the next one a period later, not a catch-up burst
    assert s.next_t == pytest.approx(5.1)


def test_array_and_named_messages_carry_the_values_in_key_order():
    values = [float(i) for i in range(24)]
    (arr,) = InternalsStream("aismc", KEYS, "array", 1.0).messages(2.5, values)
    mav = ml.MAVLink(None, 1, 191)
    arr = mav.decode(bytearray(arr.pack(mav)))  # as a ground station reads it
    assert arr.time_usec == 2_500_000 and arr.name == "aismc" and list(arr.data[:24]) == values
    named = [mav.decode(bytearray(m.pack(mav))) for m in InternalsStream("aismc", KEYS, "named", 1.0).messages(2.5, values)]
    assert [(m.name, m.value, m.time_boot_ms) for m in named[:2]] == [("sig_r", 0.0, 2500), ("s_r", 1.0, 2500)]


def test_set_message_interval_for_our_message_only():
    s = InternalsStream("aismc", KEYS, "array", 0.0)
    assert s.next_t == float("inf")  # off
    assert s.set_interval_us(ml.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY, 50_000) and s.rate_hz == 20.0
    assert not s.set_interval_us(ml.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, 50_000)
    assert s.set_interval_us(ml.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY, -1) and s.rate_hz == 0.0
    with pytest.raises(ValueError, match="internals mode"):
        InternalsStream("aismc", KEYS, "csv")
