"""Dropping stopped vehicles from a batch's per-vehicle state, so that the step loop stops paying for them.

Contract: ``take_vehicles(obj, keep, n)`` replaces, in ``obj`` and in the batch objects it holds (instances
of classes of :mod:`sitl.batch`, also inside tuples and lists), every per-vehicle array by its vehicles
``keep`` (indices into the ``n`` vehicles, in order); an ``n`` attribute becomes ``len(keep)``. The vehicle
axis of an array is its last, or the one a class names in ``VEHICLE_AXIS``; arrays a class names in
``SHARED`` are not per vehicle (left alone) and those in ``ROW_INDEX`` (``arange`` over the vehicles) are
rebuilt. An array whose vehicle axis is not ``n`` long is an AssertionError naming it: a class that comes
to hold another kind of array must declare it.

Every vehicle of a batch is stepped independently, elementwise, so the vehicles kept step on to the same
numbers as in the whole batch; flags computed once over the whole batch (``any_*``, ``has_*``) stay as
they were, as the whole batch would have used them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["take_vehicles"]


def take_vehicles(obj: Any, keep: np.ndarray, n: int) -> None:
    """Keep vehicles ``keep`` of ``n`` in ``obj``'s per-vehicle state, in place; see the module docstring."""
    cls = type(obj)
    axes: dict[str, int] = getattr(cls, "VEHICLE_AXIS", {})
    shared: frozenset[str] = getattr(cls, "SHARED", frozenset())
    rows: frozenset[str] = getattr(cls, "ROW_INDEX", frozenset())
    for name, value in list(vars(obj).items()):
        if name in shared:
            continue
        where = f"{cls.__name__}.{name}"
        new = _take(value, keep, n, axes.get(name, -1), name in rows, where)
        if new is not value:
            setattr(obj, name, new)
    if getattr(obj, "n", None) == n:
        obj.n = len(keep)


def _take(value: Any, keep: np.ndarray, n: int, axis: int, row_index: bool, where: str) -> Any:
    if isinstance(value, np.ndarray):
        if value.ndim == 0:
            return value
        if value.shape[axis] != n:
            raise AssertionError(f"{where}: an array of shape {value.shape} has no vehicle axis of {n} (declare it)")
        if row_index:
            shape = list(value.shape)
            shape[axis] = len(keep)
            return np.arange(len(keep)).reshape(shape)
        return np.take(value, keep, axis=axis)
    if isinstance(value, (tuple, list)):
        out = [_take(v, keep, n, axis, row_index, f"{where}[{i}]") for i, v in enumerate(value)]
        return type(value)(out) if any(a is not b for a, b in zip(out, value)) else value
    if type(value).__module__.startswith(__package__ + "."):
        take_vehicles(value, keep, n)
    return value
