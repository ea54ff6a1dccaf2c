"""The shared argument checks and the one angle wrap (helixopt.core.checks)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from helixopt.core.checks import finite, fraction, positive, positive_int, wrap_angle
from helixopt.core.exceptions import ConfigError


@pytest.mark.parametrize("bad", ["3", True, None, [1.0], float("nan"), float("inf")])
def test_finite_refuses_non_numbers(bad):
    with pytest.raises(ConfigError, match="speed"):
        finite(bad, "speed")


def test_positive_and_zero():
    assert positive(np.float32(2.5), "x") == 2.5
    assert positive(0, "x", allow_zero=True) == 0.0
    with pytest.raises(ConfigError, match=r"x must be > 0, got 0"):
        positive(0, "x")
    with pytest.raises(ConfigError, match=r"≥ 0"):
        positive(-1.0, "x", allow_zero=True)


def test_fraction_and_int():
    assert fraction(1, "f") == 1.0
    with pytest.raises(ConfigError, match=r"\[0, 1\]"):
        fraction(1.01, "f")
    assert positive_int(np.int64(3), "n") == 3
    for bad in (3.0, True, "3", 0):
        with pytest.raises(ConfigError, match="n must be an integer"):
            positive_int(bad, "n")


@given(st.floats(-1e6, 1e6, allow_nan=False))
def test_wrap_range_and_equivalence(a):
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-6)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-6)


def test_wrap_endpoints_and_arrays():
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    out = wrap_angle(np.array([-math.pi, 0.0, 3 * math.pi]))
    np.testing.assert_allclose(out, [math.pi, 0.0, math.pi])
