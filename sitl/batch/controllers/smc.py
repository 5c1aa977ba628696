"""The first-order SMC of :mod:`controller.smc` for N vehicles, axes stacked as ``(3, N)``."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from controller.smc import SMCGains

from .aismc import _wrap_row
from .base import SampleClock, euler_rates_array, gains_of, stack_vec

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
        roll, pitch, _yaw, p, q, r = meas
        rates = euler_rates_array(roll, pitch, p, q, r)
        jx, jy, jz = self.inertia
        f = np.stack(((jy - jz) * q * r, (jz - jx) * p * r, (jx - jy) * p * q))
        e = ref[0] - meas[:3]
        e = np.concatenate((e[:2], _wrap_row(e[2:3])))
        e_dot = ref[1] - rates
        C = self.C
        s = e_dot + C * e
        self.s = np.where(valid[None, :], s, self.s)
        return self.inertia * (ref[2] + C * e_dot) - f + self.K1 * np.sign(s) + self.K2 * s

    def applied(self, applied: np.ndarray, saturated: np.ndarray, updated: np.ndarray) -> None:
        """Static law: nothing to wind up."""

    def telemetry(self) -> dict[str, np.ndarray]:
        return {f"s_{axis}": self.s[i] for i, axis in enumerate(("roll", "pitch", "yaw"))}
