"""The camera's sensor noise: Gaussian read noise rounded to grey levels, drawn fast.

A frame takes the noise by saturating add and subtract of its positive and negative parts
(both uint8), so the noise is drawn as those two parts.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numpy.typing import NDArray
from scipy import special

from helixopt.core.jit import compiled_on_first_use

__all__ = ["rounded_gaussian_parts"]

#: Resolution of :func:`rounded_gaussian_parts`' sampler: probabilities in steps of 2⁻¹⁶.
_NOISE_LEVELS = 1 << 16


def rounded_gaussian_parts(
    rng: np.random.Generator, sigma: float, shape: tuple[int, ...]
) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
    """Sensor noise ``n = round(N(0, σ²))`` in grey levels, as its parts ``max(n, 0)`` and
    ``max(−n, 0)`` (uint8, saturated at 255), which a frame takes by saturating add and subtract.

    Drawn by inverse transform of 16-bit uniform integers through a table of the rounded
    Gaussian's distribution, ``P(n ≤ k) = Φ((k + ½)/σ)``: each level's probability is exact to
    2⁻¹⁶, so the tails beyond ``|n| ≈ 4.3 σ`` (probability < 2⁻¹⁶) are cut. About 4× faster
    than drawing the normals and rounding them; the tables are made once per ``sigma``.

    Parameters
    ----------
    rng : numpy.random.Generator
        The source of the uniform integers.
    sigma : float
        Standard deviation, grey levels (> 0).
    shape : tuple of int
        Shape of the noise field.

    Returns
    -------
    pos, neg : ndarray of uint8
        The positive and negative parts.
    """
    lut_pos, lut_neg = _tables(float(sigma))
    draws = rng.integers(0, _NOISE_LEVELS, shape, dtype=np.uint16)
    pos = np.empty(draws.shape, np.uint8)
    neg = np.empty(draws.shape, np.uint8)
    _split_kernel()(draws.reshape(-1), lut_pos, lut_neg, pos.reshape(-1), neg.reshape(-1))
    return pos, neg


@functools.lru_cache(maxsize=16)
def _tables(sigma: float) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
    """The parts ``max(n, 0)`` and ``max(−n, 0)`` of the level each 16-bit integer maps to.

    A pure function of ``sigma``, kept for the next renderer of the same noise level.
    """
    kmax = int(math.ceil(8.0 * sigma)) + 1
    levels = np.arange(-kmax, kmax + 1)
    cdf = special.ndtr((levels + 0.5) / sigma)
    u = (np.arange(_NOISE_LEVELS) + 0.5) / _NOISE_LEVELS  # the centre of each integer's cell
    n = levels[np.minimum(np.searchsorted(cdf, u, side="right"), levels.size - 1)]
    lut_pos = np.minimum(np.maximum(n, 0), 255).astype(np.uint8)
    lut_neg = np.minimum(np.maximum(-n, 0), 255).astype(np.uint8)
    lut_pos.setflags(write=False)
    lut_neg.setflags(write=False)
    return lut_pos, lut_neg


def _split(
    draws: NDArray[np.uint16],
    lut_pos: NDArray[np.uint8],
    lut_neg: NDArray[np.uint8],
    pos: NDArray[np.uint8],
    neg: NDArray[np.uint8],
) -> None:
    """``pos[i], neg[i] = lut_pos[draws[i]], lut_neg[draws[i]]`` (flat arrays), in one pass."""
    for i in range(draws.size):
        d = draws[i]
        pos[i] = lut_pos[d]
        neg[i] = lut_neg[d]


#: :func:`_split` compiled by numba (imported on first use): about 4× faster than the two table
#: look-ups in numpy (measured: 1.4 M draws, 6.5 ms → 1.4 ms).
_split_kernel = compiled_on_first_use(_split)
