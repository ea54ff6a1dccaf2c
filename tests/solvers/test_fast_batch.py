"""The allocator's compiled batch path decides at the field limit as the full check does."""

from __future__ import annotations

import numpy as np
import pytest

from helixopt.core.exceptions import OutOfReachError
from helixopt.hardware.coils import EightCoilSystem
from helixopt.solvers.allocator import Allocator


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
