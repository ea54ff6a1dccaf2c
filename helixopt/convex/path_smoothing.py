"""Path smoothing around circular obstacles: the explicit QP of the planner (Fig. 13)."""

from __future__ import annotations

import cvxpy as cp
import numpy as np

from helixopt.convex.base import ConvexProblem
from helixopt.core.checks import positive_int
from helixopt.core.exceptions import InfeasibleError

__all__ = ["PathSmoother"]


class PathSmoother(ConvexProblem):
    """Smooth a path around circular obstacles: a QP, DPP, with labelled constraints.

    In dimensionless coordinates (the planner divides by a length scale so the solver sees
    O(1) numbers): variables ``X`` (n, 2),

    ``minimise  Σ_i ‖X_{i+1} − 2 X_i + X_{i−1}‖² + λ Σ_i ‖X_i − X⁰_i‖²``

    subject to ``start``: ``X_0 = a``, ``goal``: ``X_{n−1} = b``, and for each obstacle ``j``
    the label ``clear_j``: ``a_{ij} · X_i ≥ β_{ij}`` for every ``i`` — the half-plane tangent to
    the obstacle's inflated circle, facing the point of the *initial* path ``X⁰_i``
    (``a_{ij}`` the unit vector from the centre to ``X⁰_i``, ``β_{ij} = a_{ij}·c_j + ρ_j``).
    Each half-plane lies outside the circle of radius ``ρ_j``, so every feasible point clears
    it; linearising at the initial path keeps the problem convex.

    Parameters
    ----------
    n : int
        Number of path points (≥ 3).
    n_obstacles : int
        Number of obstacles (≥ 0).

    Notes
    -----
    Parameters: ``weighted_reference`` (n, 2) ``= √λ X⁰``, ``sqrt_fidelity`` (``√λ ≥ 0``),
    ``start`` (2,), ``goal`` (2,) and,
    per obstacle, ``normal_x_j``, ``normal_y_j``, ``offset_j`` (n,). Data enter only through
    Parameters and no two Parameters multiply, so the problem is DPP and a re-solve reuses the
    compiled problem.
    """

    name = "path smoothing"

    def __init__(self, n: int, n_obstacles: int) -> None:
        n = positive_int(n, "n", minimum=3)
        m = positive_int(n_obstacles, "n_obstacles", minimum=0)
        self.n, self.n_obstacles = n, m
        x = cp.Variable((n, 2), name="points")
        ref = cp.Parameter((n, 2), name="weighted_reference")
        a = cp.Parameter(2, name="start")
        b = cp.Parameter(2, name="goal")
        sqrt_lam = cp.Parameter(nonneg=True, name="sqrt_fidelity")
        d2 = x[2:] - 2 * x[1:-1] + x[:-2]
        # λ‖X − X⁰‖² = ‖√λ X − √λ X⁰‖²: √λ X⁰ is folded in NumPy so no two Parameters multiply
        objective = cp.Minimize(cp.sum_squares(d2) + cp.sum_squares(sqrt_lam * x - ref))
        constraints: dict[str, cp.Constraint] = {"start": x[0] == a, "goal": x[-1] == b}
        params: dict[str, cp.Parameter] = {
            "weighted_reference": ref,
            "start": a,
            "goal": b,
            "sqrt_fidelity": sqrt_lam,
        }
        for j in range(m):
            nx = cp.Parameter(n, name=f"normal_x_{j}")
            ny = cp.Parameter(n, name=f"normal_y_{j}")
            off = cp.Parameter(n, name=f"offset_{j}")
            constraints[f"clear_{j}"] = cp.multiply(nx, x[:, 0]) + cp.multiply(ny, x[:, 1]) >= off
            params.update({f"normal_x_{j}": nx, f"normal_y_{j}": ny, f"offset_{j}": off})
        self._build(objective, constraints, variables={"points": x}, parameters=params)

    def linearise(
        self, reference: np.ndarray, obstacles: np.ndarray, radii: np.ndarray
    ) -> dict[str, np.ndarray]:
        """Parameter values for half-planes tangent to circles of ``radii`` facing ``reference``.

        Parameters
        ----------
        reference : numpy.ndarray (n, 2)
            Linearisation points (dimensionless coordinates).
        obstacles : numpy.ndarray (m, 3)
            Obstacles ``(x, y, r)`` (dimensionless; ``r`` unused here).
        radii : numpy.ndarray (m,)
            Inflated radii ``ρ_j`` the points must clear.

        Returns
        -------
        dict
            ``normal_x_j``, ``normal_y_j``, ``offset_j`` for every obstacle.
        """
        out: dict[str, np.ndarray] = {}
        for j in range(self.n_obstacles):
            c = obstacles[j, :2]
            v = reference - c
            norm = np.linalg.norm(v, axis=1)
            if np.any(norm < 1e-12):
                raise InfeasibleError(f"a reference point sits on the centre of obstacle {j}")
            u = v / norm[:, None]
            out[f"normal_x_{j}"] = u[:, 0]
            out[f"normal_y_{j}"] = u[:, 1]
            out[f"offset_{j}"] = u @ c + radii[j]
        return out
