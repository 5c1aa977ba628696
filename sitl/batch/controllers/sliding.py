"""The sliding surface of :mod:`controller.sliding` for N vehicles, axes stacked as ``(3, N)``: the same
products in the same order, so each element equals the scalar helper's."""

from __future__ import annotations

import numpy as np

from .aismc import _wrap_row
from .base import euler_rates_array

__all__ = ["surface_terms_array"]


def surface_terms_array(
    meas: np.ndarray, ref: np.ndarray, inertia: np.ndarray, slope: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(s, a_ff, f)``, each ``(3, N)``: ``s = e_dot + C e`` (rad/s), ``a_ff = x_d'' + C e_dot`` (rad/s^2),
    ``f`` the gyroscopic torque with the nominal inertia (N m); ``e = ref - measured``, yaw wrapped."""
    roll, pitch, _yaw, p, q, r = meas
    rates = euler_rates_array(roll, pitch, p, q, r)
    jx, jy, jz = inertia
    f = np.stack(((jy - jz) * q * r, (jz - jx) * p * r, (jx - jy) * p * q))
    e = ref[0] - meas[:3]
    e[2] = _wrap_row(e[2])
    e_dot = ref[1] - rates
    return e_dot + slope * e, ref[2] + slope * e_dot, f
