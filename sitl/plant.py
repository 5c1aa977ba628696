"""The true vehicle: rotor speed commands (rpm) held for a period in, true attitude out.

Contract: ``Plant.advance(duration_s, rotor_cmd_rpm)`` integrates eq. (1) from the current time over
``duration_s`` with the four commands held (zero-order hold), in equal RK4 sub-steps no longer than
``physics_dt_s``. :attr:`Plant.state` is the true :class:`~controller.types.Attitude` (yaw unwrapped).

What acts on the body, in order:

1. Commands are clipped to ``[rotor_min_rpm, rotor_max_rpm]`` (they are validated upstream; a NaN or
   infinite command raises ``ValueError`` naming the rotor).
2. Faults, evaluated at each sub-step start: a :class:`~sitl.spec.StuckRotor` turns at its speed whatever
   it is commanded; a :class:`~sitl.spec.LossOfEffectiveness` multiplies that rotor's thrust by
   ``1 - thrust_loss`` and its drag by ``1 - drag_loss`` (several losses on one rotor multiply). Each acts
   from its ``t_s`` until its ``end_s``, and a loss with ``ramp_s`` grows linearly to its full value.
3. Rotor lag (``motor_time_constant_s`` set): each speed approaches its command as a first-order lag,
   solved exactly, so the torque seen by every RK4 stage uses the rotor speed at that stage's time.
4. Torque = eq. (2) of the actual speeds with the vehicle's TRUE ``b``, ``d``, ``l`` (the vehicle passed in
   is already scaled by the scenario's uncertainty) and the per-rotor effectiveness, plus the external
   disturbance ``d(t)`` at the stage time.

:func:`derivative` is the same model as a pure ``f(t, x)`` for ``scipy.integrate.solve_ivp`` (the
oracle the tests compare the RK4 stepper with); it evaluates faults continuously rather than at
sub-step starts, which only matters within the sub-step in which a fault begins.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from typing import Sequence

from controller.mixer import Mixer
from controller.types import ZERO_TORQUE, Attitude, Torque

from .disturbances import DisturbanceModel
from .dynamics import rk4_coefficients, rk4_step_coeffs
from .spec import LossOfEffectiveness, StuckRotor
from .vehicle import VehicleParams

__all__ = ["Plant", "Fault", "derivative", "fault_state"]

Fault = LossOfEffectiveness | StuckRotor
Effect = tuple[float, float, float, float]
Stuck = tuple[float | None, ...]  # per rotor: its stuck speed (rpm), or None
_NO_STUCK: Stuck = (None, None, None, None)
_FULL_EFFECT: Effect = (1.0, 1.0, 1.0, 1.0)
_NAN_STATE = (math.nan,) * 6
_INF = math.inf
_new_tuple = tuple.__new__  # builds a NamedTuple without going through its Python-level __new__


def _rotor_torque(
    s: float, d: float, be: Effect, de: Effect, q1: float, q2: float, q3: float, q4: float
) -> tuple[float, float, float]:
    """Eq. (2): rotor torques (N m) from squared speeds (rpm^2) and the per-rotor thrust and drag
    effectiveness; ``s = b l / sqrt(2)``."""
    b1, b2, b3, b4 = be
    d1, d2, d3, d4 = de
    return (
        s * (b2 * q2 + b3 * q3 - b1 * q1 - b4 * q4),
        s * (b1 * q1 + b3 * q3 - b2 * q2 - b4 * q4),
        d * (d3 * q3 + d4 * q4 - d1 * q1 - d2 * q2),
    )


def _check_faults(faults: Sequence[Fault]) -> tuple[Fault, ...]:
    """Validate the faults (rotor 1..4, finite times, losses in [0, 1], speed >= 0); sorted by start time."""
    checked = []
    for i, fault in enumerate(faults):
        where = f"faults[{i}]"
        if not isinstance(fault, (LossOfEffectiveness, StuckRotor)):
            raise TypeError(f"{where}: expected LossOfEffectiveness or StuckRotor, got {type(fault).__name__}")
        if isinstance(fault.rotor, bool) or fault.rotor not in (1, 2, 3, 4):
            raise ValueError(f"{where}.rotor: expected an integer 1..4, got {fault.rotor!r}")
        if not math.isfinite(fault.t_s):
            raise ValueError(f"{where}.t_s: expected a finite time, got {fault.t_s!r}")
        if isinstance(fault, LossOfEffectiveness):
            for name in ("thrust_loss", "drag_loss") if fault.loss is None else ("loss",):
                if not 0.0 <= getattr(fault, name) <= 1.0:
                    raise ValueError(f"{where}.{name}: expected a fraction in [0, 1], got {getattr(fault, name)!r}")
        if isinstance(fault, StuckRotor) and not (math.isfinite(fault.speed_rpm) and fault.speed_rpm >= 0.0):
            raise ValueError(f"{where}.speed_rpm: expected a finite speed >= 0, got {fault.speed_rpm!r}")
        checked.append(fault)
    return tuple(sorted(checked, key=lambda f: f.t_s))


def fault_state(faults: Sequence[Fault], t_s: float) -> tuple[Effect, Effect, Stuck]:
    """Per rotor at time ``t_s``: ``(thrust effectiveness, drag effectiveness, stuck speed rpm or None)``.

    A fault acts on ``[t_s, end_s)``; a ramped loss acts with the part of it reached by then. Several
    losses on one rotor multiply; for several stuck faults on one rotor the latest started wins.
    """
    b_eff = [1.0, 1.0, 1.0, 1.0]
    d_eff = [1.0, 1.0, 1.0, 1.0]
    stuck: list[float | None] = [None, None, None, None]
    latest = [-math.inf] * 4
    for fault in faults:
        if fault.t_s > t_s or (fault.end_s is not None and t_s >= fault.end_s):
            continue
        i = fault.rotor - 1
        if isinstance(fault, LossOfEffectiveness):
            k = fault.fraction_at(t_s)
            thrust_loss, drag_loss = fault.losses
            b_eff[i] *= 1.0 - k * thrust_loss
            d_eff[i] *= 1.0 - k * drag_loss
        elif fault.t_s >= latest[i]:
            stuck[i] = float(fault.speed_rpm)
            latest[i] = fault.t_s
    return tuple(b_eff), tuple(d_eff), tuple(stuck)  # type: ignore[return-value]


def _fault_changes(faults: Sequence[Fault]) -> tuple[tuple[float, ...], tuple[tuple[float, float], ...]]:
    """The times at which the fault state jumps (starts, ends) and the intervals in which it ramps."""
    times = {f.t_s for f in faults} | {f.end_s for f in faults if f.end_s is not None}
    ramps = tuple(
        (f.t_s, f.t_s + f.ramp_s) for f in faults if isinstance(f, LossOfEffectiveness) and f.ramp_s > 0.0
    )
    times |= {t1 for _, t1 in ramps}
    return tuple(sorted(times)), ramps


def _clip_commands(rotor_cmd_rpm: Sequence[float], lo: float, hi: float) -> tuple[float, float, float, float]:
    """Commands clipped to ``[lo, hi]``; ``ValueError`` naming the rotor for a non-finite one."""
    if len(rotor_cmd_rpm) != 4:
        raise ValueError(f"expected 4 rotor commands (rpm), got {len(rotor_cmd_rpm)}: {rotor_cmd_rpm!r}")
    c1, c2, c3, c4 = rotor_cmd_rpm
    isfinite = math.isfinite
    # A finite sum means four finite commands (one call instead of four); a non-finite sum may still be an
    # overflow of finite ones, so then each is checked.
    if not isfinite(c1 + c2 + c3 + c4) and not (
        isfinite(c1) and isfinite(c2) and isfinite(c3) and isfinite(c4)
    ):
        for i, c in enumerate(rotor_cmd_rpm):
            if not isfinite(c):
                raise ValueError(f"rotor {i + 1} command must be a finite speed in rpm, got {c!r}")
    return (
        lo if c1 < lo else hi if c1 > hi else float(c1),
        lo if c2 < lo else hi if c2 > hi else float(c2),
        lo if c3 < lo else hi if c3 > hi else float(c3),
        lo if c4 < lo else hi if c4 > hi else float(c4),
    )


def derivative(
    t_s: float,
    x: Sequence[float],
    rotor_cmd_rpm: Sequence[float],
    vehicle: VehicleParams,
    disturbance: DisturbanceModel | None = None,
    faults: Sequence[Fault] = (),
) -> list[float]:
    """Pure time derivative of the plant, for ``solve_ivp(lambda t, x: derivative(t, x, ...), ...)``.

    ``x`` is ``(phi, theta, psi, p, q, r)`` (rad, rad/s), followed by the four rotor speeds (rpm) when
    ``vehicle.motor_time_constant_s`` is set. The commands are clipped as in :meth:`Plant.advance`. A
    stuck rotor turns at its stuck speed and its speed state is frozen (zero derivative).
    Returns a list of the same length as ``x``. Written apart from :mod:`sitl.dynamics` and through
    :meth:`Mixer.forward_sq`, so that it is a second implementation, not a copy, for the oracle tests.
    """
    cmd = _clip_commands(rotor_cmd_rpm, vehicle.rotor_min_rpm, vehicle.rotor_max_rpm)
    b_eff, d_eff, stuck = fault_state(faults, t_s) if faults else (_FULL_EFFECT, _FULL_EFFECT, _NO_STUCK)
    tau = vehicle.motor_time_constant_s
    if tau is None:
        speeds = [c if s is None else s for c, s in zip(cmd, stuck)]
        rotor_dot: list[float] = []
    else:
        speeds = [float(x[6 + i]) if s is None else s for i, s in enumerate(stuck)]
        rotor_dot = [0.0 if s is not None else (cmd[i] - float(x[6 + i])) / tau for i, s in enumerate(stuck)]
    mixer = Mixer(
        vehicle.arm_length_m,
        vehicle.thrust_coeff_n_per_rpm2,
        vehicle.drag_coeff_nm_per_rpm2,
        vehicle.rotor_min_rpm,
        vehicle.rotor_max_rpm,
    )
    # Thrust (roll, pitch) from the thrust-effective squared speeds, drag (yaw) from the drag-effective ones.
    u_r, u_p, _, _ = mixer.forward_sq(*(b_eff[i] * speeds[i] * speeds[i] for i in range(4)))
    _, _, u_y, _ = mixer.forward_sq(*(d_eff[i] * speeds[i] * speeds[i] for i in range(4)))
    if disturbance is not None:
        d_r, d_p, d_y = disturbance.torque(t_s)
        u_r += d_r
        u_p += d_p
        u_y += d_y
    phi, theta, _psi, p, q, r = (float(v) for v in x[:6])
    jx, jy, jz = vehicle.inertia
    s_phi, c_phi = math.sin(phi), math.cos(phi)
    return [
        p + (q * s_phi + r * c_phi) * math.tan(theta),
        q * c_phi - r * s_phi,
        (q * s_phi + r * c_phi) / math.cos(theta),
        ((jy - jz) * q * r + u_r) / jx,
        ((jz - jx) * p * r + u_p) / jy,
        ((jx - jy) * p * q + u_y) / jz,
    ] + rotor_dot


class Plant:
    """The true quadrotor attitude dynamics with faults, rotor lag and external torque.

    Parameters
    ----------
    vehicle:
        True physical constants (already scaled by the scenario's uncertainty). Used: ``b``, ``d``,
        ``l``, inertia, rotor limits and ``motor_time_constant_s``.
    disturbance:
        External torque model, or None. A model whose ``is_zero`` is True is skipped.
    faults:
        Rotor faults; each acts from its ``t_s`` until its ``end_s``.
    physics_dt_s:
        Longest RK4 sub-step, s.
    initial:
        Initial attitude (default: level, at rest). The rotors start at the vehicle's hover speed.
    """

    def __init__(
        self,
        vehicle: VehicleParams,
        disturbance: DisturbanceModel | None,
        faults: Sequence[Fault],
        physics_dt_s: float,
        initial: Attitude | None = None,
    ):
        if not (math.isfinite(physics_dt_s) and physics_dt_s > 0.0):
            raise ValueError(f"physics_dt_s must be a finite positive time step, got {physics_dt_s!r}")
        tau = vehicle.motor_time_constant_s
        if tau is not None and not (math.isfinite(tau) and tau > 0.0):
            raise ValueError(f"motor_time_constant_s must be None or a finite positive time, got {tau!r}")
        self.vehicle = vehicle
        self.physics_dt_s = float(physics_dt_s)
        self.disturbance = disturbance
        self.faults = _check_faults(faults)
        # Eq. (2) gains with the TRUE b, d, l, inlined in advance() (the mixer's forward, minus a call).
        self._s = vehicle.thrust_coeff_n_per_rpm2 * vehicle.arm_length_m / math.sqrt(2.0)
        self._d = vehicle.drag_coeff_nm_per_rpm2
        self._dist = None if disturbance is None or disturbance.is_zero else disturbance.torque
        self._tau = tau
        self._rk4_coeffs = rk4_coefficients(vehicle.inertia)  # Euler's equations, computed once
        self._lo = vehicle.rotor_min_rpm
        self._hi = vehicle.rotor_max_rpm
        self._fault_times, self._ramps = _fault_changes(self.faults)
        self.reset(initial)

    def reset(self, initial: Attitude | None = None) -> None:
        """Back to ``t_s = 0`` at ``initial`` (default level, at rest), rotors at hover speed, no faults yet."""
        x: tuple[float, ...]
        if initial is None:
            x = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        else:
            x = tuple(float(v) for v in initial)
            if len(x) != 6 or not all(math.isfinite(v) for v in x):
                raise ValueError(f"initial attitude must be 6 finite numbers, got {initial!r}")
        self._x = x
        self._t = 0.0
        hover = self.vehicle.hover_rpm
        self._rpm = (hover, hover, hover, hover)
        self._last_torque: tuple[float, float, float] = ZERO_TORQUE
        self._fault_idx = 0  # number of fault state changes passed at the cached fault state
        self._b_eff = _FULL_EFFECT
        self._d_eff = _FULL_EFFECT
        self._stuck = _NO_STUCK

    @property
    def state(self) -> Attitude:
        """True attitude: Euler angles (rad, yaw unwrapped) and FRD body rates (rad/s)."""
        return _new_tuple(Attitude, self._x)  # Attitude(*self._x) without the Python-level __new__ (speed)

    @property
    def rotor_rpm(self) -> tuple[float, float, float, float]:
        """Actual rotor speeds at the end of the last sub-step, rpm (hover speed before the first advance)."""
        return self._rpm

    @property
    def t_s(self) -> float:
        """Simulated time, s."""
        return self._t

    @property
    def last_torque_nm(self) -> Torque:
        """Total torque (rotors + disturbance) at the start of the last sub-step, N m; zero before the first."""
        return Torque(*self._last_torque)

    def _faults_at(self, t_s: float) -> None:
        """Refresh the cached per-rotor effectiveness and stuck speeds when the fault state changed by ``t_s``
        (a fault started or ended) or is changing (a ramp)."""
        idx = bisect_right(self._fault_times, t_s)
        if idx != self._fault_idx or any(t0 <= t_s < t1 for t0, t1 in self._ramps):
            self._b_eff, self._d_eff, self._stuck = fault_state(self.faults, t_s)
            self._fault_idx = idx

    def advance(self, duration_s: float, rotor_cmd_rpm: Sequence[float]) -> None:
        """Integrate over ``duration_s`` (s) with ``rotor_cmd_rpm`` (4 speeds, rpm) held.

        Uses ``n = ceil(duration_s / physics_dt_s - 1e-9)`` equal RK4 sub-steps; ``duration_s == 0`` does
        nothing. If the integration breaks down numerically (the state overflowed, or pitch reached the
        Euler singularity at +-pi/2) the state becomes NaN rather than raising: a non-finite state is the
        runner's "diverged" outcome, not an input error.
        """
        if not 0.0 <= duration_s < _INF:  # finite and >= 0 (NaN fails both comparisons)
            raise ValueError(f"duration_s must be a finite time >= 0, got {duration_s!r}")
        cmd = _clip_commands(rotor_cmd_rpm, self._lo, self._hi)
        n = math.ceil(duration_s / self.physics_dt_s - 1e-9)
        if n <= 0:
            if duration_s == 0.0:
                return
            n = 1
        h = duration_s / n
        t0 = self._t
        x = self._x
        coeffs = self._rk4_coeffs
        s = self._s
        dd = self._d
        dist = self._dist
        tau = self._tau
        faults = self.faults
        b_eff = d_eff = _FULL_EFFECT
        stuck = _NO_STUCK
        if tau is not None:
            decay_end = math.exp(-h / tau)
            decay_mid = math.exp(-0.5 * h / tau)
        try:
            for i in range(n):
                t = t0 + i * h
                if faults:
                    self._faults_at(t)
                    b_eff = self._b_eff
                    d_eff = self._d_eff
                    stuck = self._stuck
                if stuck is _NO_STUCK:
                    c1, c2, c3, c4 = cmd
                else:
                    c1, c2, c3, c4 = (c if s is None else s for c, s in zip(cmd, stuck))
                e1, e2, e3, e4 = b_eff
                g1, g2, g3, g4 = d_eff
                if tau is None:
                    # Rotor speeds = commands: the rotor torque is constant over the sub-step.
                    q1 = c1 * c1
                    q2 = c2 * c2
                    q3 = c3 * c3
                    q4 = c4 * c4
                    ur = s * (e2 * q2 + e3 * q3 - e1 * q1 - e4 * q4)
                    up = s * (e1 * q1 + e3 * q3 - e2 * q2 - e4 * q4)
                    uy = dd * (g3 * q3 + g4 * q4 - g1 * q1 - g2 * q2)
                    if dist is None:
                        total0 = (ur, up, uy)
                        x = rk4_step_coeffs(x, total0, total0, total0, coeffs, h)
                    else:
                        d0 = dist(t)
                        dm = dist(t + 0.5 * h)
                        d1 = dist(t + h)
                        total0 = (ur + d0[0], up + d0[1], uy + d0[2])
                        x = rk4_step_coeffs(
                            x,
                            total0,
                            (ur + dm[0], up + dm[1], uy + dm[2]),
                            (ur + d1[0], up + d1[1], uy + d1[2]),
                            coeffs,
                            h,
                        )
                    self._rpm = cmd if stuck is _NO_STUCK else (c1, c2, c3, c4)
                else:
                    w1, w2, w3, w4 = self._rpm
                    if stuck is not _NO_STUCK:
                        # A stuck rotor is at its stuck speed at once, whatever it was doing.
                        w1 = c1 if stuck[0] is not None else w1
                        w2 = c2 if stuck[1] is not None else w2
                        w3 = c3 if stuck[2] is not None else w3
                        w4 = c4 if stuck[3] is not None else w4
                    # Exact first-order response w(s) = c + (w0 - c) exp(-s / tau), sampled at the RK4 stages.
                    m1 = c1 + (w1 - c1) * decay_mid
                    m2 = c2 + (w2 - c2) * decay_mid
                    m3 = c3 + (w3 - c3) * decay_mid
                    m4 = c4 + (w4 - c4) * decay_mid
                    f1 = c1 + (w1 - c1) * decay_end
                    f2 = c2 + (w2 - c2) * decay_end
                    f3 = c3 + (w3 - c3) * decay_end
                    f4 = c4 + (w4 - c4) * decay_end
                    total0 = _rotor_torque(s, dd, b_eff, d_eff, w1 * w1, w2 * w2, w3 * w3, w4 * w4)
                    um = _rotor_torque(s, dd, b_eff, d_eff, m1 * m1, m2 * m2, m3 * m3, m4 * m4)
                    u1 = _rotor_torque(s, dd, b_eff, d_eff, f1 * f1, f2 * f2, f3 * f3, f4 * f4)
                    if dist is not None:
                        d0 = dist(t)
                        dm = dist(t + 0.5 * h)
                        d1 = dist(t + h)
                        total0 = (total0[0] + d0[0], total0[1] + d0[1], total0[2] + d0[2])
                        um = (um[0] + dm[0], um[1] + dm[1], um[2] + dm[2])
                        u1 = (u1[0] + d1[0], u1[1] + d1[1], u1[2] + d1[2])
                    x = rk4_step_coeffs(x, total0, um, u1, coeffs, h)
                    self._rpm = (f1, f2, f3, f4)
                self._last_torque = total0
        except (ValueError, ZeroDivisionError, OverflowError):
            x = _NAN_STATE
        self._x = x
        self._t = t0 + duration_s
