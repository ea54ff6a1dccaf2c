"""The plant's ``trial``: a repeated experiment on the same bench with fresh run-level noise."""

from __future__ import annotations

import numpy as np
import pytest

from helixopt.core.exceptions import ConfigError
from helixopt.hardware.coils import EightCoilSystem
from helixopt.sim.plant import Plant
from helixopt.solvers.allocator import allocate


def _drive(plant: Plant, seconds: float = 1.0) -> np.ndarray:
    """Drive a 5 Hz, 10 mT field rotating about the x axis; return the x, y track."""
    t = np.arange(int(seconds * 1000)) / 1000.0
    b = 10e-3 * np.column_stack(
        [np.zeros_like(t), -np.sin(2 * np.pi * 5 * t), np.cos(2 * np.pi * 5 * t)]
    )
    cur = allocate(EightCoilSystem(), b)
    trace = plant.simulate(cur, 1e-3, sample_every=10)
    return np.column_stack([trace.x, trace.y])


def test_same_trial_reproduces_and_new_trial_changes_noise_only() -> None:
    a = _drive(Plant("TS", "bench", seed=5))
    b = _drive(Plant("TS", "bench", seed=5))
    c = _drive(Plant("TS", "bench", seed=5, trial=1))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    # same bench: the noise-driven difference is small next to the distance travelled
    travelled = np.linalg.norm(a[-1] - a[0])
    assert np.linalg.norm(a[-1] - c[-1]) < 0.3 * travelled


def test_trial_keeps_the_bench() -> None:
    p0 = Plant("TS", "bench", seed=9)
    p1 = Plant("TS", "bench", seed=9, trial=3)
    other = Plant("TS", "bench", seed=10)
    g0, g1 = p0._true_coils.field_matrix(), p1._true_coils.field_matrix()  # bench check only
    np.testing.assert_array_equal(g0, g1)
    assert not np.array_equal(g0, other._true_coils.field_matrix())
    assert p1.trial == 3 and p1.reset(trial=4) is not None and p1.trial == 4


def test_bad_trial_is_typed() -> None:
    with pytest.raises(ConfigError, match="trial"):
        Plant("TS", trial=-1)
