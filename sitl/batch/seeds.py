"""The scenario's stream seeds (:func:`sitl.runner.derived_seeds`) of N scenario seeds at once.

Contract: ``derived_seeds_array(seeds)`` returns a ``(N, 4)`` uint64 array whose row ``i`` equals
``derived_seeds(seeds[i])`` (disturbance, sensor, link up, link down). It is numpy's
:class:`numpy.random.SeedSequence` hashing (``SeedSequence(seed).generate_state(4)``, 32-bit words)
written on arrays: a seed below 2**128 is its four little-endian 32-bit words (missing words hash as
zeros, as the pool of four does); anything else (negative, larger, not an integer) goes through
``derived_seeds`` itself, which gives its value or its error.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..runner import derived_seeds

__all__ = ["derived_seeds_array"]

_POOL = 4
_INIT_A, _MULT_A = np.uint32(0x43B0D7E5), np.uint32(0x931E8875)
_INIT_B, _MULT_B = np.uint32(0x8B51F9DD), np.uint32(0x58F38DED)
_MIX_L, _MIX_R = np.uint32(0xCA01F9DD), np.uint32(0x4973F715)
_SHIFT = np.uint32(16)


def derived_seeds_array(seeds: Sequence[int] | np.ndarray) -> np.ndarray:
    """``derived_seeds`` of every seed, as rows of a ``(N, 4)`` uint64 array (see the module docstring)."""
    values = list(seeds.tolist() if isinstance(seeds, np.ndarray) else seeds)
    out = np.zeros((len(values), _POOL), dtype=np.uint64)
    plain = [i for i, v in enumerate(values) if type(v) is int and 0 <= v < 1 << 64]
    other = sorted(set(range(len(values))) - set(plain)) if len(plain) < len(values) else []
    if plain:
        s = np.array([values[i] for i in plain], dtype=np.uint64)
        words = [(s & np.uint64(0xFFFFFFFF)).astype(np.uint32), (s >> np.uint64(32)).astype(np.uint32)]
        out[plain] = _generate(words + [np.zeros_like(words[0])] * (_POOL - 2)).astype(np.uint64)
    for i in other:
        out[i] = derived_seeds(values[i])
    return out


def _generate(entropy: list[np.ndarray]) -> np.ndarray:
    """SeedSequence's ``mix_entropy`` then ``generate_state(4)`` on columns of 32-bit words."""
    with np.errstate(over="ignore"):
        hash_const = _INIT_A

        def hashmix(value: np.ndarray) -> np.ndarray:
            nonlocal hash_const
            value = value ^ hash_const
            hash_const = hash_const * _MULT_A
            value = value * hash_const
            return value ^ (value >> _SHIFT)

        def mix(x: np.ndarray, y: np.ndarray) -> np.ndarray:
            r = _MIX_L * x - _MIX_R * y
            return r ^ (r >> _SHIFT)

        pool = [hashmix(e) for e in entropy]
        for i_src in range(_POOL):
            for i_dst in range(_POOL):
                if i_src != i_dst:
                    pool[i_dst] = mix(pool[i_dst], hashmix(pool[i_src]))
        state = np.empty((len(entropy[0]), _POOL), dtype=np.uint32)
        const = _INIT_B
        for i in range(_POOL):
            v = pool[i] ^ const
            const = const * _MULT_B
            v = v * const
            state[:, i] = v ^ (v >> _SHIFT)
    return state
