"""Attitude controllers for a quadrotor: pure maths, no I/O.

Contract: a controller (``AttitudeController`` in :mod:`controller.types`) takes the sample time (s),
the measured attitude (Euler ZYX angles in rad, FRD body rates in rad/s) and the reference (each angle
with three time derivatives) and returns body torques (N m). It reads no clock, opens no file or socket
and prints nothing; the caller (``sitl`` in process, ``mavlink_bridge`` across processes) passes time in.

Modules: ``types`` (value types), ``kinematics`` (body rates <-> Euler rates, angle wrapping),
``reference`` (reference signals and the live command filter), ``aismc`` / ``pid`` / ``smc`` (the paper's
controllers), ``aismc_derive`` (the robust AISMC's parameters derived from the vehicle), ``px4`` /
``smc_bl`` / ``stsmc`` (baselines: PX4's cascade, boundary-layer and super-twisting SMC), ``authority``
(torque authority and rotor-loss limits of a mixer), ``mixer`` (torques <-> rotor speeds, eq. (2)),
``stack`` (reference -> controller -> mixer), ``registry`` (controllers by name, gains from a mapping).
"""

from .registry import CONTROLLER_NAMES, gains_from_mapping, make_controller
from .types import Attitude, AttitudeController, AttitudeReference, AxisReference, Torque

__all__ = [
    "Attitude",
    "AttitudeController",
    "AttitudeReference",
    "AxisReference",
    "Torque",
    "CONTROLLER_NAMES",
    "gains_from_mapping",
    "make_controller",
]
