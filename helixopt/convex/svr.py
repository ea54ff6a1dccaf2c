"""Weighted ε-support-vector regression as explicit cvxpy problems (paper eqs. 19-22, 26-27).

Two formulations of the same problem, each a :class:`~helixopt.convex.base.ConvexProblem`:

* :class:`WeightedSVRPrimal` -- eq. 20 in an explicit feature space ``z(x)`` (linear, exact
  polynomial monomials, Nyström / pivoted-Cholesky landmarks, or random Fourier features)::

      min_{w, b, ξ, ξ*}  ½‖w‖² + Σ_i C_i (ξ_i + ξ_i*)
      s.t.  y_i − z_iᵀw − b ≤ ε + ξ_i,   z_iᵀw + b − y_i ≤ ε + ξ_i*,   ξ, ξ* ≥ 0.

* :class:`WeightedSVRDual` -- eq. 21 with per-sample bounds ``C_i = α(i)·C0`` (eq. 27)::

      min_{α, α*}  ½‖Zᵀ(α − α*)‖² + ε Σ(α + α*) − yᵀ(α − α*)
      s.t.  0 ≤ α_i, α_i* ≤ C_i,   Σ(α − α*) = 0,

  where ``K ≈ Z Zᵀ`` is a factor of the kernel matrix (:func:`kernel_factor`): a dense Cholesky
  with jitter, an eigendecomposition (the only exact choice for the indefinite sigmoid kernel,
  whose negative eigenvalues are clipped and reported), or a low-rank pivoted-Cholesky /
  Nyström factor whose trace error ``Σ_i (K_ii − ‖z_i‖²)`` is reported with every fit.

In both, ``C`` (per sample), ``y`` and ``ε`` are ``cp.Parameter``\\ s, so new sample weights
re-solve without recompiling. The feature matrix ``Z`` is a Parameter too when it is small
(``factor_parameter=None`` decides by size): cvxpy 1.9 densifies the objective's parameter
coefficients to a (objective variables) × (all parameter entries) array, which for an ``n × r``
Parameter grows as ``n r²``; above :data:`FACTOR_PARAMETER_LIMIT` entries ``Z`` is folded into
the problem as a constant (the problem stays DPP; a new data set needs a new problem, new weights
do not). For the same reason the loss terms sit in a labelled epigraph row rather than in the
objective.

Both problems are solved by a named cvxpy solver (Clarabel by default, OSQP) or, with
``solver="LOWRANK_IPM"``, by :func:`lowrank_ipm`: a Mehrotra interior point written for this
structure, which reduces each Newton step to one (r+1)×(r+1) dense system and so scales as
O(n r²) per iteration with BLAS. Through cvxpy, a general sparse LDLᵀ of the KKT system with n
dense feature rows costs several seconds at n = 20000 (``benchmarks/svr.py``); the structured
solver takes ~0.2 s and returns the same SolveReport (labels, duals, residuals).

The bias follows libsvm: the mean of ``y_i − f₀(x_i) ∓ ε`` over free support vectors
(``0 < α_i < C_i``); when none is free, the midpoint of the interval of biases allowed by the KKT
conditions.

Units: the SVR is unit-agnostic; helixopt feeds it angles in rad or direction cosines.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field, replace
from itertools import combinations_with_replacement
from types import MappingProxyType
from typing import Any

import cvxpy as cp
import numpy as np
import scipy.linalg as sla

from helixopt.convex.base import ConvexProblem, SolveReport
from helixopt.core.exceptions import ConfigError

__all__ = [
    "KERNELS",
    "FACTOR_METHODS",
    "FEATURE_MAPS",
    "FACTOR_PARAMETER_LIMIT",
    "SVR_SOLVER_OPTIONS",
    "LOWRANK_IPM",
    "lowrank_ipm",
    "Kernel",
    "KernelFactor",
    "FeatureMap",
    "resolve_gamma",
    "kernel_factor",
    "feature_map",
    "svr_bias",
    "weight_error_bound",
    "WeightedSVRDual",
    "WeightedSVRPrimal",
]

#: Kernels understood by :class:`Kernel` (the scikit-learn definitions).
KERNELS = ("rbf", "sigmoid", "linear", "poly")
#: Factorisations of the kernel matrix offered by :func:`kernel_factor`.
FACTOR_METHODS = ("cholesky", "eigh", "pivoted_cholesky", "nystrom")
#: Explicit feature maps offered by :func:`feature_map`.
FEATURE_MAPS = ("linear", "poly", "pivoted_cholesky", "nystrom", "rff")
#: Largest ``Z.size`` entered as a cvxpy Parameter when ``factor_parameter=None``.
FACTOR_PARAMETER_LIMIT = 20_000

#: Solver options used by the SVR problems unless overridden. Clarabel's defaults (1e-8) leave
#: the degenerate SVR duals (e.g. a rank-2 linear kernel) 1e-7 above the optimum, which moves
#: predictions by ~1e-4; these tighter tolerances reach libsvm's tol=1e-6 optimum.
SVR_SOLVER_OPTIONS: Mapping[str, Mapping[str, Any]] = MappingProxyType(
    {
        "CLARABEL": MappingProxyType(
            {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "tol_ktratio": 1e-8}
        ),
    }
)

#: Relative threshold under which a multiplier counts as sitting on a bound (0 or C_i).
_FREE_TOL = 1e-6
#: Name of helixopt's structured interior-point solver for low-rank factors (see
#: :func:`lowrank_ipm`); accepted by ``solve(solver=...)`` of both SVR problems.
LOWRANK_IPM = "LOWRANK_IPM"
#: The IPM stops at an average complementarity ~1e-9·max C, where multipliers of inactive
#: constraints are ~μ/slack; this threshold keeps them out of the free set (a misclassified
#: point moves the bias by less than its slack, < μ/(1e-4·C)).
_IPM_FREE_TOL = 1e-4


# ---------------------------------------------------------------------------------------------
# kernels
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Kernel:
    """A kernel function with scikit-learn's definitions.

    ``rbf``: exp(−γ‖x − x'‖²); ``sigmoid``: tanh(γ xᵀx' + coef0); ``linear``: xᵀx';
    ``poly``: (γ xᵀx' + coef0)^degree.

    Parameters
    ----------
    name : str
        One of :data:`KERNELS`.
    gamma : float
        Kernel coefficient, > 0 (in 1/(input unit)²).
    degree : int
        Polynomial degree (``poly`` only), ≥ 1.
    coef0 : float
        Independent term of ``poly`` and ``sigmoid``.
    """

    name: str = "rbf"
    gamma: float = 1.0
    degree: int = 3
    coef0: float = 0.0

    def __post_init__(self) -> None:
        if self.name not in KERNELS:
            raise ConfigError(f"kernel must be one of {KERNELS}, got {self.name!r}")
        if not (np.isfinite(self.gamma) and self.gamma > 0):
            raise ConfigError(f"kernel gamma must be a positive finite number, got {self.gamma!r}")
        if int(self.degree) != self.degree or self.degree < 1:
            raise ConfigError(f"kernel degree must be an integer >= 1, got {self.degree!r}")
        if not np.isfinite(self.coef0):
            raise ConfigError(f"kernel coef0 must be finite, got {self.coef0!r}")

    @property
    def psd(self) -> bool:
        """bool: whether the kernel is positive semidefinite for every data set."""
        return self.name != "sigmoid"

    def __call__(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """Kernel matrix ``K[i, j] = k(A[i], B[j])``, shape (len(A), len(B))."""
        A = np.atleast_2d(np.asarray(A, dtype=float))
        B = np.atleast_2d(np.asarray(B, dtype=float))
        if self.name == "rbf":
            sq = (
                np.einsum("ij,ij->i", A, A)[:, None]
                + np.einsum("ij,ij->i", B, B)[None, :]
                - 2.0 * (A @ B.T)
            )
            return np.exp(-self.gamma * np.maximum(sq, 0.0))
        G = A @ B.T
        if self.name == "linear":
            return G
        if self.name == "poly":
            return (self.gamma * G + self.coef0) ** self.degree
        return np.tanh(self.gamma * G + self.coef0)

    def diag(self, A: np.ndarray) -> np.ndarray:
        """Diagonal ``k(a_i, a_i)`` of the kernel matrix of ``A``, shape (len(A),)."""
        A = np.atleast_2d(np.asarray(A, dtype=float))
        if self.name == "rbf":
            return np.ones(len(A))
        s = np.einsum("ij,ij->i", A, A)
        if self.name == "linear":
            return s
        if self.name == "poly":
            return (self.gamma * s + self.coef0) ** self.degree
        return np.tanh(self.gamma * s + self.coef0)


def resolve_gamma(gamma: str | float, X: np.ndarray) -> float:
    """Turn scikit-learn's ``gamma`` option into a number.

    Parameters
    ----------
    gamma : {"scale", "auto"} or float
        ``"scale"``: 1 / (n_features · X.var()) (1 if the variance is 0); ``"auto"``:
        1 / n_features; a float is used as given (must be > 0).
    X : numpy.ndarray, shape (n, d)
        Training inputs (all of them, including samples of weight 0, as scikit-learn does).

    Returns
    -------
    float
        The kernel coefficient.
    """
    X = np.atleast_2d(np.asarray(X, dtype=float))
    if isinstance(gamma, str):
        if gamma == "scale":
            var = float(X.var())
            return 1.0 / (X.shape[1] * var) if var != 0 else 1.0
        if gamma == "auto":
            return 1.0 / X.shape[1]
        raise ConfigError(f"gamma must be 'scale', 'auto' or a positive float, got {gamma!r}")
    g = float(gamma)
    if not (np.isfinite(g) and g > 0):
        raise ConfigError(f"gamma must be 'scale', 'auto' or a positive float, got {gamma!r}")
    return g


# ---------------------------------------------------------------------------------------------
# factors and feature maps
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class FeatureMap:
    """An explicit feature map ``z(x)`` with ``k̃(x, x') = z(x)ᵀz(x')``.

    Attributes
    ----------
    kind : str
        One of :data:`FEATURE_MAPS`.
    kernel : Kernel
        The kernel this map reproduces (``linear``/``poly``: exactly) or approximates.
    arrays : Mapping[str, numpy.ndarray]
        The map's data: ``landmarks`` (m, d) and ``projection`` (m, r) for Nyström-type maps
        (``z(x) = k(x, landmarks) @ projection``); ``omega`` (d, r) and ``phase`` (r,) for
        random Fourier features; ``exponents`` (r, d) and ``coefficients`` (r,) for polynomial
        monomials.
    """

    kind: str
    kernel: Kernel
    arrays: Mapping[str, np.ndarray] = field(default_factory=dict)

    @property
    def dim(self) -> int:
        """int: number of features r."""
        a = self.arrays
        if self.kind in ("nystrom", "pivoted_cholesky"):
            return int(a["projection"].shape[1])
        if self.kind == "rff":
            return int(a["phase"].size)
        if self.kind == "poly":
            return int(a["coefficients"].size)
        return int(a["n_features"])

    def transform(self, X: np.ndarray) -> np.ndarray:
        """Features of ``X``.

        Parameters
        ----------
        X : numpy.ndarray, shape (k, d)
            Inputs.

        Returns
        -------
        numpy.ndarray, shape (k, r)
            ``z(x)`` for each row.
        """
        X = np.atleast_2d(np.asarray(X, dtype=float))
        a = self.arrays
        if self.kind == "linear":
            return X.copy()
        if self.kind == "poly":
            e = a["exponents"]
            mono = np.prod(X[:, None, :] ** e[None, :, :], axis=2)
            return mono * a["coefficients"][None, :]
        if self.kind == "rff":
            r = a["phase"].size
            return math.sqrt(2.0 / r) * np.cos(X @ a["omega"] + a["phase"][None, :])
        return self.kernel(X, a["landmarks"]) @ a["projection"]


@dataclass(frozen=True, eq=False)
class KernelFactor:
    """A factor ``Z`` of the training kernel matrix, ``K ≈ Z Zᵀ``, and its error.

    Attributes
    ----------
    Z : numpy.ndarray, shape (n, r)
        The factor on the training points.
    method : str
        ``"cholesky"``, ``"eigh"``, ``"pivoted_cholesky"``, ``"nystrom"`` or a feature-map kind.
    diag_error : numpy.ndarray, shape (n,)
        ``K_ii − ‖z_i‖²``. Non-negative for Nyström-type (projection) factors.
    trace_error : float
        ``Σ_i (K_ii − ‖z_i‖²)`` (the sum of ``diag_error``).
    jitter : float
        Ridge added to the diagonal before a dense Cholesky (0 otherwise).
    negative_mass : float
        Sum of the magnitudes of the negative eigenvalues removed (indefinite kernels), 0 else.
    exact : bool
        True when predictions should use the exact kernel with the dual coefficients
        (dense factors); False when they use the feature map (``feature_map``).
    projection : bool
        True when ``K̃`` is the kernel of the RKHS projection onto the span of landmark
        features (pivoted Cholesky and Nyström): then :func:`weight_error_bound` applies.
    feature_map : FeatureMap or None
        The map that extends ``Z`` to new inputs (low-rank factors and explicit features).
    """

    Z: np.ndarray
    method: str
    diag_error: np.ndarray
    trace_error: float
    jitter: float = 0.0
    negative_mass: float = 0.0
    exact: bool = False
    projection: bool = False
    feature_map: FeatureMap | None = None

    @property
    def rank(self) -> int:
        """int: number of columns of ``Z``."""
        return int(self.Z.shape[1])

    def info(self) -> dict[str, Any]:
        """The factor's figures for a SolveReport's ``info``."""
        return {
            "factor": self.method,
            "rank": self.rank,
            "trace_error": float(self.trace_error),
            "max_diag_error": float(np.max(np.abs(self.diag_error))) if self.Z.size else 0.0,
            "jitter": float(self.jitter),
            "negative_mass": float(self.negative_mass),
        }


def _check_X(X: Any, name: str = "X") -> np.ndarray:
    X = np.asarray(X, dtype=float)
    if X.ndim == 1:
        X = X[:, None]
    if X.ndim != 2 or X.shape[0] == 0:
        raise ConfigError(f"{name} must be a non-empty 2-D array (n_samples, n_features)")
    if not np.all(np.isfinite(X)):
        raise ConfigError(f"{name} contains NaN or inf; remove or impute those samples")
    return X


def _single_blas_thread() -> AbstractContextManager[Any]:
    """Limit BLAS to one thread: the matrix-vector products of the pivoted Cholesky and the
    (r+1)-sized systems of the IPM run several times faster single-threaded on a loaded
    machine (measured: 0.04 s against 0.2-0.35 s for n = 20000, r = 60)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl ships with scikit-learn
        return nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def _pivoted_cholesky(
    kernel: Kernel, X: np.ndarray, rank: int, tol: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Greedy pivoted (incomplete) Cholesky of ``K(X, X)``, one kernel column per step.

    Returns the factor (n, k), the pivot indices (k,) and the residual diagonal (n,).
    Stops at ``rank`` columns or when the residual trace falls to ``tol`` (absolute).
    """
    with _single_blas_thread():
        return _pivoted_cholesky_loop(kernel, X, rank, tol)


def _pivoted_cholesky_loop(
    kernel: Kernel, X: np.ndarray, rank: int, tol: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = len(X)
    d = kernel.diag(X).astype(float)
    L = np.zeros((n, min(rank, n)))
    piv: list[int] = []
    for k in range(min(rank, n)):
        if d.sum() <= tol:
            break
        i = int(np.argmax(d))
        if d[i] <= 0:
            break
        col = kernel(X, X[i : i + 1])[:, 0]
        if k:
            col = col - L[:, :k] @ L[i, :k]
        L[:, k] = col / math.sqrt(d[i])
        d = d - L[:, k] ** 2
        d[i] = 0.0
        d[piv] = 0.0
        piv.append(i)
        np.maximum(d, 0.0, out=d)
    k = len(piv)
    return L[:, :k], np.asarray(piv, dtype=int), d


def _nystrom_projection(
    kernel: Kernel, landmarks: np.ndarray, rel_tol: float = 1e-12
) -> tuple[np.ndarray, float]:
    """``P`` with ``K_mm ≈ (K_mm P)(K_mm P)ᵀ``: eigen-decomposition of the landmark kernel,
    eigenvalues under ``rel_tol·λ_max`` (and negative ones) dropped. Returns P and the dropped
    negative mass."""
    Kmm = kernel(landmarks, landmarks)
    lam, V = np.linalg.eigh((Kmm + Kmm.T) / 2)
    neg = float(-lam[lam < 0].sum())
    keep = lam > rel_tol * max(float(lam.max()), 0.0)
    return V[:, keep] / np.sqrt(lam[keep]), neg


def kernel_factor(
    kernel: Kernel,
    X: np.ndarray,
    *,
    method: str = "pivoted_cholesky",
    rank: int | None = None,
    tol: float = 1e-12,
    jitter: float | None = None,
    seed: int | None = 0,
) -> KernelFactor:
    """Factor the kernel matrix of the training inputs, ``K ≈ Z Zᵀ``.

    Parameters
    ----------
    kernel : Kernel
        The kernel.
    X : numpy.ndarray, shape (n, d)
        Training inputs.
    method : str, optional
        ``"cholesky"``: dense Cholesky of ``K + jitter·I`` (jitter raised ×10 from
        ``1e-12·mean(diag K)`` until the factorisation succeeds, at most ``1e-6·mean``), rank n;
        ``"eigh"``: dense eigendecomposition, eigenvalues ≤ ``tol·λ_max`` dropped (negative ones
        are clipped and reported in ``negative_mass``: the way to use the indefinite sigmoid
        kernel); ``"pivoted_cholesky"``: greedy pivoted Cholesky up to ``rank`` columns or a
        residual trace ≤ ``tol·trace(K)``, O(n r²) without forming K; ``"nystrom"``: ``rank``
        landmarks drawn uniformly (seeded).
    rank : int or None, optional
        Largest rank (low-rank methods). ``None``: as many as ``tol`` needs (``"nystrom"``
        then uses min(n, 500)).
    tol : float, optional
        Relative tolerance (see ``method``).
    jitter : float or None, optional
        A fixed jitter for ``"cholesky"`` instead of the automatic sequence.
    seed : int or None, optional
        Seed of the Nyström landmark draw.

    Returns
    -------
    KernelFactor
        The factor with its trace error ``Σ_i (K_ii − ‖z_i‖²)``.

    Raises
    ------
    ConfigError
        Unknown method, bad rank, a Cholesky of an indefinite kernel, or a Cholesky that fails
        with the largest jitter.
    """
    X = _check_X(X)
    n = len(X)
    if rank is not None and (int(rank) != rank or rank < 1):
        raise ConfigError(f"rank must be a positive integer or None, got {rank!r}")
    if method not in FACTOR_METHODS:
        raise ConfigError(f"factor method must be one of {FACTOR_METHODS}, got {method!r}")
    kd = kernel.diag(X)
    if method == "cholesky":
        if not kernel.psd:
            raise ConfigError(
                f"the {kernel.name} kernel is not positive semidefinite, so it has no Cholesky "
                "factor; use method='eigh' (clips negative eigenvalues) or a low-rank method"
            )
        K = kernel(X, X)
        scale = max(float(np.mean(kd)), 1e-300)
        tries = [float(jitter)] if jitter is not None else [scale * 10.0**e for e in range(-12, -5)]
        for j in tries:
            try:
                Lc = np.linalg.cholesky(K + j * np.eye(n))
            except np.linalg.LinAlgError:
                continue
            derr = kd - np.einsum("ij,ij->i", Lc, Lc)
            return KernelFactor(Lc, "cholesky", derr, float(derr.sum()), jitter=j, exact=True)
        raise ConfigError(
            f"Cholesky of the {n}x{n} kernel matrix failed with jitter up to {tries[-1]:.3g}; "
            "use method='eigh' or 'pivoted_cholesky'"
        )
    if method == "eigh":
        K = kernel(X, X)
        lam, V = np.linalg.eigh((K + K.T) / 2)
        neg = float(-lam[lam < 0].sum())
        keep = lam > tol * max(float(lam.max()), 0.0)
        Z = V[:, keep] * np.sqrt(lam[keep])
        derr = kd - np.einsum("ij,ij->i", Z, Z)
        return KernelFactor(Z, "eigh", derr, float(derr.sum()), negative_mass=neg, exact=True)
    if method == "pivoted_cholesky":
        if not kernel.psd:
            raise ConfigError(
                "pivoted Cholesky needs a positive semidefinite kernel; for the sigmoid kernel "
                "use method='nystrom' or 'eigh'"
            )
        r = n if rank is None else int(rank)
        Lp, piv, d = _pivoted_cholesky(kernel, X, r, tol * float(kd.sum()))
        # z(x) = L_S^{-1} k(x_S, x): the RKHS projection onto span{phi(x_s)}
        LS = Lp[piv]
        proj = sla.solve_triangular(LS, np.eye(len(piv)), lower=True).T  # (k, k)
        fmap = FeatureMap(
            "pivoted_cholesky",
            kernel,
            MappingProxyType({"landmarks": X[piv].copy(), "projection": proj}),
        )
        return KernelFactor(
            Lp, "pivoted_cholesky", d, float(d.sum()), projection=True, feature_map=fmap
        )
    # nystrom
    m = min(n, 500 if rank is None else int(rank))
    rng = np.random.default_rng(seed)
    idx = np.sort(rng.choice(n, size=m, replace=False))
    proj, neg = _nystrom_projection(kernel, X[idx], tol)
    fmap = FeatureMap(
        "nystrom", kernel, MappingProxyType({"landmarks": X[idx], "projection": proj})
    )
    Z = fmap.transform(X)
    derr = kd - np.einsum("ij,ij->i", Z, Z)
    return KernelFactor(
        Z,
        "nystrom",
        derr,
        float(derr.sum()),
        negative_mass=neg,
        projection=kernel.psd,
        feature_map=fmap,
    )


def _poly_features(kernel: Kernel, d: int) -> FeatureMap:
    g, c0, deg = kernel.gamma, kernel.coef0, int(kernel.degree)
    if c0 < 0:
        raise ConfigError(
            f"the explicit polynomial feature map needs coef0 >= 0 (got {c0}); with coef0 < 0 "
            "the kernel has negative expansion coefficients -- use formulation='dual'"
        )
    exps: list[np.ndarray] = []
    coefs: list[float] = []
    for k in range(deg + 1):
        ck = math.comb(deg, k) * (c0 ** (deg - k) if deg - k else 1.0) * g**k
        if ck == 0:
            continue
        for combo in combinations_with_replacement(range(d), k):
            e = np.bincount(np.asarray(combo, dtype=int), minlength=d) if k else np.zeros(d)
            multinom = math.factorial(k) / math.prod(math.factorial(int(v)) for v in e)
            exps.append(np.asarray(e, dtype=float))
            coefs.append(math.sqrt(ck * multinom))
    return FeatureMap(
        "poly",
        kernel,
        MappingProxyType({"exponents": np.array(exps), "coefficients": np.array(coefs)}),
    )


def feature_map(
    kind: str,
    kernel: Kernel,
    X: np.ndarray,
    *,
    rank: int | None = None,
    tol: float = 1e-12,
    seed: int | None = 0,
) -> KernelFactor:
    """An explicit feature map for :class:`WeightedSVRPrimal`, evaluated on the training set.

    Parameters
    ----------
    kind : str
        ``"linear"`` (z = x; linear kernel, exact), ``"poly"`` (all monomials of degree ≤
        ``degree`` with the multinomial weights of (γ xᵀx' + coef0)^degree; exact, needs
        coef0 ≥ 0), ``"pivoted_cholesky"`` / ``"nystrom"`` (landmark features, see
        :func:`kernel_factor`), ``"rff"`` (random Fourier features of the RBF kernel,
        ``rank`` of them, default 500; Monte-Carlo, not a projection).
    kernel : Kernel
        The kernel to reproduce or approximate.
    X : numpy.ndarray, shape (n, d)
        Training inputs.
    rank, tol, seed
        As in :func:`kernel_factor`.

    Returns
    -------
    KernelFactor
        ``Z`` (n, r) with ``feature_map`` set and the trace error against the exact kernel.
    """
    X = _check_X(X)
    if kind not in FEATURE_MAPS:
        raise ConfigError(f"feature map must be one of {FEATURE_MAPS}, got {kind!r}")
    if kind in ("pivoted_cholesky", "nystrom"):
        return kernel_factor(kernel, X, method=kind, rank=rank, tol=tol, seed=seed)
    if kind == "linear":
        if kernel.name != "linear":
            raise ConfigError(
                f"the linear feature map reproduces the linear kernel, not {kernel.name!r}"
            )
        fmap = FeatureMap("linear", kernel, MappingProxyType({"n_features": np.array(X.shape[1])}))
    elif kind == "poly":
        if kernel.name != "poly":
            raise ConfigError(
                f"the poly feature map reproduces the poly kernel, not {kernel.name!r}"
            )
        fmap = _poly_features(kernel, X.shape[1])
    else:
        if kernel.name != "rbf":
            raise ConfigError(
                f"random Fourier features approximate the rbf kernel, not {kernel.name!r}"
            )
        r = 500 if rank is None else int(rank)
        rng = np.random.default_rng(seed)
        omega = rng.normal(scale=math.sqrt(2.0 * kernel.gamma), size=(X.shape[1], r))
        phase = rng.uniform(0.0, 2.0 * math.pi, size=r)
        fmap = FeatureMap("rff", kernel, MappingProxyType({"omega": omega, "phase": phase}))
    Z = fmap.transform(X)
    derr = kernel.diag(X) - np.einsum("ij,ij->i", Z, Z)
    return KernelFactor(Z, kind, derr, float(derr.sum()), feature_map=fmap)


# ---------------------------------------------------------------------------------------------
# bias and error bound
# ---------------------------------------------------------------------------------------------
def svr_bias(
    residual: np.ndarray,
    alpha: np.ndarray,
    alpha_star: np.ndarray,
    C: np.ndarray,
    epsilon: float,
    *,
    free_tol: float = _FREE_TOL,
) -> tuple[float, dict[str, Any]]:
    """The bias from the KKT conditions, as libsvm computes it.

    Parameters
    ----------
    residual : numpy.ndarray, shape (n,)
        ``y_i − f₀(x_i)``, the training residual without bias.
    alpha, alpha_star : numpy.ndarray, shape (n,)
        Multipliers of the upper (``y − f ≤ ε + ξ``) and lower tube constraints.
    C : numpy.ndarray, shape (n,)
        Per-sample bounds.
    epsilon : float
        Tube half-width.
    free_tol : float, optional
        A multiplier within ``free_tol·C_i`` of 0 or ``C_i`` counts as on the bound.

    Returns
    -------
    bias : float
        Mean of ``residual_i − ε`` (free α_i) and ``residual_i + ε`` (free α_i*); without free
        multipliers, the midpoint of the KKT interval [lb, ub].
    info : dict
        ``bias_rule`` ("free" | "midpoint"), ``n_free``, ``bias_interval`` (lb, ub),
        ``n_support``.
    """
    r = np.asarray(residual, dtype=float)
    a, s, C = (np.asarray(v, dtype=float) for v in (alpha, alpha_star, C))
    lo_t, hi_t = free_tol * C, (1 - free_tol) * C
    free_a = (a > lo_t) & (a < hi_t)
    free_s = (s > lo_t) & (s < hi_t)
    at_c_a = a >= hi_t
    at_c_s = s >= hi_t
    zero = (a <= lo_t) & (s <= lo_t)
    # KKT interval for b: inside points |r - b| <= eps; alpha = C -> r - b >= eps; alpha* = C ->
    # b - r >= eps; free points pin b.
    lower = np.concatenate([(r - epsilon)[zero], (r + epsilon)[at_c_s]])
    upper = np.concatenate([(r + epsilon)[zero], (r - epsilon)[at_c_a]])
    lb = float(lower.max()) if lower.size else -np.inf
    ub = float(upper.min()) if upper.size else np.inf
    n_free = int(free_a.sum() + free_s.sum())
    n_support = int(np.sum((a > lo_t) | (s > lo_t)))
    if n_free:
        b = float(np.concatenate([(r - epsilon)[free_a], (r + epsilon)[free_s]]).mean())
        rule = "free"
    else:
        if not np.isfinite(lb) and not np.isfinite(ub):
            lb = ub = float(np.median(r))
        elif not np.isfinite(lb):
            lb = ub
        elif not np.isfinite(ub):
            ub = lb
        b = 0.5 * (lb + ub)
        rule = "midpoint"
    return b, {
        "bias_rule": rule,
        "n_free": n_free,
        "bias_interval": (lb, ub),
        "n_support": n_support,
    }


def weight_error_bound(objective: float, C: np.ndarray, diag_error: np.ndarray) -> float:
    """Bound on ‖w − w̃‖ (RKHS norm) between the exact and a projected low-rank SVR.

    For a Nyström-type factor the approximate problem is the exact one with features
    ``Pφ(x)`` (P an orthogonal projection), so with G, G̃ the two primal objectives (each
    1-strongly convex in w) and w̃ ∈ range(P)::

        ‖w − w̃‖² ≤ G̃(w, b) − G(w, b) ≤ ‖w‖ Σ_i C_i √e_i,   ‖w‖² ≤ 2 G(w, b) ≤ 2 G̃(w̃, b̃),

    with ``e_i = K_ii − ‖z_i‖²`` (the loss is 1-Lipschitz). Hence
    ``‖w − w̃‖ ≤ (√(2 G̃*) Σ C_i √e_i)^{1/2}``. The kernel part of a prediction then differs by
    at most that times √k(x, x), and the bias (an argmin of a convex piecewise-linear function
    of residuals that move by at most the same amount on training points) by at most that times
    max_i √K_ii, when the exact problem pins a single bias.

    Parameters
    ----------
    objective : float
        Optimal value of the approximate primal problem (``½‖w̃‖² + Σ C_i(ξ + ξ*)``).
    C : numpy.ndarray, shape (n,)
        Per-sample bounds.
    diag_error : numpy.ndarray, shape (n,)
        ``K_ii − ‖z_i‖²`` (≥ 0).

    Returns
    -------
    float
        The bound on ‖w − w̃‖.
    """
    e = np.maximum(np.asarray(diag_error, dtype=float), 0.0)
    s = float(np.sum(np.asarray(C, dtype=float) * np.sqrt(e)))
    return math.sqrt(math.sqrt(2.0 * max(objective, 0.0)) * s)


# ---------------------------------------------------------------------------------------------
# structured interior point for K = Z Zᵀ
# ---------------------------------------------------------------------------------------------
def lowrank_ipm(
    Z: np.ndarray,
    y: np.ndarray,
    C: np.ndarray,
    epsilon: float,
    *,
    tol_feas: float = 1e-8,
    tol_mu: float = 1e-9,
    max_iter: int = 100,
) -> dict[str, Any]:
    """Mehrotra predictor-corrector interior point for the SVR primal (eq. 20) in features Z.

    The same problem as :class:`WeightedSVRPrimal` (and, through its multipliers, the dual):
    variables w (r), b, ξ, ξ* ≥ 0 with slacks s₁ = z_iᵀw + b + ξ_i − y_i + ε ≥ 0 and
    s₂ = y_i − z_iᵀw − b + ξ_i* + ε ≥ 0, multipliers α, α*, ν, ν*. Each Newton step eliminates
    the 8n sample-wise unknowns in closed form and solves one (r+1)×(r+1) system
    ``(E + Z̃ᵀΘZ̃) Δ(w, b) = ...`` with Z̃ = [Z, 1] and Θ_i the harmonic combinations of the
    barrier weights (Θ → 0 inside the tube and for bounded SVs, large only for free SVs). The
    cost per iteration is one n×r product Z̃ᵀΘZ̃ (BLAS), O(n r²), against a sparse LDLᵀ of the
    (6n+r)-dimensional KKT system in a general solver.

    Parameters
    ----------
    Z : numpy.ndarray, shape (n, r)
        Features (a factor of K).
    y : numpy.ndarray, shape (n,)
        Targets.
    C : numpy.ndarray, shape (n,)
        Per-sample bounds, all > 0 (drop zero-weight samples first).
    epsilon : float
        Tube half-width, ≥ 0.
    tol_feas : float, optional
        Stop when primal residuals / (1 + max|y|) and dual residuals / (1 + max C) fall below.
    tol_mu : float, optional
        ... and the mean complementarity below ``tol_mu·(1 + max C)``.
    max_iter : int, optional
        Iteration limit.

    Returns
    -------
    dict
        ``status`` ("optimal", "optimal_inaccurate" when the limit was hit with residuals
        < 1e-6, else "solver_error"), ``iterations``, ``objective``, ``w``, ``b``, ``xi``,
        ``xi_star``, ``alpha``, ``alpha_star``, ``nu``, ``nu_star``, ``mu``, ``primal_residual``,
        ``dual_residual``.
    """
    with _single_blas_thread():
        return _lowrank_ipm(Z, y, C, epsilon, tol_feas, tol_mu, max_iter)


def _lowrank_ipm(
    Z: np.ndarray,
    y: np.ndarray,
    C: np.ndarray,
    epsilon: float,
    tol_feas: float,
    tol_mu: float,
    max_iter: int,
) -> dict[str, Any]:
    Z = np.asarray(Z, dtype=float)
    y = np.asarray(y, dtype=float)
    C = np.asarray(C, dtype=float)
    n, r = Z.shape
    if np.any(C <= 0):
        raise ConfigError(
            "LOWRANK_IPM needs C_i > 0 for every sample; drop samples of weight 0 first"
        )
    Zt = np.hstack([Z, np.ones((n, 1))])
    E = np.ones(r + 1)
    E[-1] = 0.0
    v = np.zeros(r + 1)
    ysc, csc = 1.0 + float(np.abs(y).max()), 1.0 + float(C.max())
    xi, xs, s1, s2 = (np.ones(n) for _ in range(4))
    a, as_, nu, nus = (C / 2 for _ in range(4))
    best: dict[str, Any] | None = None
    it = 0
    for it in range(max_iter + 1):
        f = Zt @ v
        r_v = E * v - Zt.T @ (a - as_)
        r_xi, r_xs = C - a - nu, C - as_ - nus
        r1 = s1 - f - xi + y - epsilon
        r2 = s2 + f - xs - y - epsilon
        mu = float(s1 @ a + s2 @ as_ + xi @ nu + xs @ nus) / (4 * n)
        pres = max(float(np.abs(r1).max()), float(np.abs(r2).max())) / ysc
        dres = (
            max(float(np.abs(r_v).max()), float(np.abs(r_xi).max()), float(np.abs(r_xs).max()))
            / csc
        )
        merit = max(pres, dres, mu / csc)
        if best is None or merit < best["merit"]:
            best = {
                "merit": merit,
                "w": v[:r].copy(),
                "b": float(v[r]),
                "xi": xi.copy(),
                "xi_star": xs.copy(),
                "alpha": a.copy(),
                "alpha_star": as_.copy(),
                "nu": nu.copy(),
                "nu_star": nus.copy(),
                "s1": s1.copy(),
                "s2": s2.copy(),
                "mu": mu,
                "primal_residual": pres,
                "dual_residual": dres,
                "iterations": it,
            }
        if (pres < tol_feas and dres < tol_feas and mu < tol_mu * csc) or it == max_iter:
            break
        d1, e1, d2, e2 = a / s1, nu / xi, as_ / s2, nus / xs
        th1, th2 = d1 * e1 / (d1 + e1), d2 * e2 / (d2 + e2)
        M = Zt.T @ ((th1 + th2)[:, None] * Zt)
        M[np.diag_indices(r + 1)] += E
        try:
            lu = sla.lu_factor(M, check_finite=True)
        except (ValueError, np.linalg.LinAlgError):
            break

        state = (Zt, M, lu, r1, r2, r_xi, r_xs, r_v, a, as_, xi, xs, s1, s2, d1, e1, d2, e2)

        def newton(rc1, rc2, rc3, rc4, state=state):
            return _ipm_newton(state, rc1, rc2, rc3, rc4)

        max_step = _ipm_max_step
        point = (xi, xs, s1, s2, a, as_, nu, nus)
        aff = newton(s1 * a, s2 * as_, xi * nu, xs * nus)
        al = max_step(point, aff[1:])
        mu_aff = sum(
            float((p_ + al * d_) @ (q_ + al * e_))
            for p_, d_, q_, e_ in (
                (s1, aff[3], a, aff[5]),
                (s2, aff[4], as_, aff[6]),
                (xi, aff[1], nu, aff[7]),
                (xs, aff[2], nus, aff[8]),
            )
        ) / (4 * n)
        sm = (mu_aff / mu) ** 3 * mu
        cor = newton(
            s1 * a + aff[3] * aff[5] - sm,
            s2 * as_ + aff[4] * aff[6] - sm,
            xi * nu + aff[1] * aff[7] - sm,
            xs * nus + aff[2] * aff[8] - sm,
        )
        al = min(1.0, 0.99 * max_step(point, cor[1:]))
        v = v + al * cor[0]
        xi, xs, s1, s2 = xi + al * cor[1], xs + al * cor[2], s1 + al * cor[3], s2 + al * cor[4]
        a, as_, nu, nus = a + al * cor[5], as_ + al * cor[6], nu + al * cor[7], nus + al * cor[8]
    assert best is not None
    ok = best["primal_residual"] < tol_feas and best["dual_residual"] < tol_feas
    ok = ok and best["mu"] < tol_mu * csc
    best["polished"] = False
    if best["primal_residual"] < 1e-6 and best["dual_residual"] < 1e-6:
        polished = _ipm_polish(Z, y, C, epsilon, best)
        if polished is not None:
            best.update(polished)
            best["polished"] = True
            ok = True
    if ok:
        status = "optimal"
    elif max(best["primal_residual"], best["dual_residual"], best["mu"] / csc) < 1e-6:
        status = "optimal_inaccurate"
    else:
        status = "solver_error"
    best["status"] = status
    best["objective"] = 0.5 * float(best["w"] @ best["w"]) + float(
        C @ (best["xi"] + best["xi_star"])
    )
    for key in ("merit", "s1", "s2"):
        best.pop(key)
    return best


def _ipm_polish(
    Z: np.ndarray, y: np.ndarray, C: np.ndarray, epsilon: float, pt: dict[str, Any]
) -> dict[str, Any] | None:
    """Exact solution on the active set guessed from an interior point (as OSQP polishes).

    Each sample is classified by comparing multipliers with their slacks: α_i > s1_i means the
    upper tube constraint is active, and then ν_i > ξ_i means α_i < C_i (a free SV), else
    α_i = C_i. With β fixed at ±C_i on bounded SVs and 0 off the tube, the free coefficients
    and the bias solve the linear KKT system ``z_jᵀw + b = y_j ∓ ε`` (free j),
    ``Σβ = 0``, ``w = Zᵀβ``. The result is accepted only if it satisfies every KKT condition
    to 1e-9 (relative); otherwise None (the interior point stands).
    """
    a, s, nu, nus, xi, xs = (
        pt[k] for k in ("alpha", "alpha_star", "nu", "nu_star", "xi", "xi_star")
    )
    up = a > pt["s1"]
    lo = s > pt["s2"]
    if np.any(up & lo):
        return None
    free_up, bnd_up = up & (nu > xi), up & (nu <= xi)
    free_lo, bnd_lo = lo & (nus > xs), lo & (nus <= xs)
    beta = np.zeros(len(y))
    beta[bnd_up], beta[bnd_lo] = C[bnd_up], -C[bnd_lo]
    F = np.flatnonzero(free_up | free_lo)
    target = np.where(free_up, y - epsilon, y + epsilon)[F]
    wB = Z.T @ beta
    if F.size:
        ZF = Z[F]
        m = F.size
        Ksys = np.zeros((m + 1, m + 1))
        Ksys[:m, :m] = ZF @ ZF.T
        Ksys[:m, m] = 1.0
        Ksys[m, :m] = 1.0
        rhs = np.r_[target - ZF @ wB, -beta.sum()]
        sol, *_ = np.linalg.lstsq(Ksys, rhs, rcond=None)
        beta[F] = sol[:m]
        b = float(sol[m])
    else:
        b = float(pt["b"])
    w = Z.T @ beta
    f = Z @ w + b
    scale = 1.0 + float(np.abs(y).max())
    tol = 1e-9 * scale
    ctol = 1e-9 * (1.0 + float(C.max()))
    resid = y - f
    inside = ~(up | lo)
    checks = (
        np.all(np.abs(resid[inside]) <= epsilon + tol),
        np.all(resid[bnd_up] >= epsilon - tol),
        np.all(-resid[bnd_lo] >= epsilon - tol),
        np.all((beta[free_up] >= -ctol) & (beta[free_up] <= C[free_up] + ctol)),
        np.all((beta[free_lo] <= ctol) & (beta[free_lo] >= -C[free_lo] - ctol)),
        np.all(np.abs(resid[F] - np.where(free_up, epsilon, -epsilon)[F]) <= tol),
        abs(float(beta.sum())) <= ctol,
    )
    if not all(checks):
        return None
    alpha = np.clip(np.maximum(beta, 0.0), 0.0, C)
    alpha_star = np.clip(np.maximum(-beta, 0.0), 0.0, C)
    xi_new = np.maximum(resid - epsilon, 0.0)
    xs_new = np.maximum(-resid - epsilon, 0.0)
    return {
        "w": w,
        "b": b,
        "alpha": alpha,
        "alpha_star": alpha_star,
        "nu": C - alpha,
        "nu_star": C - alpha_star,
        "xi": xi_new,
        "xi_star": xs_new,
    }


def _ipm_newton(state: tuple, rc1, rc2, rc3, rc4) -> tuple:
    """One reduced Newton solve of :func:`lowrank_ipm` (see there for the elimination)."""
    Zt, M, lu, r1, r2, r_xi, r_xs, r_v, a, as_, xi, xs, s1, s2, d1, e1, d2, e2 = state
    th1, th2 = d1 * e1 / (d1 + e1), d2 * e2 / (d2 + e2)
    q1, q2 = r1 - rc1 / a, r2 - rc2 / as_
    t1, t2 = r_xi + rc3 / xi, r_xs + rc4 / xs
    p1 = t1 + e1 * (d1 * q1 - t1) / (d1 + e1)
    p2 = t2 + e2 * (d2 * q2 - t2) / (d2 + e2)
    rhs = Zt.T @ (p1 - p2) - r_v
    dv = sla.lu_solve(lu, rhs)
    dv = dv + sla.lu_solve(lu, rhs - M @ dv)  # one step of iterative refinement
    g = Zt @ dv
    dxi = (d1 * q1 - t1 - d1 * g) / (d1 + e1)
    dxs = (d2 * q2 - t2 + d2 * g) / (d2 + e2)
    da, das = p1 - th1 * g, p2 + th2 * g
    ds1, ds2 = (-rc1 - s1 * da) / a, (-rc2 - s2 * das) / as_
    return dv, dxi, dxs, ds1, ds2, da, das, r_xi - da, r_xs - das


def _ipm_max_step(point: tuple, direction: tuple) -> float:
    """Largest step in [0, 1] keeping every array of ``point`` non-negative."""
    steps = [1.0]
    for p_, d_ in zip(point, direction, strict=True):
        neg = d_ < 0
        if neg.any():
            steps.append(float(np.min(-p_[neg] / d_[neg])))
    return min(steps)


# ---------------------------------------------------------------------------------------------
# problems
# ---------------------------------------------------------------------------------------------
def _ro(value: Any) -> np.ndarray:
    arr = np.array(value, dtype=float, copy=True)
    arr.setflags(write=False)
    return arr


def _use_param(Z: np.ndarray, factor_parameter: bool | None) -> bool:
    if factor_parameter is None:
        return Z.size <= FACTOR_PARAMETER_LIMIT
    return bool(factor_parameter)


class _SVRProblem(ConvexProblem):
    """Shared solve/bias/info logic of the two formulations."""

    _factor: KernelFactor
    _Zp: cp.Parameter | None

    def _set_common(self, Z: np.ndarray, factor: KernelFactor | None, method: str) -> None:
        if factor is None:
            factor = KernelFactor(Z, method, np.zeros(Z.shape[0]), 0.0)
        self._factor = factor

    def _data_parameters(
        self, Z: np.ndarray, factor_parameter: bool | None
    ) -> tuple[dict[str, cp.Parameter], Any]:
        """The Parameters both formulations share: C (n,), y (n,), ε, and Z when it is one.

        Returns the parameters by name and the expression to use for Z (the Parameter, or the
        constant array when :func:`_use_param` folds it in).
        """
        n, r = Z.shape
        params: dict[str, cp.Parameter] = {
            "C": cp.Parameter(n, nonneg=True, name="C"),
            "y": cp.Parameter(n, name="y"),
            "epsilon": cp.Parameter(nonneg=True, name="epsilon"),
        }
        if _use_param(Z, factor_parameter):
            self._Zp = cp.Parameter((n, r), name="Z")
            self._Zp.value = Z
            params["Z"] = self._Zp
            return params, self._Zp
        self._Zp = None
        return params, Z

    @property
    def factor(self) -> KernelFactor:
        """KernelFactor: the factor (dual) or features (primal) the problem was built with."""
        return self._factor

    def set_factor(self, factor: KernelFactor) -> None:
        """Swap in a new factor of the same shape (only when ``Z`` is a Parameter).

        Parameters
        ----------
        factor : KernelFactor
            The new factor or feature matrix.

        Raises
        ------
        ConfigError
            If ``Z`` was folded into the problem as a constant, or the shape differs.
        """
        if self._Zp is None:
            raise ConfigError(
                f"{self.name}: Z was built in as a constant (factor_parameter=False); build a "
                "new problem for new data"
            )
        self.set_parameters(Z=factor.Z)
        self._factor = factor

    def solve(  # type: ignore[override]
        self,
        solver: str = "CLARABEL",
        *,
        warm_start: bool = True,
        verbose: bool = False,
        solver_options: Mapping[str, Any] | None = None,
        **parameter_values: Any,
    ) -> SolveReport:
        """Solve for the given ``C`` (n,), ``y`` (n,) and ``epsilon`` and add the bias.

        Parameters
        ----------
        solver : str, optional
            ``"CLARABEL"`` (default), ``"OSQP"`` (the problem is a QP), or ``"LOWRANK_IPM"``
            (:func:`lowrank_ipm`, helixopt's structured interior point for K = Z Zᵀ: fast for
            large n and small rank; needs every C_i > 0; ``solver_options`` go to it).
        warm_start, verbose
            As in :meth:`ConvexProblem.solve`.
        solver_options : Mapping, optional
            Override :data:`SVR_SOLVER_OPTIONS` (then the base defaults).
        **parameter_values
            ``C`` (per-sample bounds, ≥ 0), ``y`` (targets), ``epsilon`` (≥ 0) and, if ``Z`` is a
            Parameter, ``Z``.

        Returns
        -------
        SolveReport
            ``info`` holds ``bias`` (libsvm rule), ``bias_rule``, ``bias_interval``,
            ``n_free``, ``n_support``, ``bias_dual`` (the multiplier of the balance constraint
            or the primal b), the factor's ``rank``, ``trace_error``, ``max_diag_error``,
            ``jitter``, ``negative_mass`` and, for projection factors, ``weight_error_bound``.
        """
        if "Z" in parameter_values and self._Zp is None:
            raise ConfigError(f"{self.name}: Z is a constant of this problem, not a Parameter")
        if "C" in parameter_values:
            Cv = np.asarray(parameter_values["C"], dtype=float)
            if np.any(Cv < 0) or not np.all(np.isfinite(Cv)):
                raise ConfigError(f"{self.name}: C must be finite and >= 0 per sample")
        if "epsilon" in parameter_values and float(parameter_values["epsilon"]) < 0:
            raise ConfigError(f"{self.name}: epsilon must be >= 0")
        free_tol = _FREE_TOL
        if isinstance(solver, str) and solver.upper() == LOWRANK_IPM:
            self.set_parameters(**parameter_values)
            unset = [k for k, p in self._parameters.items() if p.value is None]
            if unset:
                raise ConfigError(f"{self.name}: parameters not set: {', '.join(unset)}")
            report = self._solve_ipm(dict(solver_options or {}))
            free_tol = _IPM_FREE_TOL
        else:
            options = dict(SVR_SOLVER_OPTIONS.get(str(solver).upper(), {}))
            options.update(solver_options or {})
            report = super().solve(
                solver,
                warm_start=warm_start,
                verbose=verbose,
                solver_options=options,
                **parameter_values,
            )
        info: dict[str, Any] = dict(self._factor.info())
        info.update(report.info)
        if report.status in ("optimal", "optimal_inaccurate"):
            extra = self._postprocess(report, free_tol)
            info.update(extra)
            if self._factor.projection:
                info["weight_error_bound"] = weight_error_bound(
                    self._primal_objective(float(report.objective or 0.0)),
                    self._parameters["C"].value,
                    self._factor.diag_error,
                )
        return replace(report, info=MappingProxyType(info))

    def _postprocess(self, report: SolveReport, free_tol: float) -> dict[str, Any]:
        raise NotImplementedError  # pragma: no cover

    def _current_Z(self) -> np.ndarray:
        return self._factor.Z if self._Zp is None else np.asarray(self._Zp.value)

    def _solve_ipm(self, options: dict[str, Any]) -> SolveReport:
        """Solve with :func:`lowrank_ipm` and report in this problem's variables and labels."""
        Z = self._current_Z()
        y = np.asarray(self._parameters["y"].value, dtype=float)
        C = np.asarray(self._parameters["C"].value, dtype=float)
        eps = float(self._parameters["epsilon"].value)
        t0 = time.perf_counter()
        out = lowrank_ipm(Z, y, C, eps, **options)
        total = time.perf_counter() - t0
        ok = out["status"] in ("optimal", "optimal_inaccurate")
        primal, duals, residuals, objective = (
            self._ipm_solution(out, Z, y, C, eps) if ok else ({}, {}, {}, None)
        )
        return SolveReport(
            problem=self.name,
            status=out["status"],
            objective=objective,
            solver=LOWRANK_IPM,
            compile_time=0.0,
            solve_time=total,
            setup_time=None,
            total_time=total,
            iterations=int(out["iterations"]),
            primal=MappingProxyType({k: _ro(v) for k, v in primal.items()}),
            duals=MappingProxyType({k: _ro(v) for k, v in duals.items()}),
            residuals=MappingProxyType(residuals),
            recompiled=False,
            message=""
            if ok
            else (
                f"LOWRANK_IPM stopped after {out['iterations']} iterations with primal "
                f"residual {out['primal_residual']:.2e}, dual residual "
                f"{out['dual_residual']:.2e}; try solver='CLARABEL'"
            ),
            info=MappingProxyType({"ipm_polished": bool(out.get("polished", False))}),
        )

    def _ipm_solution(self, out, Z, y, C, eps):  # pragma: no cover - overridden
        raise NotImplementedError

    def _primal_objective(self, objective: float) -> float:
        """The primal (eq. 20) optimum from this problem's optimum."""
        return objective


class WeightedSVRDual(_SVRProblem):
    """The weighted ε-SVR dual (eq. 21 with C_i = α(i)·C0, eq. 27) on a kernel factor.

    Variables ``alpha``, ``alpha_star`` (n,) and the epigraph scalar ``loss``; Parameters
    ``C`` (n, ≥ 0), ``y`` (n), ``epsilon`` (≥ 0) and, when small, ``Z`` (n, r). Constraints:
    ``alpha_lower`` α ≥ 0, ``alpha_upper`` α ≤ C, ``alpha_star_lower``, ``alpha_star_upper``,
    ``balance`` Σ(α − α*) = 0 and ``linear_terms`` ε Σ(α + α*) − yᵀ(α − α*) ≤ loss.
    The objective is ½‖Zᵀ(α − α*)‖² + loss.

    Parameters
    ----------
    factor : KernelFactor or numpy.ndarray
        ``K ≈ Z Zᵀ`` from :func:`kernel_factor` (or a raw (n, r) array).
    factor_parameter : bool or None, optional
        Enter ``Z`` as a Parameter (True), as a constant (False), or decide by size (None;
        Parameter when ``Z.size <= FACTOR_PARAMETER_LIMIT``).

    Examples
    --------
    >>> import numpy as np
    >>> X = np.linspace(-1, 1, 20)[:, None]; y = np.sin(3 * X[:, 0])
    >>> f = kernel_factor(Kernel("rbf", gamma=2.0), X)
    >>> rep = WeightedSVRDual(f).solve(C=np.ones(20), y=y, epsilon=0.1)
    >>> rep.status, rep.info["bias_rule"]
    ('optimal', 'free')
    """

    name = "weighted eps-SVR dual"

    def _primal_objective(self, objective: float) -> float:
        # strong duality: min(dual) = -min(primal)
        return -objective

    def __init__(self, factor: KernelFactor | np.ndarray, *, factor_parameter: bool | None = None):
        Z = factor.Z if isinstance(factor, KernelFactor) else np.asarray(factor, dtype=float)
        if Z.ndim != 2 or Z.shape[0] < 1:
            raise ConfigError("the factor Z must be a 2-D array (n_samples, rank)")
        n, r = Z.shape
        self._set_common(Z, factor if isinstance(factor, KernelFactor) else None, "given")
        a = cp.Variable(n, name="alpha")
        s = cp.Variable(n, name="alpha_star")
        loss = cp.Variable(name="loss")
        params, Zexpr = self._data_parameters(Z, factor_parameter)
        C, y, eps = params["C"], params["y"], params["epsilon"]
        beta = a - s
        quad = 0.5 * cp.sum_squares(Zexpr.T @ beta) if r else 0
        self._build(
            cp.Minimize(quad + loss),
            {
                "alpha_lower": a >= 0,
                "alpha_upper": a <= C,
                "alpha_star_lower": s >= 0,
                "alpha_star_upper": s <= C,
                "balance": cp.sum(beta) == 0,
                "linear_terms": eps * cp.sum(a + s) - y @ beta <= loss,
            },
            variables={"alpha": a, "alpha_star": s, "loss": loss},
            parameters=params,
        )

    def _ipm_solution(self, out, Z, y, C, eps):
        a, s = out["alpha"], out["alpha_star"]
        beta = a - s
        lin = eps * float(np.sum(a + s)) - float(y @ beta)
        zb = Z.T @ beta
        objective = 0.5 * float(zb @ zb) + lin
        residuals = {
            "alpha_lower": float(max(0.0, -a.min())),
            "alpha_upper": float(max(0.0, (a - C).max())),
            "alpha_star_lower": float(max(0.0, -s.min())),
            "alpha_star_upper": float(max(0.0, (s - C).max())),
            "balance": abs(float(beta.sum())),
            "linear_terms": 0.0,
        }
        duals = {"balance": np.array(out["b"])}
        return {"alpha": a, "alpha_star": s, "loss": np.array(lin)}, duals, residuals, objective

    def _postprocess(self, report: SolveReport, free_tol: float) -> dict[str, Any]:
        a = np.asarray(report.primal["alpha"])
        s = np.asarray(report.primal["alpha_star"])
        Z = self._current_Z()
        beta = a - s
        w = Z.T @ beta
        f0 = Z @ w
        C = self._parameters["C"].value
        y = self._parameters["y"].value
        eps = float(self._parameters["epsilon"].value)
        b, binfo = svr_bias(y - f0, a, s, C, eps, free_tol=free_tol)
        out: dict[str, Any] = {"bias": b, **binfo, "beta": beta, "w": w}
        out["primal_objective"] = self._primal_objective(float(report.objective or 0.0))
        if "balance" in report.duals:  # pragma: no branch
            # cvxpy's multiplier of sum(beta) == 0 is the bias b (Lagrangian stationarity)
            out["bias_dual"] = float(np.asarray(report.duals["balance"]).reshape(-1)[0])
        return out


class WeightedSVRPrimal(_SVRProblem):
    """The weighted ε-SVR primal (eq. 20 with C_i = α(i)·C0) in an explicit feature space.

    Variables ``w`` (r), ``b``, ``xi``, ``xi_star`` (n) and the epigraph scalar ``loss``;
    Parameters ``C`` (n, ≥ 0), ``y`` (n), ``epsilon`` (≥ 0) and, when small, ``Z`` (n, r).
    Constraints: ``upper_tube`` y − Zw − b ≤ ε + ξ (multiplier α), ``lower_tube``
    Zw + b − y ≤ ε + ξ* (multiplier α*), ``xi_nonneg``, ``xi_star_nonneg`` and ``loss_terms``
    Cᵀ(ξ + ξ*) ≤ loss. The objective is ½‖w‖² + loss.

    Parameters
    ----------
    features : KernelFactor or numpy.ndarray
        ``Z`` from :func:`feature_map` (or a raw (n, r) array).
    factor_parameter : bool or None, optional
        As in :class:`WeightedSVRDual`.
    """

    name = "weighted eps-SVR primal"

    def __init__(
        self, features: KernelFactor | np.ndarray, *, factor_parameter: bool | None = None
    ):
        Z = features.Z if isinstance(features, KernelFactor) else np.asarray(features, dtype=float)
        if Z.ndim != 2 or Z.shape[0] < 1 or Z.shape[1] < 1:
            raise ConfigError("the feature matrix Z must be a 2-D array (n_samples, n_features)")
        n, r = Z.shape
        self._set_common(Z, features if isinstance(features, KernelFactor) else None, "given")
        w = cp.Variable(r, name="w")
        b = cp.Variable(name="b")
        xi = cp.Variable(n, name="xi")
        xs = cp.Variable(n, name="xi_star")
        loss = cp.Variable(name="loss")
        params, Zexpr = self._data_parameters(Z, factor_parameter)
        C, y, eps = params["C"], params["y"], params["epsilon"]
        f = Zexpr @ w + b
        self._build(
            cp.Minimize(0.5 * cp.sum_squares(w) + loss),
            {
                "upper_tube": y - f <= eps + xi,
                "lower_tube": f - y <= eps + xs,
                "xi_nonneg": xi >= 0,
                "xi_star_nonneg": xs >= 0,
                "loss_terms": C @ (xi + xs) <= loss,
            },
            variables={"w": w, "b": b, "xi": xi, "xi_star": xs, "loss": loss},
            parameters=params,
        )

    def _ipm_solution(self, out, Z, y, C, eps):
        w, b, xi, xs = out["w"], out["b"], out["xi"], out["xi_star"]
        f = Z @ w + b
        loss = float(C @ (xi + xs))
        residuals = {
            "upper_tube": float(max(0.0, (y - f - eps - xi).max())),
            "lower_tube": float(max(0.0, (f - y - eps - xs).max())),
            "xi_nonneg": float(max(0.0, -xi.min())),
            "xi_star_nonneg": float(max(0.0, -xs.min())),
            "loss_terms": 0.0,
        }
        duals = {
            "upper_tube": out["alpha"],
            "lower_tube": out["alpha_star"],
            "xi_nonneg": out["nu"],
            "xi_star_nonneg": out["nu_star"],
            "loss_terms": np.array(1.0),
        }
        primal = {"w": w, "b": np.array(b), "xi": xi, "xi_star": xs, "loss": np.array(loss)}
        return primal, duals, residuals, out["objective"]

    def _postprocess(self, report: SolveReport, free_tol: float) -> dict[str, Any]:
        w = np.asarray(report.primal["w"])
        a = np.asarray(report.duals.get("upper_tube", np.zeros(0)))
        s = np.asarray(report.duals.get("lower_tube", np.zeros(0)))
        Z = self._current_Z()
        C = self._parameters["C"].value
        y = self._parameters["y"].value
        eps = float(self._parameters["epsilon"].value)
        if a.size != len(y) or s.size != len(y):  # pragma: no cover - solver gave no duals
            return {"bias": float(report.primal["b"]), "bias_rule": "primal", "w": w}
        b, binfo = svr_bias(y - Z @ w, a, s, C, eps, free_tol=free_tol)
        return {"bias": b, **binfo, "beta": a - s, "w": w, "bias_dual": float(report.primal["b"])}
