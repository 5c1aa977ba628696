"""The first-order sliding surface shared by the SMC baselines (:mod:`.smc`, :mod:`.smc_bl`, :mod:`.stsmc`).

Per axis, with ``e = angle_ref - angle`` (yaw wrapped to (-pi, pi]) and Euler rates from the body rates:

    s    = e_dot + C e                      (rad/s)
    a_ff = x_d'' + C e_dot                  (rad/s^2, the model feed-forward's acceleration)
    f    = the gyroscopic torque of eq. (4) with the nominal inertia (N m)

so that each law's torque is ``J a_ff - f + (its reaching term)``. Pure function, no state.
"""

from __future__ import annotations

from .kinematics import euler_rates, wrap_pi
from .types import Attitude, AttitudeReference

__all__ = ["surface_terms"]

Vec3 = tuple[float, float, float]


def surface_terms(
    meas: Attitude, ref: AttitudeReference, inertia_kg_m2: tuple[float, ...], slope_1_s: tuple[float, ...]
) -> tuple[Vec3, Vec3, Vec3]:
    """``(s, a_ff, f)`` per axis (roll, pitch, yaw); see the module docstring."""
    roll, pitch, yaw, p, q, r = meas
    rates = euler_rates(roll, pitch, p, q, r)
    jx, jy, jz = inertia_kg_m2
    f = ((jy - jz) * q * r, (jz - jx) * p * r, (jx - jy) * p * q)
    s = [0.0, 0.0, 0.0]
    a_ff = [0.0, 0.0, 0.0]
    for i, (angle, axref) in enumerate(zip((roll, pitch, yaw), ref)):
        e = axref.angle - angle
        if i == 2:
            e = wrap_pi(e)
        e_dot = axref.rate - rates[i]
        c = slope_1_s[i]
        s[i] = e_dot + c * e
        a_ff[i] = axref.accel + c * e_dot
    return (s[0], s[1], s[2]), (a_ff[0], a_ff[1], a_ff[2]), f
