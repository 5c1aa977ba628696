"""Checks of plain numbers, written once for every layer (this is the lowest one, so all may import it).

A *real* is an ``int`` or ``float`` (numpy's scalars included) that is not a ``bool`` and is finite; an int
too large for a float (400 digits) is not finite here, where ``math.isfinite`` would raise OverflowError.
An *integer* is an ``int`` (numpy's included) that is not a ``bool``, and never a float such as ``3.0``.
The callers keep their own messages, which name the field; these only answer yes or no.
"""

from __future__ import annotations

import math
import numbers

__all__ = ["is_real", "is_integer"]


def is_real(value: object, *, gt: float | None = None, ge: float | None = None) -> bool:
    """``value`` is a finite real number (not a bool), above ``gt`` and at least ``ge`` when given."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return False
    try:
        x = float(value)
    except OverflowError:
        return False
    return math.isfinite(x) and (gt is None or x > gt) and (ge is None or x >= ge)


def is_integer(value: object, lo: int | None = None, hi: int | None = None) -> bool:
    """``value`` is an integer (not a bool, not a float) in ``[lo, hi]`` (either bound optional)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        return False
    n = int(value)
    return (lo is None or n >= lo) and (hi is None or n <= hi)
