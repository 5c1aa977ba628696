"""The super-twisting SMC of :mod:`controller.stsmc` (implicit discretisation) for N vehicles, ``(3, N)``."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from controller.stsmc import STSMCGains

from .base import SampleClock, gains_of, stack_vec
from .sliding import surface_terms_array

__all__ = ["BatchSTSMC"]


class BatchSTSMC:
    """N three-axis super-twisting controllers with model feedforward; ``z`` stops on a saturated axis."""

    name = "stsmc"

    def __init__(self, controllers: Sequence[Any], inertia: np.ndarray):
        gains: Sequence[STSMCGains] = gains_of(controllers)
        n = len(gains)
        self.C = stack_vec(gains, "C")
        self.k1 = stack_vec(gains, "k1")
        self.k2 = stack_vec(gains, "k2")
        self.inertia = np.asarray(inertia, dtype=float)
        self.clock = SampleClock(n, stack_vec(gains, "max_dt_s"))
        self.s = np.zeros((3, n))
        self.z = np.zeros((3, n))
        self.dz = np.zeros((3, n))

    def update(self, t: np.ndarray, active: np.ndarray, meas: np.ndarray, ref: np.ndarray) -> np.ndarray:
        valid, _first, h = self.clock.step(t, active)
        s, a_ff, f = surface_terms_array(meas, ref, self.inertia, self.C)
        # the implicit step of STSMC._implicit, element by element
        k1, k2, z = self.k1, self.k2, self.z
        s_hat = s - h * z
        h2k2 = h * h * k2
        inside = (h > 0.0) & (np.abs(s_hat) <= h2k2)
        with np.errstate(invalid="ignore", divide="ignore"):
            y = 0.5 * (-h * k1 + np.sqrt(h * h * k1 * k1 + 4.0 * (np.abs(s_hat) - h2k2)))
            sg = np.where(inside, s_hat / h2k2, np.sign(s_hat))
        x = np.where(inside, 0.0, np.sign(s_hat) * y * y)
        dz = h * k2 * sg
        z_new = z + dz
        w = k1 * np.sqrt(np.abs(x)) * np.sign(x) + z_new
        vmask = valid[None, :]
        self.s = np.where(vmask, s, self.s)
        self.dz = np.where(vmask, dz, self.dz)
        self.z = np.where(vmask, z_new, self.z)
        return self.inertia * (a_ff + w) - f

    def applied(self, applied: np.ndarray, saturated: np.ndarray, updated: np.ndarray) -> None:
        sat = saturated & updated[None, :]
        if sat.any():
            self.z = np.where(sat, self.z - self.dz, self.z)
            self.dz = np.where(sat, 0.0, self.dz)

    def telemetry(self) -> dict[str, np.ndarray]:
        out = {f"s_{axis}": self.s[i] for i, axis in enumerate(("roll", "pitch", "yaw"))}
        out.update({f"z_{axis}": self.z[i] for i, axis in enumerate(("roll", "pitch", "yaw"))})
        return out
