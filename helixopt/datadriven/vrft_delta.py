"""The FIR estimate δ̂(θ) of δ(θ) = M − C(θ)(1 − M) G from data (the stability constraint).

With ε(θ) = M u − C(θ)(1 − M) y = δ(θ) u (noise aside), an FIR of length ℓ fitted by least
squares from u to ε is affine in θ: h(θ) = h₀ − H θ (:class:`DeltaModel`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import control
import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from helixopt.core.exceptions import ConfigError
from helixopt.datadriven.vrft_basis import Basis, as_basis
from helixopt.datadriven.vrft_config import DEFAULTS, default_fir_length
from helixopt.datadriven.vrft_signals import discrete_model, lfilter, signal, tf_polys

__all__ = ["delta_response"]


def _xcorr(x: np.ndarray, u: np.ndarray, ell: int, nfft: int, uf: np.ndarray) -> np.ndarray:
    """Σ_t x[t] u[t − l] for l = 0..ell−1, all columns of x."""
    xf = np.fft.rfft(x, nfft, axis=0)
    c = np.fft.irfft(xf * np.conj(uf)[:, None], nfft, axis=0)
    return c[:ell]


def fir_regression(u: np.ndarray, targets: np.ndarray, ell: int) -> tuple[np.ndarray, float]:
    """Least-squares FIR of length ell from u to each column of targets (zero pre-history).

    Solves the normal equations UᵀU h = Uᵀx with the exact Gram matrix of the Toeplitz
    regressor U[t, l] = u[t − l] (computed from the autocorrelation with edge corrections) and
    FFT cross-correlations. Returns (h (ell, m), reciprocal condition number of UᵀU).
    """
    n = u.size
    nfft = int(2 ** math.ceil(math.log2(n + ell)))
    uf = np.fft.rfft(u, nfft)
    r = np.fft.irfft(np.abs(uf) ** 2, nfft)[:ell]
    # G[i, i+k] = r[k] - sum_{m<i} w[m] w[m+k], w = u reversed
    w = u[::-1][: 2 * ell]
    w = np.r_[w, np.zeros(2 * ell - w.size)]
    prod = w[:ell, None] * np.lib.stride_tricks.sliding_window_view(w, ell)[:ell]
    corr = np.vstack([np.zeros((1, ell)), np.cumsum(prod, axis=0)[:-1]])  # (i, k)
    G = np.empty((ell, ell))
    for i in range(ell):
        G[i, i:] = r[: ell - i] - corr[i, : ell - i]
    G = np.triu(G) + np.triu(G, 1).T
    rhs = _xcorr(targets, u, ell, nfft, uf)
    evals = np.linalg.eigvalsh(G)
    rcond = float(evals[0] / evals[-1]) if evals[-1] > 0 else 0.0
    if rcond < DEFAULTS.rank_tol:
        return np.full((ell, targets.shape[1]), np.nan), rcond
    cho = scipy.linalg.cho_factor(G)
    return scipy.linalg.cho_solve(cho, rhs), rcond


@dataclass(frozen=True)
class DeltaModel:
    """The FIR estimate h(θ) = h₀ − H θ of δ(θ), ℓ taps."""

    h0: np.ndarray  # (ell,)
    H: np.ndarray  # (ell, p): h(θ) = h0 − H θ
    ell: int

    def h(self, theta: np.ndarray) -> np.ndarray:
        return self.h0 - self.H @ theta

    def response(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        E = np.exp(-1j * np.outer(w, np.arange(self.ell)))
        return E @ self.h0, E @ self.H


def delta_model(
    u: np.ndarray, y: np.ndarray, M: control.TransferFunction, basis: Basis, ell: int
) -> tuple[DeltaModel | None, float]:
    bm, am = tf_polys(M)
    x0 = lfilter(bm, am, u)
    y1 = lfilter(np.polysub(am, bm), am, y)
    X = np.column_stack([lfilter(n, d, y1) for n, d in basis.polys()])
    h, rcond = fir_regression(u, np.column_stack([x0, X]), ell)
    if not np.all(np.isfinite(h)):
        return None, rcond
    return DeltaModel(h[:, 0], h[:, 1:], ell), rcond


def delta_response(
    u: ArrayLike,
    y: ArrayLike,
    reference_model: control.TransferFunction,
    controller: Any,
    theta: ArrayLike,
    *,
    dt: float | None = None,
    fir_length: int | None = None,
    n_points: int = DEFAULTS.dense_grid,
) -> tuple[np.ndarray, np.ndarray]:
    """The FIR estimate δ̂(e^{jω}, θ) of δ(θ) = M − C(θ)(1 − M)G from data.

    Parameters
    ----------
    u, y : array_like, shape (N,)
        Experiment data.
    reference_model : control.TransferFunction
        M.
    controller : ExtendedPID, LinearBasis or list of control.TransferFunction
        The class.
    theta : array_like, shape (p,)
        Parameters.
    dt : float, optional
        Sampling time in s.
    fir_length : int, optional
        ℓ (default ``min(100, N // 10)``).
    n_points : int, optional
        Frequencies on [0, π/dt].

    Returns
    -------
    omega : numpy.ndarray
        Frequencies in rad/s.
    delta : numpy.ndarray of complex
        δ̂(e^{jω dt}, θ).
    """
    u, y = signal(u, "u"), signal(y, "y")
    if u.size != y.size:
        raise ConfigError(f"u and y must have the same length, got {u.size} and {y.size}")
    M, dt = discrete_model(reference_model, dt)
    basis = as_basis(controller)
    ell = fir_length or default_fir_length(u.size)
    model, rcond = delta_model(u, y, M, basis, ell)
    if model is None:
        raise ConfigError(
            f"u is not exciting enough for an FIR of length {ell} (rcond {rcond:.2e})"
        )
    w = np.linspace(0.0, np.pi, n_points)
    a0, A = model.response(w)
    return w / dt, a0 - A @ np.asarray(theta, dtype=float)
