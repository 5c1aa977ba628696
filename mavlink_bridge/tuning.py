"""Live tuning: a controller's gains as MAVLink parameters, and the record of every change.

Every numeric gain of the controller's gains dataclass (:mod:`controller.aismc`, ``pid``, ``smc``) is one
float parameter per element, named ``<CONTROLLER>_<GAIN>_<AXIS>`` in at most 16 characters: the axis is
``R``, ``P`` or ``Y`` for a per-axis triple, the index ``0`` .. ``4`` for the five Θ entries
(``AISMC_K_R``, ``AISMC_LAM1_P``, ``AISMC_GAMMA3``, ``PID_KP_Y``, ``SMC_K1_R``, ``PX4_RATE_P_R``). Strings
(``switching``, ``law``, a gain given as ``'auto'``) and bounds that are off (``theta_min: null``) are not
parameters.

A set builds the new gains with :func:`dataclasses.replace`, so the dataclass checks them as the gains
file is checked (a refused value raises ValueError and changes nothing), and hands them to the
controller's ``set_gains``: from the next sample on, with every state (integrals, Θ̂) carried over.
:meth:`GainTuner.record` is the run's gains record: the initial gains, every change with its sample time
and sender (the owner's events), and the final gains.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from .params import PARAM_ID_LEN, Param

__all__ = ["GainTuner", "gain_param_names"]

_ABBREV = {
    "lambda1": "LAM1", "lambda2": "LAM2", "c": "C", "K": "K", "theta_init": "THINIT", "gamma": "GAMMA",
    "boundary_layer": "BLAYER", "adaptation_dead_zone": "DEADZONE", "theta_min": "THMIN", "theta_max": "THMAX",
    "leakage": "LEAK", "accel_filter_hz": "ACC_FHZ", "max_dt_s": "MAX_DT", "adaptation_time_s": "ADAPT_T",
    "kp": "KP", "ki": "KI", "kd": "KD", "integral_limit": "ILIM", "C": "C", "K1": "K1", "K2": "K2",
    "angle_p": "ANG_P", "rate_max_deg_s": "RATE_MAX", "rate_p": "RATE_P", "rate_i": "RATE_I", "rate_d": "RATE_D",
    "rate_ff": "RATE_FF", "rate_k": "RATE_K", "int_lim": "INT_LIM", "integrator_attenuation_deg_s": "I_ATT",
    "dgyro_cutoff_hz": "DGYRO_HZ", "yaw_torque_cutoff_hz": "YAW_TQ_HZ", "phi": "PHI", "k1": "K1", "k2": "K2",
}
_AXES = ("R", "P", "Y")


def _slots(gains: Any) -> list[tuple[str, str, int | None]]:
    """(parameter name, field, element index or None) for every numeric gain of ``gains``."""
    prefix = type(gains).__name__.removesuffix("Gains").upper()
    out: list[tuple[str, str, int | None]] = []
    for f in dataclasses.fields(gains):
        value = getattr(gains, f.name)
        short = _ABBREV.get(f.name, f.name.upper()[:8])
        if isinstance(value, bool) or isinstance(value, str) or value is None:
            continue
        if isinstance(value, (int, float)):
            out.append((f"{prefix}_{short}", f.name, None))
        elif isinstance(value, tuple):
            for i in range(len(value)):
                suffix = f"_{_AXES[i]}" if len(value) == 3 else str(i)
                out.append((f"{prefix}_{short}{suffix}", f.name, i))
    for name, _, _ in out:
        if len(name) > PARAM_ID_LEN:
            raise ValueError(f"gain parameter name {name!r} is longer than {PARAM_ID_LEN} characters")
    return out


def gain_param_names(gains: Any) -> list[str]:
    return [name for name, _, _ in _slots(gains)]


class GainTuner:
    """The gains of ``controller`` (anything with ``gains`` and ``set_gains``) as parameters."""

    def __init__(self, controller: Any):
        self.controller = controller
        self.initial = _as_data(controller.gains)

    def params(self) -> list[Param]:
        gains = self.controller.gains
        out = []
        for name, field_name, index in _slots(gains):
            value = getattr(gains, field_name)
            out.append(Param(name, float(value if index is None else value[index]), self._setter(name, field_name, index)))
        return out

    def _setter(self, name: str, field_name: str, index: int | None):
        def apply(value: float) -> float:
            if not math.isfinite(value):
                raise ValueError(f"{name}: expected a finite number, got {value!r}")
            gains = self.controller.gains
            old = getattr(gains, field_name)
            new = float(value) if index is None else tuple(float(value) if i == index else v for i, v in enumerate(old))
            try:
                updated = dataclasses.replace(gains, **{field_name: new})
            except ValueError as exc:
                raise ValueError(f"{name}: {exc}") from None
            self.controller.set_gains(updated)
            return float(value)

        return apply

    def record(self, changes: list[dict[str, Any]]) -> dict[str, Any]:
        """The run's gains record (``gains`` in ``companion_summary.json``): the initial gains, ``changes``
        (the owner's events, one per parameter set, with its sample time and sender) and the final gains."""
        return {"initial": self.initial, "changes": changes, "final": _as_data(self.controller.gains)}


def _as_data(gains: Any) -> dict[str, Any]:
    return {f.name: (list(v) if isinstance(v, tuple) else v)
            for f in dataclasses.fields(gains) for v in (getattr(gains, f.name),)}
