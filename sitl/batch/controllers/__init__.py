"""Batched controllers by name: one module per controller, registered here (see :mod:`.base` for the contract).

Adding a controller to the batched engine is one module with a class following the contract of
:mod:`sitl.batch.controllers.base` (built from the vehicles' scalar controllers, whose parameters it
reads) and one line in :data:`BATCHED`; ``tests/test_batch_controllers.py``
then pins it to its scalar counterpart (it iterates over :data:`BATCHED` and every preset of the
controller's gains file).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np


from ...runner import build_control_stack
from ...spec import ScenarioSpec
from .aismc import BatchAISMC
from .pid import BatchPID
from .px4 import BatchPX4
from .smc import BatchSMC
from .smc_bl import BatchSMCBL
from .stsmc import BatchSTSMC

__all__ = ["BATCHED", "make_batch_controller", "UnsupportedController"]

BATCHED: dict[str, type] = {
    "aismc": BatchAISMC,
    "pid": BatchPID,
    "smc": BatchSMC,
    "smc_bl": BatchSMCBL,
    "stsmc": BatchSTSMC,
    "px4": BatchPX4,
}


class UnsupportedController(ValueError):
    """The controller has no batched implementation (the scalar engine runs it)."""


def _key(mapping: Any) -> object | None:
    try:
        key = tuple(sorted(mapping.items()))
        hash(key)
        return key
    except TypeError:
        return None


def make_batch_controller(specs: Sequence[ScenarioSpec]) -> Any:
    """The batched controller of ``specs`` (one controller name; gains may differ per vehicle).

    Each vehicle's scalar controller is built first, exactly as the in-process runner builds it
    (:func:`sitl.runner.build_control_stack`: nominal inertia, what it may know of the vehicle, derived
    gains); the batched class reads its parameters from those, so every derivation is the scalar one.
    One scalar controller is built per distinct (gains, nominal vehicle, sensor noise, rate)."""
    names = {s.controller.name for s in specs}
    if len(names) != 1:
        raise ValueError(f"controller.name varies across the batch ({sorted(names)}); one controller per batch")
    name = names.pop()
    cls = BATCHED.get(name)
    if cls is None:
        raise UnsupportedController(
            f"controller.name: {name!r} has no batched implementation (batched: {sorted(BATCHED)}); "
            "run it with the scalar engine (aismc-sitl run / sweep)"
        )
    cache: dict[object, Any] = {}
    scalars = []
    for s in specs:
        gkey = _key(s.controller.gains)
        key = None if gkey is None else (gkey, s.vehicle, s.sensor_noise, s.control_rate_hz)
        c = cache.get(key) if key is not None else None
        if c is None:
            c = build_control_stack(s).controller
            if key is not None:
                cache[key] = c
        scalars.append(c)
    inertia = np.array([s.vehicle.inertia for s in specs], dtype=float).T
    return cls(scalars, inertia)
