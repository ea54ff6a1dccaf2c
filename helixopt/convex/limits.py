"""The shared pieces of the allocation problems: argument checks and the labelled limits.

Every allocation problem (:mod:`helixopt.convex.allocation`, :mod:`helixopt.convex.reach`) works
on the currents ``I`` (A) of a coil system's ``n`` coils, with the same labelled limits:

    I_k <= I_max,k,  -I_k <= I_max,k   "current_upper", "current_lower"
    I_k = 0 for failed coils           "failed"
    Σ R_k I_k² <= P_max                "power" (if the system has a power cap)
    ∂B(p) I = 0  or  |∂B(p) I| <= g    "gradient" (optional)
    |I - I_prev| <= ΔI                 "slew" (optional)

The field rows are written in mT (``G`` in mT/A) for conditioning only.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import cvxpy as cp
import numpy as np
from numpy.typing import ArrayLike

from helixopt.core.exceptions import ConfigError
from helixopt.hardware.system import CoilSystem
from helixopt.solvers.allocator import POLICIES

__all__ = ["GRADIENT_MODES", "ALLOCATION_SOLVER_OPTIONS", "LABEL_UNITS", "MT"]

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

MT = 1e3  # field rows in mT (conditioning only)

#: Units of the dual of each labelled constraint.
LABEL_UNITS = MappingProxyType(
    {
        "field": "W/mT",
        "current_upper": "W/A",
        "current_lower": "W/A",
        "failed": "W/A",
        "gradient": "W/(T/m)",
        "slew": "W/A",
        "field_limit": "1/mT",
        "scale_max": "1",
        "power": "1 (W/W)",
    }
)


def options(solver: str, kwargs: dict[str, Any]) -> dict[str, Any]:
    """Merge the allocation defaults under the caller's ``solver_options``."""
    out = dict(kwargs)
    opts = dict(ALLOCATION_SOLVER_OPTIONS.get(str(solver).upper(), {}))
    opts.update(out.get("solver_options") or {})
    out["solver_options"] = opts
    return out


def check_system(system: Any) -> CoilSystem:
    """The coil system, or a ``ConfigError`` naming what was given."""
    if not isinstance(system, CoilSystem):
        raise ConfigError(f"system must be a CoilSystem, got {type(system).__name__}")
    return system


def check_point(system: CoilSystem, p: ArrayLike | None) -> np.ndarray | None:
    """A single point (3,) in m inside the system's workspace, or ``None`` (the centre)."""
    if p is None:
        return None
    arr = np.asarray(p, dtype=float)
    if arr.shape != (3,):
        raise ConfigError(f"p must be a single point of shape (3,) in m, got shape {arr.shape}")
    system.field_matrix(arr)  # validates finiteness and the workspace
    return arr


def check_gradient(gradient: Any) -> str | None:
    """One of :data:`GRADIENT_MODES`."""
    if gradient not in GRADIENT_MODES:
        raise ConfigError(f"gradient must be None, 'zero' or 'bounded', got {gradient!r}")
    return gradient


def check_policy(policy: Any) -> str:
    """One of the beyond-reach policies."""
    if policy not in POLICIES:
        raise ConfigError(f"policy must be one of {', '.join(POLICIES)}, got {policy!r}")
    return policy


def check_slew(slew: Any, n_coils: int) -> np.ndarray | None:
    """A positive current step per sample (A), one per coil, or ``None``."""
    if slew is None:
        return None
    arr = np.asarray(slew, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n_coils, float(arr))
    if arr.shape != (n_coils,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ConfigError(
            f"slew must be a positive current step per sample in A (a scalar or {n_coils} "
            f"values, e.g. system.max_current_step(1e-3)), got {slew!r}"
        )
    return arr


def check_field(B: Any, name: str = "B") -> np.ndarray:
    """A finite 3-vector (T)."""
    try:
        arr = np.asarray(B, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be a 3-vector in T: {exc}") from exc
    if arr.shape != (3,):
        raise ConfigError(f"{name} must have shape (3,) in T, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} contains NaN or Inf; give a finite field in T")
    return arr


def check_previous(previous: Any, slew: np.ndarray | None, n_coils: int) -> dict[str, Any]:
    """The ``previous`` Parameter value of a slew-limited problem (and refuse it otherwise)."""
    if slew is None:
        if previous is not None:
            raise ConfigError("previous= is only used with a slew limit (slew=...)")
        return {}
    if previous is None:
        raise ConfigError(f"this problem has a slew limit: pass previous= ({n_coils} currents, A)")
    prev = np.asarray(previous, dtype=float)
    if prev.shape != (n_coils,) or not np.all(np.isfinite(prev)):
        raise ConfigError(
            f"previous must be {n_coils} finite currents in A, got shape {prev.shape}"
        )
    return {"previous": prev}


def field_expression(
    system: CoilSystem, p: np.ndarray | None, currents: cp.Variable
) -> tuple[cp.Expression, dict[str, cp.Parameter]]:
    """``G(p) I + B_off(p)`` in mT, with ``G_mT`` (and ``B_offset_mT`` if the system has one)."""
    n = system.n_coils
    G = cp.Parameter((3, n), name="G_mT", value=system.field_matrix(p) * MT)
    params = {"G_mT": G}
    expr = G @ currents
    if system.has_offset:
        off = cp.Parameter(3, name="B_offset_mT", value=system.offset_field(p) * MT)
        params["B_offset_mT"] = off
        expr = expr + off
    return expr, params


def limit_constraints(
    system: CoilSystem,
    p: np.ndarray | None,
    gradient: str | None,
    slew: np.ndarray | None,
    currents: cp.Variable,
) -> tuple[dict[str, cp.Constraint], dict[str, cp.Parameter]]:
    """The labelled limit constraints over ``currents`` and the Parameters they use."""
    n = system.n_coils
    imax = cp.Parameter(n, nonneg=True, name="max_current", value=system.max_current.copy())
    cons: dict[str, cp.Constraint] = {
        "current_upper": currents <= imax,
        "current_lower": -currents <= imax,
    }
    params: dict[str, cp.Parameter] = {"max_current": imax}
    if system.failed:
        cons["failed"] = currents[list(system.failed)] == 0
    if gradient is not None:
        Gg = cp.Parameter((5, n), name="gradient_matrix", value=system.gradient_matrix(p))
        params["gradient_matrix"] = Gg
        if gradient == "zero":
            cons["gradient"] = Gg @ currents == 0
        else:
            gmax = cp.Parameter(
                5, nonneg=True, name="max_gradient", value=np.full(5, system.max_gradient)
            )
            params["max_gradient"] = gmax
            cons["gradient"] = cp.abs(Gg @ currents) <= gmax
    if system.max_power is not None:
        sr = cp.Parameter(
            n, nonneg=True, name="sqrt_resistance_cap", value=np.sqrt(system.resistance)
        )
        pmax = cp.Parameter(nonneg=True, name="max_power", value=system.max_power)
        params["sqrt_resistance_cap"] = sr
        params["max_power"] = pmax
        cons["power"] = cp.sum_squares(cp.multiply(sr, currents)) <= pmax
    if slew is not None:
        prev = cp.Parameter(n, name="previous")
        step = cp.Parameter(n, nonneg=True, name="max_step", value=slew)
        params["previous"] = prev
        params["max_step"] = step
        cons["slew"] = cp.abs(currents - prev) <= step
    return cons, params
