"""Polynomials as numpy coefficient arrays (highest power first): equality, and a basis sum.

numpy only, so that the rig runtime can rebuild a controller from its bundle without importing
python-control (:mod:`helixopt.runtime.bundle_checks`), with the very arithmetic the VRFT
design used (:meth:`helixopt.datadriven.vrft_basis.LinearBasis.controller`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["poly_equal", "basis_sum"]


def poly_equal(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two polynomials have the same coefficients (to rounding)."""
    return a.shape == b.shape and bool(np.allclose(a, b, rtol=1e-12, atol=1e-14))


def basis_sum(
    polys: Sequence[tuple[np.ndarray, np.ndarray]], theta: ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """``Σ θ_i n_i(z)/d_i(z)`` as one fraction over the product of the distinct denominators.

    Parameters
    ----------
    polys : sequence of (numerator, denominator)
        The basis functions' coefficients.
    theta : array_like (len(polys),)
        The weights.

    Returns
    -------
    num, den : numpy.ndarray
        Numerator and denominator coefficients.
    """
    th = np.asarray(theta, dtype=float).reshape(-1)
    dens: list[np.ndarray] = []
    for _, d in polys:
        if not any(poly_equal(d, e) for e in dens):
            dens.append(d)
    den = np.array([1.0])
    for d in dens:
        den = np.polymul(den, d)
    num = np.zeros(1)
    for t, (n, d) in zip(th, polys, strict=True):
        rest = np.array([1.0])
        for e in dens:
            if not poly_equal(d, e):
                rest = np.polymul(rest, e)
        num = np.polyadd(num, t * np.polymul(n, rest))
    return num, den
