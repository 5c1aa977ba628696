"""N attitude sensors: bias plus white Gaussian noise, yaw wrapped, as :class:`sitl.sensors.Sensor`.

Contract: ``BatchSensor(specs).measure(x, step)`` returns the ``(6, N)`` measurement of the true state
``x`` ``(6, N)`` at control step ``step``: ``x + bias + std * z`` per component (the scalar sensor's order of
operations), with the measured yaw wrapped to (-pi, pi] like :func:`controller.kinematics.wrap_pi`.

Noise: ``z`` is :func:`mavlink_bridge.counter_rng.normal_array` of the vehicle's sensor seed
(``derived_seeds(seed)[1]``, as the scalar sensor is seeded), stream ``STREAM_SENSOR`` and counter
``step * 6 + component`` (roll, pitch, yaw, p, q, r). The scalar sensor (:mod:`sitl.sensors`) draws the
same counters, so a batch sample and its scalar replay draw the same numbers.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from mavlink_bridge.counter_rng import STREAM_SENSOR, counter, normal_array

from ..sensors import SENSOR_WIDTH
from ..spec import ScenarioSpec
from .seeds import derived_seeds_array

__all__ = ["BatchSensor", "SENSOR_WIDTH", "scalar_noise", "wrap_pi_array"]

_PI = math.pi
_TWO_PI = 2.0 * math.pi
_HALF_TURN = math.pi  # |remainder| <= pi


def wrap_pi_array(a: np.ndarray) -> np.ndarray:
    """:func:`controller.kinematics.wrap_pi` on an array: IEEE remainder by 2 pi (exact), -pi -> pi."""
    r = np.fmod(a, _TWO_PI)  # exact, the sign of a, |r| < 2 pi
    r = np.where(r > _HALF_TURN, r - _TWO_PI, np.where(r < -_HALF_TURN, r + _TWO_PI, r))  # exact (Sterbenz)
    return np.where(r <= -_PI, _PI, r)


def scalar_noise(sensor_seed: int, step: int, std_angle: float, std_rate: float) -> tuple[float, ...]:
    """The six noise terms ``std * z`` the batch adds at ``step`` for one vehicle (scalar form)."""
    z = normal_array(sensor_seed, STREAM_SENSOR, counter(step, SENSOR_WIDTH, 0) + np.arange(6, dtype=np.uint64))
    return tuple(float(v) for v in (0.0 + std_angle * z[:3]).tolist() + (0.0 + std_rate * z[3:]).tolist())


class BatchSensor:
    """Biased, noisy attitude measurement of N vehicles; see the module docstring."""

    SHARED = frozenset({"_slots"})  # not per vehicle (sitl.batch.compact)

    def __init__(self, specs: Sequence[ScenarioSpec]):
        n = len(specs)
        self.bias = np.zeros((6, n))
        self.std = np.zeros((6, n))
        for i, s in enumerate(specs):
            ns = s.sensor_noise
            if ns.enabled:
                self.bias[:3, i] = ns.angle_bias_rad
                self.bias[3:, i] = ns.rate_bias_rad_s
                self.std[:3, i] = ns.angle_std_rad
                self.std[3:, i] = ns.rate_std_rad_s
        self.enabled = bool(np.any(self.bias) or np.any(self.std))
        self.noisy = bool(np.any(self.std))
        self.seeds = derived_seeds_array([s.seed for s in specs])[:, 1].copy()
        self._slots = np.arange(SENSOR_WIDTH, dtype=np.uint64)[:, None]

    def measure(self, x: np.ndarray, step: int) -> np.ndarray:
        """Measured ``(6, N)`` attitude for the true ``x`` ``(6, N)`` at control step ``step``."""
        if self.enabled:
            m = x + self.bias
            if self.noisy:
                z = normal_array(self.seeds[None, :], STREAM_SENSOR, counter(step, SENSOR_WIDTH, 0) + self._slots)
                m = m + (0.0 + self.std * z)
        else:
            m = x.copy()
        yaw = m[2]
        out = ~((yaw > -_PI) & (yaw <= _PI)) & np.isfinite(yaw)
        if out.any():
            m[2] = np.where(out, wrap_pi_array(np.where(out, yaw, 0.0)), yaw)
        return m
