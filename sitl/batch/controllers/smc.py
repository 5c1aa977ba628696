"""The first-order SMC of :mod:`controller.smc` for N vehicles, axes stacked as ``(3, N)``."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from controller.smc import SMCGains

from .base import SampleClock, gains_of, stack_vec
from .sliding import surface_terms_array

__all__ = ["BatchSMC"]


class BatchSMC:
    """N three-axis SMCs with model feedforward (a static law: nothing winds up)."""

    name = "smc"
    telemetry_keys = ("s",)

    def __init__(self, controllers: Sequence[Any], inertia: np.ndarray):
        gains: Sequence[SMCGains] = gains_of(controllers)
        n = len(gains)
        self.C = stack_vec(gains, "C")
        self.K1 = stack_vec(gains, "K1")
        self.K2 = stack_vec(gains, "K2")
        self.inertia = np.asarray(inertia, dtype=float)
        self.clock = SampleClock(n, None)
        self.s = np.zeros((3, n))

    def update(self, t: np.ndarray, active: np.ndarray, meas: np.ndarray, ref: np.ndarray) -> np.ndarray:
        valid, _first, _dt = self.clock.step(t, active)
        s, a_ff, f = surface_terms_array(meas, ref, self.inertia, self.C)
        self.s = np.where(valid[None, :], s, self.s)
        return self.inertia * a_ff - f + self.K1 * np.sign(s) + self.K2 * s

    def applied(self, applied: np.ndarray, saturated: np.ndarray, updated: np.ndarray) -> None:
        """Static law: nothing to wind up."""

    def telemetry(self) -> dict[str, np.ndarray]:
        return {f"s_{axis}": self.s[i] for i, axis in enumerate(("roll", "pitch", "yaw"))}
