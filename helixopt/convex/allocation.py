"""Current-minimising coil allocation as an explicit cvxpy problem, reach analysis, and its card.

The problem (DESIGN.md §4): with currents ``I`` (A) of the eight coils,

    minimise    Σ_k R_k I_k²                      (power, W)
    subject to  G(p) I = B*                       "field"
                I_k <= I_max,k,  -I_k <= I_max,k  "current_upper", "current_lower"
                I_k = 0 for failed coils          "failed"
                ∂B(p) I = 0  or  |∂B(p) I| <= 1.6 T/m   "gradient" (optional)
                |I - I_prev| <= ΔI                "slew" (optional)

and the request itself must satisfy ``|B*| <= 30 mT`` (the field limit). ``R`` enters as the
Parameter ``sqrt(R)`` (folded in NumPy) so that the objective is ``sum_squares(sqrt(R) ∘ I)`` and
the problem stays DPP. The field rows are written in mT (``G`` in mT/A, ``B*`` in mT) purely for
conditioning, so that the solvers' tolerances bound the field error at the 1e-11 T level.

Requests beyond reach follow a named policy, never per-coil clipping:

``"raise"``
    :class:`~helixopt.core.exceptions.OutOfReachError` naming the binding limit(s) and the largest
    reachable magnitude along the requested direction (from the reach LP).
``"scale"``
    the largest ``s <= 1`` with ``G I = s B*`` under every limit (an LP, :class:`FieldReach`), then
    the min-power currents for ``s B*``; ``s`` (times ``1 - SCALE_BACKOFF``) is in
    ``report.info["scale"]``.
``"least_squares"``
    the reachable field closest to ``B*`` (a QP with the field limit as a second-order cone), then
    the min-power currents for it.

Reach analysis: :func:`max_field_along` (the LP over the current box, with every optional
constraint), :func:`isotropic_reach` and :func:`rotating_reach` (exact, from the facets of the
reachable zonotope, cross-checked against the LP in the tests), :func:`reach_table`.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import Any

import cvxpy as cp
import numpy as np
from numpy.typing import ArrayLike

from helixopt.convex.base import ConvexProblem, SolveReport
from helixopt.core.exceptions import ConfigError, OutOfReachError
from helixopt.hardware.coils import EightCoilSystem, in_plane_axis, rotating_field
from helixopt.solvers.allocator import POLICIES, SCALE_BACKOFF

__all__ = [
    "CoilAllocation",
    "FieldReach",
    "AllocationCard",
    "max_field_along",
    "isotropic_reach",
    "rotating_reach",
    "reach_table",
    "GRADIENT_MODES",
]

GRADIENT_MODES = (None, "zero", "bounded")

#: Solver options of the allocation problems, under any the caller passes. Clarabel's default
#: 1e-8 gaps leave µA-level differences at targets near the reach boundary (the scale policy puts
#: them there on purpose); 1e-10 brings them to the 1e-10 A level.
ALLOCATION_SOLVER_OPTIONS: Mapping[str, Mapping[str, Any]] = MappingProxyType(
    {
        "CLARABEL": MappingProxyType(
            {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "tol_ktratio": 1e-8}
        ),
    }
)


def _options(solver: str, kwargs: dict[str, Any]) -> dict[str, Any]:
    """Merge the allocation defaults under the caller's ``solver_options``."""
    out = dict(kwargs)
    opts = dict(ALLOCATION_SOLVER_OPTIONS.get(str(solver).upper(), {}))
    opts.update(out.get("solver_options") or {})
    out["solver_options"] = opts
    return out


_MT = 1e3  # field rows in mT (conditioning only)
_LABEL_UNITS = {
    "field": "W/mT",
    "current_upper": "W/A",
    "current_lower": "W/A",
    "failed": "W/A",
    "gradient": "W/(T/m)",
    "slew": "W/A",
    "field_limit": "1/mT",
    "scale_max": "1",
}


def _check_system(system: Any) -> EightCoilSystem:
    if not isinstance(system, EightCoilSystem):
        raise ConfigError(f"system must be an EightCoilSystem, got {type(system).__name__}")
    return system


def _check_point(system: EightCoilSystem, p: ArrayLike | None) -> np.ndarray | None:
    if p is None:
        return None
    arr = np.asarray(p, dtype=float)
    if arr.shape != (3,):
        raise ConfigError(f"p must be a single point of shape (3,) in m, got shape {arr.shape}")
    system.field_matrix(arr)  # validates finiteness and the workspace
    return arr


def _check_gradient(gradient: Any) -> str | None:
    if gradient not in GRADIENT_MODES:
        raise ConfigError(f"gradient must be None, 'zero' or 'bounded', got {gradient!r}")
    return gradient


def _check_policy(policy: Any) -> str:
    if policy not in POLICIES:
        raise ConfigError(f"policy must be one of {', '.join(POLICIES)}, got {policy!r}")
    return policy


def _check_slew(slew: Any) -> np.ndarray | None:
    if slew is None:
        return None
    arr = np.asarray(slew, dtype=float)
    if arr.ndim == 0:
        arr = np.full(8, float(arr))
    if arr.shape != (8,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ConfigError(
            "slew must be a positive current step per sample in A (a scalar or 8 values, e.g. "
            f"system.max_current_step(1e-3)), got {slew!r}"
        )
    return arr


def _check_field(B: Any, name: str = "B") -> np.ndarray:
    try:
        arr = np.asarray(B, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be a 3-vector in T: {exc}") from exc
    if arr.shape != (3,):
        raise ConfigError(f"{name} must have shape (3,) in T, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} contains NaN or Inf; give a finite field in T")
    return arr


class _Limits:
    """Shared construction of the labelled limit constraints over a current variable."""

    def _limit_constraints(
        self,
        system: EightCoilSystem,
        p: np.ndarray | None,
        gradient: str | None,
        slew: np.ndarray | None,
        currents: cp.Variable,
    ) -> tuple[dict[str, cp.Constraint], dict[str, cp.Parameter]]:
        imax = cp.Parameter(8, nonneg=True, name="max_current", value=system.max_current.copy())
        cons: dict[str, cp.Constraint] = {
            "current_upper": currents <= imax,
            "current_lower": -currents <= imax,
        }
        params: dict[str, cp.Parameter] = {"max_current": imax}
        if system.failed:
            cons["failed"] = currents[list(system.failed)] == 0
        if gradient is not None:
            Gg = cp.Parameter((5, 8), name="gradient_matrix", value=system.gradient_matrix(p))
            params["gradient_matrix"] = Gg
            if gradient == "zero":
                cons["gradient"] = Gg @ currents == 0
            else:
                gmax = cp.Parameter(
                    5, nonneg=True, name="max_gradient", value=np.full(5, system.max_gradient)
                )
                params["max_gradient"] = gmax
                cons["gradient"] = cp.abs(Gg @ currents) <= gmax
        if slew is not None:
            prev = cp.Parameter(8, name="previous")
            step = cp.Parameter(8, nonneg=True, name="max_step", value=slew)
            params["previous"] = prev
            params["max_step"] = step
            cons["slew"] = cp.abs(currents - prev) <= step
        return cons, params


class FieldReach(ConvexProblem, _Limits):
    """The reach LP: the largest ``s`` with ``G I = s d`` under every limit.

    Parameters
    ----------
    system : EightCoilSystem
        Coils and limits.
    p : array_like (3,), optional
        Point in m (default the centre).
    gradient : {None, "zero", "bounded"}, optional
        Gradient constraint, as in :class:`CoilAllocation`.
    slew : float or array_like of 8, optional
        Largest current step per sample (A); needs ``previous`` at solve time.
    field_limit : bool, optional
        Include ``s |d| <= max_field`` (label ``"field_limit"``).
    cap_one : bool, optional
        Include ``s <= 1`` (label ``"scale_max"``): the scale policy's LP.

    Notes
    -----
    ``solve(direction, ...)`` sets the Parameter ``direction`` (T; the scale is then relative to
    it) and returns a report whose ``primal["scale"]`` is ``s`` and ``info["reach"]`` is
    ``s |d|`` in T.
    """

    name = "field reach LP"

    def __init__(
        self,
        system: EightCoilSystem,
        *,
        p: ArrayLike | None = None,
        gradient: str | None = None,
        slew: ArrayLike | None = None,
        field_limit: bool = True,
        cap_one: bool = False,
    ) -> None:
        self.system = _check_system(system)
        self.p = _check_point(system, p)
        self.gradient = _check_gradient(gradient)
        self.slew = _check_slew(slew)
        currents = cp.Variable(8, name="currents")
        s = cp.Variable(name="scale")
        G = cp.Parameter((3, 8), name="G_mT", value=system.field_matrix(self.p) * _MT)
        d = cp.Parameter(3, name="direction_mT")
        cons = {"field": G @ currents == s * d}
        lim, params = self._limit_constraints(system, self.p, self.gradient, self.slew, currents)
        cons.update(lim)
        params.update({"G_mT": G, "direction_mT": d})
        cons["scale_nonneg"] = s >= 0
        if field_limit:
            dn = cp.Parameter(nonneg=True, name="direction_norm_mT")
            params["direction_norm_mT"] = dn
            cons["field_limit"] = s * dn <= system.max_field * _MT
        if cap_one:
            cons["scale_max"] = s <= 1
        self._s = s
        self._build(
            cp.Maximize(s), cons, variables={"currents": currents, "scale": s}, parameters=params
        )

    def solve(  # type: ignore[override]
        self,
        direction: ArrayLike,
        *,
        solver: str = "CLARABEL",
        previous: ArrayLike | None = None,
        **kwargs: Any,
    ) -> SolveReport:
        """Solve the reach LP along ``direction`` (T, or any non-zero vector)."""
        d = _check_field(direction, "direction")
        if not np.any(d):
            raise ConfigError("direction must be non-zero")
        values: dict[str, Any] = {"direction_mT": d * _MT}
        if "direction_norm_mT" in self._parameters:
            values["direction_norm_mT"] = float(np.linalg.norm(d)) * _MT
        if self.slew is not None:
            if previous is None:
                raise ConfigError("this problem has a slew limit: pass previous= (A, 8 values)")
            values["previous"] = previous
        elif previous is not None:
            raise ConfigError("previous= is only used with a slew limit (slew=...)")
        report = super().solve(solver, **values, **_options(solver, kwargs))
        if report.status in ("optimal", "optimal_inaccurate"):
            s = float(report.primal["scale"])
            report = dataclasses.replace(
                report,
                info=MappingProxyType({"scale": s, "reach": s * float(np.linalg.norm(d))}),
            )
        return report


class CoilAllocation(ConvexProblem, _Limits):
    """Minimum-power coil currents for a requested field, under labelled limits.

    Parameters
    ----------
    system : EightCoilSystem
        Coils, limits (``max_current``, ``max_field``, ``max_gradient``), resistances and failed
        coils.
    p : array_like (3,), optional
        Point in m where the field is requested (default the centre); must be in the workspace.
    gradient : {None, "zero", "bounded"}, optional
        ``"zero"``: no gradient at ``p`` (5 equality rows); ``"bounded"``: each of the five
        gradient entries within ``±max_gradient``.
    slew : float or array_like of 8, optional
        Largest current change per sample, A (e.g. ``system.max_current_step(1e-3)``).
    policy : {"raise", "scale", "least_squares"}, optional
        Behaviour for requests beyond reach (see the module docstring).

    Examples
    --------
    >>> alloc = CoilAllocation(EightCoilSystem())
    >>> rep = alloc.solve([0.0, 0.0, 20e-3])
    >>> rep.status, rep.primal["currents"].shape
    ('optimal', (8,))
    """

    name = "coil allocation"

    def __init__(
        self,
        system: EightCoilSystem,
        *,
        p: ArrayLike | None = None,
        gradient: str | None = None,
        slew: ArrayLike | None = None,
        policy: str = "raise",
    ) -> None:
        self.system = _check_system(system)
        self.p = _check_point(system, p)
        self.gradient = _check_gradient(gradient)
        self.slew = _check_slew(slew)
        self.policy = _check_policy(policy)
        currents = cp.Variable(8, name="currents")
        G = cp.Parameter((3, 8), name="G_mT", value=system.field_matrix(self.p) * _MT)
        b = cp.Parameter(3, name="B_target_mT")
        sqrt_r = cp.Parameter(
            8, nonneg=True, name="sqrt_resistance", value=np.sqrt(system.resistance)
        )
        cons = {"field": G @ currents == b}
        lim, params = self._limit_constraints(system, self.p, self.gradient, self.slew, currents)
        cons.update(lim)
        params.update({"G_mT": G, "B_target_mT": b, "sqrt_resistance": sqrt_r})
        self._build(
            cp.Minimize(cp.sum_squares(cp.multiply(sqrt_r, currents))),
            cons,
            variables={"currents": currents},
            parameters=params,
        )
        self._reach_lp: FieldReach | None = None
        self._scale_lp: FieldReach | None = None
        self._ls: _LeastSquaresField | None = None

    def describe(self) -> str:
        """The formulation (see ``ConvexProblem.describe``) with its units and options."""
        head = (
            f"units: currents [A], objective Σ R_k I_k² [W]; the field rows are in mT "
            f"(G_mT [mT/A], B_target_mT [mT]) for conditioning\n"
            f"point p = {None if self.p is None else (self.p * 1e3).round(3).tolist()} "
            f"{'mm' if self.p is not None else '(centre)'}, gradient {self.gradient}, "
            f"slew {'off' if self.slew is None else 'on'}, policy {self.policy!r}, "
            f"field limit {self.system.max_field * 1e3:g} mT (checked on the request)\n"
        )
        return head + super().describe()

    # -- helpers ------------------------------------------------------------------------------
    def _kw(self) -> dict[str, Any]:
        return {"p": self.p, "gradient": self.gradient, "slew": self.slew}

    def reach_lp(self) -> FieldReach:
        """The reach LP with the same limits (field limit included), built once."""
        if self._reach_lp is None:
            self._reach_lp = FieldReach(self.system, **self._kw())
        return self._reach_lp

    def _scale_problem(self) -> FieldReach:
        if self._scale_lp is None:
            self._scale_lp = FieldReach(self.system, cap_one=True, **self._kw())
        return self._scale_lp

    def _ls_problem(self) -> _LeastSquaresField:
        if self._ls is None:
            self._ls = _LeastSquaresField(self.system, **self._kw())
        return self._ls

    def _explain_failure(self, status: str) -> str:
        if status.startswith("infeasible"):
            return "the requested field is beyond reach under the labelled limits"
        return ""

    def _binding(self, report: SolveReport, tol: float = 1e-6) -> list[str]:
        """Binding limits of a reach LP, with the coils at their current limits."""
        out = []
        cur = report.primal.get("currents")
        for label in report.active(tol):
            if label in ("field", "scale_nonneg"):
                continue
            if label in ("current_upper", "current_lower") and cur is not None:
                sign = 1 if label == "current_upper" else -1
                dual = report.duals[label]
                coils = [
                    k + 1
                    for k in range(8)
                    if dual[k] > tol * max(1.0, float(np.max(np.abs(dual))))
                    and abs(sign * cur[k] - self.system.max_current[k]) < 1e-6
                ]
                out.append(f"{label} (coils {', '.join(map(str, coils))})")
            else:
                out.append(label)
        return out

    # -- solving ------------------------------------------------------------------------------
    def solve(  # type: ignore[override]
        self,
        B: ArrayLike,
        *,
        solver: str = "CLARABEL",
        previous: ArrayLike | None = None,
        policy: str | None = None,
        **kwargs: Any,
    ) -> SolveReport:
        """Allocate currents for the requested field ``B`` (T).

        Parameters
        ----------
        B : array_like (3,)
            Requested field in T.
        solver : str, optional
            cvxpy solver (default ``"CLARABEL"``; ``"OSQP"`` also solves the QP and LP stages).
        previous : array_like (8,), optional
            Previous currents in A (required with a slew limit).
        policy : str, optional
            Override the problem's policy for this call.
        **kwargs
            ``warm_start``, ``verbose``, ``solver_options`` as in ``ConvexProblem.solve``.

        Returns
        -------
        SolveReport
            ``primal["currents"]`` in A; ``info`` holds ``policy``, ``scale``, ``requested``
            (T), ``field`` (T, ``G I``), ``binding`` (labels) and ``reach`` (T) when computed.

        Raises
        ------
        ConfigError
            Bad ``B``/``previous``, unknown policy or keyword.
        OutOfReachError
            ``policy="raise"`` and ``B`` is beyond reach (the message names the binding limit).
        """
        allowed = {"warm_start", "verbose", "solver_options"}
        unknown = set(kwargs) - allowed
        if unknown:
            raise ConfigError(
                f"CoilAllocation.solve got unknown keyword(s) {', '.join(sorted(unknown))}; "
                f"allowed: B, solver, previous, policy, {', '.join(sorted(allowed))}"
            )
        policy = _check_policy(self.policy if policy is None else policy)
        b = _check_field(B)
        kwargs = _options(solver, kwargs)
        values: dict[str, Any] = {}
        if self.slew is not None:
            if previous is None:
                raise ConfigError(
                    "this allocation has a slew limit: pass previous= (8 currents, A)"
                )
            prev = np.asarray(previous, dtype=float)
            if prev.shape != (8,) or not np.all(np.isfinite(prev)):
                raise ConfigError(f"previous must be 8 finite currents in A, got {prev.shape}")
            values["previous"] = prev
        elif previous is not None:
            raise ConfigError("previous= is only used with a slew limit (slew=...)")
        t0 = time.perf_counter()
        nb = float(np.linalg.norm(b))
        info: dict[str, Any] = {"policy": policy, "requested": b.copy(), "scale": 1.0}
        report: SolveReport | None = None
        if nb <= self.system.max_field * (1 + 1e-12):
            report = super().solve(solver, B_target_mT=b * _MT, **values, **kwargs)
            if report.ok or not report.status.startswith("infeasible"):
                return self._finish(report, info, t0)
        # beyond reach (field limit, or the QP is infeasible)
        if policy == "raise":
            lp = self.reach_lp().solve(b, solver=solver, previous=previous, **kwargs)
            lp.raise_for_status(allow_inaccurate=True)
            reach = float(lp.info["reach"])
            binding = self._binding(lp) or (
                ["field_limit"] if nb > self.system.max_field else ["current limits"]
            )
            raise OutOfReachError(
                f"{self.name}: |B*| = {nb * 1e3:.4g} mT is beyond reach; binding limit(s): "
                f"{'; '.join(binding)}. The largest reachable magnitude in this direction is "
                f"{reach * 1e3:.4g} mT (field limit {self.system.max_field * 1e3:g} mT). Lower the "
                "request, or use policy='scale' or 'least_squares'.",
                reachable=reach,
                requested=nb,
            )
        if policy == "scale":
            lp = self._scale_problem().solve(b, solver=solver, previous=previous, **kwargs)
            lp.raise_for_status(allow_inaccurate=True)
            s_star = float(lp.primal["scale"])
            s = s_star * (1 - SCALE_BACKOFF) if s_star < 1 else 1.0
            info.update(scale=s, binding=self._binding(lp), reach=s_star * nb)
            report = super().solve(solver, B_target_mT=s * b * _MT, **values, **kwargs)
            return self._finish(report, info, t0)
        # least squares: closest reachable field, then min power for it
        ls = self._ls_problem().solve(b, solver=solver, previous=previous)
        ls.raise_for_status(allow_inaccurate=True)
        f_star = np.asarray(ls.info["field"]) * (1 - SCALE_BACKOFF)
        info.update(binding=self._binding(ls), least_squares_field=f_star)
        report = super().solve(solver, B_target_mT=f_star * _MT, **values, **kwargs)
        return self._finish(report, info, t0)

    def _finish(self, report: SolveReport, info: dict[str, Any], t0: float) -> SolveReport:
        if report.status in ("optimal", "optimal_inaccurate"):
            cur = np.asarray(report.primal["currents"])
            G = self._parameters["G_mT"].value / _MT
            info["field"] = G @ cur
            target = info.get("least_squares_field", info["requested"] * info["scale"])
            info["field_error"] = float(np.linalg.norm(info["field"] - target))
            info["power"] = float(np.sum(self.system.resistance * cur**2))
        info["wall_time"] = time.perf_counter() - t0
        return dataclasses.replace(report, info=MappingProxyType(info))

    def active_limits(self, report: SolveReport, tol: float = 1e-6) -> list[tuple[str, int, float]]:
        """Active limit rows of a solve: ``(label, row, dual)`` for non-negligible duals.

        Parameters
        ----------
        report : SolveReport
            A report of this problem.
        tol : float, optional
            Relative threshold on the dual (default 1e-6).

        Returns
        -------
        list of (str, int, float)
            Label, row index (coil index for current rows) and dual value (units in
            :data:`_LABEL_UNITS`).
        """
        out = []
        if not report.duals:
            return out
        scale = max([float(np.max(np.abs(v))) for v in report.duals.values()] + [1.0])
        for label, dual in report.duals.items():
            if label == "field":
                continue
            for i, v in enumerate(np.atleast_1d(dual)):
                if abs(v) > tol * scale:
                    out.append((label, i, float(v)))
        return out


class _LeastSquaresField(ConvexProblem, _Limits):
    """Stage one of the least-squares policy: the reachable field closest to the request."""

    name = "coil allocation, least-squares field"

    def __init__(
        self,
        system: EightCoilSystem,
        *,
        p: np.ndarray | None,
        gradient: str | None,
        slew: np.ndarray | None,
    ) -> None:
        self.system = system
        self.slew = slew
        currents = cp.Variable(8, name="currents")
        G = cp.Parameter((3, 8), name="G_mT", value=system.field_matrix(p) * _MT)
        b = cp.Parameter(3, name="B_target_mT")
        lim, params = self._limit_constraints(system, p, gradient, slew, currents)
        cons = dict(lim)
        cons["field_limit"] = cp.norm(G @ currents, 2) <= system.max_field * _MT
        params.update({"G_mT": G, "B_target_mT": b})
        self._build(
            cp.Minimize(cp.sum_squares(G @ currents - b)),
            cons,
            variables={"currents": currents},
            parameters=params,
        )

    def solve(  # type: ignore[override]
        self, B: np.ndarray, *, solver: str = "CLARABEL", previous: Any = None
    ) -> SolveReport:
        values: dict[str, Any] = {"B_target_mT": B * _MT}
        if self.slew is not None:
            values["previous"] = previous
        used = solver if solver.upper() not in ("OSQP", "DAQP", "HIGHS") else "CLARABEL"
        report = super().solve(used, **values, **_options(used, {}))
        if report.status in ("optimal", "optimal_inaccurate"):
            f = self._parameters["G_mT"].value @ report.primal["currents"] / _MT
            report = dataclasses.replace(report, info=MappingProxyType({"field": f}))
        return report


# -- reach analysis --------------------------------------------------------------------------
def max_field_along(
    system: EightCoilSystem,
    direction: ArrayLike,
    *,
    p: ArrayLike | None = None,
    gradient: str | None = None,
    slew: ArrayLike | None = None,
    previous: ArrayLike | None = None,
    field_limit: bool = True,
    solver: str = "CLARABEL",
) -> float:
    """Largest field magnitude along ``direction`` (T): the reach LP over the current box.

    Parameters
    ----------
    system : EightCoilSystem
        Coils and limits (failed coils included).
    direction : array_like (3,)
        Direction (any non-zero vector).
    p, gradient, slew, previous
        As in :class:`CoilAllocation`.
    field_limit : bool, optional
        Cap at ``max_field`` (default True).
    solver : str, optional
        cvxpy solver (default ``"CLARABEL"``).

    Returns
    -------
    float
        Reach in T (0 if no field along the direction is possible).
    """
    d = _check_field(direction, "direction")
    d = d / np.linalg.norm(d) if np.any(d) else d
    lp = FieldReach(system, p=p, gradient=gradient, slew=slew, field_limit=field_limit)
    rep = lp.solve(d, solver=solver, previous=previous)
    rep.raise_for_status(allow_inaccurate=True)
    return float(rep.info["reach"])


def _facets(system: EightCoilSystem, p: ArrayLike | None) -> tuple[np.ndarray, np.ndarray] | None:
    try:
        return system.reach_facets(p)
    except ConfigError:
        return None


def isotropic_reach(
    system: EightCoilSystem, p: ArrayLike | None = None, *, field_limit: bool = True
) -> float:
    """The isotropic reach: the largest magnitude reachable in every direction (T).

    Exact: the in-radius of the reachable zonotope, ``min_f h_f`` over its facets (see
    :meth:`EightCoilSystem.reach_facets`), capped at ``max_field`` if ``field_limit``.

    Returns
    -------
    float
        In T; 0 if the healthy coils cannot produce some direction at all.
    """
    _check_system(system)
    f = _facets(system, p)
    if f is None:
        return 0.0
    r = float(np.min(f[1]))
    return min(r, system.max_field) if field_limit else r


def rotating_reach(
    system: EightCoilSystem,
    axis: ArrayLike,
    p: ArrayLike | None = None,
    *,
    field_limit: bool = True,
) -> float:
    """Largest magnitude of a field rotating about ``axis`` that stays reachable at every phase.

    Exact: the field circle lies in the plane ⟂ ``axis``; the in-radius of the zonotope's
    section by that plane is ``min_f h_f / |n_f - (n_f·e) e|`` over the facets.

    Parameters
    ----------
    system : EightCoilSystem
    axis : array_like (3,)
        Rotation axis (normalised internally).
    p : array_like (3,), optional
        Point in m.
    field_limit : bool, optional
        Cap at ``max_field``.

    Returns
    -------
    float
        In T.
    """
    _check_system(system)
    e = _check_field(axis, "axis")
    if not np.any(e):
        raise ConfigError("axis must be non-zero")
    e = e / np.linalg.norm(e)
    f = _facets(system, p)
    if f is None:
        # rank-deficient: sample the circle with the LP
        b0 = rotating_field(e, 1.0, 1.0, rate=360.0, n=360)[1]
        lp = FieldReach(system, p=p, field_limit=field_limit)
        vals = [lp.solve(d).info.get("reach", 0.0) for d in b0]
        return float(min(vals))
    n, h = f
    n_p = n - np.outer(n @ e, e)
    norm = np.linalg.norm(n_p, axis=1)
    ok = norm > 1e-12
    r = float(np.min(h[ok] / norm[ok]))
    return min(r, system.max_field) if field_limit else r


def reach_table(
    system: EightCoilSystem,
    directions: ArrayLike,
    p: ArrayLike | None = None,
    *,
    field_limit: bool = True,
) -> np.ndarray:
    """Reach (T) along each of ``directions`` (n, 3), exactly from the zonotope facets."""
    _check_system(system)
    d = np.asarray(directions, dtype=float)
    if d.ndim != 2 or d.shape[1] != 3 or not np.all(np.isfinite(d)):
        raise ConfigError(f"directions must be a finite (n, 3) array, got shape {d.shape}")
    f = _facets(system, p)
    if f is None:
        lp = FieldReach(system, p=p, field_limit=field_limit)
        return np.array([lp.solve(u).info.get("reach", 0.0) for u in d])
    n, h = f
    u = d / np.linalg.norm(d, axis=1, keepdims=True)
    dots = np.abs(u @ n.T)
    with np.errstate(divide="ignore"):
        rho = np.min(np.where(dots > 1e-15, h / dots, np.inf), axis=1)
    return np.minimum(rho, system.max_field) if field_limit else rho


# -- the card -------------------------------------------------------------------------------
def _fmt_mt(x: float) -> str:
    return f"{x * 1e3:.3f} mT"


class AllocationCard:
    """Handler of ``kind = "allocation"`` cards (see ``problems/allocation_30mT.toml``).

    Card tables
    -----------
    ``[coils]``
        ``max_current`` ("8 A" or a list of 8), ``max_field``, ``max_gradient``, ``resistance``,
        ``failed`` (1-based coil numbers), ``workspace_radius`` — all optional with defaults.
    ``[request]``
        ``type = "rotating"``, ``axis_angle`` (in-plane rotation axis, angle), ``frequency``,
        ``magnitude``, ``rate``, ``duration``, ``position`` (3 lengths, optional).
    ``[allocation]``
        ``policy``, ``solver``, ``gradient`` ("none" | "zero" | "bounded"), ``check_samples``
        (how many samples to cross-check against cvxpy in ``run``).
    ``[faults]``
        ``cases``: lists of 1-based failed-coil numbers to analyse (optional).
    """

    def __init__(
        self,
        *,
        name: str,
        system: EightCoilSystem,
        axis: np.ndarray,
        frequency: float,
        magnitude: float,
        rate: float,
        duration: float,
        position: np.ndarray | None,
        policy: str,
        solver: str,
        gradient: str | None,
        check_samples: int,
        fault_cases: Sequence[Sequence[int]],
        description: str = "",
    ) -> None:
        self.name = name
        self.description = description
        self.system = system
        self.axis = axis
        self.frequency = frequency
        self.magnitude = magnitude
        self.rate = rate
        self.duration = duration
        self.position = position
        self.policy = _check_policy(policy)
        self.solver = solver
        self.gradient = _check_gradient(gradient)
        self.check_samples = check_samples
        self.fault_cases = [tuple(c) for c in fault_cases]

    @classmethod
    def from_card(cls, card: Any) -> AllocationCard:
        """Build from a :class:`helixopt.core.cards.Card` of kind ``"allocation"``."""
        r = card.reader()
        c = r.table("coils", None)
        imax_raw = c.raw("max_current", "8 A")
        if isinstance(imax_raw, list):
            imax: Any = c.quantities("max_current", "current", length=8)
        else:
            imax = c.quantity("max_current", "current", 8.0)
        res_raw = c.raw("resistance", "1 Ohm")
        if isinstance(res_raw, list):
            res: Any = c.quantities("resistance", "resistance", length=8)
        else:
            res = c.quantity("resistance", "resistance", 1.0)
        failed = c.integers("failed", [])
        for k in failed:
            if not 1 <= k <= 8:
                raise ConfigError(f"{c.where}: failed: coil numbers are 1..8, got {k}")
        system = EightCoilSystem(
            max_current=imax,
            max_field=c.quantity("max_field", "magnetic_flux_density", 30e-3),
            max_gradient=c.quantity("max_gradient", "field_gradient", 1.6),
            resistance=res,
            failed=[k - 1 for k in failed],
            workspace_radius=c.quantity("workspace_radius", "length", 15e-3),
        )
        c.finish()
        q = r.table("request")
        q.string("type", "rotating", choices=["rotating"])
        axis = in_plane_axis(q.quantity("axis_angle", "angle"))
        frequency = q.quantity("frequency", "frequency")
        magnitude = q.quantity("magnitude", "magnetic_flux_density")
        rate = q.quantity("rate", "frequency", 1000.0)
        duration = q.quantity("duration", "time")
        if "position" in q:
            position = q.quantities("position", "length", length=3)
        else:
            position = None
        q.finish()
        if rate <= 0 or duration <= 0 or magnitude < 0:
            raise ConfigError(f"{q.where}: rate and duration must be positive, magnitude >= 0")
        a = r.table("allocation", None)
        policy = a.string("policy", "raise", choices=list(POLICIES))
        solver = a.string("solver", "CLARABEL").upper()
        grad = a.string("gradient", "none", choices=["none", "zero", "bounded"])
        check = a.integer("check_samples", 200, low=1)
        a.finish()
        f = r.table("faults", None)
        cases = f.raw("cases", [])
        if not isinstance(cases, list) or not all(
            isinstance(cs, list) and all(isinstance(k, int) and 1 <= k <= 8 for k in cs)
            for cs in cases
        ):
            raise ConfigError(f"{f.where}: cases must be lists of coil numbers 1..8")
        f.finish()
        r.finish()
        if position is not None:
            system.field_matrix(position)  # workspace check, named error
        return cls(
            name=card.name,
            description=card.description,
            system=system,
            axis=axis,
            frequency=frequency,
            magnitude=magnitude,
            rate=rate,
            duration=duration,
            position=position,
            policy=policy,
            solver=solver,
            gradient=None if grad == "none" else grad,
            check_samples=check,
            fault_cases=[[k - 1 for k in cs] for cs in cases],
        )

    # -- pieces ---------------------------------------------------------------------------------
    def samples(self) -> tuple[np.ndarray, np.ndarray]:
        """The requested field samples ``(t (n,), B (n, 3))`` in s and T."""
        return rotating_field(
            self.axis, self.frequency, self.magnitude, rate=self.rate, duration=self.duration
        )

    def problem(self, system: EightCoilSystem | None = None) -> CoilAllocation:
        """The allocation problem of the card (optionally for another system)."""
        return CoilAllocation(
            system or self.system, p=self.position, gradient=self.gradient, policy=self.policy
        )

    def _reach_lines(self, system: EightCoilSystem, label: str) -> list[str]:
        iso = isotropic_reach(system, self.position, field_limit=False)
        rot = rotating_reach(system, self.axis, self.position, field_limit=False)
        return [
            f"  {label:<22} isotropic {_fmt_mt(iso)}, rotating about the card axis "
            f"{_fmt_mt(rot)} (current limits only; field limit {_fmt_mt(system.max_field)})"
        ]

    def inspect(self) -> str:
        """The formulation, its checks, a solve report and the active limits with duals."""
        t, B = self.samples()
        prob = self.problem()
        lines = [f"card: {self.name}", self.description, "", self.system.describe(), ""]
        lines += [
            f"request: field rotating about {np.round(self.axis, 4).tolist()} at "
            f"{self.frequency:g} Hz, |B| = {_fmt_mt(self.magnitude)}, {len(t)} samples at "
            f"{self.rate:g} Hz, policy {self.policy!r}, solver {self.solver}",
            "",
            "formulation",
            "-----------",
            prob.describe(),
            "",
            "constraint labels: " + ", ".join(prob.constraints),
            f"DCP {prob.is_dcp()}  DPP {prob.is_dpp()}  size {prob.size()}",
            "",
        ]
        if self.policy == "scale":
            lp = prob._scale_problem()
            lines += [
                "beyond reach, policy 'scale' first solves the scale LP (max s, s <= 1):",
                "  labels: " + ", ".join(lp.constraints) + f"; DCP {lp.is_dcp()}, DPP "
                f"{lp.is_dpp()}, linear (OSQP-ready) {lp.problem.is_qp()}",
                "",
            ]
        # the sample that needs the largest least-norm current: the hardest one
        G = self.system.field_matrix(self.position)
        pinv = np.linalg.pinv(G)
        k = int(np.argmax(np.max(np.abs(B @ pinv.T) / self.system.max_current, axis=1)))
        rep = prob.solve(B[k], solver=self.solver)
        lines += [f"solve report (sample {k}, t = {t[k]:.4f} s, the hardest sample)", "------"]
        lines.append(rep.summary())
        lines.append("currents [A]  " + " ".join(f"{v:7.3f}" for v in rep.primal["currents"]))
        lines += ["", "active limits (label, coil, dual)"]
        act = prob.active_limits(rep)
        if not act:
            lines.append("  none: the least-norm current is within every limit")
        for label, i, dual in act:
            row = f"coil {i + 1}" if label.startswith("current") or label == "slew" else f"row {i}"
            lines.append(f"  {label:<14} {row:<8} dual {dual:+.6g} {_LABEL_UNITS.get(label, '')}")
        lines += ["", "reach"]
        lines += self._reach_lines(self.system, "nominal")
        from helixopt.solvers.allocator import Allocator

        for case in self.fault_cases:
            sysf = self.system.with_failed(case)
            lines += self._reach_lines(sysf, f"coils {[c + 1 for c in case]} failed")
            reach = Allocator(sysf, p=self.position).reach(B)
            beyond = np.linalg.norm(B, axis=1) > reach
            j = int(np.argmin(reach))
            lines.append(
                f"    {int(beyond.sum())} of {len(B)} samples beyond reach; the worst: sample {j} "
                f"(reach {_fmt_mt(float(reach[j]))} in its direction)"
            )
            try:
                repf = self.problem(sysf).solve(B[j], solver=self.solver)
                lines.append(
                    f"    sample {j} with policy {self.policy!r}: status {repf.status}, scale "
                    f"{repf.info.get('scale', 1.0):.6f}, binding "
                    f"{', '.join(repf.info.get('binding', [])) or '-'}"
                )
            except OutOfReachError as exc:
                lines.append(f"    sample {j}: OutOfReachError: {exc}")
        return "\n".join(lines)

    def _cvxpy_series(self, prob: CoilAllocation, B: np.ndarray) -> Any:
        from helixopt.solvers.allocator import AllocationResult

        cur = np.zeros((len(B), 8))
        scale = np.ones(len(B))
        sat = np.zeros(len(B), dtype=bool)
        for k, b in enumerate(B):
            rep = prob.solve(b, solver=self.solver).raise_for_status()
            cur[k] = rep.primal["currents"]
            scale[k] = rep.info["scale"]
            sat[k] = any(lab.startswith("current") for lab, _, _ in prob.active_limits(rep))
        return AllocationResult(
            currents=cur, scale=scale, saturated=sat, reach=np.full(len(B), np.nan)
        )

    def run(self, out_dir: Path, *, progress: bool = True) -> Mapping[str, Any]:
        """Allocate every sample (real-time path), cross-check against cvxpy, write results.

        Writes ``currents.csv`` (t, B, currents, scale) and ``metrics.json`` into ``out_dir``.

        Returns
        -------
        Mapping
            Metrics: samples, saturated fraction, scaled fraction, max |I|, max deviation from
            cvxpy (A), max field error (T), reach figures (T), per fault case. A case whose
            samples are beyond reach under ``policy = "raise"`` records the error instead.
        """
        from helixopt.solvers.allocator import Allocator

        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        t, B = self.samples()
        metrics: dict[str, Any] = {"card": self.name, "samples": len(t)}
        cases: list[tuple[str, EightCoilSystem]] = [("nominal", self.system)]
        cases += [
            (f"failed_{'_'.join(str(c + 1) for c in cs)}", self.system.with_failed(cs))
            for cs in self.fault_cases
        ]
        rng = np.random.default_rng(0)
        for label, system in cases:
            prob = self.problem(system)
            t0 = time.perf_counter()
            try:
                if self.gradient is None:
                    res = Allocator(system, p=self.position, policy=self.policy).solve(B)
                else:  # gradient rows exist only in the cvxpy problem: solve every sample
                    res = self._cvxpy_series(prob, B)
            except OutOfReachError as exc:
                metrics[label] = {"error": f"OutOfReachError: {exc}", "reachable_T": exc.reachable}
                continue
            elapsed = time.perf_counter() - t0
            idx = np.unique(
                np.concatenate(
                    [
                        np.flatnonzero(res.saturated | (res.scale < 1))[: self.check_samples // 2],
                        rng.choice(
                            len(t), size=min(len(t), self.check_samples // 2), replace=False
                        ),
                    ]
                )
            )
            dev = 0.0
            for k in idx:
                rep = prob.solve(B[k], solver=self.solver)
                dev = max(dev, float(np.max(np.abs(rep.primal["currents"] - res.currents[k]))))
            G = system.field_matrix(self.position)
            ferr = np.linalg.norm(res.currents @ G.T - B * res.scale[:, None], axis=1)
            metrics[label] = {
                "saturated_fraction": float(res.saturated.mean()),
                "scaled_fraction": float((res.scale < 1).mean()),
                "min_scale": float(np.min(res.scale)),
                "max_abs_current_A": float(np.max(np.abs(res.currents))),
                "max_field_error_T": float(np.max(ferr)),
                "max_deviation_from_cvxpy_A": dev,
                "checked_samples": len(idx),
                "path": "realtime" if self.gradient is None else "cvxpy",
                "us_per_sample": elapsed / len(t) * 1e6,
                "isotropic_reach_T": isotropic_reach(system, self.position, field_limit=False),
                "rotating_reach_T": rotating_reach(
                    system, self.axis, self.position, field_limit=False
                ),
            }
            if label == "nominal":
                header = "t_s,Bx_T,By_T,Bz_T," + ",".join(f"I{k + 1}_A" for k in range(8))
                np.savetxt(
                    out_dir / "currents.csv",
                    np.column_stack([t, B, res.currents, res.scale]),
                    delimiter=",",
                    header=header + ",scale",
                    comments="",
                )
        (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2), encoding="utf-8")
        return metrics
