"""controller.numbers: the one definition of a finite real and of an integer, for every layer."""

import math

import numpy as np
import pytest

from controller.numbers import is_integer, is_real


@pytest.mark.parametrize("value", [0, 1, -2.5, 1e300, np.float64(0.1), np.int64(3), np.float32(2.0)])
def test_finite_reals_are_real(value):
    assert is_real(value)


@pytest.mark.parametrize("value", [True, False, math.nan, math.inf, -math.inf, 10**400, "1", None, [1.0], 1j])
def test_bools_non_finite_huge_ints_and_non_numbers_are_not_real(value):
    assert not is_real(value)


def test_real_bounds_are_strict_for_gt_and_inclusive_for_ge():
    assert not is_real(0.0, gt=0.0) and is_real(1e-300, gt=0.0)
    assert is_real(0.0, ge=0.0) and not is_real(-1e-300, ge=0.0)


@pytest.mark.parametrize("value", [0, -3, 10**400, np.int64(7)])
def test_ints_are_integers(value):
    assert is_integer(value)


@pytest.mark.parametrize("value", [True, 3.0, "3", None, np.float64(3.0)])
def test_bools_floats_and_strings_are_not_integers(value):
    assert not is_integer(value)


def test_integer_bounds_are_inclusive():
    assert is_integer(1, 1, 255) and is_integer(255, 1, 255)
    assert not is_integer(0, 1, 255) and not is_integer(256, 1, 255)
    assert is_integer(5, 0) and not is_integer(-1, 0)
