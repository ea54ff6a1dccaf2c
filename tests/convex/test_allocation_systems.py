"""Allocation on calibrated N-coil systems: real time vs an independent cvxpy QP, offset, cap."""

from __future__ import annotations

from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest
from allocation_peer import cvxpy_allocation
from scipy.optimize import linprog

import helixopt
from helixopt.convex.allocation import CoilAllocation
from helixopt.convex.reach import isotropic_reach, max_field_along, reach_table, rotating_reach
from helixopt.core.exceptions import ConfigError, OutOfReachError
from helixopt.hardware.coils import in_plane_axis
from helixopt.hardware.system import CoilSystem
from helixopt.solvers.allocator import SCALE_BACKOFF, Allocator

SYNTHETIC = (
    Path(__file__).resolve().parents[1] / "hardware" / "data" / "synthetic_order3_offset.yaml"
)
P = np.array([2e-3, -1e-3, 1e-3])


def _independent_scale(system: CoilSystem, B: np.ndarray, p: np.ndarray) -> float:
    """max s s.t. G I + B_off = s B under the same limits (and s |B| <= max_field)."""
    n = system.n_coils
    cur, s = cp.Variable(n), cp.Variable()
    G = system.field_matrix(p) * 1e3
    off = system.offset_field(p) * 1e3
    R = np.asarray(system.resistance)
    cons = [G @ cur + off == s * B * 1e3, cp.abs(cur) <= system.max_current, s >= 0]
    cons.append(s * np.linalg.norm(B) <= system.max_field)
    if system.failed:
        cons.append(cur[list(system.failed)] == 0)
    if system.max_power is not None:
        cons.append(cp.sum(cp.multiply(R, cp.square(cur))) <= system.max_power)
    cp.Problem(cp.Maximize(s), cons).solve(
        solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10
    )
    return float(s.value)


def _systems() -> dict[str, CoilSystem]:
    return {
        "octomag": CoilSystem.from_file("octomag", max_field="60 mT"),  # reach: the currents
        "octomag_capped_failed": CoilSystem.from_file("octomag", max_power=150.0, failed=[4]),
        "navion": CoilSystem.from_file("navion"),
        "synthetic_offset": CoilSystem.from_file(
            SYNTHETIC, max_current="8 A", max_power=250.0, max_field="40 mT"
        ),
    }


SYSTEMS = _systems()


def _requests(system: CoilSystem, p: np.ndarray, fractions: np.ndarray, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(len(fractions), 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    reach = Allocator(system, p=p).reach(d)
    return d * (reach * fractions)[:, None]


@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_allocate_equals_an_independent_cvxpy_qp(name: str) -> None:
    system = SYSTEMS[name]
    B = _requests(system, P, np.array([0.1, 0.3, 0.6, 0.9, 0.97, 0.995, 0.999]), seed=2)
    out = helixopt.allocate(system, B, p=P)
    saturated = 0
    for b, cur in zip(B, out, strict=True):
        ref = cvxpy_allocation(system, b, P)
        assert ref is not None
        np.testing.assert_allclose(cur, ref, atol=1e-6)
        # forward field of the returned currents equals the request, offset included
        np.testing.assert_allclose(system.field(cur, P), b, atol=1e-9, rtol=0)
        saturated += bool(np.any(np.abs(cur) >= system.max_current * (1 - 1e-9)))
    if system.n_coils > 3 and system.max_power is None:
        assert saturated >= 1  # near the reach a current limit binds (the QP path)
    # single-sample path = batch path
    np.testing.assert_allclose(Allocator(system, p=P)(B[-1]), out[-1], atol=1e-9)
    # the cvxpy problem of helixopt agrees as well
    prob = CoilAllocation(system, p=P)
    for b, cur in zip(B[-3:], out[-3:], strict=True):
        np.testing.assert_allclose(prob.allocate(b).primal["currents"], cur, atol=1e-6)


@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_scale_policy_beyond_reach_matches_independent_lp(name: str) -> None:
    system = SYSTEMS[name]
    B = _requests(system, P, np.array([1.05, 1.3, 2.0]), seed=4)
    alloc = Allocator(system, p=P, policy="scale")
    res = alloc.solve(B)
    prob = CoilAllocation(system, p=P, policy="scale")
    for k, b in enumerate(B):
        s_ref = _independent_scale(system, b, P)
        assert res.scale[k] == pytest.approx(s_ref * (1 - SCALE_BACKOFF), rel=1e-7)
        # at the scaled target the power cap is active to 2e-7; the least power there is the
        # same with or without the cap, so the peer solves it without the (degenerate) cone
        ref = cvxpy_allocation(system.replace(max_power=None), res.scale[k] * b, P)
        np.testing.assert_allclose(res.currents[k], ref, atol=1e-6)
        if system.max_power is not None:
            assert system.power(res.currents[k]) <= system.max_power * (1 + 1e-9)
        np.testing.assert_allclose(system.field(res.currents[k], P), res.scale[k] * b, atol=1e-9)
        rep = prob.allocate(b)
        assert rep.info["scale"] == pytest.approx(res.scale[k], rel=1e-6)
    with pytest.raises(OutOfReachError, match="beyond reach"):
        Allocator(system, p=P).solve(B[:1])


def test_power_cap_is_labelled_and_named_when_it_binds() -> None:
    nav = SYSTEMS["navion"]
    prob = CoilAllocation(nav)
    assert "power" in prob.constraints and prob.is_dpp()
    # the current box allows more than the power cap along this direction
    u = np.array([0.0, 1.0, 0.0])
    box = max_field_along(nav.replace(max_power=None), u, field_limit=False)
    capped = max_field_along(nav, u, field_limit=False)
    assert capped < box
    b = u * 0.5 * (capped + min(box, nav.max_field))
    if np.linalg.norm(b) <= nav.max_field:
        with pytest.raises(OutOfReachError, match="power"):
            prob.allocate(b)
        with pytest.raises(OutOfReachError, match="power cap"):
            helixopt.allocate(nav, b)
    rep = prob.allocate(b * 0.5)
    assert rep.ok and nav.power(rep.primal["currents"]) <= nav.max_power * (1 + 1e-9)
    # real-time reach with the power cap equals the cvxpy reach LP (a cone program)
    assert Allocator(nav).reach(u) == pytest.approx(min(capped, nav.max_field), rel=1e-6)
    with pytest.raises(ConfigError, match="least_squares"):
        Allocator(nav, policy="least_squares")


def _lp_reach(system: CoilSystem, u: np.ndarray, p: np.ndarray) -> float:
    """Reach along u under the current box alone, offset included, with scipy's HiGHS."""
    G = system.field_matrix(p)
    off = system.offset_field(p)
    bounds = [(0, 0) if k in system.failed else (-m, m) for k, m in enumerate(system.max_current)]
    res = linprog(
        np.r_[np.zeros(system.n_coils), -1.0],
        A_eq=np.hstack([G, -u[:, None]]) * 1e3,
        b_eq=-off * 1e3,
        bounds=bounds + [(0, None)],
        method="highs",
    )
    return float(res.x[-1])


@pytest.mark.parametrize("name", ["synthetic_offset", "octomag_capped_failed", "navion"])
def test_exact_reach_with_offset_against_scipy(name: str) -> None:
    system = SYSTEMS[name]
    rng = np.random.default_rng(7)
    d = rng.normal(size=(12, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    exact = reach_table(system, d, P, field_limit=False)
    lp = np.array([_lp_reach(system, u, P) for u in d])
    np.testing.assert_allclose(exact, lp, rtol=1e-7)
    np.testing.assert_allclose(
        Allocator(system.replace(max_power=None), p=P)._reach_box(d), lp, rtol=1e-7
    )
    iso = isotropic_reach(system, P, field_limit=False)
    assert iso <= exact.min() * (1 + 1e-9)
    axis = in_plane_axis(0.3)
    rot = rotating_reach(system, axis, P, field_limit=False)
    _, ring = helixopt.rotating_field(axis, 1.0, 1.0, rate=720.0, n=720)
    sampled = reach_table(system, ring, P, field_limit=False).min()
    assert rot <= sampled * (1 + 1e-9) and sampled == pytest.approx(rot, rel=2e-3)


def test_offset_is_subtracted_and_least_squares_sees_it() -> None:
    system = SYSTEMS["synthetic_offset"].replace(max_power=None)
    off = system.offset_field(P)
    assert np.linalg.norm(off) > 1e-5
    b = np.array([5e-3, -2e-3, 8e-3])
    cur = helixopt.allocate(system, b, p=P)
    np.testing.assert_allclose(system.field_matrix(P) @ cur + off, b, atol=1e-12)
    assert np.linalg.norm(system.field_matrix(P) @ cur - b) > 1e-5  # ignoring it would miss
    far = b / np.linalg.norm(b) * 0.2
    ls = Allocator(system, p=P, policy="least_squares")
    f_rt = ls.closest_field(far)
    rep = CoilAllocation(system, p=P, policy="least_squares").allocate(far)
    np.testing.assert_allclose(
        f_rt, rep.info["least_squares_field"] / (1 - SCALE_BACKOFF), atol=1e-7
    )
    np.testing.assert_allclose(system.field(ls(far), P), f_rt * (1 - SCALE_BACKOFF), atol=1e-10)
