"""Current-minimising coil allocation as an explicit cvxpy problem.

The problem: with currents ``I`` (A) of the system's coils,

    minimise    Σ_k R_k I_k²                      (power, W)
    subject to  G(p) I = B*                       "field"
                I_k <= I_max,k,  -I_k <= I_max,k  "current_upper", "current_lower"
                I_k = 0 for failed coils          "failed"
                ∂B(p) I = 0  or  |∂B(p) I| <= 1.6 T/m   "gradient" (optional)
                |I - I_prev| <= ΔI                "slew" (optional)

and the request itself must satisfy ``|B*| <= max_field`` (the field limit). ``R`` enters as the
Parameter ``sqrt(R)`` (folded in NumPy) so that the objective is ``sum_squares(sqrt(R) ∘ I)`` and
the problem stays DPP. The field rows are written in mT (``G`` in mT/A, ``B*`` in mT) purely for
conditioning, so that the solvers' tolerances bound the field error at the 1e-11 T level.

:meth:`CoilAllocation.allocate` applies a named policy to requests beyond reach, never per-coil
clipping:

``"raise"``
    :class:`~helixopt.core.exceptions.OutOfReachError` naming the binding limit(s) and the largest
    reachable magnitude along the requested direction (from the reach LP).
``"scale"``
    the largest ``s <= 1`` with ``G I = s B*`` under every limit (an LP,
    :class:`~helixopt.convex.reach.FieldReach`), then the min-power currents for ``s B*``; ``s``
    (times ``1 - SCALE_BACKOFF``) is in ``report.info["scale"]``.
``"least_squares"``
    the reachable field closest to ``B*`` (a QP with the field limit as a second-order cone), then
    the min-power currents for it.

``solve(solver, **params)`` is the plain :meth:`ConvexProblem.solve` (Parameters by name).
"""

from __future__ import annotations

import dataclasses
import time
from types import MappingProxyType
from typing import Any

import cvxpy as cp
import numpy as np
from numpy.typing import ArrayLike

from helixopt.convex.base import ConvexProblem, SolveReport
from helixopt.convex.limits import (
    GRADIENT_MODES,
    MT,
    check_field,
    check_gradient,
    check_point,
    check_policy,
    check_previous,
    check_slew,
    check_system,
    field_expression,
    limit_constraints,
    options,
)
from helixopt.convex.reach import FieldReach
from helixopt.core.exceptions import ConfigError, OutOfReachError
from helixopt.hardware.system import CoilSystem
from helixopt.solvers.allocator import SCALE_BACKOFF

__all__ = ["CoilAllocation", "GRADIENT_MODES"]


class CoilAllocation(ConvexProblem):
    """Minimum-power coil currents for a requested field, under labelled limits.

    Parameters
    ----------
    system : CoilSystem
        Coils, limits (``max_current``, ``max_field``, ``max_gradient``), resistances and failed
        coils.
    p : array_like (3,), optional
        Point in m where the field is requested (default the centre); must be in the workspace.
    gradient : {None, "zero", "bounded"}, optional
        ``"zero"``: no gradient at ``p`` (5 equality rows); ``"bounded"``: each of the five
        gradient entries within ``±max_gradient``.
    slew : float or array_like of n_coils, optional
        Largest current change per sample, A (e.g. ``system.max_current_step(1e-3)``).
    policy : {"raise", "scale", "least_squares"}, optional
        Behaviour for requests beyond reach (see the module docstring).

    Examples
    --------
    >>> from helixopt.hardware.coils import EightCoilSystem
    >>> alloc = CoilAllocation(EightCoilSystem())
    >>> rep = alloc.allocate([0.0, 0.0, 20e-3])
    >>> rep.status, rep.primal["currents"].shape
    ('optimal', (8,))
    """

    name = "coil allocation"

    def __init__(
        self,
        system: CoilSystem,
        *,
        p: ArrayLike | None = None,
        gradient: str | None = None,
        slew: ArrayLike | None = None,
        policy: str = "raise",
    ) -> None:
        self.system = check_system(system)
        self.p = check_point(system, p)
        self.gradient = check_gradient(gradient)
        self.slew = check_slew(slew, system.n_coils)
        self.policy = check_policy(policy)
        n = system.n_coils
        currents = cp.Variable(n, name="currents")
        field, fparams = field_expression(system, self.p, currents)
        b = cp.Parameter(3, name="B_target_mT")
        sqrt_r = cp.Parameter(
            n, nonneg=True, name="sqrt_resistance", value=np.sqrt(system.resistance)
        )
        cons = {"field": field == b}
        lim, params = limit_constraints(system, self.p, self.gradient, self.slew, currents)
        cons.update(lim)
        params.update(fparams)
        params.update({"B_target_mT": b, "sqrt_resistance": sqrt_r})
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

    def scale_lp(self) -> FieldReach:
        """The scale policy's LP (max s, s <= 1) with the same limits, built once."""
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
                    for k in range(self.system.n_coils)
                    if dual[k] > tol * max(1.0, float(np.max(np.abs(dual))))
                    and abs(sign * cur[k] - self.system.max_current[k]) < 1e-6
                ]
                out.append(f"{label} (coils {', '.join(map(str, coils))})")
            else:
                out.append(label)
        return out

    # -- solving ------------------------------------------------------------------------------
    def allocate(
        self,
        B: ArrayLike,
        *,
        solver: str = "CLARABEL",
        previous: ArrayLike | None = None,
        policy: str | None = None,
        **kwargs: Any,
    ) -> SolveReport:
        """Allocate currents for the requested field ``B`` (T), applying the policy.

        Parameters
        ----------
        B : array_like (3,)
            Requested field in T.
        solver : str, optional
            cvxpy solver (default ``"CLARABEL"``; ``"OSQP"`` also solves the QP and LP stages,
            and is refused with ``ConfigError`` where a stage is not a QP).
        previous : array_like (n_coils,), optional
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
            Bad ``B``/``previous``, unknown policy, keyword or solver.
        OutOfReachError
            ``policy="raise"`` and ``B`` is beyond reach (the message names the binding limit).
        """
        allowed = {"warm_start", "verbose", "solver_options"}
        unknown = set(kwargs) - allowed
        if unknown:
            raise ConfigError(
                f"CoilAllocation.allocate got unknown keyword(s) {', '.join(sorted(unknown))}; "
                f"allowed: B, solver, previous, policy, {', '.join(sorted(allowed))}"
            )
        policy = check_policy(self.policy if policy is None else policy)
        b = check_field(B)
        kwargs = options(solver, kwargs)
        values = check_previous(previous, self.slew, self.system.n_coils)
        t0 = time.perf_counter()
        nb = float(np.linalg.norm(b))
        info: dict[str, Any] = {"policy": policy, "requested": b.copy(), "scale": 1.0}
        report: SolveReport | None = None
        if nb <= self.system.max_field * (1 + 1e-12):
            report = self.solve(solver, B_target_mT=b * MT, **values, **kwargs)
            if report.ok or not report.status.startswith("infeasible"):
                return self._finish(report, info, t0)
        # beyond reach (field limit, or the QP is infeasible)
        if policy == "raise":
            lp = self.reach_lp().reach(b, solver=solver, previous=previous, **kwargs)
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
            lp = self.scale_lp().reach(b, solver=solver, previous=previous, **kwargs)
            lp.raise_for_status(allow_inaccurate=True)
            s_star = float(lp.primal["scale"])
            s = s_star * (1 - SCALE_BACKOFF) if s_star < 1 else 1.0
            info.update(scale=s, binding=self._binding(lp), reach=s_star * nb)
            report = self.solve(solver, B_target_mT=s * b * MT, **values, **kwargs)
            return self._finish(report, info, t0)
        # least squares: closest reachable field, then min power for it
        ls = self._ls_problem().closest(b, solver=solver, previous=previous)
        ls.raise_for_status(allow_inaccurate=True)
        f_star = np.asarray(ls.info["field"]) * (1 - SCALE_BACKOFF)
        info.update(binding=self._binding(ls), least_squares_field=f_star)
        report = self.solve(solver, B_target_mT=f_star * MT, **values, **kwargs)
        return self._finish(report, info, t0)

    def _finish(self, report: SolveReport, info: dict[str, Any], t0: float) -> SolveReport:
        if report.status in ("optimal", "optimal_inaccurate"):
            cur = np.asarray(report.primal["currents"])
            info["field"] = _total_field(self, cur)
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
            :data:`LABEL_UNITS`).
        """
        out: list[tuple[str, int, float]] = []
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


class _LeastSquaresField(ConvexProblem):
    """Stage one of the least-squares policy: the reachable field closest to the request."""

    name = "coil allocation, least-squares field"

    def __init__(
        self,
        system: CoilSystem,
        *,
        p: np.ndarray | None,
        gradient: str | None,
        slew: np.ndarray | None,
    ) -> None:
        self.system = system
        self.slew = slew
        n = system.n_coils
        currents = cp.Variable(n, name="currents")
        field, fparams = field_expression(system, p, currents)
        b = cp.Parameter(3, name="B_target_mT")
        lim, params = limit_constraints(system, p, gradient, slew, currents)
        cons = dict(lim)
        cons["field_limit"] = cp.norm(field, 2) <= system.max_field * MT
        params.update(fparams)
        params["B_target_mT"] = b
        self._build(
            cp.Minimize(cp.sum_squares(field - b)),
            cons,
            variables={"currents": currents},
            parameters=params,
        )

    def closest(
        self, B: np.ndarray, *, solver: str = "CLARABEL", previous: Any = None
    ) -> SolveReport:
        """The reachable field closest to ``B`` (T): ``info["field"]``, in T.

        The field limit is a second-order cone, so a QP-only solver (OSQP) is refused with
        ``ConfigError`` rather than replaced.
        """
        values: dict[str, Any] = {"B_target_mT": B * MT}
        values.update(check_previous(previous, self.slew, self.system.n_coils))
        report = self.solve(solver, **values, **options(solver, {}))
        if report.status in ("optimal", "optimal_inaccurate"):
            f = _total_field(self, report.primal["currents"])
            report = dataclasses.replace(report, info=MappingProxyType({"field": f}))
        return report


def _total_field(problem: ConvexProblem, currents: np.ndarray) -> np.ndarray:
    """``G I + B_off`` in T from a problem's Parameters."""
    params = problem.parameters
    f = params["G_mT"].value @ np.asarray(currents)
    if "B_offset_mT" in params:
        f = f + params["B_offset_mT"].value
    return f / MT
