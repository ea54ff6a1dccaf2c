"""The per-tick fast paths give the same bits as the numpy code they stand in for."""

from __future__ import annotations

import math

import numpy as np
import pytest

import helixopt.control.paths as paths
from helixopt.control.controllers import SVRFeedforward
from helixopt.control.paths import ReferencePath

UM = 1e-6


def _paths() -> list[ReferencePath]:
    return [
        ReferencePath.line((0, 0), (5e-3, 0), 101),
        ReferencePath.arc((0, 0), 60 * UM, -np.pi / 2, 1.5 * np.pi, 200),
        ReferencePath.polyline([[0, 0], [20 * UM, 0], [20 * UM, 5 * UM], [0, 5 * UM]]),  # U-turn
        ReferencePath.polyline([[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]]),  # closed: ties
        ReferencePath.sine((0, 0), (1e-3, 0), 50 * UM, n=40),
    ]


def _key(path: ReferencePath, pos: np.ndarray, hint: float | None, window: float | None) -> tuple:
    try:
        pp = path.nearest(pos, hint=hint, window=window)
    except ValueError as exc:  # a window past the path's end: both paths raise alike
        return (type(exc).__name__,)
    return (
        pp.segment,
        pp.fraction,
        math.copysign(1.0, pp.fraction),
        pp.projection.tobytes(),
        pp.distance,
        pp.tangent,
        pp.arclength,
    )


def test_nearest_compiled_scan_equals_the_numpy_path(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(7)
    n = 0
    for path in _paths():
        length, scale = path.length, float(np.max(np.abs(path.points)))
        for _ in range(600):
            pos = path.points[rng.integers(path.n_points)].copy()
            if rng.random() > 0.05:  # else exactly on a vertex
                pos += rng.standard_normal(2) * scale * 10.0 ** rng.uniform(-4, 0)
            hint = None if rng.random() < 0.2 else float(rng.uniform(-0.1, 1.1) * length)
            window = None if rng.random() < 0.2 else float(length * 10.0 ** rng.uniform(-3, 0))
            monkeypatch.setattr(paths, "_SCALAR_SEGMENTS", 10**9)
            fast = _key(path, pos, hint, window)
            monkeypatch.setattr(paths, "_SCALAR_SEGMENTS", -1)
            assert fast == _key(path, pos, hint, window)
            n += len(fast) > 1
    assert n > 2000  # most cases project (the rest raise on both paths)


def _random_path(rng: np.random.Generator) -> ReferencePath:
    """A random polyline: a random walk, a closed one (ties at its ends) or one on a grid."""
    n = int(rng.integers(2, 400))
    kind = rng.integers(3)
    if kind == 0:
        pts = np.cumsum(rng.standard_normal((n, 2)) * 10.0 ** rng.uniform(-7, 0), axis=0)
    elif kind == 1:  # a closed loop: its first and last points coincide
        a = np.sort(rng.uniform(0, 2 * np.pi, n))
        r = 10.0 ** rng.uniform(-5, -3) * (1 + 0.3 * rng.random(n))
        pts = np.column_stack([r * np.cos(a), r * np.sin(a)])
        pts = np.vstack([pts, pts[:1]])
    else:  # grid points: exactly equal distances to several segments
        steps = rng.integers(-1, 2, (n, 2)) * 1e-6
        pts = np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)])
    keep = np.concatenate([[True], np.any(np.diff(pts, axis=0) != 0, axis=1)])
    pts = pts[keep]
    if len(pts) < 2:
        pts = np.array([[0.0, 0.0], [1e-6, 0.0]])
    return ReferencePath(pts)


def test_compiled_scan_equals_the_numpy_path_on_random_paths(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    rng = np.random.default_rng(11)
    n = 0
    for _ in range(150):
        path = _random_path(rng)
        length, scale = path.length, float(np.max(np.abs(path.points)))
        for _ in range(40):
            pos = path.points[rng.integers(path.n_points)].copy()
            if rng.random() > 0.1:  # else exactly on a vertex
                pos += rng.standard_normal(2) * max(scale, 1e-9) * 10.0 ** rng.uniform(-4, 0)
            hint = None if rng.random() < 0.2 else float(rng.uniform(-0.1, 1.1) * length)
            window = None if rng.random() < 0.2 else float(length * 10.0 ** rng.uniform(-3, 0))
            monkeypatch.setattr(paths, "_SCALAR_SEGMENTS", 1 << 62)
            fast = _key(path, pos, hint, window)
            monkeypatch.setattr(paths, "_SCALAR_SEGMENTS", -1)
            assert fast == _key(path, pos, hint, window)
            n += len(fast) > 1
    assert n > 4000


def test_nearest_many_equals_nearest_point_by_point(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(8)
    monkeypatch.setattr(paths, "_SCALAR_SEGMENTS", -1)  # the numpy reference
    monkeypatch.setattr(paths, "_MANY_PAIRS", 500)  # several chunks
    for path in _paths():
        scale = float(np.max(np.abs(path.points)))
        idx = rng.integers(path.n_points, size=300)
        pos = path.points[idx] + rng.standard_normal((300, 2)) * scale * 0.05
        pos[::29] = path.points[idx[::29]]
        pos[::31, 1] = np.nan
        dist, seg, arc = path.nearest_many(pos)
        for k, p in enumerate(pos):
            if not np.all(np.isfinite(p)):
                assert seg[k] == -1 and np.isnan(dist[k]) and np.isnan(arc[k])
                continue
            pp = path.nearest(p)
            assert (seg[k], dist[k], arc[k]) == (pp.segment, pp.distance, pp.arclength)


class _Map:
    def predict(self, a: np.ndarray) -> np.ndarray:
        return a + 0.8 * np.sin(2 * a) + 0.05 * np.cos(5 * a + 1)


@pytest.mark.parametrize("size", [16, 1000, 4096])
def test_feedforward_table_lookup_equals_np_interp(size: int) -> None:
    ff = SVRFeedforward(_Map(), table_size=size)
    rng = np.random.default_rng(9)
    grid = ff._grid
    xs = np.concatenate(
        [
            rng.uniform(-math.pi, math.pi, 20000),
            grid,
            np.nextafter(grid, 10.0),
            np.nextafter(grid, -10.0),
            [-4.0, 4.0, math.inf, -math.inf, math.nan],
        ]
    )
    want = np.interp(xs, grid, ff._vals)
    got = np.array([ff.feedforward(float(x)) for x in xs])
    assert got.tobytes() == want.tobytes()
    assert ff.feedforward(np.float64(0.25)) == float(np.interp(0.25, grid, ff._vals))
