"""A calibrated upper confidence bound on ‖δ(θ̂)‖∞, the true loop's distance to the model.

The design constrains the FIR estimate δ̂_ℓ(e^{jω}, θ) (:mod:`~helixopt.datadriven.vrft_delta`).
Its error against the true δ(θ) = M − C(θ)(1 − M)G has three parts, and the bound
:func:`delta_bound` covers each:

(a) **Noise.** The noise in the taps, ΔH θ, is the least-squares projection of the filtered
    output noise C(θ)(1 − M)v onto the input. Its law is simulated: ``draws`` realisations ṽ of
    the noise with the spectrum of a noise sample v̂ taken from the data — the difference of the
    experiment and its repeat over √2 when there is a repeat (exact noise, no model), otherwise
    the residual of a long FIR of y on u — each passed through the same filters and the same
    least squares as the data (the real u and its Gram matrix; complex Gaussian multipliers on
    v̂'s discrete Fourier transform, so the simulated noise has v̂'s periodogram). This allows
    for coloured noise, which the white-residual band of
    :meth:`~helixopt.datadriven.vrft_delta.DeltaModel.band_scale` does not.
(b) **FIR truncation.** The bound uses an FIR of length L ∈ {ℓ, 2ℓ, 4ℓ, L_max},
    L_max = max(ℓ, min(4ℓ, N/4, 1024)) (the level is split over the candidates, Bonferroni,
    and the smallest bound is reported), and adds τ_L ≥ Σ_{k≥L} |δ_k(θ̂)|, which bounds
    |δ − δ_L| at every ω. τ_L is estimated from the data: the energies of blocks of the
    L_max-tap fit's taps, less the simulated noise energy, decay geometrically; a line through
    the log energies of the leading run of blocks above 3 × their noise energy (shifted up to
    touch the highest) is extrapolated beyond L. A tail that does not decay in the data gives
    τ = ∞ (not certified).
(c) **Selection of θ̂ from the same data.** The noise term is linear in θ, n(ω)ᵀθ. The band is
    κ √(θᵀ Σ(ω) θ), Σ(ω) = E Re(n nᴴ), and κ is the (1 − α) quantile over the draws of
    sup_ω sup_θ |n(ω)ᵀθ| / √(θᵀΣ(ω)θ) (a 2 × 2 eigenvalue per frequency): a band that holds for
    every θ and every ω at once, so it holds at the θ̂ the design picked with the same noise.

Not covered: a second slow mode hidden below the noise beyond the significant taps, the leak
of the tail into the fitted taps through a coloured input, the frequencies between the grid's
4L + 1 points on [0, π], closed-loop data (noise correlated with u), a noise that is not
stationary, and the sampling error of v̂'s spectrum (the band is itself an estimate). The
coverage is measured by the Monte Carlo on known plants of
:mod:`~helixopt.datadriven.vrft_calibration` (``benchmarks/certificate.py``,
``tests/datadriven/test_certificate_mc.py``).

:meth:`DeltaBound.required_length` predicts the experiment length that would certify: the
noise band is recomputed on the first N/4 and N/2 samples (the data start from rest, so a
prefix is an experiment of its own; the draws keep the whole record's noise spectrum) and its
log–log slope against N is extrapolated, the estimate and the tail kept.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import control
import numpy as np
import scipy.linalg
import scipy.signal
from numpy.typing import ArrayLike

from helixopt.core.exceptions import ConfigError
from helixopt.datadriven.vrft_basis import Basis
from helixopt.datadriven.vrft_delta import _FIRFit, _xcorr
from helixopt.datadriven.vrft_signals import lfilter, tf_polys
from helixopt.solvers.kernels import single_blas_thread

__all__ = [
    "DeltaBound",
    "bound_grid",
    "candidate_lengths",
    "delta_bound",
    "noise_sample",
    "robust_terms",
]

#: Draws of the noise simulation (κ is the 1 − α quantile of their sup statistics).
DRAWS = 200
#: Longest FIR of the bound.
MAX_LENGTH = 1024


@dataclass(frozen=True)
class DeltaBound:
    """The calibrated upper bound on ‖δ(θ̂)‖∞ and its parts (:func:`delta_bound`).

    ``upper`` = max_ω (|δ̂_L(ω, θ̂)| + b(ω)) + τ; ``profile`` holds the two curves, shape
    (2, K), on the bound's grid.

    Attributes
    ----------
    upper : float
        The bound at ``confidence``: estimate + noise band + tail, maximised over ω
        (``inf`` when the tail cannot be bounded from the data).
    estimate : float
        max_ω |δ̂_L(e^{jω}, θ̂)|, the point estimate of ‖δ(θ̂)‖∞ with L taps.
    noise : float
        max_ω of the noise band at θ̂ (uniform over ω and θ).
    tail : float
        τ_L, the truncation bound.
    fir_length : int
        L.
    kappa : float
        The band's multiplier κ.
    confidence : float
        1 − α.
    noise_source : str
        ``"repeat"`` or ``"residual"``.
    decay : float or None
        Per-tap decay ρ of the taps' envelope (None: no decay found).
    n_samples : int
        N.
    scaling : tuple of (int, float)
        (samples, noise band) on the prefixes and the whole record (a property, measured on
        first use by ``scaler``).
    band_exponent : float or None
        Slope of log(noise band) against log N fitted to ``scaling`` (≈ −0.5 for a stationary
        experiment); None when the record is too short for prefixes (N/2 < 2L).
    candidates : int
        FIR lengths tried (the Bonferroni split of 1 − ``confidence``).
    sup_statistics : tuple of float
        The draws' sup statistics at ``fir_length`` (sorted), for other confidences.
    profile : numpy.ndarray, shape (2, K)
        |δ̂_L(ω, θ̂)| and b(ω) on the bound's grid.
    scaler : callable or None
        Computes the prefixes' bands (kept with the data it needs).
    """

    upper: float
    estimate: float
    noise: float
    tail: float
    fir_length: int
    kappa: float
    confidence: float
    noise_source: str
    decay: float | None
    n_samples: int
    candidates: int = 1
    sup_statistics: tuple[float, ...] = field(default=(), repr=False)
    profile: np.ndarray = field(default_factory=lambda: np.zeros((2, 0)), repr=False, compare=False)
    scaler: Callable[[], list[tuple[int, float]]] | None = field(
        default=None, repr=False, compare=False
    )
    _cache: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @property
    def at_peak(self) -> tuple[float, float]:
        """(|δ̂_L|, band) at the frequency where their sum, and so the bound, peaks."""
        if self.profile.shape[1] == 0:
            return self.estimate, self.noise
        k = int(np.argmax(self.profile[0] + self.profile[1]))
        return float(self.profile[0, k]), float(self.profile[1, k])

    @property
    def scaling(self) -> tuple[tuple[int, float], ...]:
        """(samples, noise band) on the prefixes N/4 and N/2 and the whole record, measured
        on first use (the prefixes' simulations cost about a third of the bound)."""
        if "scaling" not in self._cache:
            pts = [] if self.scaler is None else list(self.scaler())
            self._cache["scaling"] = (*pts, (self.n_samples, self.noise))
        return self._cache["scaling"]

    @property
    def band_exponent(self) -> float | None:
        """Slope of log(noise band) against log N over :attr:`scaling` (None: no prefixes)."""
        pts = self.scaling
        if len(pts) < 2:
            return None
        x = np.log([p_[0] for p_ in pts])
        yv = np.log([max(p_[1], 1e-300) for p_ in pts])
        return float(np.polyfit(x, yv, 1)[0])

    def noise_at(self, confidence: float | None = None) -> float:
        """The noise band at another ``confidence``: κ re-read from the draws' sup statistics
        (same Bonferroni split), the band scaled by κ'/κ."""
        if confidence is None or confidence == self.confidence:
            return self.noise
        c = float(confidence)
        if not 0.0 < c < 1.0:
            raise ConfigError(f"confidence must lie in (0, 1), got {confidence!r}")
        if not self.sup_statistics or self.kappa <= 0:
            raise ConfigError("this bound kept no draws: recompute it at that confidence")
        level = 1.0 - (1.0 - c) / self.candidates
        k = float(np.quantile(np.asarray(self.sup_statistics), level, method="higher"))
        return self.noise * k / self.kappa

    def upper_at(self, confidence: float | None = None, samples: float | None = None) -> float:
        """The bound at another ``confidence`` and/or experiment length ``samples``: the
        estimate and the tail kept, the band scaled by κ'/κ (:meth:`noise_at`) and by
        (samples/N)^``band_exponent``."""
        scale = self.noise_at(confidence) / self.noise if self.noise > 0 else 1.0
        if samples is not None:
            if self.band_exponent is None:
                raise ConfigError("no measured scaling of the band with N (record too short)")
            scale *= (float(samples) / self.n_samples) ** self.band_exponent
        if self.profile.shape[1] == 0 or not math.isfinite(self.tail):
            return self.upper - self.noise + scale * self.noise
        return float(np.max(self.profile[0] + scale * self.profile[1])) + self.tail

    def length_limit(self, delta_n: float, confidence: float | None = None) -> str:
        """Why :meth:`required_length` is None (empty when it is not)."""
        if self.required_length(delta_n, confidence) is not None:
            return ""
        if not math.isfinite(self.tail):
            return "the FIR taps do not decay within the data"
        b = self.band_exponent
        if b is None:
            return "the record is too short to measure the band's scaling with N"
        if b >= -1e-3:
            return f"the band does not shrink with N in the data (slope {b:.2f})"
        return "the estimate and the FIR tail reach δ_N"

    def required_length(self, delta_n: float, confidence: float | None = None) -> float | None:
        """Samples an experiment like this one needs for its bound to be <= ``delta_n``.

        The noise band is extrapolated along its slope against N measured on the prefixes
        (``band_exponent``); the estimate and the tail are kept. Returns ``n_samples`` when the
        bound already holds, and None when no length suffices (estimate + tail ≥ δ_N, the tail
        unbounded, or no measured decrease of the band with N).
        """
        dn = float(delta_n)
        if self.upper_at(confidence) <= dn:
            return float(self.n_samples)
        b = self.band_exponent
        if b is None or b >= -1e-3 or not math.isfinite(self.tail):
            return None
        if self.upper_at(confidence, samples=1e12 * self.n_samples) > dn:
            return None  # the estimate plus the tail alone exceed δ_N
        lo, hi = math.log(self.n_samples), math.log(1e12 * self.n_samples)
        for _ in range(60):  # bisection on log N: upper_at decreases with N
            mid = 0.5 * (lo + hi)
            if self.upper_at(confidence, samples=math.exp(mid)) <= dn:
                hi = mid
            else:
                lo = mid
        return float(math.exp(hi))


def noise_sample(
    u: np.ndarray, y: np.ndarray, y_repeat: np.ndarray | None, length: int
) -> tuple[np.ndarray, str]:
    """A sample v̂ of the output noise: (y − y_repeat)/√2 with a repeat, else the residual of
    an FIR of ``length`` taps of y on u (scaled by √(N/(N − length)))."""
    if y_repeat is not None:
        return (y - y_repeat) / math.sqrt(2.0), "repeat"
    n = u.size
    fit = _FIRFit.compute(u, y[:, None], length)
    if fit is None:
        raise ConfigError(
            f"u is not exciting enough for an FIR of {length} taps of y on u (the noise "
            "estimate of the certificate); give a repeat of the experiment (iv=) or more data"
        )
    g = fit.taps(length)[:, 0]
    resid = y - scipy.signal.fftconvolve(u, g)[:n]
    return resid * math.sqrt(n / max(n - length, 1)), "residual"


@dataclass(frozen=True, eq=False)
class _Simulation:
    """Real and simulated noise projections for FIRs up to ``top`` taps."""

    L: np.ndarray  # Cholesky factor of the Gram matrix, (top, top)
    q_data: np.ndarray  # L⁻¹ Uᵀ [x0, X] for the data, (top, p + 1)
    q_noise: np.ndarray  # L⁻¹ Uᵀ W_b for the draws, (top, draws, p)
    top: int

    def taps(self, q: np.ndarray, ell: int) -> np.ndarray:
        """Back-substitution for ℓ taps: the ℓ-tap least squares of the columns of q."""
        shp = q.shape
        flat = q[:ell].reshape(ell, -1)
        out = scipy.linalg.solve_triangular(self.L[:ell, :ell].T, flat, lower=False)
        return out.reshape((ell,) + shp[1:])


def _simulate(
    u: np.ndarray,
    y: np.ndarray,
    v: np.ndarray,
    M: control.TransferFunction,
    basis: Basis,
    top: int,
    draws: int,
    seed: int,
    rows: int | None = None,
) -> _Simulation | None:
    """Fit the data's FIR and the draws' noise FIRs with one Cholesky factor.

    With ``rows``, only the first ``rows`` samples are fitted, and the draws are the first
    ``rows`` samples of draws as long as v (so a prefix sees the same noise spectrum).
    """
    nv = v.size
    if rows is not None:
        u, y = u[:rows], y[:rows]
    n = u.size
    bm, am = tf_polys(M)
    one_minus = np.polysub(am, bm)
    x0 = lfilter(bm, am, u)
    y1 = lfilter(one_minus, am, y)
    polys = basis.polys()
    targets = np.column_stack([x0] + [lfilter(nb, db, y1) for nb, db in polys])
    fit = _FIRFit.compute(u, targets, top)
    if fit is None:
        return None
    nfft = int(2 ** math.ceil(math.log2(n + top)))
    uf = np.fft.rfft(u, nfft)
    vf = np.fft.rfft(v)
    rng = np.random.default_rng(seed)
    p = len(polys)
    q_noise = np.empty((top, draws, p))
    chunk = max(1, min(draws, int(4e6 // max(nv * p, 1))))
    with single_blas_thread():
        for start in range(0, draws, chunk):
            c = min(chunk, draws - start)
            z = (rng.normal(size=(vf.size, c)) + 1j * rng.normal(size=(vf.size, c))) / math.sqrt(2)
            z[0] = rng.normal(size=c)
            if nv % 2 == 0:
                z[-1] = rng.normal(size=c)
            vb = np.fft.irfft(vf[:, None] * z, nv, axis=0)[:n]
            yb = lfilter(one_minus, am, vb)
            w = np.concatenate([lfilter(nb, db, yb) for nb, db in polys], axis=1)
            rhs = _xcorr(w, u, top, nfft, uf)
            q = scipy.linalg.solve_triangular(fit.L, rhs, lower=True)
            # columns are (element i, draw j) in blocks of c: reorder to (draw, element)
            q_noise[:, start : start + c, :] = q.reshape(top, p, c).transpose(0, 2, 1)
    return _Simulation(fit.L, fit.q, q_noise, top)


def _band(
    sim: _Simulation,
    ell: int,
    theta: np.ndarray,
    level: float,
    grid: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray, np.ndarray]:
    """The ℓ-tap estimate and its band at θ on a grid (default: 4ℓ + 1 points on [0, π]).

    Returns (|δ̂_ℓ(ω, θ)|, band b(ω), κ, per-tap noise sd at θ, Σ(ω) of shape (K, p, p), the
    sorted sup statistics of the draws). κ is the ``level`` quantile of
    sup_ω sup_θ |n(ω)ᵀθ|/√(θᵀΣ(ω)θ) over the draws.
    """
    h = sim.taps(sim.q_data, ell)  # (ell, p + 1)
    dh = sim.taps(sim.q_noise, ell)  # (ell, draws, p)
    if grid is None:
        nfft = int(2 ** math.ceil(math.log2(8 * ell)))
        est = np.abs(np.fft.rfft(h[:, 0] - h[:, 1:] @ theta, nfft))
        nf = np.fft.rfft(dh, nfft, axis=0)  # (K, draws, p)
    else:
        E = np.exp(-1j * np.outer(np.asarray(grid, dtype=float), np.arange(ell)))
        est = np.abs(E @ (h[:, 0] - h[:, 1:] @ theta))
        nf = (E @ dh.reshape(ell, -1)).reshape(E.shape[0], dh.shape[1], dh.shape[2])
    sd_taps = np.std(dh @ theta, axis=1)
    re, im = nf.real, nf.imag
    re_t, im_t = re.transpose(0, 2, 1), im.transpose(0, 2, 1)
    sigma = (re_t @ re + im_t @ im) / nf.shape[1]  # (K, p, p)
    p = theta.size
    tr = np.trace(sigma, axis1=1, axis2=2)
    sigma = sigma + (1e-9 * np.maximum(tr, 1e-300))[:, None, None] * np.eye(p)
    inv = np.linalg.inv(sigma)
    chol = np.linalg.cholesky(inv)  # Σ⁻¹ = C Cᵀ: whiten, then three inner products
    x, z = re @ chol, im @ chol
    a = np.einsum("kdi,kdi->kd", x, x)
    c = np.einsum("kdi,kdi->kd", z, z)
    b = np.einsum("kdi,kdi->kd", x, z)
    lam = 0.5 * (a + c) + np.sqrt(0.25 * (a - c) ** 2 + b**2)  # (K, draws)
    stat = np.sort(np.sqrt(np.max(lam, axis=0)))  # (draws,)
    kappa = float(np.quantile(stat, level, method="higher"))
    band = kappa * np.sqrt(np.maximum(np.einsum("i,kij,j->k", theta, sigma, theta), 0.0))
    return est, band, kappa, sd_taps, sigma, stat


def _tail(h: np.ndarray, sd: np.ndarray, ells: list[int]) -> tuple[list[float], float | None]:
    """τ_L ≥ Σ_{k≥L} |δ_k| for each L of ``ells`` from the taps h and their noise sd."""
    top = h.size
    m = max(top // 16, 4)
    nb = top // m
    e = (h[: nb * m] ** 2).reshape(nb, m).sum(axis=1)
    noise = (sd[: nb * m] ** 2).reshape(nb, m).sum(axis=1)
    sig = e - noise
    above = e > 3.0 * noise + 1e-300
    run = int(np.argmin(above)) if not above.all() else nb  # leading run of significant blocks
    significant = np.arange(run)
    idx = np.arange(nb, dtype=float)
    if run >= 3:
        js = significant[1:]
        logs = np.log(sig[js])
    elif run >= 1:
        j0 = run - 1
        if j0 + 1 >= nb:
            return [math.inf] * len(ells), None
        js = np.array([j0, j0 + 1])
        logs = np.log(np.array([max(sig[j0], 1e-300), 3.0 * noise[j0 + 1] + 1e-300]))
    else:  # nothing above the noise: bound by the first block's noise level
        js = np.array([0, 1])
        logs = np.log(np.array([4.0 * noise[0] + 1e-300, 3.0 * noise[1] + 1e-300]))
    if js.size < 2:
        return [math.inf] * len(ells), None
    slope = float(np.polyfit(idx[js], logs, 1)[0])
    if not slope < 0:
        return [math.inf] * len(ells), None
    alpha = float(np.max(logs - slope * idx[js]))
    rho2 = math.exp(slope / m)  # per-tap energy ratio
    rho = math.sqrt(rho2)
    out = []
    for ell in ells:
        block_energy = math.exp(alpha + slope * ell / m)  # energy of m taps from ell on
        amp = math.sqrt(block_energy * (1 - rho2) / max(1 - rho2**m, 1e-300))
        out.append(amp / (1 - rho))
    return out, rho


def delta_bound(
    u: ArrayLike,
    y: ArrayLike,
    M: control.TransferFunction,
    basis: Basis,
    theta: ArrayLike,
    ell: int,
    *,
    confidence: float = 0.95,
    y_repeat: ArrayLike | None = None,
    draws: int = DRAWS,
    seed: int = 0,
    scaling: bool = True,
) -> DeltaBound:
    """The calibrated upper bound on ‖δ(θ̂)‖∞ at ``confidence`` (see the module docstring).

    Parameters
    ----------
    u, y : array_like, shape (N,)
        The experiment (deviation variables, from rest).
    M : control.TransferFunction
        The discrete reference model.
    basis : Basis
        The controller class.
    theta : array_like, shape (p,)
        The designed θ̂.
    ell : int
        The design's FIR length ℓ (the shortest candidate L).
    confidence : float, optional
        1 − α.
    y_repeat : array_like, optional
        A repeat of the experiment with the same input (the noise sample).
    draws : int, optional
        Noise draws (default 200).
    seed : int, optional
        Seed of the draws (the bound is reproducible).
    scaling : bool, optional
        Also measure the band on the prefixes N/4 and N/2 (for ``required_length``).

    Returns
    -------
    DeltaBound
        The bound and its parts.
    """
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    theta = np.asarray(theta, dtype=float)
    n = u.size
    if not 0.0 < confidence < 1.0:
        raise ConfigError(f"confidence must lie in (0, 1), got {confidence!r}")
    if draws < 20:
        raise ConfigError(f"draws must be >= 20 for a quantile, got {draws!r}")
    sim, top, v, source = _setup(u, y, M, basis, ell, y_repeat, draws, seed)
    ells = candidate_lengths(ell, n)
    level = 1.0 - (1.0 - confidence) / len(ells)
    est_top, band_top, kappa_top, sd_top, _, stat_top = _band(sim, top, theta, level)
    h_top = sim.taps(sim.q_data, top)
    tails, rho = _tail(h_top[:, 0] - h_top[:, 1:] @ theta, sd_top, ells)
    best = None
    for ell_c, tau in zip(ells, tails, strict=True):
        if ell_c == top:
            est, band, kappa, stat = est_top, band_top, kappa_top, stat_top
        else:
            est, band, kappa, _, _, stat = _band(sim, ell_c, theta, level)
        upper = float(np.max(est + band)) + tau
        cand = (upper, ell_c, float(est.max()), float(band.max()), tau, kappa, stat, est, band)
        if best is None or cand[0] < best[0]:
            best = cand
    assert best is not None
    upper, ell_b, est_b, band_b, tau_b, kappa_b, stat_b, e_arr, b_arr = best
    scaler = None
    if scaling:  # picklable, computed on first use
        scaler = functools.partial(_scaling, u, y, v, M, basis, theta, ell_b, level, seed, draws)

    return DeltaBound(
        upper=upper,
        estimate=est_b,
        noise=band_b,
        tail=tau_b,
        fir_length=ell_b,
        kappa=kappa_b,
        confidence=confidence,
        noise_source=source,
        decay=rho,
        n_samples=n,
        candidates=len(ells),
        scaler=scaler,
        sup_statistics=tuple(float(x) for x in stat_b),
        profile=np.vstack([e_arr, b_arr]),
    )


def candidate_lengths(ell: int, n: int) -> list[int]:
    """The FIR lengths of the bound: ℓ, 2ℓ, 4ℓ up to L_max = max(ℓ, min(4ℓ, N/4, 1024))."""
    top = max(ell, min(4 * ell, n // 4, MAX_LENGTH))
    return sorted({e for e in (ell, 2 * ell, 4 * ell) if e <= top} | {ell, top})


def bound_grid(ell: int) -> np.ndarray:
    """The bound's grid for ℓ taps, rad/sample: the 2^⌈log₂ 8ℓ⌉-point FFT's on [0, π]."""
    nfft = int(2 ** math.ceil(math.log2(8 * ell)))
    return np.linspace(0.0, np.pi, nfft // 2 + 1)


def _setup(
    u: np.ndarray,
    y: np.ndarray,
    M: control.TransferFunction,
    basis: Basis,
    ell: int,
    y_repeat: ArrayLike | None,
    draws: int,
    seed: int,
) -> tuple[_Simulation, int, np.ndarray, str]:
    """The noise sample and the simulation for FIRs up to L_max = min(4ℓ, N/4, 1024) ≥ ℓ."""
    n = u.size
    top = candidate_lengths(ell, n)[-1]
    rep = None if y_repeat is None else np.asarray(y_repeat, dtype=float)
    v, source = noise_sample(u, y, rep, top if n >= 2 * top else ell)
    sim = _simulate(u, y, v, M, basis, top, draws, seed)
    if sim is None:
        raise ConfigError(
            f"u is not exciting enough for the certificate's FIR of {top} taps; use a "
            "broadband input or a longer experiment"
        )
    return sim, top, v, source


def robust_terms(
    u: ArrayLike,
    y: ArrayLike,
    M: control.TransferFunction,
    basis: Basis,
    ell: int,
    grid: np.ndarray,
    theta: ArrayLike,
    *,
    confidence: float = 0.95,
    y_repeat: ArrayLike | None = None,
    draws: int = DRAWS,
    seed: int = 0,
) -> tuple[np.ndarray, float]:
    """The Parameters of the robust constraint |δ̂_ℓ(ω_k, θ)| + ‖F_k θ‖ + τ ≤ δ_N.

    F_k (p × p) has ‖F_k θ‖ = κ √(θᵀ Σ(ω_k) θ), the ℓ-tap noise band of :func:`delta_bound`
    on the constraint grid (uniform over the grid and over θ, at the level :func:`delta_bound`
    gives its ℓ-tap candidate, with the same draws); τ is the truncation bound beyond ℓ at
    ``theta`` (a pilot, e.g. the non-robust design). On :func:`bound_grid` the constraint is
    the certificate's ℓ-tap bound, up to the tail taken at the pilot.

    Returns
    -------
    factors : numpy.ndarray, shape (K·p, p)
        F_k stacked.
    tail : float
        τ (``inf`` when the taps do not decay in the data).
    """
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    theta = np.asarray(theta, dtype=float)
    sim, top, _, _ = _setup(u, y, M, basis, ell, y_repeat, draws, seed)
    level = 1.0 - (1.0 - confidence) / len(candidate_lengths(ell, u.size))
    _, _, kappa, _, sigma, _ = _band(sim, ell, theta, level, np.asarray(grid, dtype=float))
    h = sim.taps(sim.q_data, top)
    sd = np.std(sim.taps(sim.q_noise, top) @ theta, axis=1)
    tail = _tail(h[:, 0] - h[:, 1:] @ theta, sd, [ell])[0][0]
    factors = kappa * np.linalg.cholesky(sigma).transpose(0, 2, 1)
    return factors.reshape(-1, theta.size), float(tail)


def _scaling(
    u: np.ndarray,
    y: np.ndarray,
    v: np.ndarray,
    M: control.TransferFunction,
    basis: Basis,
    theta: np.ndarray,
    ell: int,
    level: float,
    seed: int,
    draws: int,
) -> list[tuple[int, float]]:
    """The noise band at θ̂ on the prefixes N/4 and N/2 (each ≥ 2ℓ samples), with the noise
    spectrum of the whole record (the slope then measures the design, not the spectrum's
    sampling error)."""
    out = []
    for frac in (4, 2):
        m = u.size // frac
        if m < 2 * ell:
            continue
        sim = _simulate(u, y, v, M, basis, ell, max(draws // 2, 20), seed + frac, rows=m)
        if sim is None:
            continue
        band = _band(sim, ell, theta, level)[1]
        out.append((m, float(band.max())))
    return out
