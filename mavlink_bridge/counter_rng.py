"""Counter-based random numbers: every draw is a pure function of (seed, stream, counter).

Contract: ``uniform(seed, stream, counter)`` is a float in [0, 1) and ``normal(seed, stream, counter)`` a
standard normal variate, for integer ``seed`` (any Python int, reduced mod 2**64), a small integer
``stream`` (one of the ``STREAM_*`` constants) and a non-negative integer ``counter`` (< 2**56). The
batched forms take numpy arrays (``seed`` and ``counter`` broadcast, uint64) and return float64 arrays;
the scalar forms return floats and give the same bits as the batched ones. The scalar hash is plain
Python integer arithmetic (exact, so the same bits as numpy's uint64 arithmetic, and about 20 times
faster than numpy on one element); the transcendental part of a normal (``log1p``, ``cos``) stays numpy
on an array, because numpy's vectorised ``log1p`` is not libm's (it differs in the last bit for some
inputs on AVX-512 machines). Per-step callers precompute the key once (:func:`key`) and draw with
:func:`uniform_at` and :func:`normals_at`. No state, no global random state: a draw never depends on how many draws came before,
on how the vehicles of a batch are grouped, or on the process it runs in.

Generator: SplitMix64 (Steele, Lea and Flood, OOPSLA 2014), which is counter-based by construction: its
n-th output is ``mix64(gamma * (n + 1) + key)``. The key is ``mix64(mix64(seed) ^ (stream * K))``, so
streams of one seed and equal streams of different seeds are unrelated. A uniform takes the top 53 bits.
A normal takes two uniforms, at counters ``2 c`` and ``2 c + 1`` of the same stream, by Box-Muller
(the cosine branch). Callers lay their counters out as ``step * width + slot`` (see ``counter``).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "STREAM_SENSOR",
    "STREAM_LINK_DOWN",
    "STREAM_LINK_UP",
    "STREAM_PARAMETERS",
    "STREAM_SAMPLE_SEED",
    "counter",
    "key",
    "uniform_at",
    "normals_at",
    "uniform",
    "normal",
    "uniform_array",
    "normal_array",
    "hash64_array",
]

# Stream ids. One per consumer; a new consumer takes a new id (never reuse one).
STREAM_SENSOR = 1  # sensor noise: counter = step * SENSOR_WIDTH + component (0..5)
STREAM_LINK_DOWN = 2  # vehicle -> companion: counter = message ordinal * LINK_WIDTH + draw slot
STREAM_LINK_UP = 3  # companion -> vehicle: same layout
STREAM_PARAMETERS = 4  # Monte Carlo drawn parameters: counter = sample * width + parameter index
STREAM_SAMPLE_SEED = 5  # Monte Carlo per-sample scenario seed: counter = sample index

_MASK = (1 << 64) - 1
_GAMMA = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_STREAM_K = np.uint64(0xD1B54A32D192ED03)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_ONE = np.uint64(1)
_TWO = np.uint64(2)
_TO_UNIT = 2.0**-53
_TWO_PI = 2.0 * np.pi


def counter(step: int | np.ndarray, width: int, slot: int) -> np.ndarray:
    """The counter ``step * width + slot`` as uint64 (the layout every caller uses)."""
    return np.asarray(step, dtype=np.uint64) * np.uint64(width) + np.uint64(slot)


def _mix64(z: np.ndarray) -> np.ndarray:
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


def _key(seed: int | np.ndarray, stream: int) -> np.ndarray:
    if isinstance(seed, np.ndarray):
        s = seed.astype(np.uint64, copy=False)
    else:
        s = np.asarray(int(seed) & _MASK, dtype=np.uint64)
    return _mix64(_mix64(s) ^ (np.uint64(stream) * _STREAM_K))


def hash64_array(seed: int | np.ndarray, stream: int, ctr: int | np.ndarray) -> np.ndarray:
    """The raw 64-bit output (uint64 array) for ``(seed, stream, counter)``, broadcast."""
    with np.errstate(over="ignore"):
        c = np.asarray(ctr, dtype=np.uint64)
        return _mix64(_key(seed, stream) + _GAMMA * (c + _ONE))


def uniform_array(seed: int | np.ndarray, stream: int, ctr: int | np.ndarray) -> np.ndarray:
    """Uniform floats in [0, 1) for ``(seed, stream, counter)``, broadcast over seed and counter."""
    return (hash64_array(seed, stream, ctr) >> _S11).astype(np.float64) * _TO_UNIT


def normal_array(seed: int | np.ndarray, stream: int, ctr: int | np.ndarray) -> np.ndarray:
    """Standard normal floats for ``(seed, stream, counter)`` (Box-Muller of counters 2c, 2c+1)."""
    c = np.asarray(ctr, dtype=np.uint64) * _TWO
    u1 = uniform_array(seed, stream, c)
    u2 = uniform_array(seed, stream, c + _ONE)
    # 1 - u1 is in (0, 1]: the logarithm is finite.
    return np.sqrt(-2.0 * np.log1p(-u1)) * np.cos(_TWO_PI * u2)


# The same constants as Python ints, for the scalar forms.
_G, _P1, _P2, _K = int(_GAMMA), int(_M1), int(_M2), int(_STREAM_K)


def _mix64_int(z: int) -> int:
    z = ((z ^ (z >> 30)) * _P1) & _MASK
    z = ((z ^ (z >> 27)) * _P2) & _MASK
    return z ^ (z >> 31)


def key(seed: int, stream: int) -> int:
    """The generator's key for ``(seed, stream)`` as a Python int (what :func:`uniform_at` takes)."""
    return _mix64_int(_mix64_int(int(seed) & _MASK) ^ ((stream * _K) & _MASK))


def uniform_at(k: int, ctr: int) -> float:
    """The uniform at counter ``ctr`` of the key ``k`` (:func:`key`): :func:`uniform_array`'s bits, in pure
    Python (a few hundred ns)."""
    z = (k + _G * (ctr + 1)) & _MASK
    z = ((z ^ (z >> 30)) * _P1) & _MASK
    z = ((z ^ (z >> 27)) * _P2) & _MASK
    return ((z ^ (z >> 31)) >> 11) * _TO_UNIT


_log1p, _cos, _asarray, _msqrt = np.log1p, np.cos, np.asarray, math.sqrt


def normals_at(k: int, ctr: int, n: int) -> list[float]:
    """The ``n`` standard normals at counters ``ctr .. ctr + n - 1`` of the key ``k``: :func:`normal_array`'s
    bits. The uniforms (:func:`uniform_at` inlined) and the exactly rounded operations (negation, products,
    ``sqrt``) are Python floats; ``log1p`` and ``cos`` are numpy's, each on one array."""
    m1, m2 = [], []
    z0 = k + _G * (2 * ctr + 1)
    for _ in range(n):  # counters 2 c (u1) and 2 c + 1 (u2) of each normal c
        z = z0 & _MASK
        z = ((z ^ (z >> 30)) * _P1) & _MASK
        z = ((z ^ (z >> 27)) * _P2) & _MASK
        m1.append(-(((z ^ (z >> 31)) >> 11) * _TO_UNIT))
        z = (z0 + _G) & _MASK
        z = ((z ^ (z >> 30)) * _P1) & _MASK
        z = ((z ^ (z >> 27)) * _P2) & _MASK
        m2.append(_TWO_PI * (((z ^ (z >> 31)) >> 11) * _TO_UNIT))
        z0 += 2 * _G
    return [_msqrt(-2.0 * a) * b for a, b in zip(_log1p(_asarray(m1)).tolist(), _cos(_asarray(m2)).tolist())]


def uniform(seed: int, stream: int, ctr: int) -> float:
    """:func:`uniform_array` for one draw, as a float (the same bits)."""
    return uniform_at(key(seed, stream), int(ctr))


def normal(seed: int, stream: int, ctr: int) -> float:
    """:func:`normal_array` for one draw, as a float (the same bits)."""
    return normals_at(key(seed, stream), int(ctr), 1)[0]
