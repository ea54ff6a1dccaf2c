"""Tests of the real-time allocation path (helixopt.solvers.allocator) against the cvxpy problem."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from helixopt.convex.allocation import CoilAllocation
from helixopt.convex.reach import reach_table
from helixopt.core.exceptions import ConfigError, OutOfReachError
from helixopt.hardware.coils import EightCoilSystem, in_plane_axis, rotating_field
from helixopt.solvers.allocator import SCALE_BACKOFF, Allocator, allocate

NOMINAL = EightCoilSystem()


def _requests(
    system: EightCoilSystem, n: int, seed: int, p=None, lo=0.6, hi=1.15, field_limit=False
) -> np.ndarray:
    """Random directions at lo..hi times the reach along them: many saturated, some beyond."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    reach = reach_table(system, d, p, field_limit=field_limit)
    return d * reach[:, None] * rng.uniform(lo, hi, size=(n, 1))


CASES = {
    "nominal": (NOMINAL, None),
    "weighted": (
        EightCoilSystem(resistance=np.linspace(0.5, 2.0, 8), max_current=np.linspace(6, 9, 8)),
        None,
    ),
    "one_failed": (NOMINAL.with_failed([2]), None),
    "two_failed": (NOMINAL.with_failed([2, 5]), None),
    "off_centre": (NOMINAL, np.array([9e-3, -4e-3, 0.0])),
}


@pytest.mark.parametrize("case", list(CASES))
def test_matches_cvxpy_including_saturated_samples(case: str) -> None:
    system, p = CASES[case]
    B = _requests(system, 40, seed=len(case), p=p)
    alloc = Allocator(system, p=p, policy="scale")
    res = alloc.solve(B)
    assert res.saturated.sum() >= 10  # the test set really exercises the QP path
    assert (res.scale < 1).sum() >= 3  # and the scale policy
    prob = CoilAllocation(system, p=p, policy="scale")
    for k in range(len(B)):
        rep = prob.allocate(B[k])
        assert rep.ok
        np.testing.assert_allclose(res.currents[k], rep.primal["currents"], atol=1e-6, rtol=0)
        assert res.scale[k] == pytest.approx(rep.info["scale"], rel=1e-7)
    # the batch and single-sample paths agree
    for k in range(0, len(B), 7):
        np.testing.assert_allclose(alloc(B[k]), res.currents[k], atol=1e-12)
    G = system.field_matrix(p)
    assert np.max(np.linalg.norm(res.currents @ G.T - B * res.scale[:, None], axis=1)) <= 1e-9
    assert np.all(np.abs(res.currents) <= system.max_current + 1e-9)


def test_least_norm_when_nothing_binds_and_raise_policy() -> None:
    G = NOMINAL.field_matrix()
    B = _requests(NOMINAL, 50, seed=3, lo=0.0, hi=0.5)
    np.testing.assert_allclose(allocate(NOMINAL, B), B @ (G.T @ np.linalg.inv(G @ G.T)).T)
    np.testing.assert_allclose(Allocator(NOMINAL).pinv, np.linalg.pinv(G), atol=1e-9)
    beyond = np.vstack([B[:3], 1.3 * _requests(NOMINAL, 1, seed=4, lo=1.0, hi=1.0)])
    with pytest.raises(OutOfReachError, match="request 3 of 4") as err:
        allocate(NOMINAL, beyond)
    assert err.value.requested > err.value.reachable
    with pytest.raises(OutOfReachError, match="beyond reach"):
        allocate(NOMINAL, [0.0, 0.0, 31e-3])  # above the 30 mT field limit


def test_least_squares_policy_matches_cvxpy() -> None:
    system = NOMINAL.with_failed([2, 5])
    B = _requests(system, 6, seed=5, lo=1.05, hi=1.3)
    out = allocate(system, B, policy="least_squares")
    prob = CoilAllocation(system, policy="least_squares")
    alloc = Allocator(system, policy="least_squares")
    for k in range(len(B)):
        rep = prob.allocate(B[k])
        # stage 1, the closest reachable field: the interior point's cone solve is accurate to
        # ~1e-8 T; the projection is at least as close to the request and within its limits
        f_rt = alloc.closest_field(B[k])
        f_cv = rep.info["least_squares_field"] / (1 - SCALE_BACKOFF)
        np.testing.assert_allclose(f_rt, f_cv, atol=1e-7)
        assert np.linalg.norm(f_rt - B[k]) <= np.linalg.norm(f_cv - B[k]) + 1e-12
        assert np.linalg.norm(f_rt) <= system.max_field * (1 + 1e-12)
        # stage 2, the min-power currents for that field, against cvxpy given the same field
        same = prob.solve(B_target_mT=f_rt * (1 - SCALE_BACKOFF) * 1e3)
        np.testing.assert_allclose(out[k], same.primal["currents"], atol=1e-6)
        np.testing.assert_allclose(system.field(out[k]), f_rt * (1 - SCALE_BACKOFF), atol=1e-11)


def test_rotating_field_batch_matches_singles() -> None:
    _, B = rotating_field(in_plane_axis(0.3), 30.0, 27e-3, n=200)
    alloc = Allocator(NOMINAL)
    batch = alloc(B)
    assert alloc.solve(B).saturated.any()
    singles = np.array([alloc(b) for b in B])
    np.testing.assert_allclose(batch, singles, atol=1e-12)
    assert allocate(NOMINAL, B).shape == (200, 8)


def test_daqp_qp_agrees_with_quadprog() -> None:
    quadprog = pytest.importorskip("quadprog")
    alloc = Allocator(NOMINAL)
    B = _requests(NOMINAL, 30, seed=6, lo=0.85, hi=0.99, field_limit=True)
    G = NOMINAL.field_matrix()
    C = np.hstack([G.T * 1e3, np.eye(8), -np.eye(8)])
    for b in B:
        bb = np.concatenate([b * 1e3, -8 * np.ones(8), -8 * np.ones(8)])
        ref = quadprog.solve_qp(np.eye(8), np.zeros(8), C, bb, 3)[0]
        np.testing.assert_allclose(alloc(b), ref, atol=1e-9)


def test_bad_input() -> None:
    alloc = Allocator(NOMINAL)
    with pytest.raises(ConfigError, match="NaN or Inf"):
        alloc([np.nan, 0.0, 0.0])
    with pytest.raises(ConfigError, match="NaN or Inf"):
        alloc(np.array([[0, 0, 1e-3], [np.inf, 0, 0]]))
    with pytest.raises(ConfigError, match=r"B must have shape"):
        alloc(np.zeros((2, 2)))
    with pytest.raises(ConfigError, match="policy"):
        allocate(NOMINAL, [0, 0, 1e-3], policy="clip")
    with pytest.raises(ConfigError, match="outside the workspace"):
        allocate(NOMINAL, [0, 0, 1e-3], p=[0.0, 0.02, 0.0])
    with pytest.raises(ConfigError, match="system"):
        Allocator("coils")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="gradient"):
        Allocator(NOMINAL, gradient="zero")  # type: ignore[call-arg]
    with pytest.raises(TypeError):
        allocate(NOMINAL, [0, 0, 1e-3], solver="OSQP")  # type: ignore[call-arg]


def test_allocate_at_a_point_equals_the_allocator_there() -> None:
    s = EightCoilSystem()
    b = np.array([1e-3, 2e-3, 3e-3])
    a0 = allocate(s, b)
    a1 = allocate(s, b, p=[5e-3, 0.0, 0.0])
    assert not np.allclose(a0, a1)
    np.testing.assert_allclose(a1, Allocator(s, p=[5e-3, 0.0, 0.0])(b), atol=1e-12)
    B = np.array([b, 2 * b])
    np.testing.assert_allclose(
        allocate(s, B, p=[5e-3, 0.0, 0.0]), Allocator(s, p=[5e-3, 0.0, 0.0])(B), atol=1e-12
    )


@pytest.mark.parametrize("case", ["nominal", "weighted", "two_failed", "off_centre"])
def test_compiled_path_equals_the_daqp_reference(case: str) -> None:
    system, p = CASES[case]
    B = _requests(system, 3000, seed=11, p=p, lo=0.5, hi=1.2)
    fast = Allocator(system, p=p, policy="scale")
    slow = Allocator(system, p=p, policy="scale", batch_method="daqp")
    a, b = fast.solve(B), slow.solve(B)
    assert a.saturated.sum() > 300
    np.testing.assert_allclose(a.currents, b.currents, atol=1e-9, rtol=0)
    np.testing.assert_allclose(fast(B), b.currents, atol=1e-9, rtol=0)  # the one-call batch
    # the compiled QP settles every saturated sample itself (DAQP is only the fallback)
    m = len(fast._healthy)
    X, ok = np.empty((int(a.saturated.sum()), m)), np.empty(int(a.saturated.sum()), dtype=bool)
    eff = np.ascontiguousarray(B[a.saturated] * a.scale[a.saturated, None] - fast._off)
    fast._k.solve_qp_batch(eff, fast._W, X, ok)
    assert ok.all()
    with pytest.raises(ConfigError, match="batch_method"):
        Allocator(system, batch_method="cvxpy")


@settings(max_examples=60, deadline=None)
@given(
    v=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(
        lambda v: np.linalg.norm(v) > 0.05
    ),
    frac=st.floats(0.0, 1.0),
)
def test_property_feasible_requests(v: tuple, frac: float) -> None:
    alloc = _ALLOC
    u = np.asarray(v) / np.linalg.norm(v)
    b = u * float(alloc.reach(u)) * frac
    cur = alloc(b)
    assert np.all(np.abs(cur) <= NOMINAL.max_current + 1e-9)
    assert np.linalg.norm(NOMINAL.field_matrix() @ cur - b) <= 1e-9


@settings(max_examples=60, deadline=None)
@given(
    v=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(
        lambda v: np.linalg.norm(v) > 0.05
    ),
    over=st.floats(1.001, 2.0),
)
def test_property_policies_beyond_reach(v: tuple, over: float) -> None:
    alloc = _ALLOC
    u = np.asarray(v) / np.linalg.norm(v)
    reach = float(alloc.reach(u))
    b = u * reach * over
    with pytest.raises(OutOfReachError) as err:
        alloc.solve(b, policy="raise")
    assert err.value.reachable == pytest.approx(reach)
    res = alloc.solve(b, policy="scale")
    s = float(res.scale[0])
    assert s == pytest.approx(1 / over * (1 - 1e-7), rel=1e-9)
    field = NOMINAL.field_matrix() @ res.currents[0]
    assert np.linalg.norm(field - s * b) <= 1e-9  # direction kept, magnitude scaled
    assert np.all(np.abs(res.currents[0]) <= NOMINAL.max_current + 1e-9)


_ALLOC = Allocator(NOMINAL)


def test_solvers_never_import_cvxpy() -> None:
    """The rig runtime imports solvers/: it must load without cvxpy (even lazily)."""
    import subprocess
    import sys

    code = (
        "import sys, numpy as np\n"
        "from helixopt.hardware.coils import EightCoilSystem\n"
        "from helixopt.solvers.allocator import Allocator\n"
        "a = Allocator(EightCoilSystem().with_failed([2, 5]), policy='least_squares')\n"
        "a(np.array([[0.0, 0.0, 40e-3], [0.03, 0.0, 0.0]]))\n"
        "assert 'cvxpy' not in sys.modules, 'cvxpy was imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
