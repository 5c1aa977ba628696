"""Summary metrics of a run, computed from its time series (numpy arrays keyed by column name).

Definitions (per axis, over the whole run):

* ``rms_u``: RMS of the commanded torque, N m (the paper's Table II).
* ``rms_error``, ``max_abs_error``: of ``angle - reference``, rad (yaw wrapped to (-pi, pi]).
* ``chattering.rms_hf``: RMS of the commanded torque minus its centred 0.1 s moving average, N m: the
  part of the command above ~10 Hz, which a smooth controller should not have.
* ``chattering.tv_per_s``: total variation of the commanded torque per second, sum |u_k - u_{k-1}| / T,
  N m/s.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from controller.types import AXES

__all__ = ["summarize", "chattering", "moving_average", "tracking_error", "CHATTER_WINDOW_S"]

CHATTER_WINDOW_S = 0.1


def _wrap(a: np.ndarray) -> np.ndarray:
    return -np.remainder(-a + math.pi, 2.0 * math.pi) + math.pi


def tracking_error(data: Mapping[str, np.ndarray], axis: str) -> np.ndarray:
    """``angle - reference`` of one axis, rad (yaw wrapped to (-pi, pi])."""
    err = data[axis] - data[f"{axis}_ref"]
    return _wrap(err) if axis == "yaw" else err


def moving_average(u: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """Centred moving average of ``u`` over :data:`CHATTER_WINDOW_S` (an odd number of samples, ends padded)."""
    if len(u) < 2:
        return np.array(u, dtype=float)
    dt = float(np.median(np.diff(t_s)))
    n = max(1, int(round(CHATTER_WINDOW_S / dt)))
    if n % 2 == 0:
        n += 1
    padded = np.pad(u, (n // 2, n // 2), mode="edge")
    return np.convolve(padded, np.ones(n) / n, mode="valid")


def chattering(u: np.ndarray, t_s: np.ndarray) -> dict[str, float]:
    """High-frequency RMS and total variation per second of one command signal (see module doc)."""
    if len(u) < 2:
        return {"rms_hf": 0.0, "tv_per_s": 0.0}
    dt = float(np.median(np.diff(t_s)))
    avg = moving_average(u, t_s)
    duration = float(t_s[-1] - t_s[0]) or dt
    return {
        "rms_hf": float(np.sqrt(np.mean((u - avg) ** 2))),
        "tv_per_s": float(np.sum(np.abs(np.diff(u))) / duration),
    }


def summarize(data: Mapping[str, np.ndarray], diverged: bool) -> dict[str, Any]:
    """Per-axis metrics and the ``diverged`` flag. The pass/fail of the run is :func:`sitl.verdict.judge`."""
    t = data["t"]
    axes: dict[str, dict[str, Any]] = {}
    for axis in AXES:
        err = tracking_error(data, axis)
        u = data[f"u_{axis}"]
        finite = np.isfinite(err)
        axes[axis] = {
            "rms_u": float(np.sqrt(np.mean(u**2))) if len(u) else 0.0,
            # None (JSON null) when there is no finite sample to measure
            "rms_error": float(np.sqrt(np.mean(err[finite] ** 2))) if finite.any() else None,
            "max_abs_error": float(np.max(np.abs(err[finite]))) if finite.any() else None,
            "chattering": chattering(u, t),
        }
    return {"axes": axes, "diverged": bool(diverged)}
