"""The boundary-layer SMC of :mod:`controller.smc_bl` for N vehicles, axes stacked as ``(3, N)``."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from controller.smc_bl import SMCBLGains

from .base import SampleClock, gains_of, stack_vec
from .sliding import surface_terms_array

__all__ = ["BatchSMCBL"]


class BatchSMCBL:
    """N three-axis boundary-layer SMCs with model feedforward (a static law: nothing winds up)."""

    name = "smc_bl"

    def __init__(self, controllers: Sequence[Any], inertia: np.ndarray):
        gains: Sequence[SMCBLGains] = gains_of(controllers)
        n = len(gains)
        self.C = stack_vec(gains, "C")
        self.K = stack_vec(gains, "K")
        self.phi = stack_vec(gains, "phi")
        self.inertia = np.asarray(inertia, dtype=float)
        self.clock = SampleClock(n, None)
        self.s = np.zeros((3, n))

    def update(self, t: np.ndarray, active: np.ndarray, meas: np.ndarray, ref: np.ndarray) -> np.ndarray:
        valid, _first, _dt = self.clock.step(t, active)
        s, a_ff, f = surface_terms_array(meas, ref, self.inertia, self.C)
        self.s = np.where(valid[None, :], s, self.s)
        sw = np.clip(s / self.phi, -1.0, 1.0)
        return self.inertia * a_ff - f + self.K * sw

    def applied(self, applied: np.ndarray, saturated: np.ndarray, updated: np.ndarray) -> None:
        """Static law: nothing to wind up."""

    def telemetry(self) -> dict[str, np.ndarray]:
        return {f"s_{axis}": self.s[i] for i, axis in enumerate(("roll", "pitch", "yaw"))}
