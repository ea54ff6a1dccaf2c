"""Reference paths: polylines through points in m, with projection onto the nearest segment.

A :class:`ReferencePath` is the sequence of points ``R_1 … R_k`` of the paper's outer loop
(§IV-A, Fig. 4), in metres in the world frame (dish centre at the origin). Its
:meth:`ReferencePath.nearest` gives the projection ``D`` of a position ``P`` onto the nearest
segment, the signed distance error ``E_d`` (eq. 12) and the segment's direction, which
:mod:`helixopt.control.guidance` turns into the guiding direction ``n*``.
"""

from __future__ import annotations

import math
from bisect import bisect_left, bisect_right
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from helixopt.core.checks import positive_int, wrap_angle
from helixopt.core.exceptions import ConfigError
from helixopt.core.jit import compiled_on_first_use

__all__ = ["ReferencePath", "PathPoint", "Path"]

_TWO_PI = 2.0 * math.pi

#: Most segments :meth:`ReferencePath.nearest` scans with its compiled loop (:func:`_scan`,
#: about 3 µs a call with 100-200 segments, against 25-70 µs for the numpy path, which the
#: tests use as the reference by setting this to -1).
_SCALAR_SEGMENTS = 1 << 62

#: (position, segment) pairs per chunk of :meth:`ReferencePath.nearest_many`: its temporaries
#: stay in cache (2000 positions × 100 segments: 2.5 ms, against 9 ms in one chunk).
_MANY_PAIRS = 10_000

#: Largest coordinate (m) of a path and a position for the plain-float scan: far below the
#: overflow of the products it forms, so it never meets Inf or NaN.
_SCALAR_BOUND = 1e100


def _point(value: ArrayLike, name: str) -> np.ndarray:
    p = np.asarray(value, dtype=float)
    if p.shape != (2,) or not np.all(np.isfinite(p)):
        raise ConfigError(f"{name} must be a finite (x, y) pair in m, got {value!r}")
    return p


def _scan(
    rows: np.ndarray,
    cum: np.ndarray,
    lo: int,
    hi: int,
    px: float,
    py: float,
    hint: float,
    use_hint: bool,
) -> tuple[int, float, float]:
    """The nearest of segments ``lo:hi`` to ``(px, py)``: its index, fraction and squared distance.

    The numpy path of :meth:`ReferencePath.nearest` in scalar steps, to the bit: each product
    sum is formed as ``einsum`` forms it (``0 + a₀b₀ + a₁b₁``), the clip and the last-of-equal
    minimum as ``np.clip`` and ``argmin`` over the reversed array; with ``use_hint``, of the
    segments within the tie tolerance the one whose projection is nearest in arclength to
    ``hint`` (the later on a tie). Positions and the path are bounded (:data:`_SCALAR_BOUND`),
    so nothing is NaN. Compiled by :func:`_scan_kernel`.
    """
    fracs = np.empty(hi - lo)
    d2s = np.empty(hi - lo)
    best = math.inf
    j = 0
    for i in range(hi - lo):
        rx = px - rows[lo + i, 0]
        ry = py - rows[lo + i, 1]
        sx, sy = rows[lo + i, 2], rows[lo + i, 3]
        fr = (0.0 + rx * sx + ry * sy) / rows[lo + i, 4]
        if fr < 0.0:
            fr = 0.0
        elif fr > 1.0:
            fr = 1.0
        dx = rx - fr * sx
        dy = ry - fr * sy
        d2 = 0.0 + dx * dx + dy * dy
        if d2 <= best:
            best, j = d2, i
        fracs[i] = fr
        d2s[i] = d2
    if use_hint:
        limit = best * (1.0 + 1e-9) + 1e-30
        if np.sum(d2s <= limit) > 1:
            gap = math.inf
            for i in range(hi - lo):
                if d2s[i] <= limit:
                    g = abs(cum[lo + i] + fracs[i] * math.sqrt(rows[lo + i, 4]) - hint)
                    if g <= gap:
                        gap, j = g, i
    return lo + j, fracs[j], d2s[j]


#: :func:`_scan` compiled by numba (imported on first use: ``import`` stays light).
_scan_kernel = compiled_on_first_use(_scan)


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
class ReferencePath:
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
    _rows: np.ndarray = field(init=False, repr=False)
    _cum_list: list[float] = field(init=False, repr=False)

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
        # per segment (start x, y, direction x, y, squared length) for nearest()'s compiled scan
        rows = np.column_stack([pts[:-1, 0], pts[:-1, 1], seg[:, 0], seg[:, 1], len2])
        rows.setflags(write=False)
        object.__setattr__(self, "_rows", rows if scale <= _SCALAR_BOUND else rows[:0])
        object.__setattr__(self, "_cum_list", cum.tolist())

    # -- constructors --------------------------------------------------------------------------
    @classmethod
    def polyline(cls, points: ArrayLike) -> ReferencePath:
        """A path through the given vertices (k, 2), m."""
        return cls(np.asarray(points, dtype=float))

    @classmethod
    def line(cls, start: ArrayLike, end: ArrayLike, n: int = 2) -> ReferencePath:
        """A straight line from ``start`` to ``end`` (m) with ``n ≥ 2`` equally spaced points."""
        a, b = _point(start, "start"), _point(end, "end")
        n = positive_int(n, "n", minimum=2)
        s = np.linspace(0.0, 1.0, n)[:, None]
        return cls(a + s * (b - a))

    @classmethod
    def spline(
        cls,
        waypoints: ArrayLike,
        n: int = 200,
        *,
        bc_type: str = "natural",
    ) -> ReferencePath:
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
        ReferencePath
        """
        from scipy.interpolate import CubicSpline

        w = ReferencePath(np.asarray(waypoints, dtype=float)).points
        n = positive_int(n, "n", minimum=2)
        if w.shape[0] == 2:
            return cls.line(w[0], w[1], n)
        u = ReferencePath(w)._cum
        cs = CubicSpline(u, w, axis=0, bc_type=bc_type)
        dense = cs(np.linspace(0.0, u[-1], max(20 * n, 2000)))
        return ReferencePath(dense).resample(n)

    @classmethod
    def sine(
        cls,
        start: ArrayLike,
        end: ArrayLike,
        amplitude: float,
        *,
        periods: float = 1.0,
        n: int = 200,
    ) -> ReferencePath:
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
        n = positive_int(n, "n", minimum=2)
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
    ) -> ReferencePath:
        """A circular arc, counter-clockwise when ``end_angle > start_angle`` (rad; radius m)."""
        c = _point(center, "center")
        if not (math.isfinite(radius) and radius > 0):
            raise ConfigError(f"radius must be positive (m), got {radius!r}")
        n = positive_int(n, "n", minimum=2)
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

    def corners(self, min_turn: float) -> tuple[np.ndarray, np.ndarray]:
        """The vertices that turn by at least ``min_turn``: their arclengths and turns.

        Parameters
        ----------
        min_turn : float
            Smallest ``|turn|`` of a corner, rad (``> 0``). A finely sampled smooth curve turns
            by a few degrees per vertex and has no corners.

        Returns
        -------
        arclength : numpy.ndarray
            Arclength of each corner from the start, m, increasing.
        turn : numpy.ndarray
            Signed turn at each corner, rad in (−π, π] (positive counter-clockwise).
        """
        if not (math.isfinite(min_turn) and min_turn > 0.0):
            raise ConfigError(f"min_turn must be a finite angle > 0 (rad), got {min_turn!r}")
        turn = self.turning_angles()
        idx = np.flatnonzero(np.abs(turn) >= min_turn)
        return self._cum[idx + 1].copy(), turn[idx].copy()

    def corner_radii(self, tolerance: float) -> np.ndarray:
        """Largest fillet radius at each interior vertex that stays within ``tolerance`` of it.

        A circular arc tangent to both segments of a vertex that turns by ``Δ`` passes
        ``r (1/cos(Δ/2) − 1)`` from the vertex (its farthest point from the polyline); the
        radius here makes that ``tolerance``, and is capped so the arc's tangent points lie on
        the first half of the shorter neighbouring segment.

        Parameters
        ----------
        tolerance : float
            Largest distance of the fillet from the vertex, m (``> 0``).

        Returns
        -------
        numpy.ndarray
            (k−2,) radii in m (``inf`` where the path goes straight on).
        """
        if not (math.isfinite(tolerance) and tolerance > 0.0):
            raise ConfigError(f"tolerance must be a finite length > 0 (m), got {tolerance!r}")
        turn = np.abs(self.turning_angles())
        seg_len = np.sqrt(self._len2)
        half = 0.5 * np.minimum(seg_len[:-1], seg_len[1:])
        with np.errstate(divide="ignore", invalid="ignore"):
            r_tol = tolerance / (1.0 / np.cos(turn / 2.0) - 1.0)
            r_len = half / np.tan(turn / 2.0)
        return np.where(turn > 1e-9, np.minimum(r_tol, r_len), np.inf)

    def round_corners(self, tolerance: float, *, points_per_radian: int = 24) -> ReferencePath:
        """The path with each corner replaced by a tangent arc within ``tolerance`` of it.

        Each interior vertex turning by ``Δ`` gets the arc of :meth:`corner_radii` (its
        farthest point is ``tolerance`` from the vertex, or less where a short segment caps
        the radius), sampled at ``points_per_radian`` points per radian of turn; the ends and
        the straight stretches are kept. The rounded path never leaves the band of half-width
        ``tolerance`` around the original one.

        Parameters
        ----------
        tolerance : float
            Largest distance from each vertex, m (``> 0``).
        points_per_radian : int, optional
            Arc sampling (≥ 2).

        Returns
        -------
        ReferencePath
        """
        radii = self.corner_radii(tolerance)
        ppr = positive_int(points_per_radian, "points_per_radian", minimum=2)
        pts, seg = self.points, self._seg
        unit = seg / np.sqrt(self._len2)[:, None]
        out = [pts[0]]
        for i, r in enumerate(radii):
            v = pts[i + 1]
            if not math.isfinite(r):
                out.append(v)
                continue
            u0, u1 = unit[i], unit[i + 1]
            delta = float(wrap_angle(math.atan2(u1[1], u1[0]) - math.atan2(u0[1], u0[0])))
            back = r * math.tan(abs(delta) / 2.0)
            a, b = v - back * u0, v + back * u1
            side = 1.0 if delta > 0 else -1.0
            normal = side * np.array([-u0[1], u0[0]])
            centre = a + r * normal
            phi0 = math.atan2(a[1] - centre[1], a[0] - centre[0])
            m = max(2, int(math.ceil(abs(delta) * ppr)) + 1)
            phis = phi0 + np.linspace(0.0, delta, m)
            arc = centre + r * np.column_stack([np.cos(phis), np.sin(phis)])
            arc[0], arc[-1] = a, b
            for q in arc:
                if np.hypot(*(q - out[-1])) > 1e-9 * max(self.length, 1e-12):
                    out.append(q)
        if np.hypot(*(pts[-1] - out[-1])) > 1e-9 * max(self.length, 1e-12):
            out.append(pts[-1])
        else:
            out[-1] = pts[-1]
        return ReferencePath(np.array(out))

    def resample(self, n: int) -> ReferencePath:
        """The same polyline resampled at ``n`` points of equal arclength (vertices may move)."""
        n = positive_int(n, "n", minimum=2)
        return ReferencePath(self.point_at(np.linspace(0.0, self.length, n)))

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
            a, b = hint - window, hint + window
            if math.isfinite(a) and math.isfinite(b):  # bisect = searchsorted on finite keys
                lo = max(bisect_right(self._cum_list, a) - 1, 0)
                hi = min(bisect_left(self._cum_list, b) + 1, hi)
            else:
                lo = max(int(np.searchsorted(self._cum, a, side="right")) - 1, 0)
                hi = min(int(np.searchsorted(self._cum, b, side="left")) + 1, hi)
            hi = max(hi, lo + 1)
        if hi - lo <= _SCALAR_SEGMENTS and hi <= len(self._rows):
            px, py = float(p[0]), float(p[1])
            if abs(px) <= _SCALAR_BOUND and abs(py) <= _SCALAR_BOUND:
                if hint is None or math.isfinite(hint):
                    return self._nearest_scalar(px, py, lo, hi, hint)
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

    def _nearest_scalar(
        self, px: float, py: float, lo: int, hi: int, hint: float | None
    ) -> PathPoint:
        """:meth:`nearest` over segments ``lo:hi`` by the compiled :func:`_scan`, to the bit."""
        j, t, d2 = _scan_kernel()(
            self._rows, self._cum, lo, hi, px, py, 0.0 if hint is None else hint, hint is not None
        )
        bx, by, sx, sy, l2 = self._rows[j].tolist()
        dist = math.sqrt(d2)
        cross = sx * (py - by) - sy * (px - bx)
        signed = dist if cross >= 0.0 else -dist
        arclen = self._cum_list[j] + t * math.sqrt(l2)
        proj = np.array([bx + t * sx, by + t * sy])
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
        bx, by = self.points[:-1, 0], self.points[:-1, 1]
        sx, sy = self._seg[:, 0], self._seg[:, 1]
        chunk = max(1, _MANY_PAIRS // max(k, 1))
        for start in range(0, rows.size, chunk):
            r = rows[start : start + chunk]
            # (c, k) planes per coordinate; the sums formed as nearest() forms them
            rx = p[r, 0, None] - bx
            ry = p[r, 1, None] - by
            frac = rx * sx
            frac += 0.0  # einsum's 0 + a0b0 + a1b1 (a -0 product gives +0)
            frac += ry * sy
            frac /= self._len2
            np.clip(frac, 0.0, 1.0, out=frac)
            dx = rx - frac * sx
            dy = ry - frac * sy
            d2 = dx * dx
            d2 += dy * dy
            j = k - 1 - np.argmin(d2[:, ::-1], axis=1)
            ar = np.arange(r.size)
            t = frac[ar, j]
            cross = sx[j] * ry[ar, j] - sy[j] * rx[ar, j]
            dd = np.sqrt(d2[ar, j])
            dist[r] = np.where(cross >= 0.0, dd, -dd)
            seg_idx[r] = j
            arc[r] = self._cum[j] + t * np.sqrt(self._len2[j])
        return dist, seg_idx, arc

    def __repr__(self) -> str:
        return f"ReferencePath({self.n_points} points, length {self.length * 1e6:.1f} um)"


#: The former name of :class:`ReferencePath` (``helixopt.Path``).
Path = ReferencePath
