"""Weighted ε-support-vector regression as explicit cvxpy problems (paper eqs. 19-22, 26-27).

Two formulations of the same problem, each a :class:`~helixopt.convex.base.ConvexProblem`:

* :class:`WeightedSVRPrimal` -- eq. 20 in an explicit feature space ``z(x)`` (linear, exact
  polynomial monomials, Nyström / pivoted-Cholesky landmarks, or random Fourier features)::

      min_{w, b, ξ, ξ*}  ½‖w‖² + Σ_i C_i (ξ_i + ξ_i*)
      s.t.  y_i − z_iᵀw − b ≤ ε + ξ_i,   z_iᵀw + b − y_i ≤ ε + ξ_i*,   ξ, ξ* ≥ 0.

* :class:`WeightedSVRDual` -- eq. 21 with per-sample bounds ``C_i = α(i)·C0`` (eq. 27)::

      min_{α, α*}  ½‖Zᵀ(α − α*)‖² + ε Σ(α + α*) − yᵀ(α − α*)
      s.t.  0 ≤ α_i, α_i* ≤ C_i,   Σ(α − α*) = 0,

  where ``K ≈ Z Zᵀ`` is a factor of the kernel matrix
  (:func:`helixopt.solvers.kernels.kernel_factor`): a dense Cholesky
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
``solver="LOWRANK_IPM"``, by :func:`helixopt.solvers.lowrank_ipm.lowrank_ipm`: a Mehrotra
interior point written for this structure, which reduces each Newton step to one (r+1)×(r+1)
dense system and so scales as O(n r²) per iteration with BLAS, and returns the same
SolveReport (labels, duals, residuals).

The bias follows libsvm: the mean of ``y_i − f₀(x_i) ∓ ε`` over free support vectors
(``0 < α_i < C_i``); when none is free, the midpoint of the interval of biases allowed by the KKT
conditions.

Units: the SVR is unit-agnostic; helixopt feeds it angles in rad or direction cosines.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import replace
from types import MappingProxyType
from typing import Any

import cvxpy as cp
import numpy as np

from helixopt.convex.base import ConvexProblem, SolveReport
from helixopt.core.exceptions import ConfigError
from helixopt.solvers.kernels import KernelFactor
from helixopt.solvers.lowrank_ipm import LOWRANK_IPM, lowrank_ipm

__all__ = [
    "FACTOR_PARAMETER_LIMIT",
    "SVR_SOLVER_OPTIONS",
    "svr_bias",
    "weight_error_bound",
    "WeightedSVRDual",
    "WeightedSVRPrimal",
]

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
#: The IPM stops at an average complementarity ~1e-9·max C, where multipliers of inactive
#: constraints are ~μ/slack; this threshold keeps them out of the free set (a misclassified
#: point moves the bias by less than its slack, < μ/(1e-4·C)).
_IPM_FREE_TOL = 1e-4
#: An IPM solution in a problem's terms: primal values and duals by name, the residual of
#: each constraint, the objective.
_IpmSolution = tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, float], float | None]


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

    def solve(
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
                    self._value("C"),
                    self._factor.diag_error,
                )
        return replace(report, info=MappingProxyType(info))

    def _postprocess(self, report: SolveReport, free_tol: float) -> dict[str, Any]:
        raise NotImplementedError  # pragma: no cover

    def _value(self, name: str) -> np.ndarray:
        """The value of parameter ``name`` (set: a solve refuses unset parameters first)."""
        value = self._parameters[name].value
        assert value is not None, f"{self.name}: parameter {name} read before it was set"
        return value

    def _current_Z(self) -> np.ndarray:
        return self._factor.Z if self._Zp is None else np.asarray(self._Zp.value)

    def _solve_ipm(self, options: dict[str, Any]) -> SolveReport:
        """Solve with :func:`lowrank_ipm` and report in this problem's variables and labels."""
        Z = self._current_Z()
        y = np.asarray(self._value("y"), dtype=float)
        C = np.asarray(self._value("C"), dtype=float)
        eps = float(self._value("epsilon"))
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

    def _ipm_solution(
        self, out: Mapping[str, Any], Z: np.ndarray, y: np.ndarray, C: np.ndarray, eps: float
    ) -> _IpmSolution:  # pragma: no cover - overridden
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
        ``K ≈ Z Zᵀ`` from :func:`~helixopt.solvers.kernels.kernel_factor` (or a raw (n, r) array).
    factor_parameter : bool or None, optional
        Enter ``Z`` as a Parameter (True), as a constant (False), or decide by size (None;
        Parameter when ``Z.size <= FACTOR_PARAMETER_LIMIT``).

    Examples
    --------
    >>> import numpy as np
    >>> X = np.linspace(-1, 1, 20)[:, None]; y = np.sin(3 * X[:, 0])
    >>> from helixopt.solvers.kernels import Kernel, kernel_factor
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

    def _ipm_solution(
        self, out: Mapping[str, Any], Z: np.ndarray, y: np.ndarray, C: np.ndarray, eps: float
    ) -> _IpmSolution:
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
        C = self._value("C")
        y = self._value("y")
        eps = float(self._value("epsilon"))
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
        ``Z`` from :func:`~helixopt.solvers.kernels.feature_map` (or a raw (n, r) array).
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

    def _ipm_solution(
        self, out: Mapping[str, Any], Z: np.ndarray, y: np.ndarray, C: np.ndarray, eps: float
    ) -> _IpmSolution:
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
        C = self._value("C")
        y = self._value("y")
        eps = float(self._value("epsilon"))
        if a.size != len(y) or s.size != len(y):  # pragma: no cover - solver gave no duals
            return {"bias": float(report.primal["b"]), "bias_rule": "primal", "w": w}
        b, binfo = svr_bias(y - Z @ w, a, s, C, eps, free_tol=free_tol)
        return {"bias": b, **binfo, "beta": a - s, "w": w, "bias_dual": float(report.primal["b"])}
