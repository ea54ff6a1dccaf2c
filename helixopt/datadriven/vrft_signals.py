"""Signal plumbing of VRFT: polynomials in z, data checks, the reference model, the filters.

The excitation checks (:func:`check_excitation`, :func:`check_regressor_rank`) refuse data that
cannot determine the controller's parameters with an
:class:`~helixopt.core.exceptions.ExcitationError`, instead of certifying a controller fitted to
a constant input.

Polynomials are numpy arrays of coefficients in powers of z, highest first. Every filter runs
causally from rest (:func:`lfilter`). :func:`filters` forms the target filter L and the
regressor filter F = L (1 − M)/M with M's denominator cancelled exactly (see
:mod:`helixopt.datadriven.vrft`); :func:`virtual_reference` computes r_v = M⁻¹ y causally.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import control
import numpy as np
import scipy.linalg
import scipy.signal
from numpy.typing import ArrayLike

from helixopt.core.checks import positive, positive_int
from helixopt.core.exceptions import ConfigError, ExcitationError, TimebaseError
from helixopt.datadriven.vrft_config import DEFAULTS, ARXInstrument, AutoPrefilter

__all__ = ["virtual_reference"]

Poly = np.ndarray


def trim(p: ArrayLike) -> Poly:
    """Drop leading zero coefficients (the zero polynomial stays ``[0]``)."""
    p = np.atleast_1d(np.asarray(p, dtype=float))
    nz = np.flatnonzero(p != 0.0)
    return p[nz[0] :] if nz.size else np.zeros(1)


def tf_polys(g: control.TransferFunction) -> tuple[Poly, Poly]:
    """Numerator and denominator of a SISO transfer function, leading zeros dropped."""
    num, den = control.tfdata(g)
    return trim(num[0][0]), trim(den[0][0])


def zpow(k: int) -> Poly:
    """The monomial z^k."""
    return np.r_[1.0, np.zeros(k)]


def cancel(num: Poly, den: Poly, tol: float = 1e-7) -> tuple[Poly, Poly]:
    """Cancel numerically common roots of num and den."""
    rn, rd = list(np.roots(num)), list(np.roots(den))
    keep_d = []
    for r in rd:
        j = next((i for i, s in enumerate(rn) if abs(s - r) <= tol * max(1.0, abs(r))), None)
        if j is None:
            keep_d.append(r)
        else:
            rn.pop(j)
    gain = num[0] / den[0]
    return np.real(gain * np.poly(rn)) if rn else np.array([gain]), np.real(np.poly(keep_d))


def lfilter(num: Poly, den: Poly, x: np.ndarray) -> np.ndarray:
    """Filter x (axis 0) by the proper num/den (powers of z) from rest."""
    num, den = trim(num), trim(den)
    if len(num) > len(den):
        raise ConfigError("internal: improper filter")  # pragma: no cover
    b = np.r_[np.zeros(len(den) - len(num)), num]
    return scipy.signal.lfilter(b / den[0], den / den[0], x, axis=0)


def is_stable(den: Poly, margin: float = 1e-9) -> bool:
    den = trim(den)
    return len(den) == 1 or bool(np.all(np.abs(np.roots(den)) < 1.0 - margin))


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------
def signal(x: Any, name: str) -> np.ndarray:
    """Check a 1-D signal of finite samples; ``name`` goes into the message."""
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be a 1-D array of numbers: {exc}") from exc
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.reshape(-1)
    if arr.ndim != 1:
        raise ConfigError(f"{name} must be 1-D (SISO data), got shape {arr.shape}")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise ConfigError(
            f"{name} contains {bad.size} NaN/Inf samples (first at index {bad[0]}); "
            "remove or interpolate them before tuning"
        )
    return arr


def check_excitation(u_raw: np.ndarray, u: np.ndarray, n_params: int) -> None:
    """Refuse an input that is not persistently exciting for ``n_params`` parameters.

    Two tests, both scale-invariant:

    - the logged input ``u_raw`` is constant (its spread ``max - min`` is at most
      ``DEFAULTS.excitation_tol`` times its largest magnitude, or it is all zero);
    - the input ``u`` the fit uses (equilibrium removed) is not persistently exciting of order
      ``p = n_params``: the ``(N - p + 1, p)`` matrix of its windows ``u[k : k + p]`` has
      ``σ_min / σ_max < DEFAULTS.excitation_tol`` (a constant has rank 1, one sinusoid rank 2).

    Parameters
    ----------
    u_raw : numpy.ndarray (N,)
        The input as logged.
    u : numpy.ndarray (N,)
        The input of the fit (deviation variables).
    n_params : int
        Number of controller parameters p.

    Raises
    ------
    ExcitationError
        Either test fails; the message names the test, the numbers and the remedy.
    """
    tol = DEFAULTS.excitation_tol
    hint = (
        "; excite the plant with a richer input (a PRBS, white noise or a multisine with at "
        f"least {math.ceil(n_params / 2)} frequencies) before tuning"
    )
    scale = float(np.max(np.abs(u_raw))) if u_raw.size else 0.0
    spread = float(np.ptp(u_raw)) if u_raw.size else 0.0
    if scale == 0.0 or spread <= tol * scale:
        raise ExcitationError(
            f"the input is not persistently exciting: u is constant (u = {u_raw[0]:.6g} at all "
            f"{u_raw.size} samples, spread {spread:.3g}), so the data cannot determine the "
            f"{n_params} controller parameter(s){hint}"
        )
    p = min(n_params, u.size)
    windows = np.lib.stride_tricks.sliding_window_view(u, p)
    sv = np.linalg.svd(windows, compute_uv=False)
    if sv[0] == 0.0 or sv[-1] / sv[0] < tol:
        ratio = 0.0 if sv[0] == 0.0 else sv[-1] / sv[0]
        raise ExcitationError(
            f"the input is not persistently exciting of order {p} (the {p} controller "
            f"parameters): the matrix of its length-{p} windows has σ_min/σ_max = {ratio:.2e} "
            f"< {tol:g}, so u spans fewer than {p} independent directions (a constant spans 1, "
            f"a sinusoid 2){hint}"
        )


def check_regressor_rank(R: np.ndarray, Z: np.ndarray | None) -> None:
    """Refuse a regressor matrix of numerically deficient rank.

    ``R`` is the triangular factor of Φ (or of Zᵀ Φ with instruments), so it has Φ's singular
    values; the test is scale-invariant: ``σ_min / σ_max < DEFAULTS.rank_tol``.

    Raises
    ------
    ExcitationError
        The regressor is rank deficient; the message gives its singular values.
    """
    s = np.linalg.svd(R, compute_uv=False)
    if s[0] == 0 or s[-1] / s[0] < DEFAULTS.rank_tol:
        which = "Zᵀ Φ (instruments × regressors)" if Z is not None else "the regressor matrix Φ"
        raise ExcitationError(
            f"the input is not persistently exciting: VRFT's {which} is rank deficient "
            f"(singular values {s[0]:.3e} … {s[-1]:.3e}, ratio below {DEFAULTS.rank_tol:g}): "
            "too little excitation in the data for this controller class. Excite the plant "
            "with a richer input (e.g. a PRBS or noise) or use fewer parameters"
        )


def discrete_model(
    reference_model: Any, dt: float | None
) -> tuple[control.TransferFunction, float]:
    """Check the reference model M and return it discrete (ZOH at ``dt``) with its dt in s."""
    M = reference_model
    if isinstance(M, control.StateSpace):
        M = control.ss2tf(M)
    if not isinstance(M, control.TransferFunction):
        raise ConfigError(
            f"reference_model must be a control.TransferFunction, got {type(M).__name__}"
        )
    if M.ninputs != 1 or M.noutputs != 1:
        raise ConfigError("reference_model must be SISO")
    if dt is not None:
        dt = positive(dt, "dt (the sampling time, s)")
    if control.isctime(M, strict=True):
        if dt is None:
            raise ConfigError(
                "reference_model is continuous-time: give the data's sampling time dt (s) "
                "so it can be discretised"
            )
        M = control.c2d(M, dt, method="zoh")
    elif M.dt is True:
        if dt is None:
            raise ConfigError("reference_model has an unspecified timebase: give dt (s)")
        num, den = tf_polys(M)
        M = control.tf(num, den, dt)
    else:
        if dt is None:
            dt = float(M.dt)
        elif not math.isclose(float(M.dt), dt, rel_tol=1e-9):
            raise TimebaseError(
                f"reference_model has dt={M.dt} s but the data have dt={dt} s; discretise "
                "it at the data's rate or pass a continuous-time model"
            )
    num, den = tf_polys(M)
    if len(num) > len(den):
        raise ConfigError("reference_model is improper (non-causal)")
    if np.allclose(num, 0.0):
        raise ConfigError("reference_model is zero")
    if not is_stable(den):
        poles = np.roots(den)
        raise ConfigError(
            "reference_model must be asymptotically stable; it has poles at |z| = "
            f"{np.abs(poles).max():.4g} >= 1. Choose a stable M (e.g. 1/(T s + 1))"
        )
    return M, float(dt)


# --------------------------------------------------------------------------------------------
# filters
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Filters:
    """The VRFT filters: target T = L and regressors F = L (1 − M)/M, both delayed by
    ``delay`` samples when F would otherwise be improper."""

    t_num: Poly  # target filter T = L (times z^-delay)
    t_den: Poly
    f_num: Poly  # regressor filter F = L (1 - M)/M (times z^-delay)
    f_den: Poly
    delay: int
    description: str


def ar_inverse_spectral_factor(u: np.ndarray, order: int) -> tuple[Poly, float]:
    """Yule–Walker AR(order) model of u: returns A(z) (monic, z^order leading) and σ."""
    n = u.size
    if not isinstance(order, int | np.integer) or order < 1 or order >= n // 4:
        raise ConfigError(f"AutoPrefilter ar_order must be an integer in [1, N/4), got {order!r}")
    uc = u - u.mean()
    spec = np.fft.rfft(uc, 2 * n)
    r = np.fft.irfft(np.abs(spec) ** 2)[: order + 1] / n  # biased autocorrelation
    if r[0] <= 0:
        raise ConfigError("u has no variance: too little excitation for VRFT")
    a = scipy.linalg.solve_toeplitz(r[:order], -r[1 : order + 1])
    sigma2 = float(r[0] + a @ r[1 : order + 1])
    if sigma2 <= 0:
        raise ConfigError("prefilter='auto': the AR model of u is degenerate; use 'standard'")
    return np.r_[1.0, a], math.sqrt(sigma2)


def filters(prefilter: Any, M: control.TransferFunction, dt: float, u: np.ndarray) -> Filters:
    """The target filter T = L and the regressor filter F = L (1 − M)/M for a prefilter."""
    bm, am = tf_polys(M)
    one_minus = np.polysub(am, bm)  # (1 - M) = (am - bm)/am
    if isinstance(prefilter, str) and prefilter == "standard":
        t_num, t_den = np.polymul(one_minus, bm), np.polymul(am, am)
        f_num, f_den = np.polymul(one_minus, one_minus), np.polymul(am, am)
        desc = "standard (1-M)M"
    elif isinstance(prefilter, AutoPrefilter) or (
        isinstance(prefilter, str) and prefilter == "auto"
    ):
        order = prefilter.ar_order if isinstance(prefilter, AutoPrefilter) else DEFAULTS.ar_order
        a_ar, sigma = ar_inverse_spectral_factor(u, order)
        # 1/S = A(z)/(sigma z^order)
        w_den = zpow(len(a_ar) - 1) * sigma
        t_num = np.polymul(np.polymul(one_minus, bm), a_ar)
        t_den = np.polymul(np.polymul(am, am), w_den)
        f_num = np.polymul(np.polymul(one_minus, one_minus), a_ar)
        f_den = t_den
        desc = f"auto (1-M)M/S, AR({len(a_ar) - 1}) input spectrum"
    elif prefilter is None:
        t_num, t_den = np.array([1.0]), np.array([1.0])
        f_num, f_den = one_minus, bm
        desc = "none (L = 1)"
    elif isinstance(prefilter, control.TransferFunction):
        if prefilter.ninputs != 1 or prefilter.noutputs != 1:
            raise ConfigError("prefilter must be SISO")
        if control.isctime(prefilter, strict=True):
            raise TimebaseError("prefilter is continuous-time; give a discrete filter")
        if prefilter.dt is not True and not math.isclose(float(prefilter.dt), dt, rel_tol=1e-9):
            raise TimebaseError(f"prefilter has dt={prefilter.dt} s but the data have dt={dt} s")
        t_num, t_den = tf_polys(prefilter)
        if len(t_num) > len(t_den):
            raise ConfigError("prefilter must be proper (causal)")
        if not is_stable(t_den):
            raise ConfigError("prefilter must be stable")
        f_num, f_den = cancel(np.polymul(t_num, one_minus), np.polymul(t_den, bm))
        desc = "user transfer function"
    else:
        raise ConfigError(
            "prefilter must be 'standard', 'auto', AutoPrefilter(...), a discrete "
            f"control.TransferFunction or None, got {prefilter!r}"
        )
    f_num, f_den, t_num, t_den = trim(f_num), trim(f_den), trim(t_num), trim(t_den)
    delay = max(0, len(f_num) - len(f_den), len(t_num) - len(t_den))
    if delay:
        f_den = np.polymul(f_den, zpow(delay))
        t_den = np.polymul(t_den, zpow(delay))
    if not is_stable(f_den):
        raise ConfigError(
            "the regressor filter L(1 - M)/M is unstable: the reference model has zeros on or "
            "outside the unit circle that the prefilter does not cancel; use "
            "prefilter='standard' (L = (1 - M) M cancels them)"
        )
    return Filters(t_num, t_den, f_num, f_den, delay, desc)


def virtual_reference(
    y: ArrayLike, reference_model: control.TransferFunction, *, dt: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The virtual reference r_v = M⁻¹ y and virtual error e_v = r_v − y, computed causally.

    y is filtered by z^{−d} M⁻¹ (d the relative degree of M; proper and, for a minimum-phase
    M, stable) from rest, so r_v is available for the first N − d samples.

    Parameters
    ----------
    y : array_like, shape (N,)
        Measured output, starting from rest.
    reference_model : control.TransferFunction
        M, continuous (discretised at ``dt``) or discrete.
    dt : float, optional
        Sampling time in s (default: that of a discrete M).

    Returns
    -------
    r_v, e_v : numpy.ndarray, shape (N − d,)

    Raises
    ------
    ConfigError
        M is not minimum phase (its inverse is unstable), or invalid input.
    """
    y = signal(y, "y")
    M, _ = discrete_model(reference_model, dt)
    bm, am = tf_polys(M)
    d = len(am) - len(bm)
    if not is_stable(bm):
        raise ConfigError(
            "the reference model has zeros on or outside the unit circle, so M⁻¹ is unstable "
            "and r_v = M⁻¹ y does not exist as a causal signal; pass u_nl as an array instead"
        )
    w = lfilter(am, np.polymul(bm, zpow(d)), y)
    rv = w[d:]
    return rv, rv - y[: rv.size]


def arx_simulate(u: np.ndarray, y: np.ndarray, spec: ARXInstrument) -> np.ndarray:
    """Identify an ARX model of (u, y) by least squares and simulate it on u (the IV)."""
    na, nb, nk = spec.na, spec.nb, spec.nk
    for name, v, lo in (("na", na, 0), ("nb", nb, 1), ("nk", nk, 0)):
        positive_int(v, f"ARXInstrument {name}", minimum=lo)
    n = u.size
    start = max(na, nk + nb - 1)
    if n - start < 4 * (na + nb):
        raise ConfigError("too few samples to identify the ARX model for iv='arx'")
    cols = [-y[start - i : n - i] for i in range(1, na + 1)]
    cols += [u[start - nk - j : n - nk - j] for j in range(nb)]
    X = np.column_stack(cols)
    par, *_ = np.linalg.lstsq(X, y[start:], rcond=None)
    a = np.r_[1.0, par[:na]]
    b = np.r_[np.zeros(nk), par[na:]]
    if na and not np.all(np.abs(np.roots(a)) < 1.0):
        raise ConfigError(
            "iv='arx': the identified ARX model is unstable, so its simulated output is no "
            "instrument; give a second experiment (iv=y2) or other ARXInstrument orders"
        )
    return scipy.signal.lfilter(b, a, u)
