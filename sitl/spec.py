"""Typed, frozen description of one run: what a scenario YAML loads into.

Defaults live here, once. Field names carry units. :mod:`sitl.scenario` builds these objects from YAML
and validates them; :mod:`sitl.runner` turns them into a plant, a sensor and a controller.
The reference signals are the classes of :mod:`controller.reference` themselves (their field names
are the YAML keys), and the link impairments are :class:`mavlink_bridge.link.LinkSpec`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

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
    """From ``t_s`` on, rotor ``rotor`` (1..4, eq. (2) order) gives ``1 - loss`` of its thrust and drag."""

    rotor: int
    t_s: float
    loss: float  # 0..1


@dataclass(frozen=True)
class StuckRotor:
    """From ``t_s`` on, rotor ``rotor`` (1..4) turns at ``speed_rpm`` whatever it is commanded."""

    rotor: int
    t_s: float
    speed_rpm: float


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


@dataclass(frozen=True)
class CriteriaSpec:
    """Optional pass criteria, checked against the summary."""

    max_rms_error_rad: Mapping[str, float] = field(default_factory=dict)  # axis -> bound
    max_abs_error_rad: Mapping[str, float] = field(default_factory=dict)
    must_not_diverge: bool = True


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
    source: str = "<memory>"

    @property
    def control_period_s(self) -> float:
        return 1.0 / self.control_rate_hz
