"""VRFT least squares with data-driven stability and gain constraints, as one cvxpy problem.

Virtual reference feedback tuning (paper eqs. 23–25) fits a controller linear in its parameters
θ ∈ Rᵖ to data: the prefiltered VRFT criterion

    J(θ) = ‖b − Φ θ‖² / N,

where b (N,) is the prefiltered (linear part of the) input and the columns of Φ (N, p) are the
controller basis elements applied to the filtered output (``helixopt.datadriven.vrft`` computes both
causally). :class:`VRFTProblem` holds this criterion in one of two forms:

* **full** (``n_samples=N``): ``b`` and ``Phi`` are Parameters of shape (N,) and (N, p);
* **compressed** (default): a thin QR of [Φ  b] gives ‖b − Φθ‖² = ‖c − Rθ‖² + r², with R (p, p),
  c (p,) and r² the part of b no controller in the class can explain. The Parameters are then
  ``R`` (p, p), ``c`` (p,) and ``r2`` (scalar) — already divided by √N, N and N — so the cvxpy
  problem is tiny and independent of N. Instrumental variables use the same slots with
  R = Q_Zᵀ Φ/√N and c = Q_Zᵀ b/√N (two-stage least squares onto the instruments).

Constraints, each labelled:

``stability``
    The data-driven small-gain condition of van Heusden, Karimi & Bonvin (2011): with
    ε(θ) = M u − C(θ)(1 − M) y, an FIR estimate δ̂(θ) of the map u → ε is affine in θ, and
    |δ̂(e^{jω_k}, θ)| ≤ δ_N < 1 on a grid of K frequencies (K second-order cones). The
    Parameters ``delta_re0``/``delta_im0`` (K,) and ``delta_re``/``delta_im`` (K, p) hold
    δ̂(e^{jω_k}, θ) = (delta_re0 − delta_re θ) + j (delta_im0 − delta_im θ); ``delta_n`` is δ_N.
    Built with ``robust=True``, the bound becomes |δ̂(e^{jω_k}, θ)| + ‖F_k θ‖ + τ ≤ δ_N:
    ``band_factor`` (K·p, p) stacks the p × p factors F_k of the noise band (for the
    calibrated band of :mod:`helixopt.datadriven.vrft_bound`, ‖F_k θ‖ = κ √(θᵀΣ(ω_k)θ),
    uniform over θ and the grid) and ``band_tail`` (scalar ≥ 0) holds τ, the FIR truncation
    bound.
``gain_lower``, ``gain_upper``
    θ_i ≥ ``theta_lower`` and θ_i ≤ ``theta_upper`` for the indices given at build time.
``zero_location``
    For the extended PID class (θ = numerator coefficients of χ₀zⁿ + χ₁zⁿ⁻¹ + … + χₙ): the
    controller zeros lie in |z| ≤ ρ. n = 1: |χ₁| ≤ ρ s χ₀; n = 2: the stability triangle
    |χ₂| ≤ ρ² s χ₀, ρ|χ₁| ≤ ρ² s χ₀ + s χ₂ (exact); n ≥ 3: the sufficient Rouché condition
    Σ_{i≥1} ρ⁻ⁱ |χ_i| ≤ s χ₀. s = ±1 is the sign of the leading gain.
``controller_gain``
    |C(e^{jω_m}, θ)| ≤ ``cmag_max``_m at J given frequencies; C(e^{jω_m}, θ) =
    (cmag_re θ) + j (cmag_im θ).

Examples
--------
>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> Phi = rng.normal(size=(200, 2)); theta = np.array([1.0, -0.5]); b = Phi @ theta
>>> prob = VRFTProblem(2, n_samples=200)
>>> report = prob.solve(Phi=Phi, b=b)
>>> np.allclose(report.primal["theta"], theta, atol=1e-7)
True
"""

from __future__ import annotations

from collections.abc import Sequence
from types import MappingProxyType

import cvxpy as cp
import numpy as np

from helixopt.convex.base import ConvexProblem
from helixopt.core.checks import positive_int
from helixopt.core.exceptions import ConfigError

__all__ = ["VRFTProblem", "compress_least_squares"]


def compress_least_squares(
    Phi: np.ndarray, b: np.ndarray, *, instruments: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, float]:
    """Compress ‖b − Φθ‖²/N into the (R, c, r2) Parameters of a compressed :class:`VRFTProblem`.

    Parameters
    ----------
    Phi : numpy.ndarray, shape (N, p)
        Regressors.
    b : numpy.ndarray, shape (N,)
        Target.
    instruments : numpy.ndarray, shape (N, p), optional
        Instrumental variables Z. When given, the criterion becomes the two-stage least squares
        ‖P_Z (b − Φθ)‖²/N (P_Z the orthogonal projector onto the columns of Z), whose
        unconstrained minimiser solves Zᵀ Φ θ = Zᵀ b (the IV estimate).

    Returns
    -------
    R : numpy.ndarray, shape (p, p)
        Upper triangular (plain LS) or Q_Zᵀ Φ (IV), divided by √N.
    c : numpy.ndarray, shape (p,)
        Qᵀ b/√N.
    r2 : float
        The constant part of the criterion (‖b‖² − ‖Qᵀb‖²)/N for LS, 0 for IV.
    """
    Phi = np.asarray(Phi, dtype=float)
    b = np.asarray(b, dtype=float).reshape(-1)
    n, p = Phi.shape
    scale = 1.0 / np.sqrt(n)
    if instruments is None:
        r_full = np.linalg.qr(np.column_stack([Phi, b]), mode="r")
        # make the diagonal non-negative (QR signs are arbitrary)
        signs = np.sign(np.diag(r_full))
        signs[signs == 0] = 1.0
        r_full = signs[:, None] * r_full
        return (
            r_full[:p, :p] * scale,
            r_full[:p, p] * scale,
            float(r_full[p, p] ** 2) / n,
        )
    q_z, _ = np.linalg.qr(np.asarray(instruments, dtype=float), mode="reduced")
    return (q_z.T @ Phi) * scale, (q_z.T @ b) * scale, 0.0


class VRFTProblem(ConvexProblem):
    """The VRFT fit of a linear-in-θ controller, with labelled stability and gain constraints.

    Built once for a controller class (``n_params``), a data length (full form only) and the
    constraint structure; every data-dependent number is a Parameter, so re-solving with new
    data of the same shape does not recompile.

    Parameters
    ----------
    n_params : int
        Number p of controller parameters θ.
    n_samples : int, optional
        Build the full form with ``Phi`` (N, p) and ``b`` (N,) as Parameters. Default: the
        compressed form with ``R`` (p, p), ``c`` (p,), ``r2`` (see the module docstring).
    n_freq : int, optional
        Number K of frequencies of the ``stability`` constraint; 0 (default) omits it.
    lower, upper : sequence of int, optional
        Indices of θ with a lower/upper gain bound (Parameters ``theta_lower``/``theta_upper``
        of that length).
    zero_radius : float, optional
        Radius ρ ∈ (0, 1] of the ``zero_location`` constraint (extended PID class only).
    gain_sign : {1, -1}, optional
        Sign s of the leading gain χ₀ assumed by ``zero_location``.
    n_magnitude : int, optional
        Number J of frequencies of the ``controller_gain`` constraint.
    robust : bool, optional
        Add the noise band and the truncation bound to the ``stability`` constraint (see the
        module docstring).

    Raises
    ------
    ConfigError
        Invalid sizes, indices, radius or sign.
    """

    name = "vrft"
    #: Clarabel stops at a duality gap; θ's error goes as the gap's square root over the
    #: curvature, so at the default gaps (1e-8) θ can be ~1e-4 off where bounds bind hard (one
    #: gain fixed by equal bounds: 1.6e-4 against the exact active-set optimum, found by the
    #: property test against ``scipy.optimize.lsq_linear``). Gaps of 1e-12 bring it to 1e-8 for
    #: two more interior-point iterations.
    solver_defaults = MappingProxyType(
        {"CLARABEL": MappingProxyType({"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12})}
    )

    def __init__(
        self,
        n_params: int,
        *,
        n_samples: int | None = None,
        n_freq: int = 0,
        lower: Sequence[int] | None = None,
        upper: Sequence[int] | None = None,
        zero_radius: float | None = None,
        gain_sign: int = 1,
        n_magnitude: int = 0,
        robust: bool = False,
    ) -> None:
        p = positive_int(n_params, "n_params")
        theta = cp.Variable(p, name="theta")
        variables: dict[str, cp.Variable] = {"theta": theta}
        params: dict[str, cp.Parameter] = {}
        cons: dict[str, cp.Constraint] = {}
        if n_samples is None:
            R = cp.Parameter((p, p), name="R")
            c = cp.Parameter(p, name="c")
            r2 = cp.Parameter(nonneg=True, name="r2")
            params.update(R=R, c=c, r2=r2)
            objective = cp.Minimize(cp.sum_squares(c - R @ theta) + r2)
            self.compressed = True
        else:
            n = positive_int(n_samples, "n_samples")
            Phi = cp.Parameter((n, p), name="Phi")
            b = cp.Parameter(n, name="b")
            params.update(Phi=Phi, b=b)
            objective = cp.Minimize(cp.sum_squares(b - Phi @ theta) / n)
            self.compressed = False
        self.n_params = p
        self.n_samples = n_samples

        k = int(n_freq)
        if k < 0:
            raise ConfigError(f"n_freq must be >= 0, got {n_freq!r}")
        self.n_freq = k
        self.robust = bool(robust) and k > 0
        if k:
            re0 = cp.Parameter(k, name="delta_re0")
            im0 = cp.Parameter(k, name="delta_im0")
            re = cp.Parameter((k, p), name="delta_re")
            im = cp.Parameter((k, p), name="delta_im")
            dn = cp.Parameter(nonneg=True, name="delta_n")
            params.update(delta_re0=re0, delta_im0=im0, delta_re=re, delta_im=im, delta_n=dn)
            stacked = cp.vstack([re0 - re @ theta, im0 - im @ theta])
            if robust:
                factor = cp.Parameter((k * p, p), name="band_factor")
                tail = cp.Parameter(nonneg=True, name="band_tail")
                params.update(band_factor=factor, band_tail=tail)
                band = cp.norm(cp.reshape(factor @ theta, (k, p), order="C"), 2, axis=1)
                cons["stability"] = cp.norm(stacked, 2, axis=0) + band + tail <= dn
            else:
                cons["stability"] = cp.norm(stacked, 2, axis=0) <= dn

        for label, idx, sense in (("gain_lower", lower, 1), ("gain_upper", upper, -1)):
            if idx is None or len(idx) == 0:
                continue
            idx = np.asarray(idx, dtype=int)
            if idx.min() < 0 or idx.max() >= p or len(set(idx.tolist())) != idx.size:
                raise ConfigError(f"{label} indices must be distinct in [0, {p}), got {idx}")
            name = "theta_lower" if sense > 0 else "theta_upper"
            bound = cp.Parameter(idx.size, name=name)
            params[name] = bound
            cons[label] = theta[idx] >= bound if sense > 0 else theta[idx] <= bound

        if zero_radius is not None:
            rho = float(zero_radius)
            if not 0.0 < rho <= 1.0:
                raise ConfigError(f"zero_radius must lie in (0, 1], got {zero_radius!r}")
            if gain_sign not in (1, -1):
                raise ConfigError(f"gain_sign must be 1 or -1, got {gain_sign!r}")
            if p < 2:
                raise ConfigError("zero_location needs at least two numerator coefficients")
            s = float(gain_sign)
            # each entry of g(θ) must be <= 0
            if p == 2:
                g = [cp.abs(theta[1]) - rho * s * theta[0]]
            elif p == 3:
                g = [
                    cp.abs(theta[2]) - rho**2 * s * theta[0],
                    rho * cp.abs(theta[1]) - rho**2 * s * theta[0] - s * theta[2],
                ]
            else:
                weights = rho ** -np.arange(1, p, dtype=float)
                g = [weights @ cp.abs(theta[1:]) - s * theta[0]]
            cons["zero_location"] = cp.hstack(g) <= 0
        self.zero_radius = zero_radius

        j = int(n_magnitude)
        if j < 0:
            raise ConfigError(f"n_magnitude must be >= 0, got {n_magnitude!r}")
        self.n_magnitude = j
        if j:
            cre = cp.Parameter((j, p), name="cmag_re")
            cim = cp.Parameter((j, p), name="cmag_im")
            cmax = cp.Parameter(j, nonneg=True, name="cmag_max")
            params.update(cmag_re=cre, cmag_im=cim, cmag_max=cmax)
            cons["controller_gain"] = (
                cp.norm(cp.vstack([cre @ theta, cim @ theta]), 2, axis=0) <= cmax
            )

        self._build(objective, cons, variables=variables, parameters=params)

    def _explain_failure(self, status: str) -> str:
        if status.startswith("infeasible"):
            labels = ", ".join(self._constraints) or "none"
            return (
                "no controller in the class meets the constraints "
                f"({labels}); try a slower reference model, a larger controller class "
                "(higher order or more basis elements), a larger delta_n or looser bounds"
            )
        if status.startswith("unbounded"):
            return "the regressors are rank deficient (too little excitation)"
        return ""
