"""What the vehicle and its sensor allow a controller: torque authority, the largest holdable rotor loss.

Contract: pure functions of a :class:`~controller.mixer.Mixer` (rotor geometry, coefficients, speed
limits) and a collective thrust (N). :class:`VehicleInfo` carries the result to a controller through
:func:`controller.registry.make_controller` (``vehicle=``); ``sitl.runner.build_control_stack`` builds it
once per run with :func:`vehicle_info`. No I/O.

Definitions (squared speeds ``w_i^2`` in rpm^2, each in ``[w_min^2, w_max^2]``):

* Torque authority of an axis, N m: the largest torque of that axis alone (the other two zero) that the
  rotors can produce while the collective thrust stays ``thrust_n``. For a quad-X at hover thrust with
  ``w_min = 0`` this is ``4 k e`` with ``e = thrust / (4 b)`` the hover ``w^2`` (a rotor pair goes to
  zero) unless ``w_max^2 < 2 e`` (then ``4 k (w_max^2 - e)``), ``k = b l / sqrt(2)`` on roll/pitch and
  ``k = d`` on yaw. The paper's vehicle: 2.68 N m on roll and pitch, 0.323 N m on yaw.
* Largest holdable loss on one rotor: the largest ``loss`` for which, with rotor ``i`` giving
  ``1 - loss`` of its thrust and drag, some speeds in range give the hover thrust and zero torque on all
  three axes. Four equations, four unknowns: the solution is unique, so the limit is where it leaves the
  speed range. Thrust and drag scale together, so zero torque forces equal effective thrust on all four
  rotors; the damaged one needs ``w^2 = e / (1 - loss)``, hence ``loss_max = 1 - e / w_max^2``:
  0.698 for the paper's vehicle (the damaged rotor at 8000 rpm). With ``thrust_loss != drag_loss`` the
  yaw row no longer cancels and the limit moves; :func:`max_single_rotor_loss` solves the general case.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

from .mixer import Mixer

__all__ = ["VehicleInfo", "torque_authority", "vehicle_info", "hover_speeds_sq", "max_single_rotor_loss",
           "loss_torque", "px4_unit_torque"]

Vec3 = tuple[float, float, float]
_SQRT2 = math.sqrt(2.0)


class VehicleInfo(NamedTuple):
    """What a controller may know about the vehicle and its sensor (nominal values).

    ``torque_authority_nm``: per-axis torque authority at the nominal thrust (see the module docstring);
    ``angle_noise_std_rad`` and ``rate_noise_std_rad_s``: 1-sigma white noise of the measured Euler
    angles and body rates; ``control_period_s``: the nominal sample period of the loop;
    ``fault_torque_nm``: the per-axis torque request that holds the largest holdable single-rotor loss
    (:func:`loss_torque` at :func:`max_single_rotor_loss`, worst rotor); ``px4_unit_torque_nm``: the torque
    of one unit of PX4's normalised torque on each axis (:func:`px4_unit_torque`).
    """

    torque_authority_nm: Vec3
    angle_noise_std_rad: float
    rate_noise_std_rad_s: float
    control_period_s: float
    fault_torque_nm: Vec3
    px4_unit_torque_nm: Vec3


def _row_gains(mixer: Mixer) -> Vec3:
    """Torque per unit of ``w^2`` differential on each axis, N m rpm^-2."""
    s = mixer.thrust_coeff_n_per_rpm2 * mixer.arm_length_m / _SQRT2
    return (s, s, mixer.drag_coeff_nm_per_rpm2)


def torque_authority(mixer: Mixer, thrust_n: float) -> Vec3:
    """Per-axis torque authority (N m) at collective thrust ``thrust_n`` (N); see the module docstring."""
    e = thrust_n / (4.0 * mixer.thrust_coeff_n_per_rpm2)
    lo, hi = mixer.rotor_min_rpm ** 2, mixer.rotor_max_rpm ** 2
    if not lo <= e <= hi:
        raise ValueError(f"thrust_n={thrust_n!r} N is outside what the rotors can give at equal speeds")
    half_range = min(e - lo, hi - e)  # every axis moves two rotors up and two down by the same w^2
    return tuple(4.0 * k * half_range for k in _row_gains(mixer))  # type: ignore[return-value]


def vehicle_info(
    mixer: Mixer, thrust_n: float, angle_noise_std_rad: float, rate_noise_std_rad_s: float, control_period_s: float
) -> VehicleInfo:
    """The :class:`VehicleInfo` of a run: the mixer's authority at ``thrust_n`` plus the sensor and period."""
    for name, value in (("angle_noise_std_rad", angle_noise_std_rad), ("rate_noise_std_rad_s", rate_noise_std_rad_s)):
        if not (math.isfinite(value) and value >= 0.0):
            raise ValueError(f"{name}: expected a finite number >= 0, got {value!r}")
    if not (math.isfinite(control_period_s) and control_period_s > 0.0):
        raise ValueError(f"control_period_s: expected a positive number, got {control_period_s!r}")
    worst_loss = max(max_single_rotor_loss(mixer, thrust_n, rotor) for rotor in (1, 2, 3, 4))
    return VehicleInfo(torque_authority(mixer, thrust_n), float(angle_noise_std_rad), float(rate_noise_std_rad_s),
                       float(control_period_s), loss_torque(mixer, thrust_n, worst_loss), px4_unit_torque(mixer))


def px4_unit_torque(mixer: Mixer) -> Vec3:
    """Torque (N m) of one unit of PX4's normalised roll, pitch and yaw torque on this quad-X.

    PX4's control allocation (``ControlAllocationPseudoInverse``) takes the pseudo-inverse of the
    effectiveness matrix, whose columns are each actuator's torque per unit of command (command in [0, 1],
    thrust linear in it up to the rotor's maximum, so one unit is ``w_max^2 - w_min^2`` of ``w^2``), then
    scales the roll and pitch columns by ``sqrt(max(|col_roll|^2, |col_pitch|^2) / (n / 2))`` and the yaw
    column by its largest entry. For a quad-X with row gain ``k`` that makes a unit roll or pitch command
    move every rotor by ``1 / sqrt(2)`` of its range (torque ``2 sqrt(2) k R``) and a unit yaw command by
    its whole range (``4 d R``), ``R = w_max^2 - w_min^2``: 6.28 N m on roll and pitch and 1.07 N m on yaw
    for the paper's vehicle, against a torque authority at hover of 2.68 and 0.323 N m.
    """
    span = mixer.rotor_max_rpm ** 2 - mixer.rotor_min_rpm ** 2
    k_roll, k_pitch, k_yaw = _row_gains(mixer)
    return (2.0 * _SQRT2 * k_roll * span, 2.0 * _SQRT2 * k_pitch * span, 4.0 * k_yaw * span)


def hover_speeds_sq(
    mixer: Mixer, thrust_n: float, rotor: int, thrust_loss: float, drag_loss: float | None = None
) -> tuple[float, float, float, float]:
    """Squared speeds (rpm^2) giving ``thrust_n`` and zero torque with rotor ``rotor`` (1..4) damaged.

    The damaged rotor gives ``1 - thrust_loss`` of its thrust and ``1 - drag_loss`` of its drag
    (``drag_loss`` defaults to ``thrust_loss``). No speed limits are applied.
    """
    if rotor not in (1, 2, 3, 4):
        raise ValueError(f"rotor: expected 1..4, got {rotor!r}")
    drag_loss = thrust_loss if drag_loss is None else drag_loss
    kt = [1.0, 1.0, 1.0, 1.0]
    kd = [1.0, 1.0, 1.0, 1.0]
    kt[rotor - 1] = 1.0 - thrust_loss
    kd[rotor - 1] = 1.0 - drag_loss
    if min(kt) <= 0.0:
        return (math.inf,) * 4  # type: ignore[return-value]
    # Effective thrusts T_i = b kt_i w_i^2. Roll and pitch zero give T1 = T2 and T3 = T4 (eq. (2) rows);
    # yaw zero gives (d/b) (kd1/kt1 T1 + kd2/kt2 T2) = (d/b) (kd3/kt3 T3 + kd4/kt4 T4); the sum is thrust_n.
    r = [kd[i] / kt[i] for i in range(4)]
    # T1 = T2 = A, T3 = T4 = B: A (r1 + r2) = B (r3 + r4), 2 A + 2 B = thrust_n.
    a_share = (r[2] + r[3]) / (r[0] + r[1] + r[2] + r[3])
    thrusts = (thrust_n * a_share / 2.0,) * 2 + (thrust_n * (1.0 - a_share) / 2.0,) * 2
    b = mixer.thrust_coeff_n_per_rpm2
    return tuple(thrusts[i] / (b * kt[i]) for i in range(4))  # type: ignore[return-value]


def max_single_rotor_loss(
    mixer: Mixer, thrust_n: float, rotor: int, drag_fraction: float = 1.0, tol: float = 1e-9
) -> float:
    """Largest thrust loss of rotor ``rotor`` at which hover (``thrust_n``, zero torque) is still feasible.

    The drag loss is ``drag_fraction`` times the thrust loss (1.0: both scale together, the paper's fault).
    Found by bisection on the closed-form hover speeds of :func:`hover_speeds_sq` (the feasible losses are
    an interval starting at 0); a pure function of its numbers, so it is remembered (every run builds its
    controller's :class:`VehicleInfo`, and a sweep builds thousands for the same vehicle).
    """
    return _max_single_rotor_loss(mixer.arm_length_m, mixer.thrust_coeff_n_per_rpm2, mixer.drag_coeff_nm_per_rpm2,
                                  mixer.rotor_min_rpm, mixer.rotor_max_rpm, thrust_n, rotor, drag_fraction, tol)


@functools.lru_cache(maxsize=1024)
def _max_single_rotor_loss(arm_length_m: float, thrust_coeff: float, drag_coeff: float, rotor_min_rpm: float,
                           rotor_max_rpm: float, thrust_n: float, rotor: int, drag_fraction: float,
                           tol: float) -> float:
    mixer = Mixer(arm_length_m, thrust_coeff, drag_coeff, rotor_min_rpm, rotor_max_rpm)
    lo_sq, hi_sq = mixer.rotor_min_rpm ** 2, mixer.rotor_max_rpm ** 2

    def feasible(loss: float) -> bool:
        w = hover_speeds_sq(mixer, thrust_n, rotor, loss, min(1.0, drag_fraction * loss))
        return all(lo_sq <= x <= hi_sq for x in w)

    if not feasible(0.0):
        return 0.0
    a, b = 0.0, 1.0
    while b - a > tol:
        m = 0.5 * (a + b)
        a, b = (m, b) if feasible(m) else (a, m)
    return a


def loss_torque(mixer: Mixer, thrust_n: float, loss: float) -> Vec3:
    """Torque request (N m, magnitude per axis) that holds zero true torque after a ``loss`` on one rotor.

    In the controller's nominal model, with the mixer holding the nominal collective ``thrust_n`` (the
    attitude-only bench): the solution of :func:`hover_speeds_sq` for that ``w^2`` sum puts the damaged
    rotor at ``4 e / (1 + 3 k)`` and the others at ``4 e k / (1 + 3 k)`` (``k = 1 - loss``), which the
    nominal mixer reads as ``4 g e loss / (4 - 3 loss)`` on each axis (``g`` the row gain). It grows faster
    than the loss: the damaged rotor is asked to spin faster and loses the same fraction of more thrust.
    """
    e = thrust_n / (4.0 * mixer.thrust_coeff_n_per_rpm2)
    return tuple(4.0 * k * e * loss / (4.0 - 3.0 * loss) for k in _row_gains(mixer))  # type: ignore[return-value]
