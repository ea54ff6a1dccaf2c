"""The camera's rounded Gaussian noise: its distribution against the exact one (a chi-square
test), its tails, and what a rendered empty frame shows."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import special, stats

from helixopt.sim.microscope import MicroscopeRenderer
from helixopt.sim.sensor_noise import rounded_gaussian_parts


@pytest.mark.parametrize("sigma", [0.7, 3.0, 8.0])
def test_levels_follow_the_rounded_gaussian(sigma: float) -> None:
    pos, neg = rounded_gaussian_parts(np.random.default_rng(3), sigma, (400, 1000))
    assert pos.dtype == neg.dtype == np.uint8
    assert not np.any((pos > 0) & (neg > 0))  # one part per pixel
    n = pos.astype(int) - neg.astype(int)
    k = np.arange(-int(4 * sigma) - 1, int(4 * sigma) + 2)  # the levels a 4σ band holds
    pmf = special.ndtr((k + 0.5) / sigma) - special.ndtr((k - 0.5) / sigma)
    counts = np.array([(n == v).sum() for v in k])
    inside = counts.sum()
    res = stats.chisquare(counts, pmf / pmf.sum() * inside)
    assert res.pvalue > 1e-3
    # the rounded Gaussian's variance is σ² + 1/12 (Sheppard)
    assert n.std() == pytest.approx(np.sqrt(sigma**2 + 1 / 12), rel=0.01)
    # tails are cut where a level's probability drops below 2⁻¹⁶
    assert np.abs(n).max() <= 4.6 * sigma + 1


def test_an_empty_frame_shows_the_noise_level() -> None:
    cam = MicroscopeRenderer(320, 240, 1.0, seed=4, noise=5.0, illumination=0.0)
    frames = np.stack([cam.empty().astype(float) for _ in range(40)])
    resid = frames - cam.background.astype(float)
    assert resid.mean() == pytest.approx(0.0, abs=0.05)
    assert resid.std() == pytest.approx(np.sqrt(25 + 1 / 12), rel=0.02)


@pytest.mark.parametrize("sigma", [0.7, 3.0])
def test_the_compiled_split_equals_the_table_look_ups(sigma: float) -> None:
    from helixopt.sim.sensor_noise import _NOISE_LEVELS, _tables

    pos, neg = rounded_gaussian_parts(np.random.default_rng(5), sigma, (3, 70, 90))
    draws = np.random.default_rng(5).integers(0, _NOISE_LEVELS, (3, 70, 90), dtype=np.uint16)
    lut_pos, lut_neg = _tables(sigma)
    assert np.array_equal(pos, lut_pos[draws]) and np.array_equal(neg, lut_neg[draws])
    assert pos.shape == neg.shape == (3, 70, 90)
