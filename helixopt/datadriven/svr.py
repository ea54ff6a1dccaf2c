"""A scikit-learn compatible weighted ε-SVR on helixopt's explicit cvxpy problems.

:class:`WeightedSVR` solves the problems of :mod:`helixopt.convex.svr` and behaves as
``sklearn.svm.SVR`` does with ``fit(X, y, sample_weight=w)`` (per-sample ``C_i = w_i·C``,
eq. 27; samples of weight 0 dropped; ``gamma="scale"`` computed on all of X), with multi-output
targets fitted as one model per output (eq. 18 maps a 2-D motion direction to a 2-D field
direction). The inverse map built on it is :mod:`helixopt.datadriven.inverse_model`, the TS→HS
transfer weights :mod:`helixopt.datadriven.transfer`.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from numbers import Integral, Real
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.utils.validation import check_is_fitted, validate_data

from helixopt.convex.svr import FACTOR_PARAMETER_LIMIT, WeightedSVRDual, WeightedSVRPrimal
from helixopt.core.exceptions import ConfigError
from helixopt.solvers.kernels import (
    FACTOR_METHODS,
    KERNELS,
    Kernel,
    KernelFactor,
    feature_map,
    kernel_factor,
    resolve_gamma,
)
from helixopt.solvers.lowrank_ipm import LOWRANK_IPM

__all__ = ["AUTO_EXACT_MAX_N", "AUTO_EIGH_MAX_N", "WeightedSVR"]

#: ``solver="auto"``: largest number of weighted samples solved by cvxpy + Clarabel (above it,
#: the structured interior point, which is faster from a few thousand samples on).
AUTO_EXACT_MAX_N = 1000
#: Largest n for which the indefinite sigmoid kernel is factored by a dense eigendecomposition
#: (n × n); above it, a Nyström factor (memory n·r).
AUTO_EIGH_MAX_N = 3000

_APPROXIMATIONS = ("auto", *FACTOR_METHODS, "rff")
#: Dual coefficients smaller than this fraction of max C_i are not kept as support vectors.
_SV_TOL = 1e-9
#: Built problems kept per thread for reuse (:func:`_problem_for`), least recently used first out.
PROBLEM_CACHE_SIZE = 16
_LOCAL = threading.local()


class WeightedSVR(RegressorMixin, BaseEstimator):
    """Weighted ε-support-vector regression built on explicit cvxpy problems.

    Parameters
    ----------
    kernel : {"rbf", "sigmoid", "linear", "poly"}, default="rbf"
        Kernel, with scikit-learn's definitions. The sigmoid kernel matrix is indefinite on
        most data: helixopt clips its negative eigenvalues (convex problem of the nearest PSD
        kernel) and warns with :class:`~helixopt.solvers.kernels.IndefiniteKernelWarning`,
        giving the clipped mass; libsvm instead solves the non-convex problem of the
        indefinite matrix, so the two differ.
    C : float, default=1.0
        Regularisation C0 (> 0); sample ``i`` gets ``C_i = sample_weight_i · C`` (eq. 27).
    epsilon : float, default=0.1
        Tube half-width (≥ 0), in the units of y.
    gamma : {"scale", "auto"} or float, default="scale"
        Kernel coefficient; "scale" = 1/(n_features·X.var()) over all training rows.
    degree : int, default=3
        Degree of the poly kernel.
    coef0 : float, default=0.0
        Independent term of the poly and sigmoid kernels.
    formulation : {"dual", "primal"}, default="dual"
        ``"dual"``: :class:`~helixopt.convex.svr.WeightedSVRDual` on a kernel factor;
        ``"primal"``: :class:`~helixopt.convex.svr.WeightedSVRPrimal` in an explicit feature
        space (linear: x; poly: exact monomials, coef0 ≥ 0; rbf: landmark or random Fourier
        features; sigmoid: Nyström features).
    rank : int or None, default=None
        Largest rank of the kernel factor / number of features. ``None``: exact to rounding
        (pivoted Cholesky run to a residual trace ≤ ``tol``·trace K; for the sigmoid kernel a
        dense eigendecomposition with negative eigenvalues clipped).
    solver : str, default="auto"
        ``"auto"``: the exact cvxpy problem on Clarabel for n ≤ :data:`AUTO_EXACT_MAX_N`
        (weighted samples), else the same problem solved by helixopt's structured interior
        point ``"LOWRANK_IPM"`` (:func:`helixopt.solvers.lowrank_ipm.lowrank_ipm`) on the
        pivoted-Cholesky factor run to the ``tol`` trace error (exact to rounding for smooth
        kernels; memory n·r, cost O(n r²) per iteration). ``fit_info_["weight_error_bound"]``
        is the certified bound on ‖w − w̃‖ from the trace error; it is loose (6.8 on the
        hard data of ``benchmarks/svr.py``, where predictions are within 9e-5 of libsvm at
        tol = 1e-6), so the rank is set by the trace tolerance. If the interior point does not
        reach its tolerances the fit falls back to Clarabel; ``fit_info_`` records the path
        (``path``, ``path_reason``, ``fallback``). Any cvxpy solver name (``"CLARABEL"``,
        ``"OSQP"``: less accurate) or ``"LOWRANK_IPM"`` forces that path.
    approximation : str, default="auto"
        ``"auto"`` or one of ``"cholesky"``, ``"eigh"``, ``"pivoted_cholesky"``,
        ``"nystrom"``, ``"rff"`` (primal only).
    tol : float, default=1e-12
        Relative trace tolerance of the factor.
    random_state : int, default=0
        Seed for Nyström landmarks and random Fourier features.

    Attributes
    ----------
    support_vectors_ : ndarray of shape (m, n_features)
        Points of the kernel expansion (support vectors, or landmarks of a low-rank factor).
    dual_coef_ : ndarray of shape (n_outputs, m)
        Expansion coefficients: ``prediction = K(X, support_vectors_) @ dual_coef_.T + intercept_``.
    intercept_ : ndarray of shape (n_outputs,)
        Bias per output (libsvm's KKT rule).
    rff_omega_, rff_phase_, coef_ : ndarray or None
        Random Fourier features and their weights (``approximation="rff"`` only).
    gamma_ : float
        Kernel coefficient used.
    approximation_error_ : float
        Trace error Σ(K_ii − ‖z_i‖²) of the factor on the training set (0 when exact).
    rank_ : int
        Rank of the factor or number of features.
    fit_info_ : list of dict
        Per output: status, solver, ``path`` ("cvxpy" or "lowrank_ipm"), ``path_reason``,
        ``fallback`` (None, or why the interior point was replaced by Clarabel), objective,
        times, iterations, recompiled, bias rule, n_support, trace_error,
        weight_error_bound, ... (plain floats/ints/str).
    n_features_in_ : int
        Number of features seen in fit.
    """

    def __init__(
        self,
        kernel: str = "rbf",
        C: float = 1.0,
        epsilon: float = 0.1,
        gamma: str | float = "scale",
        degree: int = 3,
        coef0: float = 0.0,
        formulation: str = "dual",
        rank: int | None = None,
        solver: str = "auto",
        approximation: str = "auto",
        tol: float = 1e-12,
        random_state: int = 0,
    ) -> None:
        self.kernel = kernel
        self.C = C
        self.epsilon = epsilon
        self.gamma = gamma
        self.degree = degree
        self.coef0 = coef0
        self.formulation = formulation
        self.rank = rank
        self.solver = solver
        self.approximation = approximation
        self.tol = tol
        self.random_state = random_state

    # -- validation ---------------------------------------------------------------------------
    def _check_params(self) -> None:
        if self.kernel not in KERNELS:
            raise ConfigError(f"kernel must be one of {KERNELS}, got {self.kernel!r}")
        if not isinstance(self.C, Real) or not np.isfinite(self.C) or self.C <= 0:
            raise ConfigError(f"C must be a finite number > 0, got {self.C!r}")
        if not isinstance(self.epsilon, Real) or not np.isfinite(self.epsilon) or self.epsilon < 0:
            raise ConfigError(f"epsilon must be a finite number >= 0, got {self.epsilon!r}")
        if self.formulation not in ("dual", "primal"):
            raise ConfigError(f"formulation must be 'dual' or 'primal', got {self.formulation!r}")
        if self.rank is not None and (not isinstance(self.rank, Integral) or self.rank < 1):
            raise ConfigError(f"rank must be a positive integer or None, got {self.rank!r}")
        if not isinstance(self.degree, Integral) or self.degree < 1:
            raise ConfigError(f"degree must be an integer >= 1, got {self.degree!r}")
        if not isinstance(self.coef0, Real) or not np.isfinite(self.coef0):
            raise ConfigError(f"coef0 must be a finite number, got {self.coef0!r}")
        if self.approximation not in _APPROXIMATIONS:
            raise ConfigError(
                f"approximation must be one of {_APPROXIMATIONS}, got {self.approximation!r}"
            )
        if self.approximation == "rff" and self.formulation != "primal":
            raise ConfigError("approximation='rff' is a feature map: use formulation='primal'")
        if not isinstance(self.tol, Real) or not (0 < self.tol < 1):
            raise ConfigError(f"tol must be in (0, 1), got {self.tol!r}")
        if not isinstance(self.solver, str):
            raise ConfigError(f"solver must be a solver name, got {self.solver!r}")

    @staticmethod
    def _check_weights(sample_weight: Any, n: int) -> np.ndarray:
        if sample_weight is None:
            return np.ones(n)
        try:
            w = np.asarray(sample_weight, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"sample_weight must be numeric: {exc}") from exc
        if w.ndim == 0:
            w = np.full(n, float(w))
        if w.ndim != 1 or w.shape[0] != n:
            raise ConfigError(
                f"sample_weight has shape {w.shape} but X has {n} samples; pass one "
                "non-negative weight per sample"
            )
        if not np.all(np.isfinite(w)):
            raise ConfigError("sample_weight contains NaN or inf; pass finite weights")
        if np.any(w < 0):
            raise ConfigError(
                f"sample_weight has {int(np.sum(w < 0))} negative entries; weights must be >= 0 "
                "(use 0 to drop a sample)"
            )
        if not np.any(w > 0):
            raise ConfigError(
                "every sample weight is zero: nothing to fit; give some samples weight > 0"
            )
        return w

    # -- fitting ------------------------------------------------------------------------------
    def fit(self, X: Any, y: Any, sample_weight: Any = None) -> WeightedSVR:
        """Fit one weighted ε-SVR per output.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Training inputs.
        y : array-like of shape (n_samples,) or (n_samples, n_outputs)
            Targets.
        sample_weight : array-like of shape (n_samples,), optional
            Non-negative weights α(i); C_i = α(i)·C. Samples of weight 0 are dropped.

        Returns
        -------
        WeightedSVR
            ``self``.

        Raises
        ------
        ConfigError
            NaN/inf in X, y or the weights, negative or all-zero weights, mismatched lengths,
            C ≤ 0, ε < 0 or another bad hyper-parameter.
        InfeasibleError, SolverError, InaccurateSolutionError
            The solver failed.
        """
        self._check_params()
        try:
            X, y = validate_data(self, X, y, multi_output=True, y_numeric=True, dtype=np.float64)
        except ValueError as exc:
            if isinstance(exc, ConfigError):
                raise
            raise ConfigError(str(exc)) from exc
        w = self._check_weights(sample_weight, X.shape[0])
        Y = y.reshape(-1, 1) if y.ndim == 1 else y
        self._y_1d = y.ndim == 1
        self.gamma_ = resolve_gamma(self.gamma, X)
        keep = w > 0
        Xk, Yk, Ck = X[keep], Y[keep], w[keep] * float(self.C)
        kern = Kernel(self.kernel, self.gamma_, int(self.degree), float(self.coef0))
        factor = self._factor(kern, Xk)
        eps = float(self.epsilon)
        n_out = Yk.shape[1]
        problem = _problem_for(self.formulation, factor)
        solver, reason = self._path(len(Xk), factor)
        betas, ws, bs, infos = [], [], [], []
        solved: set[str] = set()
        for j in range(n_out):
            rep, fallback = _solve(problem, solver, solved, C=Ck, y=Yk[:, j], epsilon=eps)
            info = rep.info
            betas.append(np.asarray(info["beta"]))
            ws.append(np.asarray(info["w"]))
            bs.append(float(info["bias"]))
            infos.append(
                {
                    "status": rep.status,
                    "solver": rep.solver,
                    "objective": float(rep.objective or 0.0),
                    "total_time": float(rep.total_time),
                    "solve_time": None if rep.solve_time is None else float(rep.solve_time),
                    "compile_time": float(rep.compile_time),
                    "iterations": rep.iterations,
                    "recompiled": bool(rep.recompiled),
                    "max_residual": float(rep.max_residual),
                    "path": "lowrank_ipm" if solver == LOWRANK_IPM else "cvxpy",
                    "path_reason": reason,
                    "fallback": fallback,
                    **{
                        k: (tuple(float(t) for t in v) if isinstance(v, tuple) else v)
                        for k, v in info.items()
                        if k not in ("beta", "w")
                    },
                }
            )
        self.intercept_ = np.asarray(bs, dtype=float)
        self.rank_ = int(factor.rank)
        self.approximation_error_ = float(factor.trace_error)
        self.fit_info_ = infos
        self.rff_omega_ = None
        self.rff_phase_ = None
        self.coef_ = None
        fmap = factor.feature_map
        if factor.exact or (fmap is not None and fmap.kind in ("linear", "poly")):
            B = np.vstack(betas)  # (k, n_kept)
            cmax = float(Ck.max())
            sv = np.any(np.abs(B) > _SV_TOL * cmax, axis=0)
            if not np.any(sv):
                sv[:1] = True
            self.support_ = np.flatnonzero(keep)[sv]
            self.support_vectors_ = Xk[sv].copy()
            self.dual_coef_ = B[:, sv].copy()
        elif fmap is not None and fmap.kind == "rff":
            self.support_ = np.zeros(0, dtype=int)
            self.support_vectors_ = np.zeros((0, X.shape[1]))
            self.dual_coef_ = np.zeros((n_out, 0))
            self.rff_omega_ = np.array(fmap.arrays["omega"])
            self.rff_phase_ = np.array(fmap.arrays["phase"])
            self.coef_ = np.vstack(ws)
        else:
            assert fmap is not None
            P = np.asarray(fmap.arrays["projection"])
            self.support_ = np.zeros(0, dtype=int)
            self.support_vectors_ = np.array(fmap.arrays["landmarks"])
            self.dual_coef_ = np.vstack([P @ wj for wj in ws])
        return self

    def _path(self, n: int, factor: KernelFactor) -> tuple[str, str]:
        """The solver to use and why (``solver="auto"`` decides by n)."""
        if self.solver != "auto":
            return self.solver, f"solver={self.solver!r} was asked for"
        desc = f"{factor.method} factor of rank {factor.rank}, trace error {factor.trace_error:.2e}"
        if n <= AUTO_EXACT_MAX_N:
            return "CLARABEL", f"n = {n} <= {AUTO_EXACT_MAX_N}: exact cvxpy problem ({desc})"
        return LOWRANK_IPM, (
            f"n = {n} > {AUTO_EXACT_MAX_N}: the same problem by the structured interior "
            f"point ({desc})"
        )

    def _factor(self, kern: Kernel, X: np.ndarray) -> KernelFactor:
        approx, rank, tol, seed = self.approximation, self.rank, float(self.tol), self.random_state
        if self.formulation == "dual":
            if approx == "auto":
                if kern.psd:
                    approx = "pivoted_cholesky"
                elif rank is None and len(X) <= AUTO_EIGH_MAX_N:
                    approx = "eigh"
                else:
                    approx = "nystrom"
            return kernel_factor(kern, X, method=approx, rank=rank, tol=tol, seed=seed)
        # primal: explicit features
        if approx == "auto":
            if kern.name == "linear":
                approx = "linear"
            elif kern.name == "poly":
                approx = "poly"
            elif kern.name == "rbf":
                approx = "pivoted_cholesky"
            else:
                approx = "nystrom"
        if approx in ("cholesky", "eigh"):
            raise ConfigError(
                f"approximation={approx!r} is a dense factor of the dual; the primal needs a "
                "feature map ('pivoted_cholesky', 'nystrom', 'rff', or 'auto')"
            )
        return feature_map(approx, kern, X, rank=rank, tol=tol, seed=seed)

    # -- prediction ---------------------------------------------------------------------------
    def predict(self, X: Any) -> np.ndarray:
        """Predict with the fitted model(s).

        Parameters
        ----------
        X : array-like of shape (n, n_features)
            Inputs.

        Returns
        -------
        numpy.ndarray
            Shape (n,) for a 1-D training target, else (n, n_outputs).
        """
        check_is_fitted(self, "intercept_")
        try:
            X = validate_data(self, X, reset=False, dtype=np.float64)
        except ValueError as exc:
            if isinstance(exc, ConfigError):
                raise
            raise ConfigError(str(exc)) from exc
        if self.rff_omega_ is not None:
            phase, coef = self.rff_phase_, self.coef_
            assert phase is not None and coef is not None  # fit sets the three together
            r = phase.size
            Z = math.sqrt(2.0 / r) * np.cos(X @ self.rff_omega_ + phase[None, :])
            out = Z @ coef.T + self.intercept_[None, :]
        else:
            kern = Kernel(self.kernel, self.gamma_, int(self.degree), float(self.coef0))
            out = kern.expansion(X, self.support_vectors_, self.dual_coef_, self.intercept_)
        return out[:, 0] if self._y_1d else out

    def __sklearn_tags__(self) -> Any:  # noqa: D105
        tags = super().__sklearn_tags__()
        tags.target_tags.multi_output = True
        tags.target_tags.single_output = True
        return tags


def _problem_for(formulation: str, factor: KernelFactor) -> WeightedSVRDual | WeightedSVRPrimal:
    """The problem of ``formulation`` on ``factor``: a built one of the same shape, reused.

    A grid search fits one SVR per grid point and fold, on factors of a few shapes. Building
    the cvxpy problem (its DPP canonicalisation) costs several times its solve, so the
    problems built in this thread are kept by ``(formulation, Z.shape)`` (at most
    :data:`PROBLEM_CACHE_SIZE`) and given the new factor, ``C``, ``y`` and ``ε`` as parameter
    values. Its first solve in a fit is cold (:func:`_solve`): a reused problem hands the solver
    the same data as a new one, so the fit is the same bit for bit (a test checks it). A factor
    too large to be a Parameter (``FACTOR_PARAMETER_LIMIT``) gets a new problem.
    """
    cls = WeightedSVRDual if formulation == "dual" else WeightedSVRPrimal
    if factor.Z.size > FACTOR_PARAMETER_LIMIT:
        return cls(factor)
    cache: OrderedDict[tuple[str, tuple[int, ...]], Any] | None = getattr(_LOCAL, "problems", None)
    if cache is None:
        cache = _LOCAL.problems = OrderedDict()
    key = (formulation, tuple(factor.Z.shape))
    problem = cache.get(key)
    if problem is None:
        problem = cache[key] = cls(factor)
        while len(cache) > PROBLEM_CACHE_SIZE:
            cache.popitem(last=False)
    else:
        problem.set_factor(factor)
        cache.move_to_end(key)
    return problem


def _solve(problem: Any, solver: str, solved: set[str], **values: Any) -> tuple[Any, str | None]:
    """Solve; a failed interior point falls back to Clarabel (recorded), else raise.

    ``solved`` holds the solvers this fit has already called on ``problem`` (updated here). A
    solver is warm-started (cvxpy hands it the new data in place) only after this fit's own
    call of it: the first output of a fit is solved cold, so that a problem reused from
    :func:`_problem_for` gives what a new one gives, bit for bit, and a fit never starts from
    another fit's solver.

    Above :data:`AUTO_EXACT_MAX_N` samples an ``optimal_inaccurate`` interior point (primal,
    dual and complementarity residuals all < 1e-6) is kept, with a note: there cvxpy +
    Clarabel would take minutes.
    """
    rep = problem.solve(solver, warm_start=solver.upper() in solved, **values)
    solved.add(solver.upper())
    fallback = None
    n = len(values["y"])
    if solver == LOWRANK_IPM and rep.status == "optimal_inaccurate" and n > AUTO_EXACT_MAX_N:
        note = f"kept LOWRANK_IPM optimal_inaccurate (residuals < 1e-6, {rep.iterations} its)"
        return rep, note
    if solver == LOWRANK_IPM and rep.status != "optimal":
        fallback = f"LOWRANK_IPM ended {rep.status!r} ({rep.message}); solved by CLARABEL"
        rep = problem.solve("CLARABEL", warm_start="CLARABEL" in solved, **values)
        solved.add("CLARABEL")
    rep.raise_for_status()
    return rep, fallback
