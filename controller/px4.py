"""PX4-style cascaded attitude controller: angle P feeding a body-rate PID with feed-forward.

The structure of PX4's multicopter attitude controller (``mc_att_control``, AttitudeControl.cpp) and
rate controller (``mc_rate_control``, ``lib/rate_control`` RateControl.cpp), per axis:

    rate_sp  = clamp(angle_p * e_angle + rate_ref, -rate_max, rate_max)       (body rates, rad/s)
    torque_n = rate_k * (rate_p (rate_sp - rate) + integral - rate_d * rate_dot_f) + rate_ff * rate_sp
    integral += i_factor * rate_k * rate_i * (rate_sp - rate) dt,  clamped to [-int_lim, int_lim]
    i_factor = max(0, 1 - (rate_error / integrator_attenuation)^2)            (PX4's 400 deg/s)

``e_angle`` is the Euler-angle error (reference minus measured, yaw wrapped), turned into a body-rate
setpoint together with the reference's Euler rates (the feed-forward PX4 takes from the setpoint) through
the kinematics; PX4 uses the quaternion error, which equals this to first order near level. ``rate_dot_f``
is the measured body-rate derivative through a first-order low-pass (PX4's IMU_DGYRO_CUTOFF), and the
yaw torque goes through PX4's MC_YAW_TQ_CUTOFF low-pass. Anti-windup as PX4: while the mixer saturates an
axis in one direction (flags from :meth:`applied`), the integral may only move away from it.

Scaling. PX4's rate loop outputs a normalised torque in [-1, 1]; its control allocation maps one unit
to the torque :func:`controller.authority.px4_unit_torque` gives (the pseudo-inverse of the
effectiveness matrix, normalised as ``ControlAllocationPseudoInverse`` does: a unit roll or pitch command
moves each rotor by 1/sqrt(2) of its thrust range, a unit yaw command by the whole range). Here
``torque_nm = torque_n * unit`` with that unit (6.28 N m roll/pitch, 1.07 N m yaw for the paper's
vehicle), ``torque_n`` clamped to [-1, 1] (the output limit), so a default means on this airframe what
it means on a PX4 vehicle with these rotors. (An earlier version took the torque authority at hover,
2.68 / 0.323 N m, as the unit: 2.3x too little on roll and pitch and 3.3x on yaw, which made PX4's
default yaw loop a 0.46 rad/s rate pole.)

Reference airframe. With ``reference_airframe: x500`` the gains are PX4's values as on the x500 of PX4's
SITL: the rate P, I, D and FF run multiplied per axis by :func:`controller.px4_scaling.rate_gain_scale`,
so ``rate_p * unit / J`` (and I, D, FF likewise) is what it is on the x500 (:func:`effective_gains`;
``gains`` stays as given, :attr:`PX4.run_gains` is what runs, :attr:`PX4.derived` records the scaling).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from .numbers import is_real
from .authority import VehicleInfo
from .px4_scaling import REFERENCE_AIRFRAMES, rate_gain_scale
from .kinematics import body_rates, wrap_pi
from .types import Attitude, AttitudeReference, Torque, ZERO_TORQUE

__all__ = ["PX4Gains", "PX4", "NO_REFERENCE", "effective_gains"]

NO_REFERENCE = "none"

Vec3 = tuple[float, float, float]
_TELEMETRY_KEYS = ("rate_sp_p", "rate_sp_q", "rate_sp_r", "integral_roll", "integral_pitch", "integral_yaw")


@dataclass(frozen=True)
class PX4Gains:
    """PX4 parameters (roll, pitch, yaw) with PX4's units. Values live in ``scenarios/gains/px4.yaml``."""

    angle_p: Vec3  # MC_ROLL_P, MC_PITCH_P, MC_YAW_P: rad/s of rate setpoint per rad of error
    rate_max_deg_s: Vec3  # MC_ROLLRATE_MAX, MC_PITCHRATE_MAX, MC_YAWRATE_MAX, deg/s
    rate_p: Vec3  # MC_*RATE_P: normalised torque per rad/s
    rate_i: Vec3  # MC_*RATE_I: normalised torque per rad
    rate_d: Vec3  # MC_*RATE_D: normalised torque per rad/s^2
    rate_ff: Vec3  # MC_*RATE_FF: normalised torque per rad/s of setpoint
    rate_k: Vec3  # MC_*RATE_K: scales P, I and D
    int_lim: Vec3  # MC_RR_INT_LIM, MC_PR_INT_LIM, MC_YR_INT_LIM: normalised torque
    integrator_attenuation_deg_s: float  # rate error at which PX4's i_factor reaches 0 (400 deg/s)
    dgyro_cutoff_hz: float  # IMU_DGYRO_CUTOFF: low-pass of the rate derivative for the D term
    yaw_torque_cutoff_hz: float  # MC_YAW_TQ_CUTOFF: low-pass of the yaw torque (0 = none)
    max_dt_s: float  # longer sample gaps are integrated as this long
    reference_airframe: str  # 'none': rate gains as given; 'x500': PX4's x500 values, carried over (scaled)

    def __post_init__(self) -> None:
        for name in ("angle_p", "rate_max_deg_s", "rate_p", "rate_i", "rate_d", "rate_ff", "rate_k", "int_lim"):
            v = getattr(self, name)
            if not isinstance(v, tuple) or len(v) != 3 or any(
                not is_real(x, ge=0.0) for x in v
            ):
                raise ValueError(f"{name}: expected 3 finite non-negative numbers, got {v!r}")
        for name in ("integrator_attenuation_deg_s", "dgyro_cutoff_hz", "max_dt_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name}: expected a positive number, got {v!r}")
        if not (math.isfinite(self.yaw_torque_cutoff_hz) and self.yaw_torque_cutoff_hz >= 0.0):
            raise ValueError(f"yaw_torque_cutoff_hz: expected a number >= 0, got {self.yaw_torque_cutoff_hz!r}")
        if self.reference_airframe != NO_REFERENCE and self.reference_airframe not in REFERENCE_AIRFRAMES:
            raise ValueError(f"reference_airframe: expected one of {[NO_REFERENCE, *REFERENCE_AIRFRAMES]}, "
                             f"got {self.reference_airframe!r}")


_SCALED_FIELDS = ("rate_p", "rate_i", "rate_d", "rate_ff")


def effective_gains(
    gains: PX4Gains, unit_torque_nm: Vec3, inertia_kg_m2: Vec3 | None
) -> tuple[PX4Gains, dict[str, Vec3]]:
    """The gains the cascade runs with, and a record ``{field: per-axis values}`` of what was scaled.

    With ``reference_airframe`` ``'none'`` these are ``gains``; otherwise ``rate_p``, ``rate_i``,
    ``rate_d`` and ``rate_ff`` are multiplied per axis by
    :func:`controller.px4_scaling.rate_gain_scale` (the reference's rate-loop dynamics kept on this
    vehicle, ``inertia_kg_m2`` its nominal inertia) and the record holds them and the factor.
    """
    if gains.reference_airframe == NO_REFERENCE:
        return gains, {}
    if inertia_kg_m2 is None:
        raise ValueError("reference_airframe: scaling PX4's gains needs the nominal inertia")
    scale = rate_gain_scale(REFERENCE_AIRFRAMES[gains.reference_airframe], unit_torque_nm, inertia_kg_m2)
    scaled: dict[str, Vec3] = {
        name: tuple(v * k for v, k in zip(getattr(gains, name), scale)) for name in _SCALED_FIELDS  # type: ignore[misc]
    }
    run = dataclasses.replace(gains, reference_airframe=NO_REFERENCE, rate_p=scaled["rate_p"], rate_i=scaled["rate_i"],
                              rate_d=scaled["rate_d"], rate_ff=scaled["rate_ff"])
    return run, {"rate_scale": scale, **scaled}


class PX4:
    """The cascade of the module docstring on three axes; needs the vehicle's PX4 unit torque (and its
    nominal inertia when the gains name a ``reference_airframe``)."""

    name = "px4"

    def __init__(self, gains: PX4Gains, inertia_kg_m2: Vec3 | None = None, vehicle: VehicleInfo | None = None):
        if vehicle is None:
            raise ValueError("px4: needs the vehicle's torque per unit of PX4's normalised torque "
                             "(make_controller(..., vehicle=...)): its gains are normalised to it")
        self.unit_torque_nm = tuple(float(t) for t in vehicle.px4_unit_torque_nm)
        self.inertia = None if inertia_kg_m2 is None else tuple(float(j) for j in inertia_kg_m2)
        self.set_gains(gains)
        self.reset()

    def set_gains(self, gains: PX4Gains) -> None:
        """Use ``gains`` from the next update on (live tuning); the integrals and filters carry over.

        ``gains`` are kept as given (a scaled preset's stay PX4's reference values); :attr:`run_gains` are
        what the cascade uses and :attr:`derived` what scaling made of them (:func:`effective_gains`).
        """
        self.gains = gains
        self.run_gains, self.derived = effective_gains(gains, self.unit_torque_nm, self.inertia)  # type: ignore[arg-type]
        self._rate_max = tuple(math.radians(r) for r in gains.rate_max_deg_s)
        self._att = math.radians(gains.integrator_attenuation_deg_s)

    def reset(self) -> None:
        self.integral = [0.0, 0.0, 0.0]  # normalised torque
        self.rate_sp = (0.0, 0.0, 0.0)
        self._sat_pos = [False, False, False]
        self._sat_neg = [False, False, False]
        self._rate_prev: tuple[float, float, float] | None = None
        self._rate_dot = [0.0, 0.0, 0.0]
        self._yaw_f = 0.0
        self._t_prev: float | None = None
        self._last = ZERO_TORQUE

    def update(self, t_s: float, meas: Attitude, ref: AttitudeReference) -> Torque:
        if self._t_prev is None:
            dt = 0.0
        else:
            dt = t_s - self._t_prev
            if dt <= 0.0:
                return self._last
            dt = min(dt, self.gains.max_dt_s)
        self._t_prev = t_s
        g = self.run_gains
        roll, pitch, yaw, p, q, r = meas
        e = (ref.roll.angle - roll, ref.pitch.angle - pitch, wrap_pi(ref.yaw.angle - yaw))
        euler_sp = [g.angle_p[i] * e[i] + ref[i].rate for i in range(3)]
        sp = body_rates(roll, pitch, *euler_sp)
        rmax = self._rate_max
        rate_sp = (min(max(sp[0], -rmax[0]), rmax[0]), min(max(sp[1], -rmax[1]), rmax[1]),
                   min(max(sp[2], -rmax[2]), rmax[2]))
        self.rate_sp = rate_sp
        rates = (p, q, r)
        if self._rate_prev is not None and dt > 0.0:
            k = 1.0 - math.exp(-2.0 * math.pi * g.dgyro_cutoff_hz * dt)
            for i in range(3):
                raw = (rates[i] - self._rate_prev[i]) / dt
                self._rate_dot[i] += k * (raw - self._rate_dot[i])
        self._rate_prev = rates
        out = [0.0, 0.0, 0.0]
        for i in range(3):
            err = rate_sp[i] - rates[i]
            kk = g.rate_k[i]
            out[i] = kk * (g.rate_p[i] * err + self.integral[i] - g.rate_d[i] * self._rate_dot[i]) + g.rate_ff[i] * rate_sp[i]
            # Integral after the output, as PX4 (RateControl::update then updateIntegral).
            if self._sat_pos[i]:
                err = min(err, 0.0)
            if self._sat_neg[i]:
                err = max(err, 0.0)
            i_factor = max(0.0, 1.0 - (err / self._att) ** 2)
            new = self.integral[i] + i_factor * kk * g.rate_i[i] * err * dt
            lim = g.int_lim[i]
            self.integral[i] = min(max(new, -lim), lim)
        if g.yaw_torque_cutoff_hz > 0.0 and dt > 0.0:
            k = 1.0 - math.exp(-2.0 * math.pi * g.yaw_torque_cutoff_hz * dt)
            self._yaw_f += k * (out[2] - self._yaw_f)
            out[2] = self._yaw_f
        elif g.yaw_torque_cutoff_hz > 0.0:
            self._yaw_f = out[2]
        tau = self.unit_torque_nm
        clamped = [min(max(out[i], -1.0), 1.0) for i in range(3)]
        for i in range(3):  # the output limit is a saturation too
            self._sat_pos[i] = out[i] > 1.0
            self._sat_neg[i] = out[i] < -1.0
        self._last = Torque(clamped[0] * tau[0], clamped[1] * tau[1], clamped[2] * tau[2])
        return self._last

    def applied(self, torque: Torque, saturated: tuple[bool, bool, bool]) -> None:
        """Saturation flags with their direction, for the next integral step (PX4's allocator feedback)."""
        for i in range(3):
            if saturated[i]:
                if self._last[i] > torque[i]:
                    self._sat_pos[i] = True
                elif self._last[i] < torque[i]:
                    self._sat_neg[i] = True

    def telemetry(self) -> dict[str, float]:
        return dict(zip(_TELEMETRY_KEYS, self.telemetry_values()))

    def telemetry_values(self) -> tuple[float, ...]:
        """The values of :meth:`telemetry` as a tuple, in its key order (the runner logs one per step)."""
        return (*self.rate_sp, *self.integral)
