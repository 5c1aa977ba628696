"""sitl.batch.seeds: the vectorised stream seeds equal sitl.runner.derived_seeds seed by seed."""

import numpy as np
import pytest

from sitl.batch.seeds import derived_seeds_array
from sitl.runner import derived_seeds


def test_equals_derived_seeds_over_word_boundaries():
    seeds = [0, 1, 2, 12345, 2**31 - 1, 2**32 - 1, 2**32, 2**32 + 1, 2**63 + 5, 2**64 - 1, 2**64, 2**100]
    seeds += np.random.default_rng(7).integers(0, 2**63, 200).tolist()
    got = derived_seeds_array(seeds)
    assert got.shape == (len(seeds), 4) and got.dtype == np.uint64
    assert got.tolist() == [list(derived_seeds(s)) for s in seeds]


def test_array_input_and_bad_seed():
    assert derived_seeds_array(np.arange(5)).tolist() == [list(derived_seeds(s)) for s in range(5)]
    with pytest.raises(ValueError):
        derived_seeds_array([3, -1])
