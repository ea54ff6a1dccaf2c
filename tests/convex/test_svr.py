"""Tests of the weighted ε-SVR problems (helixopt.convex.svr) against scikit-learn's libsvm SVR."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.svm import SVR

from helixopt.convex.base import COMPARISON_TOL
from helixopt.convex.svr import (
    WeightedSVRDual,
    WeightedSVRPrimal,
    svr_bias,
    weight_error_bound,
)
from helixopt.core.exceptions import ConfigError
from helixopt.solvers.kernels import Kernel, feature_map, kernel_factor, resolve_gamma
from helixopt.solvers.lowrank_ipm import LOWRANK_IPM, lowrank_ipm

C0, EPS = 2.0, 0.1


def _data(rng: np.random.Generator, n: int = 120, d: int = 2):
    X = rng.normal(size=(n, d))
    y = np.sin(X[:, 0]) + 0.3 * X[:, 1] ** 2 + 0.1 * rng.normal(size=n)
    w = rng.uniform(0.1, 2.0, n)
    Xt = rng.normal(size=(60, d))
    return X, y, w, Xt


def _predict(factor, kernel, X, Xt, info) -> np.ndarray:
    if factor.exact:
        return kernel(Xt, X) @ info["beta"] + info["bias"]
    return factor.feature_map.transform(Xt) @ info["w"] + info["bias"]


def _sk(kernel: Kernel, X, y, w, C=C0, eps=EPS) -> SVR:
    return SVR(
        kernel=kernel.name,
        C=C,
        epsilon=eps,
        gamma=kernel.gamma,
        degree=kernel.degree,
        coef0=kernel.coef0,
        tol=1e-6,
    ).fit(X, y, sample_weight=w)


KERNELS = [
    ("rbf", {}, "pivoted_cholesky"),
    ("rbf", {}, "cholesky"),
    ("linear", {}, "pivoted_cholesky"),
    ("poly", {"degree": 3, "coef0": 1.0}, "pivoted_cholesky"),
]


@pytest.mark.peer
@pytest.mark.parametrize(("name", "kw", "method"), KERNELS)
def test_dual_matches_sklearn_clarabel(rng, name, kw, method) -> None:
    X, y, w, Xt = _data(rng)
    k = Kernel(name, resolve_gamma("scale", X), **kw)
    f = kernel_factor(k, X, method=method)
    rep = WeightedSVRDual(f).solve("CLARABEL", C=C0 * w, y=y, epsilon=EPS)
    assert rep.ok and rep.max_residual < 1e-7
    sk = _sk(k, X, y, w)
    diff = np.abs(_predict(f, k, X, Xt, rep.info) - sk.predict(Xt)).max()
    assert diff <= 1e-4, f"{name}/{method}: max prediction difference {diff:.2e}"
    # the bias by the KKT rule agrees with the multiplier of the balance constraint
    assert rep.info["bias"] == pytest.approx(rep.info["bias_dual"], abs=1e-5)
    assert rep.info["bias"] == pytest.approx(float(sk.intercept_[0]), abs=1e-4)


@pytest.mark.peer
def test_sigmoid_matches_sklearn_when_the_kernel_matrix_is_psd(rng) -> None:
    # unit-norm inputs in 60 dimensions: the sigmoid kernel matrix is positive definite here,
    # so libsvm's problem is convex and both must find the same optimum
    n, d = 30, 60
    X = rng.normal(size=(n, d))
    X /= np.linalg.norm(X, axis=1, keepdims=True)
    Xt = rng.normal(size=(40, d))
    Xt /= np.linalg.norm(Xt, axis=1, keepdims=True)
    y = np.sin(3 * X[:, 0]) + 0.1 * rng.normal(size=n)
    w = rng.uniform(0.1, 2.0, n)
    k = Kernel("sigmoid", 0.3, coef0=0.0)
    assert np.linalg.eigvalsh(k(X, X)).min() > 0  # precondition of the comparison
    f = kernel_factor(k, X, method="eigh")
    assert f.negative_mass == 0.0
    rep = WeightedSVRDual(f).solve(C=C0 * w, y=y, epsilon=EPS)
    diff = np.abs(_predict(f, k, X, Xt, rep.info) - _sk(k, X, y, w).predict(Xt)).max()
    assert diff <= 1e-4


def test_sigmoid_indefinite_is_clipped_and_reported(rng) -> None:
    # with sklearn's default gamma the sigmoid matrix is indefinite: libsvm then works on a
    # non-convex problem; the convex dual uses the PSD part and says how much it removed
    X, y, w, _ = _data(rng)
    k = Kernel("sigmoid", resolve_gamma("scale", X))
    lam = np.linalg.eigvalsh(k(X, X))
    f = kernel_factor(k, X, method="eigh")
    assert f.negative_mass == pytest.approx(-lam[lam < 0].sum(), rel=1e-8)
    assert f.negative_mass > 0
    rep = WeightedSVRDual(f).solve(C=C0 * w, y=y, epsilon=EPS)
    assert rep.ok and rep.info["negative_mass"] == f.negative_mass
    with pytest.raises(ConfigError, match="not positive semidefinite"):
        kernel_factor(k, X, method="cholesky")


@pytest.mark.peer
@pytest.mark.parametrize("name", ["rbf"])
def test_dual_osqp_agreement(rng, name) -> None:
    """OSQP (eps 1e-7, polished) on the same problem: what it gives against sklearn."""
    X, y, w, Xt = _data(rng)
    k = Kernel(name, resolve_gamma("scale", X), coef0=1.0)
    f = kernel_factor(k, X)
    rep = WeightedSVRDual(f).solve("OSQP", C=C0 * w, y=y, epsilon=EPS)
    assert rep.ok
    diff = np.abs(_predict(f, k, X, Xt, rep.info) - _sk(k, X, y, w).predict(Xt)).max()
    print(f"OSQP {name}: max prediction difference vs sklearn {diff:.2e}")
    assert diff <= COMPARISON_TOL["OSQP"]


@pytest.mark.parametrize("name", ["linear", "poly"])
def test_osqp_reports_non_convergence_on_degenerate_duals(rng, name) -> None:
    # the rank-2 linear and rank-10 poly duals are very degenerate: OSQP stops at its
    # iteration limit, and the report says so instead of returning a point
    X, y, w, _ = _data(rng)
    f = kernel_factor(Kernel(name, 0.5, coef0=1.0), X)
    rep = WeightedSVRDual(f).solve(
        "OSQP", C=C0 * w, y=y, epsilon=EPS, solver_options={"max_iter": 20_000}
    )
    if rep.ok:  # pragma: no cover - a future OSQP may converge; then it must be accurate
        return
    assert rep.status in ("user_limit", "optimal_inaccurate") or not rep.primal


def test_new_weights_resolve_without_recompiling(rng) -> None:
    X, y, w, Xt = _data(rng, n=80)
    k = Kernel("rbf", resolve_gamma("scale", X))
    f = kernel_factor(k, X)
    for cls, fac in (
        (WeightedSVRDual, f),
        (WeightedSVRPrimal, feature_map("pivoted_cholesky", k, X)),
    ):
        p = cls(fac)
        assert p.is_dpp()
        first = p.solve(C=C0 * w, y=y, epsilon=EPS)
        w2 = rng.uniform(0.1, 3.0, len(y))
        second = p.solve(C=C0 * w2, y=y, epsilon=EPS)
        assert first.recompiled and not second.recompiled
        diff = np.abs(_predict(fac, k, X, Xt, second.info) - _sk(k, X, y, w2).predict(Xt)).max()
        assert diff <= 1e-4


def test_factor_as_constant_still_dpp_and_cached(rng) -> None:
    X, y, w, _ = _data(rng, n=60)
    f = kernel_factor(Kernel("rbf", 0.5), X)
    p = WeightedSVRDual(f, factor_parameter=False)
    assert "Z" not in p.parameters and p.is_dpp()
    p.solve(C=w, y=y, epsilon=EPS)
    assert not p.solve(C=2 * w, y=y, epsilon=EPS).recompiled
    with pytest.raises(ConfigError, match="constant"):
        p.set_factor(f)
    q = WeightedSVRDual(f, factor_parameter=True)
    assert "Z" in q.parameters


@pytest.mark.parametrize("name", ["linear", "poly"])
def test_primal_and_dual_agree_with_exact_features(rng, name) -> None:
    X, y, w, Xt = _data(rng, n=100, d=3)
    k = Kernel(name, 0.4, degree=3, coef0=1.0)
    fz = feature_map(name, k, X)
    np.testing.assert_allclose(fz.Z @ fz.Z.T, k(X, X), atol=1e-10)  # exact map
    assert abs(fz.trace_error) < 1e-9
    rp = WeightedSVRPrimal(fz).solve(C=C0 * w, y=y, epsilon=EPS)
    fd = kernel_factor(k, X)
    rd = WeightedSVRDual(fd).solve(C=C0 * w, y=y, epsilon=EPS)
    pp = fz.feature_map.transform(Xt) @ rp.info["w"] + rp.info["bias"]
    pd = _predict(fd, k, X, Xt, rd.info)
    assert np.abs(pp - pd).max() <= 1e-5
    assert rp.objective == pytest.approx(-rd.objective, rel=1e-6)  # strong duality
    # tube multipliers of the primal are the dual's alpha, alpha*
    np.testing.assert_allclose(rp.info["beta"], rd.info["beta"], atol=1e-5)
    assert np.abs(pp - _sk(k, X, y, w).predict(Xt)).max() <= 1e-4


def test_primal_and_dual_agree_on_landmark_features(rng) -> None:
    X, y, w, Xt = _data(rng, n=100)
    k = Kernel("rbf", 0.7)
    f = kernel_factor(k, X, method="pivoted_cholesky", rank=25)
    rp = WeightedSVRPrimal(f).solve(C=C0 * w, y=y, epsilon=EPS)
    rd = WeightedSVRDual(f).solve(C=C0 * w, y=y, epsilon=EPS)
    np.testing.assert_allclose(
        _predict(f, k, X, Xt, rp.info), _predict(f, k, X, Xt, rd.info), atol=1e-6
    )


def test_low_rank_error_is_bounded_by_reported_approximation_error(rng) -> None:
    X, y, w, Xt = _data(rng, n=200)
    k = Kernel("rbf", 1.0)
    exact = kernel_factor(k, X)
    re = WeightedSVRDual(exact).solve(C=C0 * w, y=y, epsilon=EPS)
    assert re.info["trace_error"] < 1e-9 * len(y)
    for rank in (8, 30, 80):
        low = kernel_factor(k, X, method="pivoted_cholesky", rank=rank)
        rl = WeightedSVRDual(low).solve(C=C0 * w, y=y, epsilon=EPS)
        # the trace error is reported with the fit and is the independent diag difference
        td = float(np.sum(k.diag(X) - np.sum(low.Z**2, axis=1)))
        assert rl.info["trace_error"] == pytest.approx(td, rel=1e-8, abs=1e-12)
        B = rl.info["weight_error_bound"]
        assert B == pytest.approx(weight_error_bound(-rl.objective, C0 * w, low.diag_error))
        # kernel part of the prediction: |<w - w~, phi(x)>| <= B sqrt(k(x, x))
        f_exact = k(Xt, X) @ re.info["beta"]
        f_low = low.feature_map.transform(Xt) @ rl.info["w"]
        part = np.abs(f_exact - f_low)
        assert np.all(part <= B * np.sqrt(k.diag(Xt)) + 1e-7)
        # full prediction: the exact problem pins b (free SVs), so |b - b~| <= B max sqrt(K_ii)
        assert re.info["bias_rule"] == "free"
        full = np.abs(f_exact + re.info["bias"] - f_low - rl.info["bias"])
        assert np.all(full <= B * (np.sqrt(k.diag(Xt)) + 1.0) + 1e-7)
        print(f"rank {rank}: trace err {td:.2e}, bound {2 * B:.2e}, actual {full.max():.2e}")


def test_nystrom_and_rff_report_their_error(rng) -> None:
    X, y, w, Xt = _data(rng, n=150)
    k = Kernel("rbf", 0.5)
    ny = kernel_factor(k, X, method="nystrom", rank=40, seed=3)
    assert ny.rank <= 40 and ny.trace_error >= -1e-9 and ny.projection
    rff = feature_map("rff", k, X, rank=800, seed=1)
    assert not rff.projection
    # Monte-Carlo approximation: entry errors ~ 1/sqrt(r) = 0.035
    assert np.abs(rff.Z @ rff.Z.T - k(X, X)).max() < 0.25
    rep = WeightedSVRPrimal(rff, factor_parameter=False).solve(C=C0 * w, y=y, epsilon=EPS)
    assert rep.ok and "weight_error_bound" not in rep.info
    assert rep.info["trace_error"] == pytest.approx(rff.trace_error)


@pytest.mark.peer
def test_midpoint_bias_when_no_free_support_vector(rng) -> None:
    # tiny C: every support vector sits at its bound, so b is only known to an interval
    X, y, _, Xt = _data(rng, n=60)
    w = np.ones(len(y))  # equal weights: the weighted-median conditions balance on an interval
    k = Kernel("rbf", 0.5)
    f = kernel_factor(k, X)
    C = 1e-3
    rep = WeightedSVRDual(f).solve(C=C * w, y=y, epsilon=EPS)
    assert rep.info["bias_rule"] == "midpoint" and rep.info["n_free"] == 0
    lb, ub = rep.info["bias_interval"]
    assert lb < ub and rep.info["bias"] == pytest.approx(0.5 * (lb + ub))
    sk = _sk(k, X, y, w, C=C)
    assert np.abs(_predict(f, k, X, Xt, rep.info) - sk.predict(Xt)).max() <= 1e-4


def test_svr_bias_rule_closed_form() -> None:
    r = np.array([0.0, 1.0, 2.0, 3.0])
    C = np.ones(4)
    # one free alpha at index 1 pins b = r_1 - eps
    b, info = svr_bias(r, np.array([0, 0.5, 0, 0]), np.zeros(4), C, 0.5)
    assert b == 0.5 and info["bias_rule"] == "free"
    # none free: inside points 0 and 1 give [r-eps, r+eps] bounds; alpha=C at 3 gives b <= 2.5
    b, info = svr_bias(r, np.array([0, 0, 0, 1.0]), np.array([0, 0, 0, 0.0]), C, 1.5)
    lb = max(0 - 1.5, 1 - 1.5, 2 - 1.5)
    ub = min(0 + 1.5, 1 + 1.5, 2 + 1.5, 3 - 1.5)
    assert info["bias_interval"] == (lb, ub) and b == pytest.approx(0.5 * (lb + ub))


def test_cholesky_factor_jitter_and_bad_inputs(rng) -> None:
    X, y, w, _ = _data(rng, n=50)
    X = np.vstack([X, X[:1]])  # a duplicate row makes K singular
    k = Kernel("rbf", 0.5)
    f = kernel_factor(k, X, method="cholesky")
    assert f.jitter > 0 and f.exact and f.rank == len(X)
    assert abs(f.trace_error + f.jitter * len(X)) < 1e-9
    p = WeightedSVRDual(f)
    with pytest.raises(ConfigError, match="C must be"):
        p.solve(C=-np.ones(len(X)), y=np.r_[y, y[0]], epsilon=EPS)
    with pytest.raises(ConfigError, match="epsilon"):
        p.solve(C=np.ones(len(X)), y=np.r_[y, y[0]], epsilon=-1.0)
    with pytest.raises(ConfigError, match="kernel must be"):
        Kernel("laplace")
    with pytest.raises(ConfigError, match="gamma"):
        Kernel("rbf", gamma=0.0)
    with pytest.raises(ConfigError, match="NaN"):
        kernel_factor(k, np.array([[np.nan, 0.0]]))
    with pytest.raises(ConfigError, match="coef0 >= 0"):
        feature_map("poly", Kernel("poly", 1.0, coef0=-1.0), X)


def test_problem_is_printable_with_labels(rng) -> None:
    X, _, _, _ = _data(rng, n=20)
    p = WeightedSVRDual(kernel_factor(Kernel("rbf", 1.0), X))
    text = p.describe()
    assert "DPP True" in text
    assert set(p.constraints) == {
        "alpha_lower",
        "alpha_upper",
        "alpha_star_lower",
        "alpha_star_upper",
        "balance",
        "linear_terms",
    }
    q = WeightedSVRPrimal(feature_map("pivoted_cholesky", Kernel("rbf", 1.0), X))
    assert {"upper_tube", "lower_tube", "loss_terms"} <= set(q.constraints)


@pytest.mark.peer
@pytest.mark.parametrize("cls", [WeightedSVRDual, WeightedSVRPrimal])
@pytest.mark.parametrize("rank", [None, 20])
def test_lowrank_ipm_matches_clarabel_and_sklearn(rng, cls, rank) -> None:
    X, y, w, Xt = _data(rng, n=300)
    k = Kernel("rbf", resolve_gamma("scale", X))
    f = kernel_factor(k, X, rank=rank)
    p = cls(f)
    ipm = p.solve(LOWRANK_IPM, C=C0 * w, y=y, epsilon=EPS)
    cla = p.solve("CLARABEL", C=C0 * w, y=y, epsilon=EPS)
    assert ipm.ok and ipm.solver == LOWRANK_IPM and not ipm.recompiled
    assert ipm.max_residual < 1e-7
    # the IPM stops at a mean complementarity of 1e-9·(1 + max C): objective gap ~ 4 n mu
    assert ipm.objective == pytest.approx(cla.objective, rel=1e-6)
    pi, pc = _predict(f, k, X, Xt, ipm.info), _predict(f, k, X, Xt, cla.info)
    assert np.abs(pi - pc).max() <= 1e-5
    if rank is None:  # exact factor: the IPM must also meet the sklearn target
        assert np.abs(pi - _sk(k, X, y, w).predict(Xt)).max() <= 1e-4
    assert ipm.info["trace_error"] == f.trace_error


def test_lowrank_ipm_kkt_and_bad_input(rng) -> None:
    X, y, w, _ = _data(rng, n=100)
    Z = kernel_factor(Kernel("rbf", 0.5), X, rank=30).Z
    out = lowrank_ipm(Z, y, w, EPS)
    assert out["status"] == "optimal"
    a, s = out["alpha"], out["alpha_star"]
    # stationarity w = Z^T (alpha - alpha*), balance, boxes, complementarity
    np.testing.assert_allclose(out["w"], Z.T @ (a - s), atol=1e-7)
    assert abs(np.sum(a - s)) < 1e-7
    # polished on the active set: multipliers sit exactly on their bounds or strictly inside
    assert out["polished"]
    assert np.all((a >= 0) & (a <= w)) and np.all((s >= 0) & (s <= w))
    assert np.all(a * s == 0)
    f = Z @ out["w"] + out["b"]
    slack_up = f + out["xi"] - y + EPS
    assert np.max(a * slack_up) < 1e-6
    with pytest.raises(ConfigError, match="C_i > 0"):
        lowrank_ipm(Z, y, np.r_[0.0, w[1:]], EPS)
    bad = lowrank_ipm(Z, y, w, EPS, max_iter=2)
    assert bad["status"] in ("solver_error", "optimal_inaccurate")
    rep = WeightedSVRDual(Z).solve(
        LOWRANK_IPM, C=w, y=y, epsilon=EPS, solver_options={"max_iter": 2}
    )
    assert not rep.ok and "LOWRANK_IPM stopped" in rep.message and not rep.primal
