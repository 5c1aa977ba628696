"""Batched controllers by name: one module per controller, registered here (see :mod:`.base` for the contract).

Adding a controller to the batched engine is one module with a class following the contract of
:mod:`sitl.batch.controllers.base` and one line in :data:`BATCHED`; ``tests/test_batch_controllers.py``
then pins it to its scalar counterpart (it iterates over :data:`BATCHED` and every preset of the
controller's gains file).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from controller.registry import gains_from_mapping

from ...spec import ScenarioSpec
from .aismc import BatchAISMC
from .pid import BatchPID
from .smc import BatchSMC

__all__ = ["BATCHED", "make_batch_controller", "UnsupportedController"]

BATCHED: dict[str, type] = {
    "aismc": BatchAISMC,
    "pid": BatchPID,
    "smc": BatchSMC,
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
    """The batched controller of ``specs`` (one controller name; gains may differ per vehicle)."""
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
    gains = []
    for s in specs:  # one gains object per distinct mapping (a study usually varies none)
        key = _key(s.controller.gains)
        g = cache.get(key) if key is not None else None
        if g is None:
            g = gains_from_mapping(name, s.controller.gains)
            if key is not None:
                cache[key] = g
        gains.append(g)
    inertia = np.array([s.vehicle.inertia for s in specs], dtype=float).T
    return cls(gains, inertia)
