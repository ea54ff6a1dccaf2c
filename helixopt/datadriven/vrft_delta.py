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
import scipy.stats
from numpy.typing import ArrayLike

from helixopt.core.exceptions import ConfigError
from helixopt.datadriven.vrft_basis import Basis, as_basis
from helixopt.datadriven.vrft_config import DEFAULTS
from helixopt.datadriven.vrft_signals import discrete_model, lfilter, signal, tf_polys
from helixopt.solvers.kernels import single_blas_thread

__all__ = ["delta_response"]


def _xcorr(x: np.ndarray, u: np.ndarray, ell: int, nfft: int, uf: np.ndarray) -> np.ndarray:
    """Σ_t x[t] u[t − l] for l = 0..ell−1, all columns of x."""
    xf = np.fft.rfft(x, nfft, axis=0)
    c = np.fft.irfft(xf * np.conj(uf)[:, None], nfft, axis=0)
    return c[:ell]


def _toeplitz_gram(u: np.ndarray, ell: int) -> np.ndarray:
    """The exact Gram matrix UᵀU of the Toeplitz regressor U[t, l] = u[t − l], zero pre-history.

    Computed from the autocorrelation with edge corrections, shape (ell, ell); its leading
    k × k block is the Gram matrix of the first k taps.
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
    return np.triu(G) + np.triu(G, 1).T


def fir_regression(u: np.ndarray, targets: np.ndarray, ell: int) -> tuple[np.ndarray, float]:
    """Least-squares FIR of length ell from u to each column of targets (zero pre-history).

    Solves the normal equations UᵀU h = Uᵀx with the exact Gram matrix of the Toeplitz
    regressor U[t, l] = u[t − l] and FFT cross-correlations. Every row t = 0 … N − 1 is used:
    VRFT's data start from rest, so u[t] = 0 for t < 0 is known, not assumed.

    Returns
    -------
    h : numpy.ndarray, shape (ell, m)
        The taps (NaN when UᵀU is singular to ``DEFAULTS.rank_tol``).
    rcond : float
        Reciprocal condition number of UᵀU.
    """
    fit = _FIRFit.compute(u, targets, ell)
    if fit is None:
        return np.full((ell, targets.shape[1]), np.nan), 0.0
    return fit.taps(ell), fit.rcond


@dataclass(frozen=True, eq=False)
class _FIRFit:
    """One Cholesky factor of the Gram matrix for ℓ_max taps, reused for every ℓ ≤ ℓ_max.

    The leading block of the Cholesky factor L of UᵀU is the factor for fewer taps, so with
    q = L⁻¹ Uᵀx the residual sum of squares of the ℓ-tap fit is xᵀx − ‖q[:ℓ]‖² for all ℓ at
    once.
    """

    L: np.ndarray  # (ell_max, ell_max) lower
    q: np.ndarray  # (ell_max, m)
    xx: np.ndarray  # (m, m) targetsᵀ targets
    n: int
    rcond: float

    @classmethod
    def compute(cls, u: np.ndarray, targets: np.ndarray, ell_max: int) -> _FIRFit | None:
        """Factor UᵀU for ``ell_max`` taps; None when it is singular to ``rank_tol``.

        The reciprocal condition number is estimated from the Cholesky diagonal,
        (min L_ii / max L_ii)², which bounds λ_min/λ_max from above.
        """
        G = _toeplitz_gram(u, ell_max)
        with single_blas_thread():  # small dense algebra: threads only contend
            try:
                L = scipy.linalg.cholesky(G, lower=True)
            except np.linalg.LinAlgError:
                return None
            d = np.diag(L)
            rcond = float((d.min() / d.max()) ** 2) if d.max() > 0 else 0.0
            if rcond < DEFAULTS.rank_tol:
                return None
            n = u.size
            nfft = int(2 ** math.ceil(math.log2(n + ell_max)))
            uf = np.fft.rfft(u, nfft)
            rhs = _xcorr(targets, u, ell_max, nfft, uf)
            q = scipy.linalg.solve_triangular(L, rhs, lower=True)
        return cls(L, q, targets.T @ targets, n, rcond)

    def rss(self) -> np.ndarray:
        """Residual sums of squares, shape (ell_max, m): row k is the fit with k + 1 taps."""
        return np.diag(self.xx)[None, :] - np.cumsum(self.q**2, axis=0)

    def taps(self, ell: int) -> np.ndarray:
        """The ℓ-tap least-squares FIR, shape (ell, m)."""
        return scipy.linalg.solve_triangular(self.L[:ell, :ell].T, self.q[:ell], lower=False)

    def residual_gram(self, ell: int) -> np.ndarray:
        """Gram matrix of the ℓ-tap fit's residual columns, shape (m, m) (PSD)."""
        q = self.q[:ell]
        S = self.xx - q.T @ q
        return (S + S.T) / 2


def select_fir_length(fit: _FIRFit, ell_max: int) -> int:
    """ℓ minimising the Bayesian (Schwarz) criterion Σ_j N log(RSS_j(ℓ)/N) + m ℓ log N.

    The sum runs over the m fitted columns (the parts of ε(θ)); each RSS is floored at
    ``1e-12`` of its column's energy, so noise-free data pick the shortest FIR that reaches
    rounding rather than the longest.
    """
    rss = fit.rss()[:ell_max]
    energy = np.maximum(np.diag(fit.xx), 1e-300)
    rss = np.maximum(rss, 1e-12 * energy[None, :])
    m = rss.shape[1]
    ells = np.arange(1, ell_max + 1)
    crit = fit.n * np.log(rss / fit.n).sum(axis=1) + math.log(fit.n) * m * ells
    crit[0] = np.inf  # at least 2 taps
    return int(ells[int(np.argmin(crit))])


@dataclass(frozen=True)
class DeltaModel:
    """The FIR estimate h(θ) = h₀ − H θ of δ(θ), ℓ taps, with its noise model.

    Attributes
    ----------
    h0, H : numpy.ndarray
        Taps, shape (ℓ,) and (ℓ, p).
    ell : int
        ℓ.
    rule : str
        How ℓ was chosen: ``"given"`` or ``"bic"``.
    noise_factor : numpy.ndarray, shape (p + 1, p + 1)
        Upper-triangular T with ‖T (1, −θ)‖² the residual sum of squares of the fit at θ.
    dof : int
        Residual degrees of freedom N − ℓ.
    gram_factor : numpy.ndarray, shape (ℓ, ℓ)
        Lower Cholesky factor of UᵀU.
    """

    h0: np.ndarray
    H: np.ndarray
    ell: int
    rule: str = "given"
    noise_factor: np.ndarray | None = None
    dof: int = 1
    gram_factor: np.ndarray | None = None

    def h(self, theta: np.ndarray) -> np.ndarray:
        """The taps at θ, shape (ℓ,)."""
        return self.h0 - self.H @ theta

    def response(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(δ̂₀(e^{jw}), Ĥ(e^{jw})) with δ̂(e^{jw}, θ) = δ̂₀ − Ĥ θ, at ``w`` rad/sample.

        On the uniform grid ``linspace(0, π, K)`` the response is one real FFT of length
        2(K − 1); other grids use the explicit sums.
        """
        w = np.asarray(w, dtype=float)
        k = w.size
        uniform = k > 1 and 2 * (k - 1) >= self.ell
        if uniform and np.allclose(w, np.linspace(0.0, np.pi, k), rtol=0, atol=1e-12):
            F = np.fft.rfft(np.column_stack([self.h0, self.H]), 2 * (k - 1), axis=0)
            return F[:, 0], F[:, 1:]
        E = np.exp(-1j * np.outer(w, np.arange(self.ell)))
        return E @ self.h0, E @ self.H

    def band_scale(self, w: np.ndarray, confidence: float) -> np.ndarray:
        """Per-frequency scale s_k of the noise band: |δ̂ − δ_ℓ| ≤ s_k ‖T (1, −θ)‖.

        With white Gaussian residuals of variance σ² (estimated as RSS(θ)/(N − ℓ)), the taps'
        error is N(0, σ² (UᵀU)⁻¹), so at each frequency |δ̂(e^{jω}) − δ_ℓ(e^{jω})|² ≤
        χ²₂(c) σ² φᴴ(UᵀU)⁻¹φ with probability ≥ c (φ_k = e^{−jωk}); δ_ℓ is the best ℓ-tap FIR.
        The band is pointwise in ω and does not cover the truncation beyond ℓ.
        """
        # g(ω) = φᴴ G⁻¹ φ = c₀ + 2 Σ_k c_k cos(ωk), c_k the k-th diagonal sum of G⁻¹
        Ginv = scipy.linalg.cho_solve((self.gram_factor, True), np.eye(self.ell))
        c = np.array([np.trace(Ginv, offset=k) for k in range(self.ell)])
        c[1:] *= 2.0
        w = np.asarray(w, dtype=float)
        g = np.cos(np.outer(w, np.arange(self.ell))) @ c
        g = np.maximum(g, 0.0)
        q = math.sqrt(scipy.stats.chi2.ppf(confidence, 2))
        return q * np.sqrt(g / self.dof)

    def noise_level(self, theta: np.ndarray) -> float:
        """‖T (1, −θ)‖: the residual norm of the fit at θ."""
        return float(np.linalg.norm(self.noise_factor @ np.r_[1.0, -np.asarray(theta)]))


def delta_model(
    u: np.ndarray,
    y: np.ndarray,
    M: control.TransferFunction,
    basis: Basis,
    ell: int | None,
    ell_max: int | None = None,
) -> tuple[DeltaModel | None, float]:
    """Fit δ̂(θ) from data: ℓ taps, or (``ell=None``) ℓ ≤ ``ell_max`` chosen by
    :func:`select_fir_length`. Returns the model (None if u is not exciting enough) and the
    reciprocal condition number of UᵀU."""
    bm, am = tf_polys(M)
    x0 = lfilter(bm, am, u)
    y1 = lfilter(np.polysub(am, bm), am, y)
    X = np.column_stack([lfilter(n, d, y1) for n, d in basis.polys()])
    targets = np.column_stack([x0, X])
    top = ell if ell is not None else int(ell_max or max_fir_length(u.size))
    fit = _FIRFit.compute(u, targets, top)
    if fit is None:
        return None, 0.0
    rule = "given" if ell is not None else "bic"
    ell = top if ell is not None else select_fir_length(fit, top)
    h = fit.taps(ell)
    S = fit.residual_gram(ell)
    lam, V = np.linalg.eigh(S)
    T = (V * np.sqrt(np.maximum(lam, 0.0))).T  # TᵀT = S
    model = DeltaModel(
        h0=h[:, 0],
        H=h[:, 1:],
        ell=ell,
        rule=rule,
        noise_factor=T,
        dof=max(u.size - ell, 1),
        gram_factor=fit.L[:ell, :ell],
    )
    return model, fit.rcond


def max_fir_length(n_samples: int) -> int:
    """The longest FIR considered: ``min(N // 2, DEFAULTS.max_fir_length)`` taps (N ≥ 2ℓ rows
    for ℓ unknowns keeps the least squares well posed)."""
    return max(2, min(n_samples // 2, DEFAULTS.max_fir_length))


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
        ℓ (default: chosen from the data, see :func:`select_fir_length`).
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
    model, rcond = delta_model(u, y, M, basis, fir_length)
    if model is None:
        raise ConfigError(
            f"u is not exciting enough for an FIR of length "
            f"{fir_length or max_fir_length(u.size)} (rcond {rcond:.2e})"
        )
    w = np.linspace(0.0, np.pi, n_points)
    a0, A = model.response(w)
    return w / dt, a0 - A @ np.asarray(theta, dtype=float)
