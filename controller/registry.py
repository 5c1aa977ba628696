"""Controllers by name: gains from a plain mapping (as parsed from a gains file) and construction."""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

from .numbers import is_real
from .aismc import AISMC, AISMCGains
from .authority import VehicleInfo
from .pid import PID, PIDGains
from .px4 import PX4, PX4Gains
from .smc import SMC, SMCGains
from .smc_bl import SMCBL, SMCBLGains
from .stsmc import STSMC, STSMCGains
from .types import AttitudeController

__all__ = ["CONTROLLER_NAMES", "gains_from_mapping", "make_controller"]

_CLASSES: dict[str, tuple[type, type]] = {
    "aismc": (AISMC, AISMCGains),
    "pid": (PID, PIDGains),
    "smc": (SMC, SMCGains),
    "px4": (PX4, PX4Gains),
    "smc_bl": (SMCBL, SMCBLGains),
    "stsmc": (STSMC, STSMCGains),
}
CONTROLLER_NAMES = tuple(_CLASSES)


def _width(annotation: str) -> int | None:
    """Vector width of a gains field from its annotation string, None for scalars and strings."""
    if "Vec3" in annotation:
        return 3
    if "Vec5" in annotation:
        return 5
    return None


def gains_from_mapping(name: str, mapping: Mapping[str, Any]) -> Any:
    """Build the gains dataclass of controller ``name`` from ``mapping``.

    Every field must be given (the gains file holds every knob); a per-axis triple may be written as one
    number for all axes. Raises ValueError naming the offending key.
    """
    if name not in _CLASSES:
        raise ValueError(f"unknown controller {name!r}; expected one of {list(CONTROLLER_NAMES)}")
    cls = _CLASSES[name][1]
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(mapping) - set(fields))
    if unknown:
        raise ValueError(f"{unknown[0]}: unknown {name} gain; expected one of {sorted(fields)}")
    missing = sorted(set(fields) - set(mapping))
    if missing:
        raise ValueError(f"{missing[0]}: missing {name} gain (the gains file must list every knob)")
    kwargs: dict[str, Any] = {}
    for key, f in fields.items():
        value = mapping[key]
        width = _width(str(f.type))
        if value == "auto" and "str" in str(f.type):
            pass  # derived by the controller from the vehicle (controller.aismc_derive)
        elif width is not None and value is not None:
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                value = (float(value),) * width
            elif isinstance(value, (list, tuple)) and len(value) == width and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
            ):
                value = tuple(float(v) for v in value)
            else:
                raise ValueError(f"{key}: expected a number or a list of {width} numbers, got {value!r}")
        elif str(f.type) == "float":
            if not is_real(value):
                raise ValueError(f"{key}: expected a number, got {value!r}")
            value = float(value)
        elif str(f.type) == "str" and not isinstance(value, str):
            raise ValueError(f"{key}: expected a string, got {value!r}")
        kwargs[key] = value
    try:
        return cls(**kwargs)
    except ValueError as exc:  # __post_init__ names the field first
        raise ValueError(str(exc)) from None


def make_controller(
    name: str, gains: Any, inertia_kg_m2: tuple[float, float, float], vehicle: VehicleInfo | None = None
) -> AttitudeController:
    """A fresh controller ``name`` with ``gains`` (a gains dataclass or a mapping) and nominal inertia.

    ``vehicle`` (:func:`controller.authority.vehicle_info`: torque authority, sensor noise, period) is
    what a controller may know of the vehicle; ``px4`` needs it (its gains are normalised to the torque
    authority) and so do AISMC gains given as ``'auto'``. The others ignore it.
    """
    if name not in _CLASSES:
        raise ValueError(f"unknown controller {name!r}; expected one of {list(CONTROLLER_NAMES)}")
    ctrl_cls, gains_cls = _CLASSES[name]
    if not isinstance(gains, gains_cls):
        gains = gains_from_mapping(name, gains)
    return ctrl_cls(gains, inertia_kg_m2, vehicle=vehicle)
