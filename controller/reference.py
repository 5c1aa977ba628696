"""Reference signals with exact derivatives, and a live command filter.

Contract: every signal is a frozen dataclass with ``eval(t_s) -> AxisReference``: the angle (rad) and
its exact first, second and third time derivatives (rad/s, rad/s^2, rad/s^3) at time ``t_s`` (s),
in closed form. The AISMC and SMC use the reference up to its second derivative in the control law
and the third in the derivative of the sliding variable, so they need a reference that is smooth to
that order; :class:`SmoothStep` and :class:`CommandFilter` provide one.

The dataclass field names (and defaults) are the YAML keys of scenario files; :data:`SIGNALS` maps
the YAML ``type`` names to the classes. Bad numbers raise ``ValueError`` naming the field and value.

:class:`CommandFilter` is the live counterpart of :class:`SmoothStep`: a critically damped third-order
filter ``a^3 / (s + a)^3`` that turns raw setpoints arriving at arbitrary times into a smooth
reference, discretised exactly for any step.

No I/O and no clock: the caller passes ``t_s``.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from .kinematics import unwrap_near
from .types import AttitudeReference, AxisReference

__all__ = [
    "Signal",
    "Constant",
    "Step",
    "SmoothStep",
    "Sine",
    "Chirp",
    "Sum",
    "AttitudeSignal",
    "SIGNALS",
    "CommandFilter",
    "AttitudeCommandFilter",
]

_ZERO = AxisReference(0.0, 0.0, 0.0, 0.0)
_new_tuple = tuple.__new__  # builds a NamedTuple without going through its Python-level __new__
_EXP_UNDERFLOW = 745.0  # exp(-x) == 0.0 in double precision for x above this


@runtime_checkable
class Signal(Protocol):
    """Anything with ``eval(t_s) -> AxisReference`` (angle, rate, accel, jerk)."""

    def eval(self, t_s: float) -> AxisReference:
        """Value and first three time derivatives at time ``t_s`` (s)."""


def _check_real(obj: object, name: str, value: object) -> float:
    """Return ``value`` as a finite float or raise naming ``Class.field`` and the value."""
    where = f"{type(obj).__name__}.{name}"
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{where} must be a real number, got {value!r}")
    as_float = float(value)
    if not math.isfinite(as_float):
        raise ValueError(f"{where} must be finite, got {value!r}")
    return as_float


def _validate(obj: object, *names: str) -> None:
    """Check the named fields of a frozen dataclass and store them as floats."""
    for name in names:
        object.__setattr__(obj, name, _check_real(obj, name, getattr(obj, name)))


def _require(obj: object, name: str, ok: bool, expected: str) -> None:
    if not ok:
        raise ValueError(f"{type(obj).__name__}.{name} must be {expected}, got {getattr(obj, name)!r}")


def _check_signal(obj: object, name: str, value: object) -> None:
    if not isinstance(value, Signal):
        raise TypeError(
            f"{type(obj).__name__}.{name} must be a signal with eval(t_s), got {value!r}"
        )


@dataclass(frozen=True)
class Constant:
    """Constant angle ``value_rad`` (rad); all derivatives zero."""

    value_rad: float

    def __post_init__(self) -> None:
        _validate(self, "value_rad")

    def eval(self, t_s: float) -> AxisReference:
        """Value (rad) and zero derivatives at any ``t_s`` (s)."""
        return AxisReference(self.value_rad, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Step:
    """Ideal step: 0 before ``t_s`` (s), ``amplitude_rad`` (rad) from ``t_s`` on.

    The derivatives are reported as zero everywhere (the impulse at ``t_s`` is dropped). The AISMC
    and SMC need a smooth reference (they use its first three derivatives); give them
    :class:`SmoothStep` instead. This one is for the PID and for tests.
    """

    t_s: float
    amplitude_rad: float

    def __post_init__(self) -> None:
        _validate(self, "t_s", "amplitude_rad")

    def eval(self, t_s: float) -> AxisReference:
        """Value (rad) and zero derivatives at time ``t_s`` (s)."""
        if t_s < self.t_s:
            return _ZERO
        return AxisReference(self.amplitude_rad, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class SmoothStep:
    """Step of ``amplitude_rad`` (rad) at ``t_s`` (s) seen through ``a^3 / (s + a)^3``.

    With ``a = bandwidth_rad_s`` (rad/s), ``tau = t - t_s`` and ``u = a tau``, for ``tau >= 0``::

        y    = A (1 - e^-u (1 + u + u^2/2))
        y'   = A a   e^-u u^2 / 2
        y''  = A a^2 e^-u u (1 - u/2)
        y''' = A a^3 e^-u (1 - 2u + u^2/2)

    and zero before ``t_s``. ``y, y', y''`` are continuous; ``y'''`` jumps from 0 to ``A a^3`` at
    ``t_s`` (the value at exactly ``t_s`` is the right limit, ``A a^3``). The output reaches 99 % of
    ``A`` at ``tau ~ 8.4 / a``. :class:`CommandFilter` fed the same step reproduces this exactly.
    """

    t_s: float
    amplitude_rad: float
    bandwidth_rad_s: float = 2.0

    def __post_init__(self) -> None:
        _validate(self, "t_s", "amplitude_rad", "bandwidth_rad_s")
        _require(self, "bandwidth_rad_s", self.bandwidth_rad_s > 0.0, "> 0")

    def eval(self, t_s: float) -> AxisReference:
        """Value (rad) and exact rate, accel, jerk at time ``t_s`` (s)."""
        tau = t_s - self.t_s
        if tau < 0.0:
            return _ZERO
        a = self.bandwidth_rad_s
        amp = self.amplitude_rad
        u = a * tau
        if u > _EXP_UNDERFLOW:  # settled; also avoids inf * 0 for huge tau
            return AxisReference(amp, 0.0, 0.0, 0.0)
        e = math.exp(-u)
        half_u2 = 0.5 * u * u
        return _new_tuple(AxisReference, (
            amp * (1.0 - e * (1.0 + u + half_u2)),
            amp * a * e * half_u2,
            amp * a * a * e * (u - half_u2),
            amp * a * a * a * e * (1.0 - 2.0 * u + half_u2),
        ))


@dataclass(frozen=True)
class Sine:
    """``A sin(2 pi f (t - t_start_s) + phase_rad) + offset_rad`` from ``t_start_s`` on, rad.

    Before ``t_start_s`` (s) the signal is ``offset_rad`` with zero derivatives. At ``t_start_s`` the
    value jumps by ``A sin(phase_rad)`` and the rate by ``A 2 pi f cos(phase_rad)``: a raw sine is not
    smooth at its start; start it from hover or add a :class:`SmoothStep` if that matters.
    Derivatives with ``w = 2 pi f``: ``A w cos``, ``-A w^2 sin``, ``-A w^3 cos``.
    """

    amplitude_rad: float
    frequency_hz: float
    phase_rad: float = 0.0
    offset_rad: float = 0.0
    t_start_s: float = 0.0

    def __post_init__(self) -> None:
        _validate(self, "amplitude_rad", "frequency_hz", "phase_rad", "offset_rad", "t_start_s")
        _require(self, "frequency_hz", self.frequency_hz >= 0.0, ">= 0")

    def eval(self, t_s: float) -> AxisReference:
        """Value (rad) and exact rate, accel, jerk at time ``t_s`` (s)."""
        tau = t_s - self.t_start_s
        if tau < 0.0:
            return AxisReference(self.offset_rad, 0.0, 0.0, 0.0)
        w = 2.0 * math.pi * self.frequency_hz
        amp = self.amplitude_rad
        phase = w * tau + self.phase_rad
        s = math.sin(phase)
        c = math.cos(phase)
        aw = amp * w
        return AxisReference(amp * s + self.offset_rad, aw * c, -aw * w * s, -aw * w * w * c)


@dataclass(frozen=True)
class Chirp:
    """Linear chirp ``A sin(theta(tau))`` on ``[t_start_s, t_start_s + duration_s]``, zero outside, rad.

    ``theta = 2 pi (f0 tau + (f1 - f0) tau^2 / (2 T))``, so the instantaneous frequency sweeps
    linearly from ``f0_hz`` to ``f1_hz`` over ``T = duration_s``. With ``w = theta' = 2 pi (f0 + k tau)``,
    ``k = (f1 - f0) / T`` and ``b = theta'' = 2 pi k`` (``theta''' = 0``)::

        y    = A sin(theta)
        y'   = A w cos(theta)
        y''  = A (b cos(theta) - w^2 sin(theta))
        y''' = -A (w^3 cos(theta) + 3 w b sin(theta))

    The rate jumps at both ends of the interval (by ``A 2 pi f0`` at the start).
    """

    amplitude_rad: float
    f0_hz: float
    f1_hz: float
    t_start_s: float = 0.0
    duration_s: float = 10.0

    def __post_init__(self) -> None:
        _validate(self, "amplitude_rad", "f0_hz", "f1_hz", "t_start_s", "duration_s")
        _require(self, "f0_hz", self.f0_hz >= 0.0, ">= 0")
        _require(self, "f1_hz", self.f1_hz >= 0.0, ">= 0")
        _require(self, "duration_s", self.duration_s > 0.0, "> 0")

    def eval(self, t_s: float) -> AxisReference:
        """Value (rad) and exact rate, accel, jerk at time ``t_s`` (s)."""
        tau = t_s - self.t_start_s
        if tau < 0.0 or tau > self.duration_s:
            return _ZERO
        two_pi = 2.0 * math.pi
        k = (self.f1_hz - self.f0_hz) / self.duration_s  # Hz/s
        theta = two_pi * tau * (self.f0_hz + 0.5 * k * tau)
        w = two_pi * (self.f0_hz + k * tau)  # rad/s
        b = two_pi * k  # rad/s^2
        s = math.sin(theta)
        c = math.cos(theta)
        amp = self.amplitude_rad
        return AxisReference(
            amp * s,
            amp * w * c,
            amp * (b * c - w * w * s),
            -amp * (w * w * w * c + 3.0 * w * b * s),
        )


@dataclass(frozen=True)
class Sum:
    """Sum of signals (rad); ``terms`` is a tuple of signals (a list is converted). Empty is zero.

    A sum of :class:`SmoothStep` s is the typical scenario reference.
    """

    terms: tuple = ()
    # Set by __post_init__: the smooth steps' precomputed rows, or None when any term is not a SmoothStep.
    _smooth: tuple | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if isinstance(self.terms, (list, tuple)):
            object.__setattr__(self, "terms", tuple(self.terms))
        else:
            raise TypeError(f"Sum.terms must be a tuple of signals, got {self.terms!r}")
        for i, term in enumerate(self.terms):
            _check_signal(self, f"terms[{i}]", term)
        # All smooth steps (the paper scenarios): evaluated inline, without a call and a tuple per term.
        # Per term (t_s, a, A, A a, A a^2, A a^3): the products are formed left to right, as in
        # SmoothStep.eval (``amp * a * a * e`` is ``((amp * a) * a) * e``), so precomputing them is exact.
        smooth = None
        if self.terms and all(type(term) is SmoothStep for term in self.terms):
            rows = []
            for term in self.terms:
                a, amp = term.bandwidth_rad_s, term.amplitude_rad
                rows.append((term.t_s, a, amp, amp * a, amp * a * a, amp * a * a * a))
            smooth = tuple(rows)
        object.__setattr__(self, "_smooth", smooth)

    def eval(self, t_s: float) -> AxisReference:
        """Sum of the terms' values and derivatives at time ``t_s`` (s)."""
        angle = rate = accel = jerk = 0.0
        smooth = self._smooth
        if smooth is not None:
            # Same arithmetic, in the same order, as SmoothStep.eval then the loop below. Terms that have not
            # started add exactly 0.0, which cannot change a sum that starts at +0.0, so they are skipped.
            exp = math.exp
            for t0, a, amp, amp_a, amp_a2, amp_a3 in smooth:
                tau = t_s - t0
                if tau < 0.0:
                    continue
                u = a * tau
                if u > _EXP_UNDERFLOW:
                    angle += amp
                    continue
                e = exp(-u)
                half_u2 = 0.5 * u * u
                angle += amp * (1.0 - e * (1.0 + u + half_u2))
                rate += amp_a * e * half_u2
                accel += amp_a2 * e * (u - half_u2)
                jerk += amp_a3 * e * (1.0 - 2.0 * u + half_u2)
            return _new_tuple(AxisReference, (angle, rate, accel, jerk))
        for term in self.terms:
            ref = term.eval(t_s)
            angle += ref[0]
            rate += ref[1]
            accel += ref[2]
            jerk += ref[3]
        return _new_tuple(AxisReference, (angle, rate, accel, jerk))


@dataclass(frozen=True)
class AttitudeSignal:
    """One signal per Euler angle (e.g. each a :class:`Sum`); yaw is the unwrapped reference."""

    roll: Signal
    pitch: Signal
    yaw: Signal

    def __post_init__(self) -> None:
        for name in ("roll", "pitch", "yaw"):
            _check_signal(self, name, getattr(self, name))

    def eval(self, t_s: float) -> AttitudeReference:
        """Reference of the three axes at time ``t_s`` (s)."""
        return _new_tuple(AttitudeReference, (self.roll.eval(t_s), self.pitch.eval(t_s), self.yaw.eval(t_s)))


SIGNALS = {
    "constant": Constant,
    "step": Step,
    "smooth_step": SmoothStep,
    "sine": Sine,
    "chirp": Chirp,
}


class CommandFilter:
    """Third-order command filter ``a^3 / (s + a)^3``: raw live setpoints in, smooth reference out.

    State: output ``y`` (rad) and its derivatives ``y'``, ``y''``; the setpoint ``r`` is held
    between samples (zero-order hold). Between samples the error ``e = y - r`` obeys
    ``e''' = -a^3 e - 3 a^2 e' - 3 a e''`` whose solution ``e(tau) = e^(-a tau)(c0 + c1 tau + c2 tau^2)``
    is evaluated in closed form, so the result is exact for any step: a sequence of irregular steps
    gives the same output as one step over the same span (up to rounding). Fed a step at time
    ``t0`` from rest it reproduces :class:`SmoothStep` exactly.

    Timing: the setpoint passed to ``update(t_s, setpoint)`` is held from ``t_s`` until the next
    update (it is the value that arrived at ``t_s``). The returned angle, rate and accel are the state
    at ``t_s`` (continuous); the jerk ``a^3 (r - y) - 3 a^2 y' - 3 a y''`` uses the new setpoint, i.e.
    it is the right limit at ``t_s``, as in :meth:`SmoothStep.eval`.

    Parameters
    ----------
    bandwidth_rad_s : float
        Triple-pole frequency ``a``, rad/s (> 0). The step response reaches 99 % at ``~8.4 / a`` s.
    initial_rad : float
        Output at rest after construction and :meth:`reset` without argument, rad.
    wrap : bool
        For yaw: move each setpoint by ``2 pi k`` to the value nearest the current output, so a
        setpoint crossing +-pi does not turn the vehicle the long way. The output is then unwrapped
        (continuous, not confined to ``(-pi, pi]``).
    """

    __slots__ = ("bandwidth_rad_s", "initial_rad", "wrap", "_y", "_yd", "_ydd", "_r", "_t", "_out")

    def __init__(self, bandwidth_rad_s: float, initial_rad: float = 0.0, wrap: bool = False) -> None:
        self.bandwidth_rad_s = _check_real(self, "bandwidth_rad_s", bandwidth_rad_s)
        _require(self, "bandwidth_rad_s", self.bandwidth_rad_s > 0.0, "> 0")
        self.initial_rad = _check_real(self, "initial_rad", initial_rad)
        self.wrap = bool(wrap)
        self._y = self._yd = self._ydd = self._r = 0.0
        self._t: float | None = None
        self._out = _ZERO
        self.reset()

    def reset(self, value_rad: float | None = None) -> None:
        """Put the filter at rest at ``value_rad`` (rad; default ``initial_rad``) and forget the time."""
        value = self.initial_rad if value_rad is None else _check_real(self, "value_rad", value_rad)
        self._y = self._r = value
        self._yd = self._ydd = 0.0
        self._t = None
        self._out = AxisReference(value, 0.0, 0.0, 0.0)

    @property
    def output(self) -> AxisReference:
        """The last returned reference (rad, rad/s, rad/s^2, rad/s^3)."""
        return self._out

    @property
    def setpoint_rad(self) -> float:
        """The setpoint currently held, rad (after unwrapping when ``wrap`` is set)."""
        return self._r

    @property
    def time_s(self) -> float | None:
        """Time of the last accepted update, s (``None`` before the first one)."""
        return self._t

    def update(self, t_s: float, setpoint_rad: float) -> AxisReference:
        """Advance to ``t_s`` (s) with the held setpoint, then latch ``setpoint_rad`` (rad).

        The first call after construction or :meth:`reset` only sets the time (and latches the
        setpoint). A step ``dt = t_s - t_prev <= 0`` (repeated or out-of-order sample) changes
        nothing and returns the previous output; its setpoint is ignored.

        Raises
        ------
        ValueError
            If ``t_s`` or ``setpoint_rad`` is not finite.
        """
        if not (math.isfinite(t_s) and math.isfinite(setpoint_rad)):
            raise ValueError(
                f"CommandFilter.update needs finite t_s and setpoint_rad, got {t_s!r}, {setpoint_rad!r}"
            )
        if self._t is not None:
            dt = t_s - self._t
            if dt <= 0.0:
                return self._out
            self._advance(dt)
        self._t = t_s
        a = self.bandwidth_rad_s
        y, yd, ydd = self._y, self._yd, self._ydd
        r = unwrap_near(setpoint_rad, y) if self.wrap else setpoint_rad
        self._r = r
        out = AxisReference(y, yd, ydd, a * a * a * (r - y) - 3.0 * a * a * yd - 3.0 * a * ydd)
        self._out = out
        return out

    def _advance(self, dt: float) -> None:
        """Exact flow of the state over ``dt`` (s) > 0 with the setpoint held."""
        a = self.bandwidth_rad_s
        r = self._r
        ah = a * dt
        if ah > _EXP_UNDERFLOW:  # e^(-a dt) == 0: fully settled (avoids inf * 0)
            self._y, self._yd, self._ydd = r, 0.0, 0.0
            return
        e0 = self._y - r
        e1 = self._yd
        e2 = self._ydd
        # e(tau) = exp(-a tau) (c0 + c1 tau + c2 tau^2), matched to e, e', e'' at tau = 0.
        c0 = e0
        c1 = e1 + a * c0
        c2 = 0.5 * (e2 + 2.0 * a * c1 - a * a * c0)
        decay = math.exp(-ah)
        h = dt
        h2 = h * h
        a2 = a * a
        self._y = r + decay * (c0 + c1 * h + c2 * h2)
        self._yd = decay * (e1 + (2.0 * c2 - a * c1) * h - a * c2 * h2)
        self._ydd = decay * (e2 + (a2 * c1 - 4.0 * a * c2) * h + a2 * c2 * h2)


class AttitudeCommandFilter:
    """Three :class:`CommandFilter` s (roll, pitch, yaw) sharing one bandwidth; yaw is wrapped.

    Parameters
    ----------
    bandwidth_rad_s : float
        Triple-pole frequency of every axis, rad/s (> 0).
    initial : tuple of float
        Initial ``(roll, pitch, yaw)`` output at rest, rad.
    """

    __slots__ = ("roll", "pitch", "yaw")

    def __init__(
        self, bandwidth_rad_s: float, initial: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ) -> None:
        if len(initial) != 3:
            raise ValueError(f"AttitudeCommandFilter.initial must be (roll, pitch, yaw), got {initial!r}")
        self.roll = CommandFilter(bandwidth_rad_s, initial[0])
        self.pitch = CommandFilter(bandwidth_rad_s, initial[1])
        self.yaw = CommandFilter(bandwidth_rad_s, initial[2], wrap=True)

    def reset(self, initial: tuple[float, float, float] | None = None) -> None:
        """Put all three axes at rest at ``initial`` (rad; default: the constructor's)."""
        if initial is None:
            self.roll.reset()
            self.pitch.reset()
            self.yaw.reset()
            return
        if len(initial) != 3:
            raise ValueError(f"AttitudeCommandFilter.initial must be (roll, pitch, yaw), got {initial!r}")
        self.roll.reset(initial[0])
        self.pitch.reset(initial[1])
        self.yaw.reset(initial[2])

    def update(self, t_s: float, roll_sp: float, pitch_sp: float, yaw_sp: float) -> AttitudeReference:
        """Advance all axes to ``t_s`` (s) and latch the setpoints (rad); see :meth:`CommandFilter.update`."""
        return AttitudeReference(
            self.roll.update(t_s, roll_sp),
            self.pitch.update(t_s, pitch_sp),
            self.yaw.update(t_s, yaw_sp),
        )
