"""Typed, frozen description of one run: what a scenario YAML loads into.

Defaults live here, once. Field names carry units. :mod:`sitl.scenario` builds these objects from YAML
and validates them; :mod:`sitl.runner` turns them into a plant, a sensor and a controller.
The reference signals are the classes of :mod:`controller.reference` themselves (their field names
are the YAML keys), and the link impairments are :class:`mavlink_bridge.link.LinkSpec`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Union

from mavlink_bridge.link_spec import LinkSpec

from .vehicle import VehicleParams

__all__ = [
    "AxisDisturbance",
    "GustSpec",
    "DisturbanceSpec",
    "UncertaintySpec",
    "LossOfEffectiveness",
    "StuckRotor",
    "SensorNoiseSpec",
    "ControllerSpec",
    "CriteriaSpec",
    "WindowSpec",
    "TrackingCriterion",
    "SettlingCriterion",
    "ChatteringCriterion",
    "SaturationCriterion",
    "EstimateCriterion",
    "Criterion",
    "DefaultVerdictSpec",
    "ReferenceSpec",
    "ScenarioSpec",
    "CLOCK_MODES",
]

CLOCK_MODES = ("lockstep", "realtime", "freerun")


@dataclass(frozen=True)
class AxisDisturbance:
    """External torque on one body axis: constant + sinusoid + steps, N m.

    ``d(t) = constant_nm + sine_amplitude_nm * sin(sine_frequency_rad_s * t + sine_phase_rad)
    + sum(torque_nm for (t_s, torque_nm) in steps if t >= t_s)``.
    """

    constant_nm: float = 0.0
    sine_amplitude_nm: float = 0.0
    sine_frequency_rad_s: float = 0.0
    sine_phase_rad: float = 0.0
    steps: tuple[tuple[float, float], ...] = ()  # (t_s, torque_nm) pairs


@dataclass(frozen=True)
class GustSpec:
    """Seeded random gusts: "1 - cos" torque pulses arriving as a Poisson process.

    Each gust lasts ``duration_s``, has a peak drawn from N(0, amplitude_std_nm[axis]) per axis,
    and gusts start at a mean rate of ``rate_per_s``.
    """

    rate_per_s: float = 0.5
    duration_s: float = 0.5
    amplitude_std_nm: tuple[float, float, float] = (0.02, 0.02, 0.01)


@dataclass(frozen=True)
class DisturbanceSpec:
    roll: AxisDisturbance = AxisDisturbance()
    pitch: AxisDisturbance = AxisDisturbance()
    yaw: AxisDisturbance = AxisDisturbance()
    gusts: GustSpec | None = None


@dataclass(frozen=True)
class UncertaintySpec:
    """Plant's true parameters relative to the controller's nominal ones (1.3 = 30 % larger)."""

    inertia_scale: float = 1.0
    thrust_coeff_scale: float = 1.0
    drag_coeff_scale: float = 1.0


@dataclass(frozen=True)
class LossOfEffectiveness:
    """Rotor ``rotor`` (1..4, eq. (2) order) gives ``1 - thrust_loss`` of its thrust and ``1 - drag_loss`` of
    its drag torque, from ``t_s`` until ``end_s`` (None: to the end of the run).

    ``loss`` is the shorthand for the same loss of both (the paper's fault); give it, or ``thrust_loss``
    and/or ``drag_loss`` (an absent one is 0), not both. With ``ramp_s > 0`` the loss grows linearly from 0
    at ``t_s`` to its full value at ``t_s + ramp_s`` (gradual onset); when the fault clears at ``end_s`` the
    rotor is whole again at once.
    """

    rotor: int
    t_s: float
    loss: float | None = None  # 0..1, thrust and drag alike
    thrust_loss: float | None = None  # 0..1, of b only
    drag_loss: float | None = None  # 0..1, of d only
    ramp_s: float = 0.0
    end_s: float | None = None

    def __post_init__(self) -> None:
        if self.loss is not None:
            if self.thrust_loss is not None or self.drag_loss is not None:
                raise ValueError("loss: give loss (thrust and drag alike) or thrust_loss/drag_loss, not both")
            object.__setattr__(self, "thrust_loss", self.loss)
            object.__setattr__(self, "drag_loss", self.loss)
        elif self.thrust_loss is None and self.drag_loss is None:
            raise ValueError("no loss given: give loss (thrust and drag alike), or thrust_loss and/or drag_loss")
        else:
            object.__setattr__(self, "thrust_loss", 0.0 if self.thrust_loss is None else self.thrust_loss)
            object.__setattr__(self, "drag_loss", 0.0 if self.drag_loss is None else self.drag_loss)
        if self.end_s is not None and not self.end_s > self.t_s:
            raise ValueError(f"end_s: expected a time after t_s = {self.t_s!r} s, got {self.end_s!r}")
        if not (math.isfinite(self.ramp_s) and self.ramp_s >= 0.0):
            raise ValueError(f"ramp_s: expected a finite duration >= 0, got {self.ramp_s!r}")

    @property
    def losses(self) -> tuple[float, float]:
        """``(thrust_loss, drag_loss)``, both set (``__post_init__`` fills an absent one with 0)."""
        assert self.thrust_loss is not None and self.drag_loss is not None
        return self.thrust_loss, self.drag_loss

    def fraction_at(self, t_s: float) -> float:
        """How much of the full loss acts at ``t_s``: 0 before ``t_s``/after ``end_s``, the ramp in between."""
        if t_s < self.t_s or (self.end_s is not None and t_s >= self.end_s):
            return 0.0
        if self.ramp_s > 0.0 and t_s < self.t_s + self.ramp_s:
            return (t_s - self.t_s) / self.ramp_s
        return 1.0


@dataclass(frozen=True)
class StuckRotor:
    """From ``t_s`` until ``end_s`` (None: the end of the run), rotor ``rotor`` (1..4) turns at ``speed_rpm``
    whatever it is commanded."""

    rotor: int
    t_s: float
    speed_rpm: float
    end_s: float | None = None

    def __post_init__(self) -> None:
        if self.end_s is not None and not self.end_s > self.t_s:
            raise ValueError(f"end_s: expected a time after t_s = {self.t_s!r} s, got {self.end_s!r}")


@dataclass(frozen=True)
class SensorNoiseSpec:
    """White Gaussian noise and constant bias on the measured angles and body rates."""

    angle_std_rad: float = 0.0
    rate_std_rad_s: float = 0.0
    angle_bias_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rate_bias_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def enabled(self) -> bool:
        return bool(self.angle_std_rad or self.rate_std_rad_s or any(self.angle_bias_rad) or any(self.rate_bias_rad_s))


@dataclass(frozen=True)
class ControllerSpec:
    """Which controller, which preset, and the resulting complete gains mapping (preset + overrides)."""

    name: str  # 'aismc' | 'pid' | 'smc'
    preset: str = "paper"
    gains: Mapping[str, Any] = field(default_factory=dict)

    @property
    def label(self) -> str:
        """Short name for tables and plots, e.g. ``aismc:robust``."""
        return self.name if self.preset == "paper" else f"{self.name}:{self.preset}"


#: A window boundary: a time (s) or a named moment of the scenario, resolved by :func:`sitl.verdict.anchor_time`:
#: ``start``, ``end``, ``fault`` (the earliest fault start), ``faults[i]`` / ``faults[i].end`` (that fault's
#: start / clearing), ``reference.<axis>[i]`` (the start time of that reference term).
Anchor = Union[float, str]


@dataclass(frozen=True)
class WindowSpec:
    """The part of the run a criterion looks at: from ``start + skip_s`` to ``end``, or, with ``last_s``,
    the last ``last_s`` seconds before ``end``. ``skip_s`` is the settling allowed after the start moment;
    ``first_s`` ends the window that long after its start (or at ``end``, whichever is first)."""

    start: Anchor = "start"
    end: Anchor = "end"
    skip_s: float = 0.0
    last_s: float | None = None
    first_s: float | None = None

    def __post_init__(self) -> None:
        if self.last_s is not None and (self.start != "start" or self.skip_s or self.first_s is not None):
            raise ValueError("last_s: give last_s (the last seconds before end) or start/skip_s/first_s, not both")


@dataclass(frozen=True)
class TrackingCriterion:
    """RMS and max of ``|angle - reference|`` per axis over the window, rad (yaw wrapped)."""

    window: WindowSpec = WindowSpec()
    max_rms_error_rad: Mapping[str, float] = field(default_factory=dict)
    max_abs_error_rad: Mapping[str, float] = field(default_factory=dict)
    name: str = ""


@dataclass(frozen=True)
class SettlingCriterion:
    """Per axis, the error enters ``band_rad`` within ``within_s`` of the window's start and stays in it to
    the window's end."""

    band_rad: Mapping[str, float]
    within_s: float
    window: WindowSpec = WindowSpec()
    name: str = ""


@dataclass(frozen=True)
class ChatteringCriterion:
    """Bounds on :func:`sitl.metrics.chattering` of the commanded torque over the window, per axis."""

    window: WindowSpec = WindowSpec()
    max_rms_hf_nm: Mapping[str, float] = field(default_factory=dict)
    max_tv_per_s_nm: Mapping[str, float] = field(default_factory=dict)
    name: str = ""


@dataclass(frozen=True)
class SaturationCriterion:
    """Fraction of control steps whose torque on the axis was clipped by the mixer, at most ``max_fraction``."""

    max_fraction: Mapping[str, float]
    window: WindowSpec = WindowSpec()
    name: str = ""


@dataclass(frozen=True)
class EstimateCriterion:
    """When ``controller`` runs, each named logged estimate (e.g. ``theta0_roll``) stays in ``[lo, hi]``
    over the window. Another controller does not log them: the criterion then reads "not applicable"."""

    controller: str
    ranges: Mapping[str, tuple[float, float]]
    window: WindowSpec = WindowSpec()
    name: str = ""


Criterion = Union[TrackingCriterion, SettlingCriterion, ChatteringCriterion, SaturationCriterion, EstimateCriterion]


@dataclass(frozen=True)
class DefaultVerdictSpec:
    """The verdict every run gets: the vehicle held attitude (roll and pitch; yaw error tilts nothing).

    Derived from what a tilt error does to a multirotor, not from any scenario: a tilt error ``e`` turns
    ``sin(e)`` of the thrust sideways, an uncommanded horizontal acceleration of ``g tan(e)`` at constant
    height. Held for ``T`` seconds it moves the vehicle ``g tan(e) T^2 / 2``.

    * ``sustained_error_rad`` (10 deg) over any ``sustained_window_s`` (3 s, RMS): 1.7 m/s^2 sideways, 7.8 m
      off station after 3 s. An attitude loop that holds that much error for that long has lost the
      vehicle to an outer position loop and to a person watching.
    * ``peak_error_rad`` (20 deg) at any instant: 3.6 m/s^2 sideways, a third of g; no transient of a
      working attitude loop gets there (a step of the whole normal tilt envelope, ArduCopter's default
      ANGLE_MAX of 30 deg, would have to go two-thirds unanswered).
    * ``max_tilt_rad`` (None: derived per vehicle by :func:`sitl.verdict.holding_tilt_rad`): the tilt beyond
      which all four rotors at full speed no longer carry the weight, ``acos(m g / (4 b w_max^2))``; past
      it the vehicle falls whatever it commands.
    * ``settle_s`` (1 s): the start of the run not judged for error (a scenario may start off its reference).

    A scenario may tighten each number (smaller); a larger one is a loosening and needs
    ``criteria.loosened_because``.
    """

    settle_s: float = 1.0
    peak_error_rad: float = math.radians(20.0)
    sustained_error_rad: float = math.radians(10.0)
    sustained_window_s: float = 3.0
    max_tilt_rad: float | None = None


@dataclass(frozen=True)
class CriteriaSpec:
    """What a run must do to pass: the default verdict (always), whole-run bounds and the listed checks.

    ``max_rms_error_rad`` / ``max_abs_error_rad`` are whole-run bounds per axis (kept from the first
    schema). ``loosened_because`` says why a scenario loosens the default (a larger default number, or
    ``must_not_diverge: false``); the loader refuses a loosening without it.
    """

    max_rms_error_rad: Mapping[str, float] = field(default_factory=dict)  # axis -> bound
    max_abs_error_rad: Mapping[str, float] = field(default_factory=dict)
    must_not_diverge: bool = True
    default: DefaultVerdictSpec = DefaultVerdictSpec()
    checks: tuple[Criterion, ...] = ()
    loosened_because: str = ""


@dataclass(frozen=True)
class ReferenceSpec:
    """Per-axis reference: the sum of the listed :mod:`controller.reference` signals (rad)."""

    roll: tuple[Any, ...] = ()
    pitch: tuple[Any, ...] = ()
    yaw: tuple[Any, ...] = ()


@dataclass(frozen=True)
class ScenarioSpec:
    """Everything one run needs. ``source`` is the file it came from (for messages)."""

    name: str
    vehicle: VehicleParams
    controller: ControllerSpec
    duration_s: float = 30.0
    physics_dt_s: float = 0.01
    control_rate_hz: float = 100.0
    seed: int = 0
    description: str = ""
    reference: ReferenceSpec = ReferenceSpec()
    disturbance: DisturbanceSpec = DisturbanceSpec()
    uncertainty: UncertaintySpec = UncertaintySpec()
    faults: tuple[LossOfEffectiveness | StuckRotor, ...] = ()
    sensor_noise: SensorNoiseSpec = SensorNoiseSpec()
    criteria: CriteriaSpec = CriteriaSpec()
    clock: str = "lockstep"  # used by the MAVLink loop; the in-process loop is always sim-timed
    divergence_limit_rad: float = 1.4  # |roll| or |pitch| beyond this (or a non-finite state) = diverged
    link: LinkSpec = LinkSpec()  # MAVLink link impairments per direction (ideal by default)
    gains_dir: str | None = None  # folder of the gains files (None: the built-in ones); --controller reads it too
    source: str = "<memory>"

    @property
    def control_period_s(self) -> float:
        return 1.0 / self.control_rate_hz
