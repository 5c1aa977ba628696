"""PX4's default gains carried to another airframe by keeping their closed-loop rate dynamics.

Contract: pure functions. :func:`reference_rate_plant` gives, per axis, the body angular acceleration
(rad/s^2) one unit of PX4's normalised torque produces on a reference airframe; :func:`rate_gain_scale`
the factor by which PX4's normalised rate gains must be multiplied on another vehicle so that every
rate-loop gain in SI units per inertia (``rate_p * unit / J`` in 1/s, ``rate_i * unit / J`` in 1/s^2,
``rate_d * unit / J`` dimensionless, likewise ``rate_ff``) is the reference's. The angle P (already
1/s), the rate limits (rad/s), the integrator limit and the output limit (fractions of the normalised
range) need no scaling. No I/O.

Why: PX4's defaults (``MC_*RATE_*``) are set for the x500 of PX4's Gazebo SITL, the airframe
``4001_gz_x500`` starts. Their meaning there is a rate-loop pole ``rate_p * unit / J``: 38 rad/s on roll
and pitch, 3.6 rad/s on yaw (:data:`X500`). The paper's vehicle (Table I), with 5x the inertia and
rotors whose normalised unit is 6.28 / 1.07 N m, gets 8.8 and 1.5 rad/s from the same numbers. The
``scaled`` preset of ``scenarios/gains/px4.yaml`` multiplies them by :func:`rate_gain_scale` instead.

The reference's unit torque is the torque one unit moves at hover on the SITL x500: PX4's allocation
(``ControlAllocationPseudoInverse``, normalised as :func:`controller.authority.px4_unit_torque` states)
moves each rotor's command by ``1 / sqrt(2)`` of its range for a unit roll or pitch and by the whole
range for a unit yaw; the Gazebo bridge maps a command ``c`` in [0, 1] to the rotor speed
``w = w_min + c (w_max - w_min)`` rad/s (``SIM_GZ_EC_MIN`` / ``SIM_GZ_EC_MAX``), and the motor model
gives thrust ``k_f w^2`` and drag torque ``k_m k_f w^2``; so near hover speed ``w_h`` one unit of
command is ``2 w_h (w_max - w_min)`` of ``w^2`` (the small-signal gain the rate loop sees; the secant
``w_max^2 - w_min^2`` of PX4's linear-thrust assumption, ``THR_MDL_FAC = 0``, is 25 % smaller).
On this bench a unit is exactly :func:`~controller.authority.px4_unit_torque` (the bench's mixer
realises the requested torque), so no such correction applies here.

Simplification, stated: the x500's allocation geometry (``CA_ROTOR*_PX`` = 0.13 m, ``CA_ROTOR*_PY`` =
0.20 / 0.22 m) is rectangular while its model (rotors at +-0.174 m, x and y) is square. With that
geometry PX4's normalisation gives pitch the ``1 / sqrt(2)`` and roll about 0.6 of it; we take the
symmetric value (the pitch axis's) for both, as the square model and the symmetric defaults suggest.
"""

from __future__ import annotations

import math
from typing import NamedTuple

__all__ = ["ReferenceAirframe", "X500", "REFERENCE_AIRFRAMES", "reference_rate_plant", "rate_gain_scale"]

Vec3 = tuple[float, float, float]
_SQRT2 = math.sqrt(2.0)


class ReferenceAirframe(NamedTuple):
    """A quad-X whose PX4 gains are the reference (SI units; rotors at ``(+-arm_xy_m, +-arm_xy_m)``)."""

    inertia_kg_m2: Vec3  # body inertia about x, y, z
    mass_kg: float  # everything the rotors carry (frame and rotors)
    gravity_m_s2: float
    arm_xy_m: float  # |x| = |y| of each rotor from the centre of mass
    motor_constant_n_per_rad2_s2: float  # thrust = k_f w^2, w in rad/s
    moment_constant_m: float  # drag torque = k_m * thrust
    rotor_min_rad_s: float  # speed at command 0
    rotor_max_rad_s: float  # speed at command 1


# PX4's SITL x500. Sources (PX4/PX4-gazebo-models, also vendored in PX4-Autopilot as
# Tools/simulation/gz/models): models/x500_base/model.sdf (base_link mass 2.0 kg, ixx = iyy = 0.0216667,
# izz = 0.04 kg m^2; four rotors of 0.0160769 kg at (+-0.174, +-0.174, 0.06) m); models/x500/model.sdf
# (MulticopterMotorModel: motorConstant 8.54858e-06 N s^2, momentConstant 0.016 m, maxRotVelocity 1000
# rad/s); PX4-Autopilot ROMFS/px4fmu_common/init.d-posix/airframes/4001_gz_x500 (SIM_GZ_EC_MIN1..4 = 150,
# SIM_GZ_EC_MAX1..4 = 1000 rad/s). Gazebo's default world gravity, 9.8 m/s^2.
X500 = ReferenceAirframe(
    inertia_kg_m2=(0.02166666666666667, 0.02166666666666667, 0.04000000000000001),
    mass_kg=2.0 + 4 * 0.016076923076923075,
    gravity_m_s2=9.8,
    arm_xy_m=0.174,
    motor_constant_n_per_rad2_s2=8.54858e-06,
    moment_constant_m=0.016,
    rotor_min_rad_s=150.0,
    rotor_max_rad_s=1000.0,
)
REFERENCE_AIRFRAMES = {"x500": X500}


def reference_unit_torque(ref: ReferenceAirframe) -> Vec3:
    """Torque (N m) of one unit of PX4's normalised roll, pitch, yaw torque on ``ref`` at hover.

    ``2 sqrt(2) k_f a dW`` on roll and pitch (``a`` = ``arm_xy_m``, the lever of each rotor about the
    axis), ``4 k_m k_f dW`` on yaw, ``dW = 2 w_h (w_max - w_min)`` the ``w^2`` of one unit of command
    at the hover speed ``w_h`` (module docstring).
    """
    w_h = math.sqrt(ref.mass_kg * ref.gravity_m_s2 / (4.0 * ref.motor_constant_n_per_rad2_s2))
    if not ref.rotor_min_rad_s <= w_h <= ref.rotor_max_rad_s:
        raise ValueError(f"reference airframe cannot hover: hover speed {w_h:.1f} rad/s outside its range")
    d_w2 = 2.0 * w_h * (ref.rotor_max_rad_s - ref.rotor_min_rad_s)
    k_rp = ref.motor_constant_n_per_rad2_s2 * ref.arm_xy_m
    k_y = ref.moment_constant_m * ref.motor_constant_n_per_rad2_s2
    return (2.0 * _SQRT2 * k_rp * d_w2, 2.0 * _SQRT2 * k_rp * d_w2, 4.0 * k_y * d_w2)


def reference_rate_plant(ref: ReferenceAirframe) -> Vec3:
    """Angular acceleration (rad/s^2) of one unit of PX4's normalised torque on ``ref``, per axis."""
    unit = reference_unit_torque(ref)
    return (unit[0] / ref.inertia_kg_m2[0], unit[1] / ref.inertia_kg_m2[1], unit[2] / ref.inertia_kg_m2[2])


def rate_gain_scale(ref: ReferenceAirframe, unit_torque_nm: Vec3, inertia_kg_m2: Vec3) -> Vec3:
    """Per-axis factor on PX4's rate P, I, D and FF that gives a vehicle ``ref``'s rate-loop dynamics.

    ``unit_torque_nm``: the vehicle's torque per unit of normalised torque
    (:func:`controller.authority.px4_unit_torque`); ``inertia_kg_m2``: its nominal inertia. The factor is
    ``(unit_ref / J_ref) / (unit / J)``, so ``scale * rate_p * unit / J == rate_p * unit_ref / J_ref``.
    """
    for name, v in (("unit_torque_nm", unit_torque_nm), ("inertia_kg_m2", inertia_kg_m2)):
        if len(v) != 3 or not all(math.isfinite(x) and x > 0.0 for x in v):
            raise ValueError(f"{name}: expected 3 positive numbers, got {v!r}")
    plant = reference_rate_plant(ref)
    return tuple(plant[i] * inertia_kg_m2[i] / unit_torque_nm[i] for i in range(3))  # type: ignore[return-value]
