"""Tests of datadriven.svr, .inverse_model and .transfer: WeightedSVR vs sklearn.svm.SVR."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from sklearn.model_selection import GridSearchCV, KFold
from sklearn.svm import SVR
from sklearn.utils.estimator_checks import parametrize_with_checks

from helixopt.core.checks import wrap_angle
from helixopt.core.exceptions import ConfigError
from helixopt.datadriven.inverse_model import DirectionInverseMap
from helixopt.datadriven.svr import WeightedSVR
from helixopt.datadriven.transfer import TRANSFER_RATIOS, transfer_alpha, transfer_weights

# scikit-learn marks exactly this check as an expected failure for its own SVR
# (sklearn/utils/_test_common/instance_generator.py, PER_ESTIMATOR_XFAIL_CHECKS[SVR]); the
# cause is shared: gamma="scale" is computed from the rows of X, so repeating a sample is not
# the same as doubling its weight (see test_weight_equals_repetition_with_fixed_gamma).
_SK_SVR_XFAIL = {
    "check_sample_weight_equivalence_on_dense_data": (
        "sample_weight is not equivalent to removing/repeating samples (as sklearn's SVR)."
    ),
}


@parametrize_with_checks([WeightedSVR()], expected_failed_checks=lambda est: _SK_SVR_XFAIL)
def test_sklearn_estimator_checks(estimator, check) -> None:
    check(estimator)


def _data(rng, n=80, d=2):
    X = rng.normal(size=(n, d))
    y = np.sin(X[:, 0]) + 0.3 * X[:, 1] ** 2 + 0.1 * rng.normal(size=n)
    w = rng.uniform(0.1, 2.0, n)
    return X, y, w, rng.normal(size=(50, d))


@pytest.mark.peer
@pytest.mark.parametrize(
    "params",
    [
        {"kernel": "rbf"},
        {"kernel": "linear"},
        {"kernel": "poly", "degree": 2, "coef0": 1.0},
        {"kernel": "rbf", "formulation": "primal"},
        {"kernel": "poly", "degree": 3, "coef0": 0.5, "formulation": "primal"},
        {"kernel": "rbf", "solver": "LOWRANK_IPM"},
        {"kernel": "poly", "degree": 2, "coef0": 1.0, "solver": "LOWRANK_IPM"},
    ],
)
def test_matches_sklearn_svr_with_sample_weight(rng, params) -> None:
    X, y, w, Xt = _data(rng)
    ours = WeightedSVR(C=1.5, epsilon=0.05, **params).fit(X, y, sample_weight=w)
    sk_params = {k: v for k, v in params.items() if k not in ("formulation", "solver")}
    sk = SVR(C=1.5, epsilon=0.05, tol=1e-6, **sk_params).fit(X, y, sample_weight=w)
    assert np.abs(ours.predict(Xt) - sk.predict(Xt)).max() <= 1e-4
    assert ours.gamma_ == pytest.approx(sk._gamma)
    assert ours.fit_info_[0]["status"] == "optimal"


def test_zero_weight_samples_are_dropped_as_sklearn_does(rng) -> None:
    X, y, w, Xt = _data(rng)
    w[::4] = 0.0
    ours = WeightedSVR(gamma=0.7).fit(X, y, sample_weight=w)
    sub = WeightedSVR(gamma=0.7).fit(X[w > 0], y[w > 0], sample_weight=w[w > 0])
    np.testing.assert_allclose(ours.predict(Xt), sub.predict(Xt), atol=1e-7)
    assert not np.isin(np.flatnonzero(w == 0), ours.support_).any()
    sk = SVR(gamma=0.7, tol=1e-6).fit(X, y, sample_weight=w)
    assert np.abs(ours.predict(Xt) - sk.predict(Xt)).max() <= 1e-4


def test_weight_equals_repetition_with_fixed_gamma(rng) -> None:
    # the reason behind the xfail above: with a numeric gamma, weight 2 == the sample twice
    X, y, _, Xt = _data(rng, n=40)
    w = np.ones(40)
    w[:10] = 2.0
    a = WeightedSVR(gamma=0.5).fit(X, y, sample_weight=w)
    b = WeightedSVR(gamma=0.5).fit(np.vstack([X, X[:10]]), np.r_[y, y[:10]])
    np.testing.assert_allclose(a.predict(Xt), b.predict(Xt), atol=1e-5)


def test_multi_output_is_one_model_per_output(rng) -> None:
    X, y, w, Xt = _data(rng)
    Y = np.column_stack([y, np.cos(X[:, 1])])
    ours = WeightedSVR().fit(X, Y, sample_weight=w)
    P = ours.predict(Xt)
    assert P.shape == (50, 2) and ours.dual_coef_.shape[0] == 2
    for j in range(2):
        single = WeightedSVR().fit(X, Y[:, j], sample_weight=w).predict(Xt)
        np.testing.assert_allclose(P[:, j], single, atol=1e-7)
        sk = SVR(tol=1e-6).fit(X, Y[:, j], sample_weight=w).predict(Xt)
        assert np.abs(P[:, j] - sk).max() <= 1e-4
    # the second output re-solved the same compiled problem (the first may reuse one built
    # by an earlier fit of the same shape: helixopt.datadriven.svr._problem_for)
    assert not ours.fit_info_[1]["recompiled"]


def test_a_reused_problem_fits_as_a_new_one_bit_for_bit(rng) -> None:
    """A fit on a problem reused from an earlier fit of the same shape (other data, other C
    and epsilon) equals the fit on a new problem, bit for bit, both outputs."""
    import helixopt.datadriven.svr as svr_module

    X, y, w, Xt = _data(rng)
    Y = np.column_stack([y, np.cos(X[:, 1])])
    X2 = X + 0.1 * rng.standard_normal(X.shape)

    def fit(Xf, C, eps):
        m = WeightedSVR(kernel="linear", C=C, epsilon=eps).fit(Xf, Y, sample_weight=w)
        return m.dual_coef_, m.intercept_, m.predict(Xt)

    svr_module._LOCAL.problems = None
    fresh = fit(X2, 4.0, 0.05)
    svr_module._LOCAL.problems = None
    fit(X, 0.5, 0.2)  # builds the problem of this shape, solves it with other data
    reused = fit(X2, 4.0, 0.05)
    assert len(svr_module._LOCAL.problems) == 1  # the same problem, not a second one
    for a, b in zip(fresh, reused, strict=True):
        assert a.tobytes() == b.tobytes()


@pytest.mark.peer
def test_grid_search_with_sample_weight_matches_sklearn(rng) -> None:
    X, y, w, _ = _data(rng, n=60)
    grid = {"C": [0.5, 4.0], "epsilon": [0.05, 0.2]}
    cv = KFold(3, shuffle=True, random_state=0)
    ours = GridSearchCV(WeightedSVR(), grid, cv=cv).fit(X, y, sample_weight=w)
    sk = GridSearchCV(SVR(tol=1e-6), grid, cv=cv).fit(X, y, sample_weight=w)
    np.testing.assert_allclose(
        ours.cv_results_["mean_test_score"], sk.cv_results_["mean_test_score"], atol=1e-4
    )
    assert ours.best_params_ == sk.best_params_


def test_pickles_and_fitted_state_is_plain_arrays(rng) -> None:
    X, y, w, Xt = _data(rng)
    for est in (
        WeightedSVR(),
        WeightedSVR(rank=10),
        WeightedSVR(formulation="primal", approximation="rff", rank=50),
    ):
        est.fit(X, y, sample_weight=w)
        clone = pickle.loads(pickle.dumps(est))
        np.testing.assert_array_equal(clone.predict(Xt), est.predict(Xt))
        for name in ("support_vectors_", "dual_coef_", "intercept_"):
            assert type(getattr(est, name)) is np.ndarray
        assert isinstance(est.approximation_error_, float)
    low = WeightedSVR(rank=10).fit(X, y, sample_weight=w)
    assert low.rank_ == 10 and low.approximation_error_ > 0
    assert "weight_error_bound" in low.fit_info_[0]


@pytest.mark.parametrize(
    ("kwargs", "fit_args", "match"),
    [
        ({}, {"X": [[np.nan, 0.0], [1.0, 1.0]], "y": [0.0, 1.0]}, "NaN"),
        ({}, {"y": [np.nan, 1.0]}, "NaN"),
        ({}, {"sample_weight": [-1.0, 1.0]}, "negative"),
        ({}, {"sample_weight": [0.0, 0.0]}, "zero"),
        ({}, {"sample_weight": [1.0, 1.0, 1.0]}, "sample_weight has shape"),
        ({}, {"sample_weight": [np.nan, 1.0]}, "NaN"),
        ({}, {"y": [0.0, 1.0, 2.0]}, "inconsistent"),
        ({"C": 0.0}, {}, "C must be"),
        ({"C": -1.0}, {}, "C must be"),
        ({"epsilon": -0.1}, {}, "epsilon must be"),
        ({"kernel": "laplacian"}, {}, "kernel must be"),
        ({"formulation": "both"}, {}, "formulation"),
        ({"rank": 0}, {}, "rank"),
        ({"approximation": "rff"}, {}, "formulation='primal'"),
    ],
)
def test_bad_input_raises_typed_errors(kwargs, fit_args, match) -> None:
    args = {"X": [[0.0, 0.0], [1.0, 1.0]], "y": [0.0, 1.0], "sample_weight": None}
    args.update(fit_args)
    with pytest.raises(ConfigError, match=match):
        WeightedSVR(**kwargs).fit(args["X"], args["y"], sample_weight=args["sample_weight"])


# ---------------------------------------------------------------------------------------------
def _synthetic_map(motion):
    # command = motion + a smooth, direction-dependent offset (up to ~35 deg), as open loop
    # misses in the paper's Fig. 9
    return wrap_angle(motion + 0.6 * np.sin(motion + 0.4) + 0.15)


def test_direction_inverse_map_has_no_jump_at_the_wrap(rng) -> None:
    motion = rng.uniform(-np.pi, np.pi, 150)
    command = wrap_angle(_synthetic_map(motion) + 0.01 * rng.normal(size=150))
    inv = DirectionInverseMap(C=10.0, epsilon=0.01).fit(motion, command)
    grid = np.linspace(-np.pi, np.pi, 721)
    pred = inv.predict(grid)
    assert np.all(pred > -np.pi) and np.all(pred <= np.pi)
    err = wrap_angle(pred - _synthetic_map(grid))
    assert np.sqrt(np.mean(err**2)) < np.deg2rad(2.0)
    # continuity across +-pi: successive predictions move by about the grid step
    steps = np.abs(wrap_angle(np.diff(np.r_[pred, pred[0]])))
    assert steps.max() < 0.05
    assert isinstance(inv.predict(0.3), float)


def test_direction_inverse_map_rejects_unknown_params() -> None:
    with pytest.raises(ConfigError, match="unknown WeightedSVR parameter"):
        DirectionInverseMap(Cee=1.0)
    with pytest.raises(ConfigError, match="samples"):
        DirectionInverseMap().fit([0.0, 1.0], [0.0])


# ---------------------------------------------------------------------------------------------
def test_transfer_weights_contract() -> None:
    old = np.linspace(-np.pi, np.pi, 62, endpoint=False)
    new = np.linspace(-0.5, 0.5, 5)
    assert [transfer_alpha(r) for r in TRANSFER_RATIOS] == [0.5, 0.6, 0.7, 0.9]
    for ratio in TRANSFER_RATIOS:
        ts = transfer_weights(old, new, ratio, radius=0.2, metric="angle")
        a = transfer_alpha(ratio)
        assert np.all(ts.weights[ts.is_new] == a)
        near = np.abs(wrap_angle(old[:, None] - new[None, :])).min(axis=1) <= 0.2
        np.testing.assert_array_equal(ts.in_vicinity[~ts.is_new], near)
        assert np.allclose(ts.weights[~ts.is_new][near], 1 - a)
        assert np.all(ts.weights[~ts.is_new][~near] == 1.0)  # default outside="keep"
        X, y, w = ts
        assert X.shape == (62 + 5,) and y is None and w is ts.weights
    scaled = transfer_weights(old, new, (4, 6), radius=0.2, metric="angle", outside="scale")
    assert np.allclose(scaled.weights[~scaled.is_new], 0.4)
    dropped = transfer_weights(old, new, (4, 6), radius=0.2, metric="angle", outside="drop")
    assert dropped.n_dropped == int((~near).sum()) and np.all(dropped.in_vicinity[~dropped.is_new])
    # default radius: the median nearest-neighbour spacing of the new samples
    assert transfer_weights(old, new, metric="angle").radius == pytest.approx(0.25)
    # the wrap: an old sample at pi - 0.01 is 0.02 rad from a new one at -pi + 0.01
    ts = transfer_weights([np.pi - 0.01], [-np.pi + 0.01], radius=0.05, metric="angle")
    assert ts.in_vicinity[0]
    # with targets, Euclidean inputs
    ts = transfer_weights(
        np.zeros((3, 2)), np.ones((2, 2)), 0.7, radius=0.1, old_y=[1, 2, 3], new_y=[4, 5]
    )
    np.testing.assert_array_equal(ts.y, [1, 2, 3, 4, 5])
    np.testing.assert_allclose(ts.weights, [1, 1, 1, 0.7, 0.7])


@pytest.mark.parametrize(
    ("args", "kwargs", "match"),
    [
        (([0.0], [0.0], (1, 0)), {}, "ratio"),
        (([0.0], [0.0], 1.5), {}, "alpha"),
        (([0.0], [np.nan]), {}, "NaN"),
        (([0.0], [0.0]), {"radius": -1.0}, "radius"),
        (([0.0], [0.0]), {"outside": "ignore"}, "outside"),
        (([0.0], [0.0]), {"old_y": [1.0]}, "both"),
        (([[0.0, 1.0]], [[0.0]]), {}, "features"),
    ],
)
def test_transfer_weights_bad_input(args, kwargs, match) -> None:
    with pytest.raises(ConfigError, match=match):
        transfer_weights(*args, **kwargs)


def test_transfer_pulls_the_fit_towards_new_data(rng) -> None:
    # old robot: command = motion + 0.3; new robot: command = motion + 0.6 on part of the range
    old_m = np.linspace(-np.pi, np.pi, 62, endpoint=False)
    new_m = np.linspace(-1.0, 1.0, 20)
    old_c, new_c = wrap_angle(old_m + 0.3), wrap_angle(new_m + 0.6)
    errs = []
    for ratio in TRANSFER_RATIOS:
        ts = transfer_weights(old_m, new_m, ratio, metric="angle", old_y=old_c, new_y=new_c)
        inv = DirectionInverseMap(C=5.0, epsilon=0.01).fit(ts.X, ts.y, sample_weight=ts.weights)
        errs.append(np.abs(wrap_angle(inv.predict(new_m) - new_c)).mean())
    assert errs[-1] < errs[0]  # 1:9 follows the new robot more closely than 1:1


# ---------------------------------------------------------------------------------------------
# solver="auto", the memory of the factor, the indefinite-kernel warning
# ---------------------------------------------------------------------------------------------
def _hard(rng, n):
    X = rng.uniform(-2, 2, size=(n, 2))
    y = np.sin(2 * X[:, 0]) * np.cos(1.5 * X[:, 1]) + 0.3 * rng.normal(size=n)
    return X, y


def test_auto_path_small_is_cvxpy_large_is_the_interior_point(rng) -> None:
    X, y = _hard(rng, 1200)
    Xt = rng.uniform(-2, 2, size=(300, 2))
    small = WeightedSVR(C=10.0, epsilon=0.05, gamma=1.0).fit(X[:300], y[:300])
    assert small.fit_info_[0]["path"] == "cvxpy" and small.fit_info_[0]["solver"] == "CLARABEL"
    auto = WeightedSVR(C=10.0, epsilon=0.05, gamma=1.0).fit(X, y)
    info = auto.fit_info_[0]
    assert info["path"] == "lowrank_ipm" and "n = 1200 > 1000" in info["path_reason"]
    assert info["fallback"] is None and info["status"] == "optimal"
    exact = WeightedSVR(C=10.0, epsilon=0.05, gamma=1.0, solver="CLARABEL").fit(X, y)
    assert exact.fit_info_[0]["path"] == "cvxpy"
    # the same problem: predictions agree with the exact cvxpy solve and with libsvm
    np.testing.assert_allclose(auto.predict(Xt), exact.predict(Xt), atol=1e-4)
    sk = SVR(C=10.0, epsilon=0.05, gamma=1.0, tol=1e-6).fit(X, y)
    np.testing.assert_allclose(auto.predict(Xt), sk.predict(Xt), atol=1e-3)


def test_auto_falls_back_when_the_interior_point_fails(rng, monkeypatch) -> None:
    import helixopt.convex.svr as csvr

    real = csvr.lowrank_ipm
    monkeypatch.setattr(csvr, "lowrank_ipm", lambda *a, **k: real(*a, **{**k, "max_iter": 1}))
    X, y = _hard(rng, 1100)
    m = WeightedSVR(C=10.0, epsilon=0.05, gamma=1.0).fit(X, y)
    info = m.fit_info_[0]
    assert info["solver"] == "CLARABEL" and "LOWRANK_IPM ended" in info["fallback"]


def test_pivoted_cholesky_memory_grows_with_rank_not_n_squared(rng) -> None:
    import tracemalloc

    from helixopt.solvers.kernels import Kernel, kernel_factor

    n = 6000
    X = rng.uniform(-2, 2, size=(n, 2))
    tracemalloc.start()
    f = kernel_factor(Kernel("rbf", 1.0), X)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert f.rank < 400 and f.trace_error <= 1e-12 * n
    assert peak < 12 * n * f.rank * 8  # a few n·r arrays; n² floats would be 288 MB
    assert peak < 0.25 * n * n * 8


def test_indefinite_kernel_warning_fires_only_when_clipping(rng) -> None:
    import warnings

    from helixopt.solvers.kernels import IndefiniteKernelWarning

    X = rng.normal(size=(150, 2))
    y = np.sin(X[:, 0])
    with pytest.warns(IndefiniteKernelWarning, match="non-convex") as rec:
        WeightedSVR(kernel="sigmoid", gamma=0.5, coef0=1.0).fit(X, y)
    assert "negative eigenvalues of total magnitude" in str(rec[0].message)
    with pytest.warns(IndefiniteKernelWarning):
        WeightedSVR(kernel="sigmoid", gamma=0.5, coef0=1.0, rank=40).fit(X, y)  # Nyström
    with warnings.catch_warnings():
        warnings.simplefilter("error", IndefiniteKernelWarning)
        WeightedSVR(kernel="rbf", approximation="eigh").fit(X, y)  # PSD: no warning
        WeightedSVR(kernel="poly", degree=2, coef0=1.0).fit(X, y)
