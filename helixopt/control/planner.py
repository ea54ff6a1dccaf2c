"""An obstacle-avoiding planner (Fig. 13): A* for the topology, convex smoothing for the shape.

:func:`plan_path` finds the topology with A* on an occupancy grid around circular obstacles,
shortcuts it by line of sight, and smooths it with the explicit convex problem
:class:`helixopt.convex.path_smoothing.PathSmoother`: minimise the sum of squared second
differences plus a fidelity term, subject to labelled linear half-planes that keep every point
outside every obstacle's margin, linearised at the initial path (so the problem is a QP and
DPP), solved by Clarabel or OSQP. The achieved clearance is measured on the final polyline and
reported.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from helixopt.control.paths import ReferencePath, _point
from helixopt.convex.base import SolveReport
from helixopt.convex.path_smoothing import PathSmoother
from helixopt.core.checks import positive_int
from helixopt.core.exceptions import ConfigError, InfeasibleError

__all__ = ["PlanResult", "clearance", "plan_path"]


def _obstacles(obstacles: ArrayLike) -> np.ndarray:
    obs = np.asarray(obstacles, dtype=float)
    if obs.size == 0:
        return np.zeros((0, 3))
    if obs.ndim == 1 and obs.shape[0] == 3:
        obs = obs[None, :]
    if obs.ndim != 2 or obs.shape[1] != 3 or not np.all(np.isfinite(obs)):
        raise ConfigError(f"obstacles must be finite rows (x, y, r) in m, got shape {obs.shape}")
    if np.any(obs[:, 2] <= 0):
        raise ConfigError("obstacle radii must be positive (m)")
    return obs


def clearance(path: ReferencePath | ArrayLike, obstacles: ArrayLike) -> float:
    """Smallest distance from the polyline to any obstacle's edge, m (exact, segment-wise).

    Parameters
    ----------
    path : ReferencePath or array_like (k, 2)
        The polyline, m.
    obstacles : array_like (m, 3)
        Circles ``(x, y, r)`` in m.

    Returns
    -------
    float
        ``min over obstacles and segments of dist(centre, segment) − r`` (negative if the path
        enters an obstacle; ``inf`` without obstacles).
    """
    pts = path.points if isinstance(path, ReferencePath) else np.asarray(path, dtype=float)
    obs = _obstacles(obstacles)
    if obs.shape[0] == 0:
        return math.inf
    a = pts[:-1][None, :, :]
    d = np.diff(pts, axis=0)[None, :, :]
    c = obs[:, None, :2]
    len2 = np.maximum(np.sum(d * d, axis=-1), 1e-300)
    t = np.clip(np.sum((c - a) * d, axis=-1) / len2, 0.0, 1.0)
    q = a + t[..., None] * d
    dist = np.linalg.norm(c - q, axis=-1) - obs[:, 2:3]
    return float(dist.min())


@dataclass(frozen=True)
class PlanResult:
    """The outcome of :func:`plan_path`.

    Attributes
    ----------
    path : ReferencePath
        The smoothed path, m.
    initial : ReferencePath
        The A* + line-of-sight path, resampled, that the smoother was linearised at, m.
    clearance : float
        Achieved clearance: smallest distance from the smoothed polyline to an obstacle edge, m.
    margin : float
        Requested clearance, m.
    initial_clearance : float
        Clearance of the initial path, m.
    smoothness : float
        ``Σ‖Δ²X‖² / h⁴`` of the smoothed path (h the mean spacing), 1/m² — a discrete
        ∫κ² ds / h; lower is smoother.
    initial_smoothness : float
        The same for the initial path.
    max_turn : float
        Largest heading change between consecutive segments of the smoothed path, rad.
    iterations : int
        Smoothing solves (re-linearised at the previous solution after the first).
    report : SolveReport
        The last smoothing solve (duals by label ``start``, ``goal``, ``clear_j``).
    """

    path: ReferencePath
    initial: ReferencePath
    clearance: float
    margin: float
    initial_clearance: float
    smoothness: float
    initial_smoothness: float
    max_turn: float
    iterations: int
    report: SolveReport

    @property
    def meets_margin(self) -> bool:
        """bool: The achieved clearance is at least the requested margin."""
        return self.clearance >= self.margin - 1e-12


def _smoothness(p: ReferencePath) -> float:
    h = p.length / (p.n_points - 1)
    d2 = p.second_differences()
    return float(np.sum(d2 * d2) / h**4)


def _astar(
    free: np.ndarray, start: tuple[int, int], goal: tuple[int, int]
) -> list[tuple[int, int]]:
    ny, nx = free.shape
    moves = [(-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0)]
    moves += [(dy, dx, math.sqrt(2.0)) for dy in (-1, 1) for dx in (-1, 1)]
    gy, gx = goal
    g = np.full(free.shape, np.inf)
    parent = -np.ones(free.shape, dtype=np.int64)
    g[start] = 0.0
    heap = [(math.hypot(start[0] - gy, start[1] - gx), 0.0, start)]
    closed = np.zeros(free.shape, dtype=bool)
    while heap:
        _, gc, (y, x) = heapq.heappop(heap)
        if closed[y, x]:
            continue
        closed[y, x] = True
        if (y, x) == goal:
            break
        for dy, dx, cost in moves:
            yy, xx = y + dy, x + dx
            if 0 <= yy < ny and 0 <= xx < nx and free[yy, xx] and not closed[yy, xx]:
                if dy and dx and not (free[y, xx] and free[yy, x]):
                    continue  # no corner cutting
                ng = gc + cost
                if ng < g[yy, xx]:
                    g[yy, xx] = ng
                    parent[yy, xx] = y * nx + x
                    heapq.heappush(heap, (ng + math.hypot(yy - gy, xx - gx), ng, (yy, xx)))
    if not closed[goal]:
        raise InfeasibleError(
            "plan_path: no obstacle-free route from start to goal on the planning grid; "
            "reduce the margin, enlarge bounds, or refine the resolution"
        )
    cells = [goal]
    while cells[-1] != start:
        idx = int(parent[cells[-1]])
        cells.append((idx // nx, idx % nx))
    return cells[::-1]


def _segment_clear(a: np.ndarray, b: np.ndarray, obs: np.ndarray, rho: np.ndarray) -> bool:
    d = b - a
    len2 = float(d @ d)
    if len2 == 0.0:
        return bool(np.all(np.linalg.norm(obs[:, :2] - a, axis=1) >= rho))
    t = np.clip((obs[:, :2] - a) @ d / len2, 0.0, 1.0)
    q = a + t[:, None] * d
    return bool(np.all(np.linalg.norm(obs[:, :2] - q, axis=1) >= rho))


def _planning_box(
    a: np.ndarray,
    b: np.ndarray,
    obs: np.ndarray,
    margin: float,
    bounds: Sequence[float] | None,
) -> tuple[float, float, float, float]:
    """The planning box (xmin, xmax, ymin, ymax), m: ``bounds`` checked, or a padded default."""
    if bounds is None:
        lo = np.minimum(a, b)
        hi = np.maximum(a, b)
        if obs.shape[0]:
            lo = np.minimum(lo, (obs[:, :2] - (obs[:, 2:3] + margin)).min(axis=0))
            hi = np.maximum(hi, (obs[:, :2] + (obs[:, 2:3] + margin)).max(axis=0))
        pad = 0.2 * max(float(np.max(hi - lo)), margin)
        return (lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad)
    box = tuple(float(v) for v in bounds)
    if len(box) != 4 or not (box[0] < box[1] and box[2] < box[3]):
        raise ConfigError(f"bounds must be (xmin, xmax, ymin, ymax) in m, got {bounds!r}")
    for name, p in (("start", a), ("goal", b)):
        if not (box[0] <= p[0] <= box[1] and box[2] <= p[1] <= box[3]):
            raise ConfigError(f"{name} lies outside bounds {box!r}")
    return box


def _line_of_sight(route: np.ndarray, obs: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """The grid route shortcut: from each kept point, the farthest point in sight (clear of rho)."""
    keep = [0]
    i = 0
    while i < len(route) - 1:
        j = len(route) - 1
        while j > i + 1 and not _segment_clear(route[i], route[j], obs, rho):
            j -= 1
        keep.append(j)
        i = j
    return route[keep]


def plan_path(
    start: ArrayLike,
    goal: ArrayLike,
    obstacles: ArrayLike,
    margin: float,
    *,
    bounds: Sequence[float] | None = None,
    resolution: float | None = None,
    n_points: int | None = None,
    fidelity: float = 1e-3,
    solver: str = "CLARABEL",
    max_iterations: int = 4,
) -> PlanResult:
    """Plan a smooth path from ``start`` to ``goal`` that clears circular obstacles (Fig. 13).

    1. Topology: A* (8-connected, no corner cutting) over an occupancy grid in which cells
       closer than ``r + margin`` plus a planning allowance to an obstacle centre are blocked.
    2. Line-of-sight shortcutting of the grid route (a visibility-graph-like polyline), then
       resampling at ``n_points`` of equal arclength.
    3. Convex smoothing (:class:`PathSmoother`), linearised at that path; the constraint radius is
       ``ρ = sqrt((r + margin)² + (h/2)²)`` with ``h`` 1.5× the point spacing, so segments up to
       that length between feasible points also clear ``r + margin``. If the measured clearance
       still falls short, the smoother is re-linearised at its solution (up to
       ``max_iterations`` solves) with the allowance recomputed from the actual longest segment.

    Parameters
    ----------
    start, goal : array_like
        End points in m; each must clear every obstacle by ``margin``.
    obstacles : array_like (m, 3)
        Circles ``(x, y, r)`` in m.
    margin : float
        Required clearance from each obstacle's edge, m (> 0).
    bounds : sequence of 4 floats, optional
        Planning box ``(xmin, xmax, ymin, ymax)`` in m; default: the bounding box of start, goal
        and the inflated obstacles, padded by 20 %.
    resolution : float, optional
        Grid cell size in m; default: box size / 200.
    n_points : int, optional
        Points of the output path; default: one per ``margin``/2 of the initial length (≥ 30,
        ≤ 400).
    fidelity : float, optional
        Weight λ of the fidelity term (dimensionless coordinates, point spacing ~1/n).
    solver : str, optional
        ``"CLARABEL"`` (default) or ``"OSQP"``.
    max_iterations : int, optional
        Maximum smoothing solves.

    Returns
    -------
    PlanResult

    Raises
    ------
    ConfigError
        Bad arguments, or start/goal inside an obstacle's margin.
    InfeasibleError
        No route exists on the grid, or the smoother is infeasible.
    """
    a, b = _point(start, "start"), _point(goal, "goal")
    obs = _obstacles(obstacles)
    if not (isinstance(margin, int | float) and math.isfinite(margin) and margin > 0):
        raise ConfigError(f"margin must be a positive clearance in m, got {margin!r}")
    for name, p in (("start", a), ("goal", b)):
        if obs.shape[0]:
            gap = np.linalg.norm(obs[:, :2] - p, axis=1) - obs[:, 2]
            if np.any(gap < margin):
                j = int(np.argmin(gap))
                raise ConfigError(
                    f"{name} {p.tolist()} is {gap[j] * 1e6:.2f} um from obstacle {j}'s edge, "
                    f"inside the {margin * 1e6:.2f} um margin; move it or reduce the margin"
                )
    box = _planning_box(a, b, obs, margin, bounds)
    size = max(box[1] - box[0], box[3] - box[2])
    h_grid = size / 200.0 if resolution is None else float(resolution)
    if not (math.isfinite(h_grid) and h_grid > 0):
        raise ConfigError(f"resolution must be positive (m), got {resolution!r}")
    max_iterations = positive_int(max_iterations, "max_iterations", minimum=1)
    if not (isinstance(fidelity, int | float) and math.isfinite(fidelity) and fidelity >= 0):
        raise ConfigError(f"fidelity must be >= 0, got {fidelity!r}")

    # 1. A* on the occupancy grid
    xs = np.arange(box[0], box[1] + 0.5 * h_grid, h_grid)
    ys = np.arange(box[2], box[3] + 0.5 * h_grid, h_grid)
    if xs.size * ys.size > 4_000_000:
        raise ConfigError("planning grid too fine (> 4e6 cells); increase resolution")
    allowance = 0.25 * margin + h_grid
    rho_plan = obs[:, 2] + margin + allowance
    gx, gy = np.meshgrid(xs, ys)
    free = np.ones(gx.shape, dtype=bool)
    for (cx, cy, _), rho in zip(obs, rho_plan, strict=True):
        free &= (gx - cx) ** 2 + (gy - cy) ** 2 >= rho**2

    def cell(p: np.ndarray) -> tuple[int, int]:
        return (int(round((p[1] - box[2]) / h_grid)), int(round((p[0] - box[0]) / h_grid)))

    cs, cg = cell(a), cell(b)
    free[cs] = free[cg] = True
    cells = _astar(free, cs, cg)
    route = np.array([[xs[c[1]], ys[c[0]]] for c in cells])
    route[0], route[-1] = a, b

    # 2. line-of-sight shortcutting against the slightly smaller planning radius
    shortcut = ReferencePath(_line_of_sight(route, obs, obs[:, 2] + margin + 0.5 * allowance))
    if n_points is None:
        n_points = int(np.clip(math.ceil(shortcut.length / (0.5 * margin)), 30, 400))
    n_points = positive_int(n_points, "n_points", minimum=3)
    initial = shortcut.resample(n_points)

    # 3. convex smoothing in dimensionless coordinates
    origin = np.array([box[0], box[2]])
    scale = size
    smoother = PathSmoother(n_points, obs.shape[0])
    obs_s = obs.copy()
    obs_s[:, :2] = (obs[:, :2] - origin) / scale
    obs_s[:, 2] = obs[:, 2] / scale
    ref = (initial.points - origin) / scale
    lin_at = ref
    h_seg = 1.5 * initial.length / (n_points - 1)
    result_pts = initial.points
    report: SolveReport | None = None
    iterations = 0
    for iterations in range(1, max_iterations + 1):  # noqa: B007
        rho = np.sqrt((obs[:, 2] + margin) ** 2 + (0.5 * h_seg) ** 2) / scale
        # Any values: mypy would match **dict[str, ndarray] against solve's own keywords
        params: dict[str, Any] = smoother.linearise(lin_at, obs_s, rho)
        report = smoother.solve(
            solver,
            weighted_reference=math.sqrt(fidelity) * ref,
            sqrt_fidelity=math.sqrt(fidelity),
            start=(a - origin) / scale,
            goal=(b - origin) / scale,
            **params,
        )
        if report.status not in ("optimal", "optimal_inaccurate"):
            raise InfeasibleError(
                f"plan_path: smoothing problem status {report.status!r} with {solver}; "
                f"{report.message}"
            )
        pts = np.asarray(report.primal["points"]) * scale + origin
        pts[0], pts[-1] = a, b
        result_pts = pts
        achieved = clearance(pts, obs)
        if achieved >= margin:
            break
        lin_at = (pts - origin) / scale
        h_seg = max(h_seg, float(np.max(np.linalg.norm(np.diff(pts, axis=0), axis=1))))
    assert report is not None
    path = ReferencePath(result_pts)
    turns = path.turning_angles()
    return PlanResult(
        path=path,
        initial=initial,
        clearance=clearance(path, obs),
        margin=float(margin),
        initial_clearance=clearance(initial, obs),
        smoothness=_smoothness(path),
        initial_smoothness=_smoothness(initial),
        max_turn=float(np.max(np.abs(turns))) if turns.size else 0.0,
        iterations=iterations,
        report=report,
    )
