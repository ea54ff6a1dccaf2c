"""The allocator's batch fast path: its field-limit shortcut decides as the full check does."""

from __future__ import annotations

import math

import numpy as np
import pytest

from helixopt.core.exceptions import OutOfReachError
from helixopt.hardware.coils import EightCoilSystem
from helixopt.solvers.allocator import Allocator, _entry_bound


@pytest.mark.parametrize("b_max", [30e-3, 10e-3, 7.3e-3, 1.0])
def test_entry_bound_is_the_largest_safe_entry(b_max: float) -> None:
    bmax2 = b_max**2
    m = _entry_bound(bmax2)
    assert 0.0 + m * m + m * m + m * m <= bmax2
    up = math.nextafter(m, math.inf)
    assert 0.0 + up * up + up * up + up * up > bmax2
    # fields with every entry within ±m (the corners included) are within the limit as
    # einsum forms |B|²
    rng = np.random.default_rng(0)
    B = rng.uniform(-m, m, size=(20000, 3))
    B[:8] = m * np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    assert np.all(np.einsum("ij,ij->i", B, B) <= bmax2)


def test_fast_path_at_the_field_limit_decides_as_solve() -> None:
    system = EightCoilSystem(max_field=12e-3)
    alloc = Allocator(system, policy="raise")
    rng = np.random.default_rng(1)
    d = rng.normal(size=(400, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for scale in (0.5, 1.0 - 1e-15, 1.0, 1.0 + 1e-15, 1.2):
        B = d * 12e-3 * scale
        for rows in (B[k : k + 10] for k in range(0, 400, 10)):
            try:
                want = alloc.solve(rows).currents
            except OutOfReachError:  # beyond the field limit: the call raises alike
                with pytest.raises(OutOfReachError):
                    alloc(rows)
                continue
            np.testing.assert_allclose(alloc(rows), want, rtol=0, atol=1e-12)
