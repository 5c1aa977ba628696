"""Attitude sensor: true :class:`~controller.types.Attitude` in, measured Attitude out (yaw wrapped).

Contract: ``Sensor(spec, seed).measure(state)`` returns the state plus the constant bias and white
Gaussian noise of :class:`~sitl.spec.SensorNoiseSpec` (angles in rad, rates in rad/s), with the measured
yaw wrapped to (-pi, pi] (:func:`controller.kinematics.wrap_pi`) as a real attitude estimate reports it;
the plant's true yaw may be unwrapped. A non-finite state passes through unchanged apart from the noise.

The noise is a pure function of (seed, step, component): the ``n``-th call of :meth:`Sensor.measure`
(from 0, or from :meth:`Sensor.reset`) is step ``n`` (the loops call it once per control step ``k``), and
its six standard normals are :func:`mavlink_bridge.counter_rng.normal_array` of the sensor's seed
(``derived_seeds(seed)[1]``), stream ``STREAM_SENSOR`` and counters ``n * 6 + component`` (roll, pitch,
yaw, p, q, r), scaled by the component's std: exactly the batched sensor's draws
(:func:`sitl.batch.sensor.scalar_noise`), so a batch vehicle and its scalar replay measure the same
numbers. No ``random`` state: it does not depend on, or disturb, any other stream. Measured component =
(true + bias) + (0.0 + std * z), the batch's order of operations; all six are drawn when either std is
positive, none when both are zero. The noise of ``_BLOCK_STEPS`` steps is drawn at once, with the
batch's own array call: the same bits, at a fraction of a microsecond a step.
"""

from __future__ import annotations

import math

import numpy as np

from controller.kinematics import wrap_pi
from controller.types import Attitude
from mavlink_bridge.counter_rng import STREAM_SENSOR, normal_array

from .spec import SensorNoiseSpec

__all__ = ["Sensor", "SENSOR_WIDTH"]

SENSOR_WIDTH = 6  # counters per step: one per measured component (the batch's layout)
_BLOCK_STEPS = 256  # steps of noise drawn at once (one numpy call: a fraction of a microsecond a step)

_PI = math.pi
_new_tuple = tuple.__new__  # builds a NamedTuple without going through its Python-level __new__


class Sensor:
    """Biased, noisy attitude measurement; see the module docstring for the draw order."""

    def __init__(self, spec: SensorNoiseSpec, seed: int):
        values = (spec.angle_std_rad, spec.rate_std_rad_s, *spec.angle_bias_rad, *spec.rate_bias_rad_s)
        if len(spec.angle_bias_rad) != 3 or len(spec.rate_bias_rad_s) != 3:
            raise ValueError(f"sensor biases must have three entries (roll, pitch, yaw), got {spec!r}")
        if not all(math.isfinite(v) for v in values) or spec.angle_std_rad < 0.0 or spec.rate_std_rad_s < 0.0:
            raise ValueError(f"sensor noise must be finite with std >= 0, got {spec!r}")
        self.spec = spec
        self.seed = seed
        self._enabled = spec.enabled
        self._angle_std = float(spec.angle_std_rad)
        self._rate_std = float(spec.rate_std_rad_s)
        self._angle_bias = tuple(float(b) for b in spec.angle_bias_rad)
        self._rate_bias = tuple(float(b) for b in spec.rate_bias_rad_s)
        self._noisy = self._angle_std > 0.0 or self._rate_std > 0.0
        self._std = np.array([self._angle_std] * 3 + [self._rate_std] * 3)
        self._step = 0
        self._block0 = 0  # first step of the noise block drawn (none yet)
        self._block: list[list[float]] = []

    def reset(self) -> None:
        """Restart the noise sequence from the seed (the next call is step 0)."""
        self._step = 0

    def _draw_block(self, step: int) -> None:
        """The noise terms ``0.0 + std * z`` of steps ``step .. step + _BLOCK_STEPS - 1`` (the batch's form)."""
        ctr = np.arange(step * SENSOR_WIDTH, (step + _BLOCK_STEPS) * SENSOR_WIDTH, dtype=np.uint64)
        z = normal_array(self.seed, STREAM_SENSOR, ctr).reshape(_BLOCK_STEPS, SENSOR_WIDTH)
        self._block = (0.0 + self._std * z).tolist()
        self._block0 = step

    def measure(self, state: Attitude) -> Attitude:
        """Measured attitude for the true ``state`` (rad, rad/s)."""
        if not self._enabled and type(state) is Attitude and -_PI < state[2] <= _PI:
            return state  # a perfect sensor and a yaw already wrapped: the measurement is the state (speed)
        roll, pitch, yaw, p, q, r = state
        if self._enabled:
            b_roll, b_pitch, b_yaw = self._angle_bias
            b_p, b_q, b_r = self._rate_bias
            roll += b_roll
            pitch += b_pitch
            yaw += b_yaw
            p += b_p
            q += b_q
            r += b_r
            if self._noisy:
                i = self._step - self._block0
                if not 0 <= i < len(self._block):
                    self._draw_block(self._step)
                    i = 0
                n_roll, n_pitch, n_yaw, n_p, n_q, n_r = self._block[i]
                roll += n_roll
                pitch += n_pitch
                yaw += n_yaw
                p += n_p
                q += n_q
                r += n_r
        self._step += 1
        if not -_PI < yaw <= _PI and math.isfinite(yaw):  # a non-finite (diverged) yaw passes through
            yaw = wrap_pi(yaw)
        return _new_tuple(Attitude, (roll, pitch, yaw, p, q, r))
