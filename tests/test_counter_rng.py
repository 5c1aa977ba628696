"""The counter-based generator: a pure function of (seed, stream, counter), scalar and batched forms alike."""

from __future__ import annotations

import numpy as np
from scipy import stats

from mavlink_bridge.counter_rng import (
    STREAM_LINK_DOWN,
    STREAM_LINK_UP,
    STREAM_SENSOR,
    normal,
    normal_array,
    uniform,
    uniform_array,
)


def test_a_draw_depends_only_on_seed_stream_and_counter() -> None:
    ctr = np.arange(1000, dtype=np.uint64)
    a = uniform_array(7, STREAM_SENSOR, ctr)
    b = uniform_array(7, STREAM_SENSOR, ctr[::-1])[::-1]  # other order, other batch shape
    c = np.concatenate([uniform_array(7, STREAM_SENSOR, part) for part in np.array_split(ctr, 7)])
    assert np.array_equal(a, b) and np.array_equal(a, c)
    seeds = np.array([7, 8, 7], dtype=np.uint64)
    per_seed = uniform_array(seeds[:, None], STREAM_SENSOR, ctr[None, :])
    assert np.array_equal(per_seed[0], a) and np.array_equal(per_seed[2], a)
    assert not np.array_equal(per_seed[1], a)


def test_scalar_and_batched_forms_give_the_same_bits() -> None:
    ctr = np.arange(0, 5000, 7, dtype=np.uint64)
    u = uniform_array(123456789, STREAM_LINK_DOWN, ctr)
    z = normal_array(123456789, STREAM_LINK_DOWN, ctr)
    for i in range(0, len(ctr), 37):
        assert uniform(123456789, STREAM_LINK_DOWN, int(ctr[i])) == u[i]
        assert normal(123456789, STREAM_LINK_DOWN, int(ctr[i])) == z[i]


def test_uniforms_and_normals_have_their_distributions() -> None:
    ctr = np.arange(200_000, dtype=np.uint64)
    u = uniform_array(1, STREAM_SENSOR, ctr)
    assert u.min() >= 0.0 and u.max() < 1.0
    assert stats.kstest(u, "uniform").pvalue > 1e-3
    z = normal_array(1, STREAM_SENSOR, ctr)
    assert stats.kstest(z, "norm").pvalue > 1e-3
    assert abs(np.corrcoef(z[:-1], z[1:])[0, 1]) < 0.01  # consecutive counters are uncorrelated


def test_streams_and_seeds_are_unrelated() -> None:
    ctr = np.arange(100_000, dtype=np.uint64)
    a = normal_array(1, STREAM_SENSOR, ctr)
    for other in (normal_array(1, STREAM_LINK_DOWN, ctr), normal_array(2, STREAM_SENSOR, ctr)):
        assert abs(np.corrcoef(a, other)[0, 1]) < 0.02


def test_the_scalar_per_step_forms_give_the_batched_bits() -> None:
    """key/uniform_at/normals_at (pure Python hash, numpy transcendental) equal the array forms bit for bit."""
    from mavlink_bridge.counter_rng import key, normals_at, uniform_at

    for seed in (0, 7, 2**64 - 1, -3, 2**70 + 5):
        for stream in (STREAM_SENSOR, STREAM_LINK_DOWN, STREAM_LINK_UP):
            k = key(seed, stream)
            c = np.arange(0, 4000, dtype=np.uint64) * np.uint64(7919)
            assert [uniform_at(k, int(x)) for x in c.tolist()] == uniform_array(seed, stream, c).tolist()
            assert normals_at(k, 0, 3000) == normal_array(seed, stream, np.arange(3000, dtype=np.uint64)).tolist()
            assert normals_at(k, 600, 6) == normal_array(seed, stream, np.arange(600, 606, dtype=np.uint64)).tolist()
