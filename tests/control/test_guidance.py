"""Tests of control.guidance: path geometry, eqs. 11-17, and the convex-smoothed planner."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from helixopt.control.guidance import PathFollower, errors, guiding_direction
from helixopt.control.paths import ReferencePath
from helixopt.control.planner import clearance, plan_path
from helixopt.convex.base import COMPARISON_TOL
from helixopt.convex.path_smoothing import PathSmoother
from helixopt.core.checks import wrap_angle
from helixopt.core.exceptions import ConfigError, InfeasibleError

UM = 1e-6


# -- wrapping --------------------------------------------------------------------------------------
def test_wrap_angle_interval_is_half_open_at_minus_pi() -> None:
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle(2 * math.pi + 0.1) == pytest.approx(0.1)
    a = np.linspace(-20, 20, 1001)
    w = wrap_angle(a)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)


# -- errors on hand-computed geometry --------------------------------------------------------------
def test_errors_on_a_straight_line() -> None:
    path = ReferencePath.line((0, 0), (100 * UM, 0), 11)  # segments of 10 um
    e_theta, e_d, seg = errors(path, (34 * UM, 4 * UM), math.radians(30))
    assert e_d == pytest.approx(4 * UM)  # left of the path: positive
    assert e_theta == pytest.approx(math.radians(30))
    assert seg == 3
    e_theta, e_d, seg = errors(path, (34 * UM, -4 * UM), np.array([1.0, -1.0]))
    assert e_d == pytest.approx(-4 * UM)
    assert e_theta == pytest.approx(-math.pi / 4)
    # eq. 11 (unsigned arccos) equals |E_theta|
    v = np.array([math.cos(2.5), math.sin(2.5)])
    e_theta, _, _ = errors(path, (50 * UM, 0), v)
    assert abs(e_theta) == pytest.approx(math.acos(np.dot(v, [1, 0])))
    assert math.isnan(errors(path, (50 * UM, 0), None)[0])


def test_errors_on_a_diagonal_and_a_reversed_line() -> None:
    path = ReferencePath.line((0, 0), (10 * UM, 10 * UM))
    _, e_d, _ = errors(path, (0, 10 * UM), 0.0)
    assert e_d == pytest.approx(10 * UM / math.sqrt(2))
    rev = ReferencePath.line((10 * UM, 10 * UM), (0, 0))
    e_theta, e_d, _ = errors(rev, (0, 10 * UM), 0.0)
    assert e_d == pytest.approx(-10 * UM / math.sqrt(2))  # now on the right
    assert e_theta == pytest.approx(wrap_angle(0.0 - (-3 * math.pi / 4)))


def test_nearest_segment_of_a_polyline_and_corner_tie() -> None:
    p = ReferencePath.polyline([(0, 0), (10 * UM, 0), (10 * UM, 10 * UM)])
    pp = p.nearest((9 * UM, 4 * UM))
    assert pp.segment == 1 and pp.distance == pytest.approx(1 * UM)  # left of the upward leg
    assert pp.arclength == pytest.approx(14 * UM)
    # outside the corner both segments are at the vertex distance: the later one wins
    pp = p.nearest((12 * UM, -2 * UM))
    assert pp.segment == 1
    assert abs(pp.distance) == pytest.approx(math.hypot(2, 2) * UM)
    # a windowed search stays on its branch
    u_turn = ReferencePath.polyline([(0, 0), (100 * UM, 0), (100 * UM, 4 * UM), (0, 4 * UM)])
    near_start = u_turn.nearest((10 * UM, 2.5 * UM), hint=10 * UM, window=20 * UM)
    assert near_start.segment == 0
    assert u_turn.nearest((10 * UM, 2.5 * UM)).segment == 2


def test_path_constructors_and_validation() -> None:
    line = ReferencePath.line((0, 0), (30 * UM, 40 * UM), 6)
    assert line.length == pytest.approx(50 * UM)
    np.testing.assert_allclose(np.diff(line.arclength), 10 * UM)
    arc = ReferencePath.arc((0, 0), 50 * UM, 0.0, math.pi / 2, 400)
    assert arc.length == pytest.approx(50 * UM * math.pi / 2, rel=1e-5)
    way = np.array([[0, 0], [50, 30], [100, 0], [150, -20]]) * UM
    sp = ReferencePath.spline(way, 300)
    for w in way:
        assert abs(sp.nearest(w).distance) < 0.05 * UM
    steps = np.diff(sp.arclength)
    # equal arclength along the curve; a chord is shorter than its arc by ~(h κ)²/24 ≈ 4e-5 here
    np.testing.assert_allclose(steps, steps.mean(), rtol=1e-4)
    sine = ReferencePath.sine((0, 0), (100 * UM, 0), 10 * UM, periods=1.0, n=401)
    assert sine.points[:, 1].max() == pytest.approx(10 * UM, rel=1e-4)
    assert sine.points[100, 1] == pytest.approx(10 * UM)  # quarter period
    with pytest.raises(ConfigError, match="coincide"):
        ReferencePath.polyline([(0, 0), (0, 0), (1, 1)])
    with pytest.raises(ConfigError, match="shape"):
        ReferencePath.polyline([(0, 0, 0), (1, 1, 1)])
    with pytest.raises(ConfigError, match="NaN"):
        ReferencePath.polyline([(0, 0), (np.nan, 1)])
    with pytest.raises(ConfigError):
        ReferencePath.line((0, 0), (1, 1), n=1)
    with pytest.raises(ConfigError):
        line.point_at(1.0)  # beyond the 50 um length


# -- guiding direction ----------------------------------------------------------------------------
def test_guiding_direction_forms() -> None:
    path = ReferencePath.line((0, 0), (100 * UM, 0))
    v = 3 * UM
    # arctan form (eq. 13): k E_d / v = 1 -> 45 deg towards the path
    assert guiding_direction(path, (50 * UM, 3 * UM), 1.0, speed=v) == pytest.approx(-math.pi / 4)
    assert guiding_direction(path, (50 * UM, -6 * UM), 0.5, speed=v) == pytest.approx(math.pi / 4)
    assert guiding_direction(path, (50 * UM, 3 * UM), 0.0, speed=v) == pytest.approx(0.0)
    # unit form (eq. 17 as printed): arctan(k) whatever the distance
    for d in (0.01, 1.0, 30.0):
        h = guiding_direction(path, (50 * UM, d * UM), 1.0, form="unit")
        assert h == pytest.approx(-math.pi / 4)
    assert guiding_direction(path, (50 * UM, 0.0), 1.0, form="unit") == pytest.approx(0.0)
    # boundary layer: proportional inside it
    h = guiding_direction(path, (50 * UM, 3 * UM), 1.0, form="unit", boundary=6 * UM)
    assert h == pytest.approx(-math.atan(0.5))
    with pytest.raises(ConfigError, match="speed"):
        guiding_direction(path, (0, 0), 1.0)
    with pytest.raises(ConfigError):
        guiding_direction(path, (0, 0), -1.0, speed=v)


def _kinematic_run(form: str, k: float, e0: float, v: float, t_end: float, dt: float = 1e-3):
    """A unicycle that moves exactly along n* (the inner loop is perfect)."""
    path = ReferencePath.line((0, 0), (1.0, 0))
    follower = PathFollower(path, k, speed=v, form=form)
    x, y = 0.0, e0
    ts, es = [], []
    for i in range(int(round(t_end / dt))):
        g = follower((x, y))
        ts.append(i * dt)
        es.append(g.distance)
        # exact integration over dt with the heading held (zero-order hold of the guidance)
        x += v * dt * math.cos(g.desired_heading)
        y += v * dt * math.sin(g.desired_heading)
    return np.array(ts), np.array(es)


def test_arctan_guidance_gives_exponential_decay_eq16() -> None:
    v, k = 38.5 * UM, 1.0
    e0 = 1 * UM  # k E_d / v = 0.026: the small-error regime
    t, e = _kinematic_run("arctan", k, e0, v, 3.0)
    expected = e0 * np.exp(-k * t)
    np.testing.assert_allclose(e, expected, rtol=2e-3, atol=1e-3 * e0)
    # fitted decay rate equals k
    rate = -np.polyfit(t, np.log(e), 1)[0]
    assert rate == pytest.approx(k, rel=2e-3)


def test_arctan_guidance_matches_eq16_for_large_errors() -> None:
    v, k = 38.5 * UM, 2.0
    e0 = 60 * UM  # k E_d / v ≈ 3: far from the linear regime
    t, e = _kinematic_run("arctan", k, e0, v, 3.0, dt=5e-4)
    sol = solve_ivp(
        lambda _t, y: -k * y / np.sqrt(1 + (k * y / v) ** 2),
        (0, 3.0),
        [e0],
        t_eval=t,
        rtol=1e-10,
        atol=1e-14,
    )
    np.testing.assert_allclose(e, sol.y[0], atol=0.02 * UM)


def test_unit_guidance_decays_linearly_then_chatters() -> None:
    v, k = 38.5 * UM, 1.0
    e0 = 20 * UM
    t, e = _kinematic_run("unit", k, e0, v, 2.0)
    # Ė_d = −v sin(arctan k) until the path is reached
    t_hit = e0 / (v * math.sin(math.atan(k)))
    early = t < 0.8 * t_hit
    np.testing.assert_allclose(e[early], e0 - v * math.sin(math.atan(k)) * t[early], atol=0.05 * UM)
    late = t > 1.2 * t_hit
    assert np.max(np.abs(e[late])) < v * 1e-3 * 1.01  # within one step of the path
    assert np.any(np.diff(np.sign(e[late])) != 0)  # ... crossing it back and forth


def test_follower_progress_and_finish() -> None:
    path = ReferencePath.line((0, 0), (100 * UM, 0), 5)
    f = PathFollower(path, 1.0, speed=10 * UM, finish_tolerance=2 * UM)
    g = f((50 * UM, 1 * UM))
    assert g.progress == pytest.approx(0.5) and not g.finished
    assert f((98.5 * UM, 0)).finished
    assert f((120 * UM, 0)).progress == pytest.approx(1.0)


# -- the convex smoother and the planner -----------------------------------------------------------
def test_smoother_is_dpp_labelled_and_matches_least_squares_without_obstacles() -> None:
    n = 12
    s = PathSmoother(n, 0)
    assert s.is_dpp() and s.problem.is_qp()
    assert set(s.constraints) == {"start", "goal"}
    rng = np.random.default_rng(3)
    ref = np.column_stack([np.linspace(0, 1, n), 0.1 * rng.standard_normal(n)])
    lam = 0.3
    rep = s.solve(
        weighted_reference=math.sqrt(lam) * ref,
        sqrt_fidelity=math.sqrt(lam),
        start=ref[0],
        goal=ref[-1],
    )
    assert rep.ok
    # closed form: minimise ||D X||^2 + lam ||X - ref||^2 with the end points fixed
    D = np.zeros((n - 2, n))
    for i in range(n - 2):
        D[i, i : i + 3] = [1, -2, 1]
    H = D.T @ D + lam * np.eye(n)
    free = slice(1, n - 1)
    X = ref.copy()
    rhs = lam * ref[free] - H[free][:, [0, n - 1]] @ ref[[0, n - 1]]
    X[free] = np.linalg.solve(H[free, free], rhs)
    np.testing.assert_allclose(rep.primal["points"], X, atol=1e-7)
    # a re-solve with new data does not recompile
    rep2 = s.solve(weighted_reference=math.sqrt(lam) * ref[::-1], start=ref[-1], goal=ref[0])
    assert rep2.ok and not rep2.recompiled


def test_smoother_obstacle_constraints_keep_points_outside_and_kkt() -> None:
    n = 25
    s = PathSmoother(n, 1)
    assert set(s.constraints) == {"start", "goal", "clear_0"}
    ref = np.column_stack([np.linspace(0, 1, n), np.full(n, 0.2)])
    obs = np.array([[0.5, 0.0, 0.1]])
    rho = np.array([0.25])  # the reference line at y = 0.2 sits inside rho: must be pushed out
    ref[:, 1] = 0.3  # linearise at a feasible line ...
    params = s.linearise(ref, obs, rho)
    rep = s.solve(
        weighted_reference=0.1 * np.column_stack([np.linspace(0, 1, n), np.full(n, 0.2)]),
        sqrt_fidelity=0.1,
        start=[0.0, 0.3],
        goal=[1.0, 0.3],
        **params,
    )
    assert rep.ok
    pts = np.asarray(rep.primal["points"])
    assert np.all(np.linalg.norm(pts - obs[0, :2], axis=1) >= rho[0] - 1e-7)
    # the obstacle constraint is active and its duals are complementary to the slacks
    assert "clear_0" in rep.active()
    u = np.column_stack([params["normal_x_0"], params["normal_y_0"]])
    slack = np.einsum("ij,ij->i", u, pts) - params["offset_0"]
    dual = np.asarray(rep.duals["clear_0"])
    assert np.all(dual >= -1e-8)
    assert np.max(np.abs(dual * slack)) < 1e-7


@pytest.fixture(scope="module")
def planned():
    obstacles = np.array([[60, 3, 18], [125, -12, 14], [95, 35, 10]]) * UM
    margin = 6 * UM
    res = {
        solver: plan_path((0, 0), (190 * UM, 0), obstacles, margin, solver=solver)
        for solver in ("CLARABEL", "OSQP")
    }
    return obstacles, margin, res


def test_planner_clearance_and_smoothness(planned) -> None:
    obstacles, margin, res = planned
    r = res["CLARABEL"]
    assert r.meets_margin and r.clearance >= margin
    assert r.clearance == pytest.approx(clearance(r.path, obstacles))
    np.testing.assert_allclose(r.path.start, (0, 0), atol=1e-12)
    np.testing.assert_allclose(r.path.end, (190 * UM, 0), atol=1e-12)
    # smoothing cuts the curvature energy of the shortcut polyline by a large factor
    assert r.smoothness < 0.2 * r.initial_smoothness
    assert r.max_turn < math.radians(8)
    assert r.report.ok and r.report.solver == "CLARABEL"
    assert any(label.startswith("clear_") for label in r.report.active())
    # the detour is short: within 30 % of the straight line
    assert r.path.length < 1.3 * 190 * UM


def test_planner_second_solver_agrees(planned) -> None:
    obstacles, margin, res = planned
    a, b = res["CLARABEL"], res["OSQP"]
    assert b.report.solver == "OSQP" and b.meets_margin
    if a.iterations == b.iterations:
        size = 1.2 * 230 * UM  # the planner's length scale (≈ padded box)
        tol = 20 * COMPARISON_TOL["OSQP"] * size
        np.testing.assert_allclose(b.path.points, a.path.points, atol=tol)


def test_planner_errors() -> None:
    obstacles = np.array([[50, 0, 10]]) * UM
    with pytest.raises(ConfigError, match="margin"):
        plan_path((42 * UM, 0), (100 * UM, 0), obstacles, 5 * UM)
    ring = (
        np.array(
            [[50 + 30 * math.cos(a), 30 * math.sin(a), 9] for a in np.linspace(0, 2 * math.pi, 24)]
        )
        * UM
    )
    with pytest.raises(InfeasibleError, match="no obstacle-free route"):
        plan_path((50 * UM, 0), (200 * UM, 0), ring, 3 * UM)
    with pytest.raises(ConfigError):
        plan_path((0, 0), (1, 0), [(0.5, 0.5, -1.0)], 0.1)
    with pytest.raises(ConfigError):
        plan_path((0, 0), (1, 0), [], 0.0)
    # no obstacles: a straight, exactly feasible path
    r = plan_path((0, 0), (100 * UM, 0), np.zeros((0, 3)), 5 * UM)
    assert math.isinf(r.clearance)
    assert np.max(np.abs(r.path.points[:, 1])) < 1e-9


def test_follower_on_a_closed_path_starts_at_the_start() -> None:
    circle = ReferencePath.arc((0, 0), 60 * UM, -math.pi / 2, 1.5 * math.pi, 200)
    assert np.allclose(circle.start, circle.end)
    for window in (None, 1.0):
        f = PathFollower(circle, 1.0, speed=40 * UM, window=window)
        g = f((0.0, -60 * UM))
        assert g.arclength == pytest.approx(0.0, abs=1e-12) and not g.finished
        # counter-clockwise: along the first chord, half an angular step above +x
        assert g.desired_heading == pytest.approx(0.5 * 2 * math.pi / 199, abs=1e-9)


def test_distance_error_property_against_the_point_line_formula() -> None:
    from hypothesis import given, settings
    from hypothesis import strategies as st

    coord = st.floats(-500.0, 500.0, allow_nan=False)

    @settings(max_examples=200, deadline=None)
    @given(coord, coord, coord, coord, st.floats(0.05, 0.95), st.floats(-80.0, 80.0))
    def check(ax, ay, bx, by, s, off):
        a, b = np.array([ax, ay]) * UM, np.array([bx, by]) * UM
        length = np.linalg.norm(b - a)
        if length < 1 * UM:
            return
        t = (b - a) / length
        nrm = np.array([-t[1], t[0]])
        p = a + s * (b - a) + off * UM * nrm  # projection inside the segment
        path = ReferencePath.line(a, b)
        _, e_d, _ = errors(path, p, None)
        # |E_d| = |cross(b − a, p − a)| / |b − a|, positive on the left
        cross = (b - a)[0] * (p - a)[1] - (b - a)[1] * (p - a)[0]
        assert e_d == pytest.approx(cross / length, abs=1e-12)

    check()
