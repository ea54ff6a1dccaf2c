"""Reach analysis of a coil system: the reach LP and the exact zonotope reach.

:class:`FieldReach` is the LP ``max s  s.t.  G(p) I = s d`` under every labelled limit of
:mod:`helixopt.convex.limits` (and optionally ``s |d| <= max_field``); :func:`max_field_along`
solves it along one direction. :func:`isotropic_reach`, :func:`rotating_reach` and
:func:`reach_table` are exact, from the facets of the reachable zonotope
``{G(p) I : |I_k| <= I_max,k}`` (cross-checked against the LP in the tests).
"""

from __future__ import annotations

import dataclasses
from types import MappingProxyType
from typing import Any

import cvxpy as cp
import numpy as np
from numpy.typing import ArrayLike

from helixopt.convex.base import ConvexProblem, SolveReport
from helixopt.convex.limits import (
    MT,
    check_field,
    check_gradient,
    check_point,
    check_previous,
    check_slew,
    check_system,
    field_expression,
    limit_constraints,
    options,
)
from helixopt.core.exceptions import ConfigError
from helixopt.hardware.coils import rotating_field
from helixopt.hardware.system import CoilSystem

__all__ = ["FieldReach", "max_field_along", "isotropic_reach", "rotating_reach", "reach_table"]


class FieldReach(ConvexProblem):
    """The reach LP: the largest ``s`` with ``G I = s d`` under every limit.

    Parameters
    ----------
    system : CoilSystem
        Coils and limits.
    p : array_like (3,), optional
        Point in m (default the centre).
    gradient : {None, "zero", "bounded"}, optional
        Gradient constraint, as in :class:`~helixopt.convex.allocation.CoilAllocation`.
    slew : float or array_like of n_coils, optional
        Largest current step per sample (A); needs ``previous`` at solve time.
    field_limit : bool, optional
        Include ``s |d| <= max_field`` (label ``"field_limit"``).
    cap_one : bool, optional
        Include ``s <= 1`` (label ``"scale_max"``): the scale policy's LP.

    Notes
    -----
    :meth:`reach` sets the Parameter ``direction_mT`` and solves; ``solve(solver, **params)`` is
    the plain :meth:`ConvexProblem.solve`.
    """

    name = "field reach LP"

    def __init__(
        self,
        system: CoilSystem,
        *,
        p: ArrayLike | None = None,
        gradient: str | None = None,
        slew: ArrayLike | None = None,
        field_limit: bool = True,
        cap_one: bool = False,
    ) -> None:
        self.system = check_system(system)
        self.p = check_point(system, p)
        self.gradient = check_gradient(gradient)
        self.slew = check_slew(slew, system.n_coils)
        n = system.n_coils
        currents = cp.Variable(n, name="currents")
        s = cp.Variable(name="scale")
        field, fparams = field_expression(system, self.p, currents)
        d = cp.Parameter(3, name="direction_mT")
        cons = {"field": field == s * d}
        lim, params = limit_constraints(system, self.p, self.gradient, self.slew, currents)
        cons.update(lim)
        params.update(fparams)
        params["direction_mT"] = d
        cons["scale_nonneg"] = s >= 0
        if field_limit:
            dn = cp.Parameter(nonneg=True, name="direction_norm_mT")
            params["direction_norm_mT"] = dn
            cons["field_limit"] = s * dn <= system.max_field * MT
        if cap_one:
            cons["scale_max"] = s <= 1
        self._build(
            cp.Maximize(s), cons, variables={"currents": currents, "scale": s}, parameters=params
        )

    def reach(
        self,
        direction: ArrayLike,
        *,
        solver: str = "CLARABEL",
        previous: ArrayLike | None = None,
        **kwargs: Any,
    ) -> SolveReport:
        """Solve the reach LP along ``direction`` (T, or any non-zero vector).

        Returns
        -------
        SolveReport
            ``primal["scale"]`` is ``s``; ``info["reach"]`` is ``s |d|`` in T.
        """
        d = check_field(direction, "direction")
        if not np.any(d):
            raise ConfigError("direction must be non-zero")
        values: dict[str, Any] = {"direction_mT": d * MT}
        if "direction_norm_mT" in self._parameters:
            values["direction_norm_mT"] = float(np.linalg.norm(d)) * MT
        values.update(check_previous(previous, self.slew, self.system.n_coils))
        report = self.solve(solver, **values, **options(solver, kwargs))
        if report.status in ("optimal", "optimal_inaccurate"):
            s = float(report.primal["scale"])
            report = dataclasses.replace(
                report,
                info=MappingProxyType({"scale": s, "reach": s * float(np.linalg.norm(d))}),
            )
        return report


def max_field_along(
    system: CoilSystem,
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
    system : CoilSystem
        Coils and limits (failed coils included).
    direction : array_like (3,)
        Direction (any non-zero vector).
    p, gradient, slew, previous
        As in :class:`~helixopt.convex.allocation.CoilAllocation`.
    field_limit : bool, optional
        Cap at ``max_field`` (default True).
    solver : str, optional
        cvxpy solver (default ``"CLARABEL"``).

    Returns
    -------
    float
        Reach in T (0 if no field along the direction is possible).
    """
    d = check_field(direction, "direction")
    d = d / np.linalg.norm(d) if np.any(d) else d
    lp = FieldReach(system, p=p, gradient=gradient, slew=slew, field_limit=field_limit)
    rep = lp.reach(d, solver=solver, previous=previous)
    rep.raise_for_status(allow_inaccurate=True)
    return float(rep.info["reach"])


def _facets(system: CoilSystem, p: ArrayLike | None) -> tuple[np.ndarray, np.ndarray] | None:
    """Facet normals and support values, each support reduced by the background field.

    With ``B_off`` the reachable set is ``B_off + Z``; for a point ``x`` the facet test
    ``|n·(x - B_off)| <= h`` holds for every ``x`` with ``|n·x| <= h - |n·B_off|``, which is what
    the in-radius figures need. ``reach_table`` uses the exact one-sided form.
    """
    try:
        return system.reach_facets(p)
    except ConfigError:
        return None


def _offset_dots(system: CoilSystem, p: ArrayLike | None, n: np.ndarray) -> np.ndarray:
    if not system.has_offset:
        return np.zeros(len(n))
    return n @ system.offset_field(p)


def isotropic_reach(
    system: CoilSystem, p: ArrayLike | None = None, *, field_limit: bool = True
) -> float:
    """The isotropic reach: the largest magnitude reachable in every direction (T).

    Exact: the in-radius of the reachable zonotope about the origin, ``min_f h_f - |n_f·B_off|``
    over its facets (see :meth:`CoilSystem.reach_facets`; ``B_off`` the background field, zero
    for most systems), capped at ``max_field`` if ``field_limit``. The power cap is not
    included (use :func:`max_field_along`, whose LP has it).

    Returns
    -------
    float
        In T; 0 if the healthy coils cannot produce some direction at all.
    """
    check_system(system)
    f = _facets(system, p)
    if f is None:
        return 0.0
    c = _offset_dots(system, p, f[0])
    r = max(float(np.min(f[1] - np.abs(c))), 0.0)
    return min(r, system.max_field) if field_limit else r


def rotating_reach(
    system: CoilSystem,
    axis: ArrayLike,
    p: ArrayLike | None = None,
    *,
    field_limit: bool = True,
) -> float:
    """Largest magnitude of a field rotating about ``axis`` that stays reachable at every phase.

    Exact: the field circle lies in the plane ⟂ ``axis``; the in-radius of the zonotope's
    section by that plane is ``min_f (h_f - |n_f·B_off|) / |n_f - (n_f·e) e|`` over the facets
    (current limits and background field; not the power cap).

    Parameters
    ----------
    system : CoilSystem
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
    check_system(system)
    e = check_field(axis, "axis")
    if not np.any(e):
        raise ConfigError("axis must be non-zero")
    e = e / np.linalg.norm(e)
    f = _facets(system, p)
    if f is None:
        # rank-deficient: sample the circle with the LP
        b0 = rotating_field(e, 1.0, 1.0, rate=360.0, n=360)[1]
        lp = FieldReach(system, p=p, field_limit=field_limit)
        vals = [lp.reach(d).info.get("reach", 0.0) for d in b0]
        return float(min(vals))
    n, h = f
    c = _offset_dots(system, p, n)
    n_p = n - np.outer(n @ e, e)
    norm = np.linalg.norm(n_p, axis=1)
    ok = norm > 1e-12
    r = max(float(np.min((h[ok] - np.abs(c[ok])) / norm[ok])), 0.0)
    return min(r, system.max_field) if field_limit else r


def reach_table(
    system: CoilSystem,
    directions: ArrayLike,
    p: ArrayLike | None = None,
    *,
    field_limit: bool = True,
) -> np.ndarray:
    """Reach (T) along each of ``directions`` (n, 3), exactly from the zonotope facets."""
    check_system(system)
    d = np.asarray(directions, dtype=float)
    if d.ndim != 2 or d.shape[1] != 3 or not np.all(np.isfinite(d)):
        raise ConfigError(f"directions must be a finite (n, 3) array, got shape {d.shape}")
    f = _facets(system, p)
    if f is None:
        lp = FieldReach(system, p=p, field_limit=field_limit)
        return np.array([lp.reach(u).info.get("reach", 0.0) for u in d])
    n, h = f
    c = _offset_dots(system, p, n)
    u = d / np.linalg.norm(d, axis=1, keepdims=True)
    a = u @ n.T
    dots = np.abs(a)
    # s u - B_off in the zonotope: s <= (h + sign(a) n·B_off) / |a| on every facet
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = np.min(np.where(dots > 1e-15, (h + np.sign(a) * c) / dots, np.inf), axis=1)
    rho = np.maximum(rho, 0.0) if np.all(np.abs(c) <= h) else np.zeros(len(u))
    return np.minimum(rho, system.max_field) if field_limit else rho
