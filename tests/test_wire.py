"""Conversions at the MAVLink edge, each checked as a round trip."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavlink_bridge.wire import euler_from_quaternion_wxyz, f32, quaternion_wxyz

EULER_CASES = [
    (0.0, 0.0, 0.0),
    (0.2, 0.0, 0.0),
    (0.0, -0.3, 0.0),
    (0.0, 0.0, 3.0),
    (0.3, -0.2, 0.5),
    (-2.9, 1.2, -3.1),
    (3.1, -1.5, 2.0),
]


@pytest.mark.parametrize("roll, pitch, yaw", EULER_CASES)
def test_euler_quaternion_euler_round_trip(roll, pitch, yaw):
    q = quaternion_wxyz(roll, pitch, yaw)
    assert math.isclose(sum(c * c for c in q), 1.0, abs_tol=1e-15)
    np.testing.assert_allclose(euler_from_quaternion_wxyz(*q), (roll, pitch, yaw), rtol=0, atol=1e-12)
    # -q is the same rotation; a scaled q is normalised first.
    np.testing.assert_allclose(euler_from_quaternion_wxyz(*(-c for c in q)), (roll, pitch, yaw), rtol=0, atol=1e-12)
    np.testing.assert_allclose(euler_from_quaternion_wxyz(*(3.0 * c for c in q)), (roll, pitch, yaw), rtol=0, atol=1e-12)


@pytest.mark.parametrize("roll, pitch, yaw", EULER_CASES)
def test_float32_quaternion_decodes_to_within_float32_rounding(roll, pitch, yaw):
    q32 = [f32(c) for c in quaternion_wxyz(roll, pitch, yaw)]
    np.testing.assert_allclose(euler_from_quaternion_wxyz(*q32), (roll, pitch, yaw), rtol=0, atol=2e-6 / math.cos(pitch))


def test_quaternion_euler_quaternion_round_trip_up_to_sign():
    rng = np.random.default_rng(3)
    for q in rng.normal(size=(200, 4)):
        q /= np.linalg.norm(q)
        back = np.array(quaternion_wxyz(*euler_from_quaternion_wxyz(*q)))
        sign = 1.0 if float(back @ q) > 0 else -1.0
        np.testing.assert_allclose(sign * back, q, rtol=0, atol=1e-9)


def test_gimbal_lock_pitch_is_clamped():
    # Rounding can put 2 (w y - z x) slightly above 1; the pitch must still be +-pi/2, not NaN.
    roll, pitch, yaw = euler_from_quaternion_wxyz(math.sqrt(0.5) * (1 + 1e-16), 0.0, math.sqrt(0.5), 0.0)
    assert pitch == pytest.approx(math.pi / 2, abs=1e-7) and math.isfinite(roll) and math.isfinite(yaw)


@pytest.mark.parametrize("q", [(0.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 0.0), (math.inf, 0.0, 0.0, 1.0)])
def test_invalid_quaternion_raises_naming_it(q):
    with pytest.raises(ValueError, match="quaternion"):
        euler_from_quaternion_wxyz(*q)


# --------------------------------------------------------------------------------------------------
# The in-process wire rounding is what a MAVLink receiver decodes


def _roundtrip(msg):  # pack with pymavlink, parse back: what the other side of the socket sees
    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    return mav.parse_char(msg.pack(mav))


_YAWS = [0.0, 1.0, -1.0, math.pi, -math.pi, math.nextafter(math.pi, 4.0), math.nextafter(-math.pi, 0.0), 7.5, -9.0,
         40.0, float("nan")]


@pytest.mark.parametrize("yaw", _YAWS)
def test_wire_attitude_is_the_decoded_attitude_message(yaw: float) -> None:
    from pymavlink.dialects.v20 import common

    from controller.kinematics import wrap_pi
    from controller.types import Attitude
    from mavlink_bridge.wire import attitude_fields, wire_attitude

    rng = np.random.default_rng(3)
    for t_s in (0.0, 0.0104999, 1.2345, 29.99):
        roll, pitch, p, q, r = rng.normal(0.0, 1.0, 5).tolist()
        meas = Attitude(roll, pitch, yaw, p, q, r)
        fields = attitude_fields(t_s, meas)
        assert fields[0] == int(round(t_s * 1000.0)) and fields[1:3] == (roll, pitch) and fields[4:] == (p, q, r)
        assert fields[3] == wrap_pi(yaw) or (math.isnan(yaw) and math.isnan(fields[3]))
        got = _roundtrip(common.MAVLink_attitude_message(*fields))
        t_w, m_w = wire_attitude(t_s, meas)
        assert type(m_w) is Attitude and t_w == got.time_boot_ms / 1000.0
        want = (got.roll, got.pitch, got.yaw, got.rollspeed, got.pitchspeed, got.yawspeed)
        assert np.array_equal(np.array(m_w), np.array(want), equal_nan=True)


def test_wire_controls_and_back_are_the_decoded_actuator_message() -> None:
    from pymavlink.dialects.v20 import common

    from mavlink_bridge.wire import controls_to_rpm, rpm_to_controls, wire_controls, wire_rotor_rpm

    lo, hi = 1000.0, 9000.0
    rng = np.random.default_rng(4)
    for rpm in [tuple(rng.uniform(lo, hi, 4).tolist()) for _ in range(50)] + [(lo, hi, lo, hi)]:
        got = _roundtrip(common.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, rpm_to_controls(rpm, lo, hi)))
        assert wire_controls(rpm, lo, hi) == tuple(got.controls)
        span = hi - lo
        assert wire_rotor_rpm(rpm, lo, hi) == controls_to_rpm(got.controls, lo, hi) == tuple(
            lo + c * span for c in got.controls[:4])
    assert len(wire_controls((lo, hi), lo, hi)) == 8  # fewer rotors: the rest of the eight are 0


@pytest.mark.parametrize("bad, reason", [(float("nan"), "non_finite"), (float("inf"), "non_finite"),
                                         (-1e-9, "out_of_range"), (1.0000001, "out_of_range")])
def test_controls_to_rpm_rejects_naming_the_control(bad: float, reason: str) -> None:
    from mavlink_bridge.wire import CommandRejected, controls_to_rpm

    for i in range(4):
        controls = [0.5] * 8
        controls[i] = bad
        with pytest.raises(CommandRejected, match=rf"^{reason}: controls\[{i}\]") as exc:
            controls_to_rpm(controls, 0.0, 100.0)
        assert exc.value.reason == reason
    assert controls_to_rpm([0.0, 1.0, 0.25, 0.5] + [float("nan")] * 4, 0.0, 100.0) == (0.0, 100.0, 25.0, 50.0)


@pytest.mark.parametrize("rate_hz", [50.0, 100.0, 250.0, 333.0, 1000.0])
def test_sample_of_inverts_answer_usec_at_the_loops_sample_times(rate_hz: float) -> None:
    from mavlink_bridge.wire import answer_usec, sample_of

    period = 1.0 / rate_hz
    for j in range(0, 3000, 7):
        usec = answer_usec(j * period)
        assert sample_of(usec, 3000, rate_hz) == j
        assert sample_of(usec + 1, 3000, rate_hz) == -1 or answer_usec(sample_of(usec + 1, 3000, rate_hz) * period) == usec + 1
