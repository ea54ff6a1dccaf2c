"""Paths, tracking errors, the guiding direction n*, and an obstacle-avoiding planner.

This is the outer loop of the paper's cascade (§IV-A, IV-B, eqs. 10–17, Fig. 4): a path is a
sequence of points ``R_1 … R_k`` (metres, world frame, dish centre at the origin); at each tick
the robot's measured position ``P`` is projected onto the nearest segment ``R_j R_{j+1}``
(projection ``D``), which gives

* the yaw error ``E_θ`` (eq. 11): the angle between the segment direction and the measured
  motion direction ``P_{j-2} → P_j``. Eq. 11 as printed (an arccos) is unsigned; here it is
  **signed**, ``E_θ = wrap(θ_motion − θ_segment)``, positive when the motion is turned
  counter-clockwise from the path, so ``|E_θ|`` equals eq. 11;
* the signed distance error ``E_d`` (eq. 12): ``|P D|`` with the sign of the cross product of
  the segment direction and ``P − R_j`` — positive when the robot is on the **left** of the path;
* the guiding direction ``n*`` (eqs. 13 and 17), the desired motion heading handed to the inner
  (heading) loop.

Two forms of ``n*`` are offered (:func:`guiding_direction`):

``"arctan"`` (default)
    Eq. 13: ``θ* = θ_segment − arctan(k E_d / v_f)``, with gain ``k`` (1/s) and propulsion speed
    ``v_f`` (m/s). This is the form whose convergence the paper proves: with it
    ``Ė_d = −k E_d / sqrt(1 + (k E_d / v_f)²)`` (eq. 16), i.e. ``E_d(t) = E_d(0) e^{−kt}`` for
    small errors, and the correction saturates smoothly at 90° far from the path. It is smooth
    at ``E_d = 0``, so measurement noise is not amplified into heading chatter. It is the
    vector ``t̂ + (k / v_f) · P D`` (eq. 17 with ``P D`` *not* normalised).
``"unit"``
    Eq. 17 exactly as printed: ``n* = t̂ + k · P D / ‖P D‖`` with a dimensionless ``k``. The
    correction angle is ``arctan k`` for *any* non-zero distance (45° at ``k = 1``), so the
    distance error decays linearly and the heading chatters across the path; an optional
    ``boundary`` (m) replaces ``‖P D‖`` by ``max(‖P D‖, boundary)`` — a boundary layer inside
    which the correction is proportional.

The planner (:func:`plan_path`, Fig. 13) finds the topology with A* on an occupancy grid around
circular obstacles, shortcuts it by line of sight, and smooths it with an explicit convex
problem (:class:`PathSmoother`): minimise the sum of squared second differences plus a fidelity
term, subject to labelled linear half-planes that keep every point outside every obstacle's
margin, linearised at the initial path (so the problem is a QP and DPP), solved by Clarabel or
OSQP. The achieved clearance is measured on the final polyline and reported.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cvxpy as cp
import numpy as np
from numpy.typing import ArrayLike

from helixopt.convex.base import ConvexProblem, SolveReport
from helixopt.core.exceptions import ConfigError, InfeasibleError

__all__ = [
    "Path",
    "PathPoint",
    "GuidanceOutput",
    "PathFollower",
    "PathSmoother",
    "PlanResult",
    "wrap_angle",
    "errors",
    "guiding_direction",
    "plan_path",
    "clearance",
]

_TWO_PI = 2.0 * math.pi


def wrap_angle(angle: ArrayLike) -> Any:
    """Wrap angles to the interval (−π, π].

    Parameters
    ----------
    angle : float or array_like
        Angles in rad.

    Returns
    -------
    float or numpy.ndarray
        The same angles in (−π, π] (a float for scalar input).
    """
    if isinstance(angle, float | int):
        return math.pi - (math.pi - float(angle)) % _TWO_PI
    a = np.asarray(angle, dtype=float)
    out = np.pi - np.mod(np.pi - a, _TWO_PI)
    return float(out) if out.ndim == 0 else out


def _point(value: ArrayLike, name: str) -> np.ndarray:
    p = np.asarray(value, dtype=float)
    if p.shape != (2,) or not np.all(np.isfinite(p)):
        raise ConfigError(f"{name} must be a finite (x, y) pair in m, got {value!r}")
    return p


# ------------------------------------------------------------------------------------------------
# Paths
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PathPoint:
    """The projection of a position onto a path.

    Attributes
    ----------
    segment : int
        Index ``j`` of the nearest segment ``R_j R_{j+1}``.
    fraction : float
        Position of the projection along the segment, in [0, 1].
    projection : numpy.ndarray
        The projection ``D`` (2,), m.
    distance : float
        Signed distance error ``E_d`` (eq. 12), m; positive on the left of the path.
    tangent : float
        Direction of the segment, rad in (−π, π].
    arclength : float
        Arclength of the projection from the path's start, m.
    """

    segment: int
    fraction: float
    projection: np.ndarray
    distance: float
    tangent: float
    arclength: float


@dataclass(frozen=True, eq=False)
class Path:
    """A planar path: a polyline through ``points`` (k, 2) in m.

    Build with :meth:`line`, :meth:`polyline`, :meth:`spline`, :meth:`sine` or :meth:`arc`.

    Parameters
    ----------
    points : array_like, shape (k, 2)
        Vertices ``R_1 … R_k`` in m; ``k ≥ 2``, finite, no two consecutive points equal.

    Raises
    ------
    ConfigError
        Wrong shape, non-finite values, or a zero-length segment.
    """

    points: np.ndarray
    _seg: np.ndarray = field(init=False, repr=False)
    _len2: np.ndarray = field(init=False, repr=False)
    _cum: np.ndarray = field(init=False, repr=False)
    _tangent: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        pts = np.array(self.points, dtype=float, copy=True)
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2:
            raise ConfigError(f"points must have shape (k, 2) with k >= 2, got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ConfigError("points contain NaN or Inf")
        seg = np.diff(pts, axis=0)
        len2 = np.einsum("ij,ij->i", seg, seg)
        scale = max(float(np.max(np.abs(pts))), 1e-12)
        bad = np.flatnonzero(len2 <= (1e-12 * scale) ** 2)
        if bad.size:
            raise ConfigError(
                f"points {bad[0]} and {bad[0] + 1} coincide (zero-length segment); "
                "remove repeated points"
            )
        cum = np.concatenate([[0.0], np.cumsum(np.sqrt(len2))])
        for arr in (pts, seg, len2, cum):
            arr.setflags(write=False)
        tangent = np.arctan2(seg[:, 1], seg[:, 0])
        tangent.setflags(write=False)
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "_seg", seg)
        object.__setattr__(self, "_len2", len2)
        object.__setattr__(self, "_cum", cum)
        object.__setattr__(self, "_tangent", tangent)

    # -- constructors --------------------------------------------------------------------------
    @classmethod
    def polyline(cls, points: ArrayLike) -> Path:
        """A path through the given vertices (k, 2), m."""
        return cls(np.asarray(points, dtype=float))

    @classmethod
    def line(cls, start: ArrayLike, end: ArrayLike, n: int = 2) -> Path:
        """A straight line from ``start`` to ``end`` (m) with ``n ≥ 2`` equally spaced points."""
        a, b = _point(start, "start"), _point(end, "end")
        n = _count(n, "n", 2)
        s = np.linspace(0.0, 1.0, n)[:, None]
        return cls(a + s * (b - a))

    @classmethod
    def spline(
        cls,
        waypoints: ArrayLike,
        n: int = 200,
        *,
        bc_type: str = "natural",
    ) -> Path:
        """A cubic spline through ``waypoints`` (m), sampled at ``n`` points of equal arclength.

        Parameters
        ----------
        waypoints : array_like, shape (w, 2)
            At least 2 distinct points, m. Parametrised by chord length.
        n : int, optional
            Number of output points.
        bc_type : str, optional
            Boundary condition of :class:`scipy.interpolate.CubicSpline` (``"natural"``,
            ``"not-a-knot"``, ``"clamped"``, or ``"periodic"`` for closed waypoints).

        Returns
        -------
        Path
        """
        from scipy.interpolate import CubicSpline

        w = Path(np.asarray(waypoints, dtype=float)).points
        n = _count(n, "n", 2)
        if w.shape[0] == 2:
            return cls.line(w[0], w[1], n)
        u = Path(w)._cum
        cs = CubicSpline(u, w, axis=0, bc_type=bc_type)
        dense = cs(np.linspace(0.0, u[-1], max(20 * n, 2000)))
        return Path(dense).resample(n)

    @classmethod
    def sine(
        cls,
        start: ArrayLike,
        end: ArrayLike,
        amplitude: float,
        *,
        periods: float = 1.0,
        n: int = 200,
    ) -> Path:
        """A sine curve about the line ``start → end``: offset ``A sin(2π periods s / L)``.

        Parameters
        ----------
        start, end : array_like
            End points in m.
        amplitude : float
            Lateral amplitude ``A`` in m (positive to the left of ``start → end``).
        periods : float, optional
            Number of sine periods along the line.
        n : int, optional
            Number of points (equally spaced along the base line).
        """
        a, b = _point(start, "start"), _point(end, "end")
        if not math.isfinite(amplitude):
            raise ConfigError(f"amplitude must be finite (m), got {amplitude!r}")
        n = _count(n, "n", 2)
        d = b - a
        length = float(np.hypot(*d))
        if length == 0.0:
            raise ConfigError("start and end coincide")
        t = d / length
        normal = np.array([-t[1], t[0]])
        s = np.linspace(0.0, 1.0, n)
        off = amplitude * np.sin(_TWO_PI * periods * s)
        return cls(a + s[:, None] * d + off[:, None] * normal)

    @classmethod
    def arc(
        cls,
        center: ArrayLike,
        radius: float,
        start_angle: float,
        end_angle: float,
        n: int = 100,
    ) -> Path:
        """A circular arc, counter-clockwise when ``end_angle > start_angle`` (rad; radius m)."""
        c = _point(center, "center")
        if not (math.isfinite(radius) and radius > 0):
            raise ConfigError(f"radius must be positive (m), got {radius!r}")
        n = _count(n, "n", 2)
        a = np.linspace(start_angle, end_angle, n)
        return cls(c + radius * np.column_stack([np.cos(a), np.sin(a)]))

    # -- geometry ------------------------------------------------------------------------------
    @property
    def n_points(self) -> int:
        """int: Number of vertices."""
        return int(self.points.shape[0])

    @property
    def length(self) -> float:
        """float: Total arclength, m."""
        return float(self._cum[-1])

    @property
    def arclength(self) -> np.ndarray:
        """numpy.ndarray: Cumulative arclength at each vertex (k,), m."""
        return self._cum

    @property
    def tangent_angles(self) -> np.ndarray:
        """numpy.ndarray: Direction of each segment (k−1,), rad."""
        return self._tangent

    @property
    def start(self) -> np.ndarray:
        """numpy.ndarray: First vertex (2,), m."""
        return self.points[0]

    @property
    def end(self) -> np.ndarray:
        """numpy.ndarray: Last vertex (2,), m."""
        return self.points[-1]

    def point_at(self, s: ArrayLike) -> np.ndarray:
        """Points at arclength ``s`` (m, clipped to [0, length] is *not* done: out of range raises).

        Parameters
        ----------
        s : float or array_like
            Arclength(s) from the start, m, within [0, length].

        Returns
        -------
        numpy.ndarray
            (2,) or (m, 2) points, m.
        """
        s_arr = np.asarray(s, dtype=float)
        tol = 1e-12 * max(self.length, 1.0)
        if np.any(s_arr < -tol) or np.any(s_arr > self.length + tol):
            raise ConfigError(f"arclength must lie in [0, {self.length!r}] m")
        x = np.interp(s_arr, self._cum, self.points[:, 0])
        y = np.interp(s_arr, self._cum, self.points[:, 1])
        return np.stack([x, y], axis=-1)

    def resample(self, n: int) -> Path:
        """The same polyline resampled at ``n`` points of equal arclength (vertices may move)."""
        n = _count(n, "n", 2)
        return Path(self.point_at(np.linspace(0.0, self.length, n)))

    def second_differences(self) -> np.ndarray:
        """``R_{i+1} − 2 R_i + R_{i−1}`` for interior vertices (k−2, 2), m."""
        return self.points[2:] - 2.0 * self.points[1:-1] + self.points[:-2]

    def turning_angles(self) -> np.ndarray:
        """Heading change at each interior vertex (k−2,), rad in (−π, π]."""
        return np.asarray(wrap_angle(np.diff(self._tangent)), dtype=float).reshape(-1)

    def nearest(
        self,
        position: ArrayLike,
        *,
        hint: float | None = None,
        window: float | None = None,
    ) -> PathPoint:
        """Project a position onto the nearest segment.

        Parameters
        ----------
        position : array_like
            ``(x, y)`` in m.
        hint : float, optional
            Arclength (m) of the previous projection; with ``window`` the search is restricted to
            segments overlapping ``[hint − window, hint + window]`` — this keeps a follower on
            its branch of a path that comes back near itself.
        window : float, optional
            Half-width of the search window in m of arclength (``None``: whole path).

        Returns
        -------
        PathPoint
            Segment index, projection, signed distance ``E_d`` (eq. 12), tangent, arclength.
            Where the distances to several segments tie (outside a corner, or the two ends of a
            closed path) the one nearest in arclength to ``hint`` is chosen, else the later.
        """
        p = np.asarray(position, dtype=float)
        if p.shape != (2,):
            raise ConfigError(f"position must be an (x, y) pair in m, got shape {p.shape}")
        lo, hi = 0, self._seg.shape[0]
        if hint is not None and window is not None:
            lo = max(int(np.searchsorted(self._cum, hint - window, side="right")) - 1, 0)
            hi = min(int(np.searchsorted(self._cum, hint + window, side="left")) + 1, hi)
            hi = max(hi, lo + 1)
        base = self.points[lo:hi]
        seg = self._seg[lo:hi]
        rel = p - base
        frac = np.einsum("ij,ij->i", rel, seg) / self._len2[lo:hi]
        np.clip(frac, 0.0, 1.0, out=frac)
        diff = rel - frac[:, None] * seg
        d2 = np.einsum("ij,ij->i", diff, diff)
        m = d2.shape[0]
        j_local = m - 1 - int(np.argmin(d2[::-1]))
        if hint is not None:
            # several equally near segments (a closed path's start and end, a corner): take
            # the one whose projection is nearest in arclength to the hint (later on a tie)
            ties = np.flatnonzero(d2 <= d2[j_local] * (1.0 + 1e-9) + 1e-30)
            if ties.size > 1:
                s_t = self._cum[lo + ties] + frac[ties] * np.sqrt(self._len2[lo + ties])
                gap = np.abs(s_t - hint)
                j_local = int(ties[ties.size - 1 - int(np.argmin(gap[::-1]))])
        j = lo + j_local
        t = float(frac[j_local])
        seg_j = seg[j_local]
        proj = base[j_local] + t * seg_j
        dist = math.sqrt(float(d2[j_local]))
        cross = seg_j[0] * rel[j_local, 1] - seg_j[1] * rel[j_local, 0]
        signed = dist if cross >= 0.0 else -dist
        arclen = float(self._cum[j] + t * math.sqrt(float(self._len2[j])))
        return PathPoint(j, t, proj, signed, float(self._tangent[j]), arclen)

    def nearest_many(self, positions: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised global :meth:`nearest` for many positions (no search window).

        Parameters
        ----------
        positions : array_like (m, 2)
            Positions in m (rows with NaN give NaN outputs and segment −1).

        Returns
        -------
        distance : numpy.ndarray (m,)
            Signed ``E_d``, m.
        segment : numpy.ndarray (m,) of int
            Nearest segment (ties: the later one).
        arclength : numpy.ndarray (m,)
            Arclength of each projection, m.
        """
        p = np.asarray(positions, dtype=float)
        if p.ndim != 2 or p.shape[1] != 2:
            raise ConfigError(f"positions must have shape (m, 2), got {p.shape}")
        m = p.shape[0]
        dist = np.full(m, np.nan)
        seg_idx = np.full(m, -1, dtype=np.int64)
        arc = np.full(m, np.nan)
        ok = np.all(np.isfinite(p), axis=1)
        rows = np.flatnonzero(ok)
        k = self._seg.shape[0]
        chunk = max(1, 2_000_000 // max(k, 1))
        for start in range(0, rows.size, chunk):
            r = rows[start : start + chunk]
            rel = p[r, None, :] - self.points[None, :-1, :]  # (c, k, 2)
            frac = np.einsum("ckj,kj->ck", rel, self._seg) / self._len2
            np.clip(frac, 0.0, 1.0, out=frac)
            diff = rel - frac[..., None] * self._seg
            d2 = np.einsum("ckj,ckj->ck", diff, diff)
            j = k - 1 - np.argmin(d2[:, ::-1], axis=1)
            ar = np.arange(r.size)
            t = frac[ar, j]
            cross = self._seg[j, 0] * rel[ar, j, 1] - self._seg[j, 1] * rel[ar, j, 0]
            dd = np.sqrt(d2[ar, j])
            dist[r] = np.where(cross >= 0.0, dd, -dd)
            seg_idx[r] = j
            arc[r] = self._cum[j] + t * np.sqrt(self._len2[j])
        return dist, seg_idx, arc

    def __repr__(self) -> str:
        return f"Path({self.n_points} points, length {self.length * 1e6:.1f} um)"


def _count(n: Any, name: str, minimum: int) -> int:
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or int(n) < minimum:
        raise ConfigError(f"{name} must be an integer >= {minimum}, got {n!r}")
    return int(n)


def _motion_angle(motion_direction: ArrayLike | float | None) -> float:
    if motion_direction is None:
        return math.nan
    m = np.asarray(motion_direction, dtype=float)
    if m.ndim == 0:
        return float(m)
    if m.shape != (2,):
        raise ConfigError(
            f"motion_direction must be an angle (rad) or a (dx, dy) vector, got shape {m.shape}"
        )
    if not np.any(m):
        return math.nan
    return math.atan2(float(m[1]), float(m[0]))


def errors(
    path: Path,
    position: ArrayLike,
    motion_direction: ArrayLike | float | None,
    *,
    hint: float | None = None,
    window: float | None = None,
) -> tuple[float, float, int]:
    """Yaw error ``E_θ`` (eq. 11) and signed distance error ``E_d`` (eq. 12).

    Parameters
    ----------
    path : Path
        The path.
    position : array_like
        Measured position ``P_j`` in m.
    motion_direction : float or array_like or None
        Measured motion direction, as an angle (rad) or a displacement vector
        ``P_{j-2} → P_j`` (m). ``None`` or a zero vector gives ``E_θ = nan``.
    hint, window : float, optional
        Restrict the nearest-segment search (see :meth:`Path.nearest`).

    Returns
    -------
    E_theta : float
        ``wrap(θ_motion − θ_segment)`` in rad (signed; ``|E_θ|`` is eq. 11).
    E_d : float
        Signed distance to the nearest segment, m; positive on the left of the path.
    segment : int
        Index ``j`` of the nearest segment.
    """
    if not isinstance(path, Path):
        raise ConfigError(
            f"path must be a helixopt.control.guidance.Path, got {type(path).__name__}"
        )
    pp = path.nearest(position, hint=hint, window=window)
    heading = _motion_angle(motion_direction)
    e_theta = wrap_angle(heading - pp.tangent) if math.isfinite(heading) else math.nan
    return e_theta, pp.distance, pp.segment


_FORMS = ("arctan", "unit")


def _direction_from(
    pp: PathPoint,
    position: np.ndarray,
    k: float,
    form: str,
    speed: float | None,
    boundary: float,
) -> float:
    if form == "arctan":
        assert speed is not None
        return wrap_angle(pp.tangent - math.atan(k * pp.distance / speed))
    # eq. 17 as printed: t_hat + k * PD / |PD|
    pd = pp.projection - position
    norm = math.hypot(pd[0], pd[1])
    denom = max(norm, boundary)
    vx, vy = math.cos(pp.tangent), math.sin(pp.tangent)
    if denom > 0.0:
        vx += k * pd[0] / denom
        vy += k * pd[1] / denom
    if vx == 0.0 and vy == 0.0:  # k = 1 exactly opposite: fall back to the tangent
        return pp.tangent
    return math.atan2(vy, vx)


def _check_guidance(k: float, form: str, speed: float | None, boundary: float | None) -> float:
    if not (isinstance(k, int | float) and math.isfinite(k) and k >= 0):
        raise ConfigError(f"k must be a finite gain >= 0, got {k!r}")
    if form not in _FORMS:
        raise ConfigError(f"form must be one of {_FORMS}, got {form!r}")
    if form == "arctan":
        if speed is None or not (math.isfinite(speed) and speed > 0):
            raise ConfigError(
                "form='arctan' (eq. 13) needs the propulsion speed v_f > 0 in m/s via speed=...; "
                "or use form='unit' (eq. 17 as printed)"
            )
    b = 0.0 if boundary is None else float(boundary)
    if not (math.isfinite(b) and b >= 0):
        raise ConfigError(f"boundary must be >= 0 (m), got {boundary!r}")
    return b


def guiding_direction(
    path: Path,
    position: ArrayLike,
    k: float = 1.0,
    *,
    form: str = "arctan",
    speed: float | None = None,
    boundary: float | None = None,
    hint: float | None = None,
    window: float | None = None,
) -> float:
    """Desired motion heading ``n*`` at ``position`` (eqs. 13 and 17).

    Parameters
    ----------
    path : Path
        The path.
    position : array_like
        Measured position in m.
    k : float, optional
        Gain: 1/s for ``form="arctan"`` (the distance error decays as ``e^{−kt}``, eq. 16);
        dimensionless for ``form="unit"``.
    form : {"arctan", "unit"}, optional
        ``"arctan"``: eq. 13, ``θ* = θ_seg − arctan(k E_d / v_f)`` (default; see the module
        notes for why). ``"unit"``: eq. 17 as printed, ``t̂ + k · PD/‖PD‖``.
    speed : float, optional
        Propulsion speed ``v_f`` in m/s (required by ``"arctan"``).
    boundary : float, optional
        For ``"unit"``: boundary-layer width in m (``PD/max(‖PD‖, boundary)``); default 0.
    hint, window : float, optional
        Restrict the nearest-segment search (see :meth:`Path.nearest`).

    Returns
    -------
    float
        The desired heading in rad, (−π, π].
    """
    b = _check_guidance(k, form, speed, boundary)
    p = np.asarray(position, dtype=float)
    pp = path.nearest(p, hint=hint, window=window)
    return _direction_from(pp, p, float(k), form, speed, b)


@dataclass(frozen=True)
class GuidanceOutput:
    """One tick of the outer loop.

    Attributes
    ----------
    desired_heading : float
        ``n*`` as an angle, rad.
    distance : float
        Signed distance error ``E_d`` at the measured position, m.
    tangent : float
        Direction of the nearest segment, rad.
    segment : int
        Nearest segment index.
    arclength : float
        Arclength of the projection, m.
    progress : float
        ``arclength / path.length`` in [0, 1].
    finished : bool
        The projection has reached the end of the path (within the follower's tolerance).
    """

    desired_heading: float
    distance: float
    tangent: float
    segment: int
    arclength: float
    progress: float
    finished: bool


class PathFollower:
    """The outer loop: measured position → desired heading, with progress and finish detection.

    Parameters
    ----------
    path : Path
        The path to follow.
    k : float, optional
        Guidance gain (see :func:`guiding_direction`); 1/s for the default arctan form.
    speed : float, optional
        Propulsion speed ``v_f`` in m/s (required by ``form="arctan"``).
    form : {"arctan", "unit"}, optional
        Form of ``n*``.
    boundary : float, optional
        Boundary layer of the ``"unit"`` form, m.
    finish_tolerance : float, optional
        The path counts as finished once the projection is within this arclength (m) of the end.
    window : float, optional
        Half-width (m of arclength) of the nearest-segment search around the last projection
        (the first search is around the start); ``None`` searches the whole path each tick.
        Ties between equally near segments go to the one nearest in arclength to the last
        projection, so a closed path is started at its start, not finished at once.
    """

    def __init__(
        self,
        path: Path,
        k: float = 1.0,
        *,
        speed: float | None = None,
        form: str = "arctan",
        boundary: float | None = None,
        finish_tolerance: float = 1e-6,
        window: float | None = None,
    ) -> None:
        if not isinstance(path, Path):
            raise ConfigError(f"path must be a Path, got {type(path).__name__}")
        self._boundary = _check_guidance(k, form, speed, boundary)
        if not (math.isfinite(finish_tolerance) and finish_tolerance >= 0):
            raise ConfigError(f"finish_tolerance must be >= 0 (m), got {finish_tolerance!r}")
        if window is not None and not (math.isfinite(window) and window > 0):
            raise ConfigError(f"window must be > 0 (m) or None, got {window!r}")
        self.path = path
        self.k = float(k)
        self.speed = speed
        self.form = form
        self.finish_tolerance = float(finish_tolerance)
        self.window = window
        self._hint: float | None = 0.0

    def reset(self) -> None:
        """Forget the last projection (the next search starts from the path's start)."""
        self._hint = 0.0

    def __call__(self, position: ArrayLike) -> GuidanceOutput:
        """Guidance for one measured position (m)."""
        p = np.asarray(position, dtype=float)
        pp = self.path.nearest(p, hint=self._hint, window=self.window)
        self._hint = pp.arclength
        heading = _direction_from(pp, p, self.k, self.form, self.speed, self._boundary)
        length = self.path.length
        finished = pp.arclength >= length - self.finish_tolerance
        return GuidanceOutput(
            heading,
            pp.distance,
            pp.tangent,
            pp.segment,
            pp.arclength,
            pp.arclength / length,
            finished,
        )


# ------------------------------------------------------------------------------------------------
# Obstacle-avoiding planner (Fig. 13)
# ------------------------------------------------------------------------------------------------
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


def clearance(path: Path | ArrayLike, obstacles: ArrayLike) -> float:
    """Smallest distance from the polyline to any obstacle's edge, m (exact, segment-wise).

    Parameters
    ----------
    path : Path or array_like (k, 2)
        The polyline, m.
    obstacles : array_like (m, 3)
        Circles ``(x, y, r)`` in m.

    Returns
    -------
    float
        ``min over obstacles and segments of dist(centre, segment) − r`` (negative if the path
        enters an obstacle; ``inf`` without obstacles).
    """
    pts = path.points if isinstance(path, Path) else np.asarray(path, dtype=float)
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
        n = _count(n, "n", 3)
        m = _count(n_obstacles, "n_obstacles", 0)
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


@dataclass(frozen=True)
class PlanResult:
    """The outcome of :func:`plan_path`.

    Attributes
    ----------
    path : Path
        The smoothed path, m.
    initial : Path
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

    path: Path
    initial: Path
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


def _smoothness(p: Path) -> float:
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
    if bounds is None:
        lo = np.minimum(a, b)
        hi = np.maximum(a, b)
        if obs.shape[0]:
            lo = np.minimum(lo, (obs[:, :2] - (obs[:, 2:3] + margin)).min(axis=0))
            hi = np.maximum(hi, (obs[:, :2] + (obs[:, 2:3] + margin)).max(axis=0))
        pad = 0.2 * max(float(np.max(hi - lo)), margin)
        box = (lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad)
    else:
        box = tuple(float(v) for v in bounds)
        if len(box) != 4 or not (box[0] < box[1] and box[2] < box[3]):
            raise ConfigError(f"bounds must be (xmin, xmax, ymin, ymax) in m, got {bounds!r}")
        for name, p in (("start", a), ("goal", b)):
            if not (box[0] <= p[0] <= box[1] and box[2] <= p[1] <= box[3]):
                raise ConfigError(f"{name} lies outside bounds {box!r}")
    size = max(box[1] - box[0], box[3] - box[2])
    h_grid = size / 200.0 if resolution is None else float(resolution)
    if not (math.isfinite(h_grid) and h_grid > 0):
        raise ConfigError(f"resolution must be positive (m), got {resolution!r}")
    max_iterations = _count(max_iterations, "max_iterations", 1)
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
    rho_los = obs[:, 2] + margin + 0.5 * allowance
    keep = [0]
    i = 0
    while i < len(route) - 1:
        j = len(route) - 1
        while j > i + 1 and not _segment_clear(route[i], route[j], obs, rho_los):
            j -= 1
        keep.append(j)
        i = j
    shortcut = Path(route[keep])
    if n_points is None:
        n_points = int(np.clip(math.ceil(shortcut.length / (0.5 * margin)), 30, 400))
    n_points = _count(n_points, "n_points", 3)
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
        params = smoother.linearise(lin_at, obs_s, rho)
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
    path = Path(result_pts)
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
