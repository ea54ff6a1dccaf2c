"""Tests of the VRFT cvxpy problem (helixopt.convex.vrft) against closed forms and peers."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize
from hypothesis import given, settings
from hypothesis import strategies as st

from helixopt.convex.base import COMPARISON_TOL
from helixopt.convex.vrft import VRFTProblem, compress_least_squares
from helixopt.core.exceptions import ConfigError, InfeasibleError

TOL = COMPARISON_TOL["CLARABEL"]


def _data(rng: np.random.Generator, n: int = 400, p: int = 3) -> tuple[np.ndarray, np.ndarray]:
    Phi = rng.normal(size=(n, p)) @ np.diag(np.arange(1, p + 1))
    b = Phi @ rng.normal(size=p) + 0.3 * rng.normal(size=n)
    return Phi, b


def _lsq(Phi: np.ndarray, b: np.ndarray) -> dict[str, object]:
    R, c, r2 = compress_least_squares(Phi, b)
    return {"R": R, "c": c, "r2": r2}


def test_compressed_and_full_forms_equal_numpy_lstsq(rng: np.random.Generator) -> None:
    Phi, b = _data(rng)
    ref, res, *_ = np.linalg.lstsq(Phi, b, rcond=None)
    full = VRFTProblem(3, n_samples=b.size).solve(Phi=Phi, b=b)
    R, c, r2 = compress_least_squares(Phi, b)
    comp = VRFTProblem(3).solve(R=R, c=c, r2=r2)
    for rep in (full, comp):
        assert rep.ok
        np.testing.assert_allclose(rep.primal["theta"], ref, atol=1e-7)
        # the objective is the VRFT cost itself, constant included
        assert rep.objective == pytest.approx(float(res[0]) / b.size, rel=1e-7)
    assert comp.objective == pytest.approx(full.objective, rel=1e-7)


def test_compressed_iv_equals_closed_form_iv(rng: np.random.Generator) -> None:
    Phi, b = _data(rng)
    Z = Phi + rng.normal(size=Phi.shape)
    R, c, r2 = compress_least_squares(Phi, b, instruments=Z)
    assert r2 == 0.0
    rep = VRFTProblem(3).solve(R=R, c=c, r2=r2)
    np.testing.assert_allclose(rep.primal["theta"], np.linalg.solve(Z.T @ Phi, Z.T @ b), atol=1e-7)


def test_resolve_with_new_data_does_not_recompile(rng: np.random.Generator) -> None:
    prob = VRFTProblem(3, n_freq=4, lower=[0], upper=[0, 1])
    assert prob.is_dpp()
    vals = dict(
        delta_re0=np.zeros(4),
        delta_im0=np.zeros(4),
        delta_re=np.zeros((4, 3)),
        delta_im=np.zeros((4, 3)),
        delta_n=0.5,
        theta_lower=[-10.0],
        theta_upper=[10.0, 10.0],
    )
    first = prob.solve(**_lsq(*_data(rng)), **vals)
    second = prob.solve(**_lsq(*_data(rng)), **vals)
    assert first.ok and second.ok
    assert first.recompiled and not second.recompiled


def test_gain_box_matches_scipy_lsq_linear(rng: np.random.Generator) -> None:
    Phi, b = _data(rng)
    lo, hi = np.array([-0.2, -np.inf, 0.0]), np.array([0.2, 0.1, np.inf])
    peer = scipy.optimize.lsq_linear(Phi, b, bounds=(lo, hi), tol=1e-12).x
    prob = VRFTProblem(3, lower=[0, 2], upper=[0, 1])
    R, c, r2 = compress_least_squares(Phi, b)
    rep = prob.solve(R=R, c=c, r2=r2, theta_lower=lo[[0, 2]], theta_upper=hi[[0, 1]])
    assert rep.ok
    np.testing.assert_allclose(rep.primal["theta"], peer, atol=1e-6)
    assert rep.max_residual <= TOL


_BOX_PROBLEM = VRFTProblem(3, lower=[0, 1, 2], upper=[0, 1, 2])


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    lo=st.lists(st.floats(-2.0, 0.0), min_size=3, max_size=3),
    width=st.lists(st.floats(0.0, 2.0), min_size=3, max_size=3),
)
def test_box_property_limits_hold_and_match_peer(seed: int, lo: list, width: list) -> None:
    rng = np.random.default_rng(seed)
    Phi, b = _data(rng, n=60)
    lo_a = np.asarray(lo)
    hi_a = lo_a + np.asarray(width)
    rep = _BOX_PROBLEM.solve(**_lsq(Phi, b), theta_lower=lo_a, theta_upper=hi_a)
    assert rep.ok
    th = rep.primal["theta"]
    assert np.all(th >= lo_a - 1e-7) and np.all(th <= hi_a + 1e-7)
    peer = scipy.optimize.lsq_linear(Phi, b, bounds=(lo_a, hi_a + 1e-12), tol=1e-12).x
    # objective values agree to the solver's relative accuracy (costs here are O(10))
    cost, cost_peer = np.mean((b - Phi @ th) ** 2), np.mean((b - Phi @ peer) ** 2)
    assert cost <= cost_peer * (1 + 1e-7)
    np.testing.assert_allclose(th, peer, atol=1e-5)


def test_stability_cones_hold_and_agree_with_scs(rng: np.random.Generator) -> None:
    Phi, b = _data(rng)
    k = 30
    re, im = rng.normal(size=(k, 3)), rng.normal(size=(k, 3))
    vals = dict(
        **_lsq(Phi, b),
        delta_re0=rng.normal(size=k) * 0.1,
        delta_im0=rng.normal(size=k) * 0.1,
        delta_re=re,
        delta_im=im,
        delta_n=0.3,
    )
    prob = VRFTProblem(3, n_freq=k)
    rep = prob.solve(**vals)
    th = rep.primal["theta"]
    mag = np.hypot(vals["delta_re0"] - re @ th, vals["delta_im0"] - im @ th)
    assert rep.ok and mag.max() <= 0.3 + 1e-7
    # unconstrained LS violates it, so the cone binds
    th_ls = np.linalg.lstsq(Phi, b, rcond=None)[0]
    assert np.hypot(vals["delta_re0"] - re @ th_ls, vals["delta_im0"] - im @ th_ls).max() > 0.3
    assert "stability" in rep.active()
    scs = VRFTProblem(3, n_freq=k).solve("SCS", **vals)
    np.testing.assert_allclose(th, scs.primal["theta"], atol=50 * COMPARISON_TOL["SCS"])


def test_robust_stability_adds_the_band_and_tail_and_agrees_with_direct_cvxpy(
    rng: np.random.Generator,
) -> None:
    """robust=True: |δ̂_k(θ)| + ‖F_k θ‖ + τ ≤ δ_N, against the same problem written directly."""
    import cvxpy as cp

    Phi, b = _data(rng)
    k, p = 30, 3
    re, im = rng.normal(size=(k, p)), rng.normal(size=(k, p))
    factors = 0.05 * rng.normal(size=(k, p, p))
    vals = dict(
        **_lsq(Phi, b),
        delta_re0=rng.normal(size=k) * 0.1,
        delta_im0=rng.normal(size=k) * 0.1,
        delta_re=re,
        delta_im=im,
        delta_n=0.4,
        band_factor=factors.reshape(k * p, p),
        band_tail=0.05,
    )
    rep = VRFTProblem(p, n_freq=k, robust=True).solve(**vals)
    th = rep.primal["theta"]
    mag = np.hypot(vals["delta_re0"] - re @ th, vals["delta_im0"] - im @ th)
    level = mag + np.linalg.norm(factors @ th, axis=1) + 0.05
    assert rep.ok and level.max() <= 0.4 + 1e-7 and "stability" in rep.active()
    t = cp.Variable(p)
    cons = [
        cp.norm(cp.hstack([vals["delta_re0"][i] - re[i] @ t, vals["delta_im0"][i] - im[i] @ t]))
        + cp.norm(factors[i] @ t)
        + 0.05
        <= 0.4
        for i in range(k)
    ]
    direct = cp.Problem(cp.Minimize(cp.sum_squares(Phi @ t - b) / b.size), cons)
    direct.solve(solver="CLARABEL")
    np.testing.assert_allclose(th, t.value, atol=1e-5)


@pytest.mark.parametrize("order", [1, 2, 3])
def test_zero_location_keeps_zeros_inside_radius(order: int, rng: np.random.Generator) -> None:
    p = order + 1
    n = 300
    Phi = rng.normal(size=(n, p))
    # a target whose LS numerator has zeros far outside the disc
    theta_bad = np.poly(np.full(order, 1.8))
    b = Phi @ theta_bad
    rho = 0.8
    prob = VRFTProblem(p, zero_radius=rho)
    rep = prob.solve(**_lsq(Phi, b))
    assert rep.ok
    th = rep.primal["theta"]
    assert th[0] > 0
    assert np.abs(np.roots(th)).max() <= rho + 1e-5
    assert "zero_location" in rep.active()


def test_stability_triangle_is_exact_for_order_2() -> None:
    # z^2 + a1 z + a2 has its zeros in the unit disc iff |a2| <= 1 and |a1| <= 1 + a2
    prob = VRFTProblem(3, zero_radius=1.0)
    con = prob.constraints["zero_location"]
    theta = prob.variables["theta"]
    rng = np.random.default_rng(3)
    for _ in range(200):
        a1, a2 = rng.uniform(-2.5, 2.5, size=2)
        theta.value = np.array([1.0, a1, a2])
        inside = np.abs(np.roots([1.0, a1, a2])).max() <= 1.0
        satisfied = bool(np.all(con.expr.value <= 1e-12))
        if abs(np.abs(np.roots([1.0, a1, a2])).max() - 1.0) > 1e-6:
            assert satisfied == inside


def test_controller_gain_limit(rng: np.random.Generator) -> None:
    Phi, b = _data(rng)
    resp = rng.normal(size=(2, 3)) + 1j * rng.normal(size=(2, 3))
    th_ls = np.linalg.lstsq(Phi, b, rcond=None)[0]
    cmax = 0.5 * np.abs(resp @ th_ls)
    prob = VRFTProblem(3, n_magnitude=2)
    rep = prob.solve(
        **_lsq(Phi, b),
        cmag_re=resp.real,
        cmag_im=resp.imag,
        cmag_max=cmax,
    )
    assert rep.ok
    assert np.all(np.abs(resp @ rep.primal["theta"]) <= cmax + 1e-7)
    assert "controller_gain" in rep.active()


def test_infeasible_constraints_are_reported_not_zero_filled(rng: np.random.Generator) -> None:
    Phi, b = _data(rng)
    prob = VRFTProblem(3, upper=[0], zero_radius=0.9)
    rep = prob.solve(**_lsq(Phi, b), theta_upper=[-1.0])
    assert rep.status.startswith("infeasible")
    assert rep.primal == {}
    assert "no controller in the class" in rep.message
    with pytest.raises(InfeasibleError, match="slower reference model"):
        rep.raise_for_status()


@pytest.mark.parametrize(
    "kwargs",
    [
        {"n_params": 0},
        {"n_params": 2, "zero_radius": 1.5},
        {"n_params": 2, "zero_radius": 0.5, "gain_sign": 0},
        {"n_params": 2, "lower": [2]},
        {"n_params": 2, "n_freq": -1},
    ],
)
def test_bad_construction_raises_config_error(kwargs: dict) -> None:
    with pytest.raises(ConfigError):
        VRFTProblem(**kwargs)
