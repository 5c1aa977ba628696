"""Tests for controller.authority: torque authority, the largest holdable single-rotor loss and the torque
request a loss needs, each checked against the mixer's own forward model (eq. (2))."""

from __future__ import annotations

import math

import pytest

from controller.authority import (hover_speeds_sq, loss_torque, max_single_rotor_loss, torque_authority,
                                  vehicle_info)
from controller.mixer import Mixer
from controller.types import Torque

MIXER = Mixer(0.243, 2.02e-7, 4.18e-9, 0.0, 8000.0)  # Table I with our rotor limits (paper-quad.yaml)
HOVER_N = 1.590 * 9.81
E = HOVER_N / (4 * 2.02e-7)  # hover w^2, rpm^2


def test_paper_vehicle_authority_closed_form():
    s = 2.02e-7 * 0.243 / math.sqrt(2.0)
    assert torque_authority(MIXER, HOVER_N) == pytest.approx((4 * s * E, 4 * s * E, 4 * 4.18e-9 * E), rel=1e-12)
    assert torque_authority(MIXER, HOVER_N) == pytest.approx((2.680, 2.680, 0.3228), abs=1e-3)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_authority_is_the_edge_of_what_the_mixer_can_give(axis):
    """At the authority (one axis alone, hover thrust) the mixer meets the request; 0.1 % more saturates."""
    tau = torque_authority(MIXER, HOVER_N)[axis]
    for scale, saturated in ((1.0 - 1e-9, False), (1.001, True)):
        req = [0.0, 0.0, 0.0]
        req[axis] = scale * tau
        out = MIXER.mix(Torque(*req), HOVER_N)
        assert out.saturated[axis] is saturated


@pytest.mark.parametrize("rotor", [1, 2, 3, 4])
def test_loss_limit_puts_the_damaged_rotor_at_top_speed_with_zero_torque(rotor):
    limit = max_single_rotor_loss(MIXER, HOVER_N, rotor)
    assert limit == pytest.approx(1.0 - E / 8000.0 ** 2, abs=1e-8)
    w = hover_speeds_sq(MIXER, HOVER_N, rotor, limit)
    assert w[rotor - 1] == pytest.approx(8000.0 ** 2, rel=1e-7)
    eff = [1.0] * 4
    eff[rotor - 1] = 1.0 - limit
    true = MIXER.forward_sq(*(w[i] * eff[i] for i in range(4)))
    assert true[:3] == pytest.approx((0.0, 0.0, 0.0), abs=1e-9) and true[3] == pytest.approx(HOVER_N)


def test_thrust_only_loss_is_limited_elsewhere_and_still_balances_yaw():
    """Thrust lost, drag kept: the yaw row no longer cancels by symmetry; the hover solution still has
    zero torque with the damaged rotor's full drag, and the limit is larger (93 % here)."""
    limit = max_single_rotor_loss(MIXER, HOVER_N, 1, drag_fraction=0.0)
    assert limit == pytest.approx(0.931, abs=1e-3)
    w = hover_speeds_sq(MIXER, HOVER_N, 1, 0.5, 0.0)
    s = 2.02e-7 * 0.243 / math.sqrt(2.0)
    t = [0.5 * w[0], w[1], w[2], w[3]]  # thrust-weighted w^2
    assert s * (t[1] + t[2] - t[0] - t[3]) == pytest.approx(0.0, abs=1e-9)
    assert s * (t[0] + t[2] - t[1] - t[3]) == pytest.approx(0.0, abs=1e-9)
    assert 4.18e-9 * (w[2] + w[3] - w[0] - w[1]) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("loss", [0.1, 0.3, 0.6, 0.69])
def test_loss_torque_is_what_the_nominal_mixer_reads_at_the_balanced_speeds(loss):
    """The speeds with the nominal w^2 sum and zero true torque read, in the nominal model, as
    loss_torque on each axis."""
    k = 1.0 - loss
    w = (4 * E / (1 + 3 * k),) + (4 * E * k / (1 + 3 * k),) * 3
    assert sum(w) == pytest.approx(4 * E)
    true = MIXER.forward_sq(w[0] * k, w[1], w[2], w[3])
    assert true[:3] == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    nominal = MIXER.forward_sq(*w)
    assert tuple(abs(x) for x in nominal[:3]) == pytest.approx(loss_torque(MIXER, HOVER_N, loss), rel=1e-9)


def test_vehicle_info_refuses_bad_sensor_numbers():
    with pytest.raises(ValueError, match=r"^angle_noise_std_rad: expected a finite number >= 0"):
        vehicle_info(MIXER, HOVER_N, -1.0, 0.0, 0.01)
    with pytest.raises(ValueError, match=r"^control_period_s: expected a positive number"):
        vehicle_info(MIXER, HOVER_N, 0.0, 0.0, 0.0)


def test_px4_unit_torque_is_the_normalised_pseudo_inverse_of_the_effectiveness():
    """PX4's allocation: pinv of the effectiveness (torque per unit command, one unit = the rotor's w^2
    range), roll/pitch columns scaled by sqrt(max col norm^2 / (n / 2)), yaw by its largest entry; the
    torque of a unit command is then what the normalised column makes the rotors produce."""
    import numpy as np

    from controller.authority import px4_unit_torque
    from controller.mixer import Mixer

    mixer = Mixer(0.243, 2.02e-7, 4.18e-9, 0.0, 8000.0)
    span = 8000.0 ** 2
    k = 2.02e-7 * 0.243 / math.sqrt(2.0)
    signs = np.array([[-1, 1, 1, -1], [1, -1, 1, -1], [1, 1, -1, -1]], dtype=float)  # any quad-X sign pattern
    eff = np.vstack([signs * np.array([[k], [k], [4.18e-9]]) * span, np.full((1, 4), 2.02e-7 * span)])
    mix = np.linalg.pinv(eff)
    scale_rp = math.sqrt(max(np.sum(mix[:, 0] ** 2), np.sum(mix[:, 1] ** 2)) / 2.0)
    unit = [eff[i] @ (mix[:, i] / s) for i, s in ((0, scale_rp), (1, scale_rp), (2, mix[:, 2].max()))]
    assert px4_unit_torque(mixer) == pytest.approx(unit, rel=1e-9)
    assert px4_unit_torque(mixer) == pytest.approx((6.283, 6.283, 1.070), abs=1e-3)
