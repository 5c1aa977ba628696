"""Vehicle parameters (Table I of the paper) with units, and their uncertain "true" counterpart."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Mapping

from controller.numbers import is_real

from .errors import ScenarioError, clipped

__all__ = ["VehicleParams", "vehicle_from_mapping"]


@dataclass(frozen=True)
class VehicleParams:
    """Physical constants of the quadrotor.

    Rotor speeds are in rpm because the paper's coefficients are per rpm^2: the thrust of rotor i is
    ``thrust_coeff * w_i**2`` (N) and its drag torque ``drag_coeff * w_i**2`` (N m).
    """

    mass_kg: float
    jx_kg_m2: float
    jy_kg_m2: float
    jz_kg_m2: float
    arm_length_m: float
    thrust_coeff_n_per_rpm2: float  # b
    drag_coeff_nm_per_rpm2: float  # d
    rotor_min_rpm: float
    rotor_max_rpm: float
    motor_time_constant_s: float | None = None  # first-order rotor lag; None (or absent from the file) = ideal rotors
    gravity_m_s2: float = 9.81

    @property
    def hover_thrust_n(self) -> float:
        """Collective thrust that balances gravity, N."""
        return self.mass_kg * self.gravity_m_s2

    @property
    def hover_rpm(self) -> float:
        """Speed of each rotor in hover with equal sharing, rpm."""
        return math.sqrt(self.hover_thrust_n / (4.0 * self.thrust_coeff_n_per_rpm2))

    @property
    def inertia(self) -> tuple[float, float, float]:
        """(Jx, Jy, Jz), kg m^2."""
        return (self.jx_kg_m2, self.jy_kg_m2, self.jz_kg_m2)

    def scaled(self, inertia: float = 1.0, thrust_coeff: float = 1.0, drag_coeff: float = 1.0) -> VehicleParams:
        """The same vehicle with inertia, b and d multiplied by the given factors (model uncertainty)."""
        return replace(
            self,
            jx_kg_m2=self.jx_kg_m2 * inertia,
            jy_kg_m2=self.jy_kg_m2 * inertia,
            jz_kg_m2=self.jz_kg_m2 * inertia,
            thrust_coeff_n_per_rpm2=self.thrust_coeff_n_per_rpm2 * thrust_coeff,
            drag_coeff_nm_per_rpm2=self.drag_coeff_nm_per_rpm2 * drag_coeff,
        )


# YAML key -> (dataclass field, unit the file must state, may be null)
_FIELDS = {
    "mass": ("mass_kg", "kg", False),
    "inertia_x": ("jx_kg_m2", "kg m^2", False),
    "inertia_y": ("jy_kg_m2", "kg m^2", False),
    "inertia_z": ("jz_kg_m2", "kg m^2", False),
    "arm_length": ("arm_length_m", "m", False),
    "thrust_coefficient": ("thrust_coeff_n_per_rpm2", "N rpm^-2", False),
    "drag_coefficient": ("drag_coeff_nm_per_rpm2", "N m rpm^-2", False),
    "rotor_speed_min": ("rotor_min_rpm", "rpm", False),
    "rotor_speed_max": ("rotor_max_rpm", "rpm", False),
    "motor_time_constant": ("motor_time_constant_s", "s", True),
    "gravity": ("gravity_m_s2", "m s^-2", False),
}
_OPTIONAL = {"gravity", "motor_time_constant"}


def _key_path(prefix: str, key: Any) -> str:
    """``prefix`` (``""`` or ``"vehicle."``) and a key as the scenario loader writes paths: ``vehicle.mass``,
    ``vehicle[0]`` for an integer key, ``vehicle.''`` for an empty one."""
    if isinstance(key, int) and not isinstance(key, bool):
        return f"{prefix.rstrip('.')}[{key}]" if prefix else f"[{key}]"
    return f"{prefix}{key if key != '' else repr('')}"


def vehicle_from_mapping(data: Any, source: str, prefix: str = "") -> VehicleParams:
    """Build :class:`VehicleParams` from the parsed vehicle YAML, checking every unit and value.

    Raises :class:`ScenarioError` naming ``source`` and the field for an unknown or missing key, a wrong
    unit, a non-number, or a non-positive constant.
    """
    if not isinstance(data, Mapping):
        raise ScenarioError(source, prefix, f"expected a mapping of vehicle parameters, got {type(data).__name__}")
    kwargs: dict[str, Any] = {}
    for key in data:
        if key not in _FIELDS:
            raise ScenarioError(source, _key_path(prefix, key), f"unknown vehicle parameter; expected one of {sorted(_FIELDS)}")
    for key, (field, unit, nullable) in _FIELDS.items():
        path = f"{prefix}{key}"
        if key not in data:
            if key in _OPTIONAL:
                continue
            raise ScenarioError(source, path, f"missing; expected {{value: ..., unit: {unit}}}")
        entry = data[key]
        if not isinstance(entry, Mapping) or set(entry) != {"value", "unit"}:
            raise ScenarioError(source, path, f"expected {{value: ..., unit: {unit}}}, got {clipped(entry)}")
        if entry["unit"] != unit:
            raise ScenarioError(source, f"{path}.unit", f"expected {unit!r}, got {clipped(entry['unit'])}")
        value = entry["value"]
        if value is None and nullable:
            kwargs[field] = None
            continue
        if not is_real(value):
            raise ScenarioError(source, f"{path}.value", f"expected a finite number, got {clipped(value)}")
        if value < 0 or (value == 0 and key not in ("rotor_speed_min",)):
            raise ScenarioError(source, f"{path}.value", f"expected a positive number, got {clipped(value)}")
        kwargs[field] = float(value)
    vehicle = VehicleParams(**kwargs)
    if vehicle.rotor_max_rpm <= vehicle.rotor_min_rpm:
        raise ScenarioError(source, f"{prefix}rotor_speed_max", "expected rotor_speed_max > rotor_speed_min")
    if not vehicle.rotor_min_rpm < vehicle.hover_rpm < vehicle.rotor_max_rpm:
        raise ScenarioError(
            source, f"{prefix}rotor_speed_max", f"hover needs {vehicle.hover_rpm:.0f} rpm, outside the rotor speed limits"
        )
    return vehicle
