"""A scikit-learn compatible weighted ε-SVR, the direction inverse map and TS→HS transfer weights.

:class:`WeightedSVR` solves the explicit cvxpy problems of :mod:`helixopt.convex.svr` and
behaves as ``sklearn.svm.SVR`` does with ``fit(X, y, sample_weight=w)`` (per-sample
``C_i = w_i·C``, eq. 27; samples of weight 0 dropped; ``gamma="scale"`` computed on all of X),
with multi-output targets fitted as one model per output (eq. 18 maps a 2-D motion direction to
a 2-D field direction). :class:`DirectionInverseMap` regresses the command direction on the
motion direction through (cos, sin) pairs and returns angles with ``atan2``, so the (−π, π]
wrap causes no jump. :func:`transfer_weights` builds the weighted TS+HS data set of eqs. 26-27
and Fig. 6.

Angles are in rad.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.utils.validation import check_is_fitted, validate_data

from helixopt.convex.svr import (
    FACTOR_METHODS,
    KERNELS,
    Kernel,
    KernelFactor,
    WeightedSVRDual,
    WeightedSVRPrimal,
    feature_map,
    kernel_factor,
    resolve_gamma,
)
from helixopt.core.exceptions import ConfigError

__all__ = [
    "WeightedSVR",
    "DirectionInverseMap",
    "TransferSet",
    "transfer_weights",
    "transfer_alpha",
    "wrap_angle",
    "TRANSFER_RATIOS",
]

#: The TS:HS weight ratios of the paper's Fig. 14 (a)-(d).
TRANSFER_RATIOS: tuple[tuple[int, int], ...] = ((1, 1), (4, 6), (3, 7), (1, 9))

_APPROXIMATIONS = ("auto", *FACTOR_METHODS, "rff")
#: Dual coefficients smaller than this fraction of max C_i are not kept as support vectors.
_SV_TOL = 1e-9


def wrap_angle(a: Any) -> np.ndarray:
    """Wrap angles to (−π, π] (rad)."""
    a = np.asarray(a, dtype=float)
    w = np.mod(a + np.pi, 2 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)


class WeightedSVR(RegressorMixin, BaseEstimator):
    """Weighted ε-support-vector regression built on explicit cvxpy problems.

    Parameters
    ----------
    kernel : {"rbf", "sigmoid", "linear", "poly"}, default="rbf"
        Kernel, with scikit-learn's definitions.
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
    solver : str, default="CLARABEL"
        cvxpy solver; ``"OSQP"`` also works (the problems are QPs), less accurately;
        ``"LOWRANK_IPM"`` solves the same problem with helixopt's structured interior point
        (:func:`helixopt.convex.svr.lowrank_ipm`), the fast path for large n with a
        low-rank factor (``rank=60`` at n = 20000: ≈5× faster than libsvm, see
        ``benchmarks/svr.py``).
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
        Expansion coefficients: prediction = K(X, support_vectors_) @ dual_coef_.T + intercept_.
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
        Per output: status, solver, objective, times, iterations, recompiled, bias rule,
        n_support, trace_error, weight_error_bound, ... (plain floats/ints/str).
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
        solver: str = "CLARABEL",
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
        if self.formulation == "dual":
            problem: WeightedSVRDual | WeightedSVRPrimal = WeightedSVRDual(factor)
        else:
            problem = WeightedSVRPrimal(factor)
        betas, ws, bs, infos = [], [], [], []
        for j in range(n_out):
            rep = problem.solve(self.solver, C=Ck, y=Yk[:, j], epsilon=eps)
            rep.raise_for_status()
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

    def _factor(self, kern: Kernel, X: np.ndarray) -> KernelFactor:
        approx, rank, tol, seed = self.approximation, self.rank, float(self.tol), self.random_state
        if self.formulation == "dual":
            if approx == "auto":
                if kern.psd:
                    approx = "pivoted_cholesky"
                else:
                    approx = "eigh" if rank is None else "nystrom"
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
            r = self.rff_phase_.size
            Z = math.sqrt(2.0 / r) * np.cos(X @ self.rff_omega_ + self.rff_phase_[None, :])
            out = Z @ self.coef_.T + self.intercept_[None, :]
        else:
            kern = Kernel(self.kernel, self.gamma_, int(self.degree), float(self.coef0))
            out = kern(X, self.support_vectors_) @ self.dual_coef_.T + self.intercept_[None, :]
        return out[:, 0] if self._y_1d else out

    def __sklearn_tags__(self):  # noqa: D105
        tags = super().__sklearn_tags__()
        tags.target_tags.multi_output = True
        tags.target_tags.single_output = True
        return tags


# ---------------------------------------------------------------------------------------------
# direction inverse map
# ---------------------------------------------------------------------------------------------
class DirectionInverseMap:
    """Inverse motion model θ_motion → θ_command (eq. 18) through direction cosines.

    Fits a two-output :class:`WeightedSVR` from (cos θ_m, sin θ_m) to (cos θ_c, sin θ_c) and
    returns ``atan2`` of the prediction, so the (−π, π] wrap causes no jump.

    Parameters
    ----------
    **svr_params
        Hyper-parameters of :class:`WeightedSVR` (kernel, C, epsilon, gamma, ...).

    Raises
    ------
    ConfigError
        On an unknown hyper-parameter name.
    """

    def __init__(self, **svr_params: Any) -> None:
        known = set(WeightedSVR().get_params())
        unknown = set(svr_params) - known
        if unknown:
            raise ConfigError(
                f"unknown WeightedSVR parameter(s) {sorted(unknown)}; known: {sorted(known)}"
            )
        self.svr_params = dict(svr_params)

    @staticmethod
    def _angles(a: Any, name: str) -> np.ndarray:
        a = np.asarray(a, dtype=float)
        if a.ndim == 2 and a.shape[1] == 1:
            a = a[:, 0]
        if a.ndim != 1 or a.size == 0:
            raise ConfigError(f"{name} must be a non-empty 1-D array of angles in rad")
        if not np.all(np.isfinite(a)):
            raise ConfigError(f"{name} contains NaN or inf")
        return a

    @staticmethod
    def features(angle: Any) -> np.ndarray:
        """(cos, sin) of angles, shape (n, 2)."""
        a = np.asarray(angle, dtype=float).reshape(-1)
        return np.column_stack([np.cos(a), np.sin(a)])

    def fit(
        self, motion_angle: Any, command_angle: Any, sample_weight: Any = None
    ) -> DirectionInverseMap:
        """Fit the inverse map.

        Parameters
        ----------
        motion_angle : array-like of shape (n,)
            Observed motion directions (rad).
        command_angle : array-like of shape (n,)
            Field rotation-axis (command) angles that produced them (rad).
        sample_weight : array-like of shape (n,), optional
            Per-sample weights (e.g. from :func:`transfer_weights`).

        Returns
        -------
        DirectionInverseMap
            ``self``.
        """
        m = self._angles(motion_angle, "motion_angle")
        c = self._angles(command_angle, "command_angle")
        if m.size != c.size:
            raise ConfigError(f"motion_angle has {m.size} samples but command_angle has {c.size}")
        self.model_ = WeightedSVR(**self.svr_params).fit(
            self.features(m), self.features(c), sample_weight=sample_weight
        )
        return self

    def predict_vector(self, desired_motion_angle: Any) -> np.ndarray:
        """The raw (cos, sin) prediction, shape (n, 2) (its norm shows the model's confidence)."""
        if not hasattr(self, "model_"):
            from helixopt.core.exceptions import NotFittedError

            raise NotFittedError("DirectionInverseMap is not fitted; call fit() first")
        a = self._angles(np.atleast_1d(desired_motion_angle), "desired_motion_angle")
        return self.model_.predict(self.features(a))

    def predict(self, desired_motion_angle: Any) -> np.ndarray | float:
        """Command angle (rad, in (−π, π]) for each desired motion angle.

        Parameters
        ----------
        desired_motion_angle : float or array-like of shape (n,)
            Desired motion directions (rad).

        Returns
        -------
        float or numpy.ndarray
            Command angles, same shape as the input.
        """
        scalar = np.ndim(desired_motion_angle) == 0
        v = self.predict_vector(desired_motion_angle)
        out = wrap_angle(np.arctan2(v[:, 1], v[:, 0]))
        return float(out[0]) if scalar else out


# ---------------------------------------------------------------------------------------------
# transfer weights
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class TransferSet:
    """A weighted old+new data set for adaptive transfer (eqs. 26-27, Fig. 6).

    Unpacks as ``X, y, weights = transfer_weights(...)``.

    Attributes
    ----------
    X : numpy.ndarray
        Old samples (those kept) followed by all new samples.
    y : numpy.ndarray or None
        Targets in the same order (None if none were given).
    weights : numpy.ndarray
        α for new samples, 1 − α for old samples in a new sample's vicinity, and the
        ``outside`` rule's weight for the other old samples.
    is_new : numpy.ndarray of bool
        True for the new-robot rows.
    in_vicinity : numpy.ndarray of bool
        True for old rows within ``radius`` of some new sample (False for new rows).
    alpha : float
        Weight of the new samples.
    radius : float
        Vicinity radius used (units of X; rad for ``metric="angle"``).
    n_dropped : int
        Old samples removed (``outside="drop"``).
    """

    X: np.ndarray
    y: np.ndarray | None
    weights: np.ndarray
    is_new: np.ndarray
    in_vicinity: np.ndarray
    alpha: float
    radius: float
    n_dropped: int

    def __iter__(self) -> Iterator[Any]:
        return iter((self.X, self.y, self.weights))


def transfer_alpha(ratio: tuple[float, float] | float) -> float:
    """α of a TS:HS ratio: ``(old, new) -> new / (old + new)``; a float in (0, 1) is α itself."""
    if isinstance(ratio, Real) and not isinstance(ratio, bool):
        a = float(ratio)
    else:
        try:
            old, new = (float(v) for v in ratio)  # type: ignore[union-attr]
        except (TypeError, ValueError) as exc:
            raise ConfigError(
                f"ratio must be (old, new) or alpha in (0, 1), got {ratio!r}"
            ) from exc
        if old < 0 or new <= 0 or not (np.isfinite(old) and np.isfinite(new)):
            raise ConfigError(f"ratio (old, new) needs old >= 0 and new > 0, got {ratio!r}")
        a = new / (old + new)
    if not (0 < a <= 1):
        raise ConfigError(f"alpha must be in (0, 1], got {a}")
    return a


def _as_points(X: Any, name: str, metric: str) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    if metric == "angle":
        if X.ndim == 2 and X.shape[1] == 1:
            X = X[:, 0]
        if X.ndim != 1:
            raise ConfigError(f"{name} must be 1-D angles (rad) for metric='angle'")
    else:
        if X.ndim == 1:
            X = X[:, None]
        if X.ndim != 2:
            raise ConfigError(f"{name} must be a 2-D array (n_samples, n_features)")
    if X.shape[0] == 0:
        raise ConfigError(f"{name} is empty")
    if not np.all(np.isfinite(X)):
        raise ConfigError(f"{name} contains NaN or inf")
    return X


def _distances(A: np.ndarray, B: np.ndarray, metric: str) -> np.ndarray:
    if metric == "angle":
        return np.abs(wrap_angle(A[:, None] - B[None, :]))
    sq = (A**2).sum(1)[:, None] + (B**2).sum(1)[None, :] - 2 * A @ B.T
    return np.sqrt(np.maximum(sq, 0.0))


def transfer_weights(
    old_X: Any,
    new_X: Any,
    ratio: tuple[float, float] | float = (4, 6),
    radius: float | None = None,
    *,
    old_y: Any = None,
    new_y: Any = None,
    metric: str = "euclidean",
    outside: str = "keep",
) -> TransferSet:
    """Weighted data set for transferring an inverse model from an old robot to a new one.

    Implements the paper's rule (Section IV-D, eqs. 26-27, Fig. 6): a new sample weighs α, an
    old sample in the vicinity of a new sample weighs 1 − α; ``C_i = α(i)·C0``. The ratio is
    given as TS:HS = old:new, so (4, 6) → α = 0.6; the paper tries (1, 1), (4, 6), (3, 7),
    (1, 9) and picks (4, 6).

    Parameters
    ----------
    old_X : array-like of shape (n_old, d) or (n_old,)
        Old-robot (TS) inputs.
    new_X : array-like of shape (n_new, d) or (n_new,)
        New-robot (HS) inputs.
    ratio : (old, new) or float, default=(4, 6)
        The TS:HS weight ratio, or α directly.
    radius : float or None, default=None
        Vicinity radius (units of X; rad for ``metric="angle"``). Default: the median
        nearest-neighbour distance among the new samples (for evenly spaced new data, one
        spacing, so the vicinity covers the range the new data spans without gaps); with a
        single new sample, π/4 rad for angles or 1.0 otherwise.
    old_y, new_y : array-like, optional
        Targets, stacked in the same order.
    metric : {"euclidean", "angle"}, default="euclidean"
        ``"angle"`` treats 1-D inputs as angles and measures the wrapped difference.
    outside : {"keep", "scale", "drop"}, default="keep"
        What happens to old samples outside every new sample's vicinity. The paper only fixes
        the weights near new data. Default ``"keep"``: they keep the weight 1 they had when the
        old model was trained -- where the new robot has given no evidence, the old model's
        knowledge is the best available, and down-weighting it there would only let the
        regulariser flatten the map. ``"scale"``: weight 1 − α like the vicinity;
        ``"drop"``: removed (counted in ``n_dropped``).

    Returns
    -------
    TransferSet
        ``X``, ``y``, ``weights`` (unpackable as a tuple) plus bookkeeping.

    Raises
    ------
    ConfigError
        Bad shapes, NaN, a bad ratio or radius, or an unknown ``outside``/``metric``.
    """
    if metric not in ("euclidean", "angle"):
        raise ConfigError(f"metric must be 'euclidean' or 'angle', got {metric!r}")
    if outside not in ("keep", "scale", "drop"):
        raise ConfigError(f"outside must be 'keep', 'scale' or 'drop', got {outside!r}")
    Xo = _as_points(old_X, "old_X", metric)
    Xn = _as_points(new_X, "new_X", metric)
    if metric == "euclidean" and Xo.shape[1] != Xn.shape[1]:
        raise ConfigError(f"old_X has {Xo.shape[1]} features but new_X has {Xn.shape[1]}")
    alpha = transfer_alpha(ratio)
    if radius is None:
        if len(Xn) > 1:
            D = _distances(Xn, Xn, metric)
            np.fill_diagonal(D, np.inf)
            radius = float(np.median(D.min(axis=1)))
        else:
            radius = math.pi / 4 if metric == "angle" else 1.0
    radius = float(radius)
    if not (np.isfinite(radius) and radius >= 0):
        raise ConfigError(f"radius must be a finite number >= 0, got {radius!r}")
    near = (_distances(Xo, Xn, metric) <= radius).any(axis=1)
    w_old = np.where(near, 1.0 - alpha, 1.0 if outside == "keep" else 1.0 - alpha)
    keep_old = near | (outside != "drop")
    yo = yn = None
    if (old_y is None) != (new_y is None):
        raise ConfigError("give both old_y and new_y, or neither")
    if old_y is not None:
        yo = np.asarray(old_y, dtype=float)
        yn = np.asarray(new_y, dtype=float)
        if yo.shape[0] != len(Xo) or yn.shape[0] != len(Xn):
            raise ConfigError(
                f"old_y has {yo.shape[0]} rows for {len(Xo)} old samples and new_y has "
                f"{yn.shape[0]} rows for {len(Xn)} new samples"
            )
        if not (np.all(np.isfinite(yo)) and np.all(np.isfinite(yn))):
            raise ConfigError("old_y or new_y contains NaN or inf")
    X = np.concatenate([Xo[keep_old], Xn], axis=0)
    y = None if yo is None else np.concatenate([yo[keep_old], yn], axis=0)
    weights = np.concatenate([w_old[keep_old], np.full(len(Xn), alpha)])
    is_new = np.concatenate([np.zeros(int(keep_old.sum()), bool), np.ones(len(Xn), bool)])
    in_vic = np.concatenate([near[keep_old], np.zeros(len(Xn), bool)])
    return TransferSet(
        X=X,
        y=y,
        weights=weights,
        is_new=is_new,
        in_vicinity=in_vic,
        alpha=alpha,
        radius=radius,
        n_dropped=int((~keep_old).sum()),
    )
