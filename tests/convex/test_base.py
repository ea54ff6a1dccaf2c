"""Tests of the shared convex-problem base (helixopt.convex.base)."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest

from helixopt.convex.base import COMPARISON_TOL, ConvexProblem, SolveReport
from helixopt.core.exceptions import (
    ConfigError,
    InfeasibleError,
    NotDPPError,
    UnboundedError,
)


class BoxProjection(ConvexProblem):
    """Project a point onto the box [lo, hi]^n: the answer is np.clip, a closed form."""

    name = "box projection"

    def __init__(self, n: int) -> None:
        x = cp.Variable(n, name="x")
        target = cp.Parameter(n, name="target")
        lo = cp.Parameter(n, name="lo")
        hi = cp.Parameter(n, name="hi")
        self._build(
            cp.Minimize(cp.sum_squares(x - target)),
            {"lower": x >= lo, "upper": x <= hi},
            variables={"x": x},
            parameters={"target": target, "lo": lo, "hi": hi},
        )


@pytest.mark.parametrize("solver", ["CLARABEL", "OSQP"])
def test_box_projection_matches_closed_form_and_kkt(solver: str) -> None:
    rng = np.random.default_rng(0)
    prob = BoxProjection(5)
    target = rng.normal(size=5) * 2
    lo, hi = -np.ones(5), np.ones(5)
    report = prob.solve(solver, target=target, lo=lo, hi=hi)
    tol = COMPARISON_TOL[solver]
    assert report.ok
    np.testing.assert_allclose(report.primal["x"], np.clip(target, lo, hi), atol=tol)
    assert report.objective == pytest.approx(
        np.sum((np.clip(target, lo, hi) - target) ** 2), abs=tol
    )
    # stationarity: 2 (x - t) - mu_lo + mu_hi = 0 ; duals are non-negative and complementary
    mu_lo, mu_hi = report.duals["lower"], report.duals["upper"]
    assert np.all(mu_lo >= -tol) and np.all(mu_hi >= -tol)
    np.testing.assert_allclose(2 * (report.primal["x"] - target) - mu_lo + mu_hi, 0, atol=10 * tol)
    np.testing.assert_allclose(mu_hi * (hi - report.primal["x"]), 0, atol=10 * tol)
    # active labels: both bounds bind for this target
    assert set(report.active()) == {"lower", "upper"}
    assert report.max_residual <= tol


def test_resolve_does_not_recompile() -> None:
    prob = BoxProjection(3)
    first = prob.solve(target=np.zeros(3), lo=-np.ones(3), hi=np.ones(3))
    second = prob.solve(target=np.full(3, 3.0))
    third = prob.solve("CLARABEL", lo=-2 * np.ones(3))
    assert first.recompiled
    assert not second.recompiled and not third.recompiled
    np.testing.assert_allclose(second.primal["x"], 1.0, atol=1e-7)
    np.testing.assert_allclose(third.primal["x"], 1.0, atol=1e-7)


def test_report_is_frozen_and_values_read_only() -> None:
    report = BoxProjection(2).solve(target=np.zeros(2), lo=-np.ones(2), hi=np.ones(2))
    with pytest.raises(AttributeError):
        report.status = "x"  # type: ignore[misc]
    with pytest.raises(ValueError):
        report.primal["x"][0] = 1.0
    assert isinstance(report, SolveReport)
    assert "box projection" in report.summary()


def test_infeasible_is_reported_not_zero_filled() -> None:
    report = BoxProjection(2).solve(target=np.zeros(2), lo=np.ones(2), hi=-np.ones(2))
    assert report.status.startswith("infeasible")
    assert report.objective is None and not report.primal and not report.duals
    with pytest.raises(InfeasibleError):
        report.raise_for_status()
    with pytest.raises(ValueError):  # typed errors subclass built-ins
        report.raise_for_status()


def test_unbounded_is_typed() -> None:
    class Unbounded(ConvexProblem):
        name = "unbounded"

        def __init__(self) -> None:
            x = cp.Variable(name="x")
            c = cp.Parameter(name="c")
            self._build(
                cp.Minimize(c * x), {"pos": x >= 0}, variables={"x": x}, parameters={"c": c}
            )

    report = Unbounded().solve(c=-1.0)
    assert report.status.startswith("unbounded")
    with pytest.raises(UnboundedError):
        report.raise_for_status()


def test_non_dpp_problem_is_refused_at_build_time() -> None:
    class NotDPP(ConvexProblem):
        name = "not dpp"

        def __init__(self) -> None:
            x = cp.Variable(2)
            a, b = cp.Parameter(2), cp.Parameter(2)
            self._build(
                cp.Minimize(cp.sum_squares(cp.multiply(cp.multiply(a, b), x) - 1)),
                {},
                variables={"x": x},
                parameters={"a": a, "b": b},
            )

    with pytest.raises(NotDPPError, match="DPP"):
        NotDPP()


def test_bad_parameters_and_solver_are_named() -> None:
    prob = BoxProjection(2)
    with pytest.raises(ConfigError, match="unknown parameter 'tgt'"):
        prob.solve(tgt=np.zeros(2))
    with pytest.raises(ConfigError, match="'target' needs shape"):
        prob.solve(target=np.zeros(3))
    with pytest.raises(ConfigError, match="NaN"):
        prob.solve(target=np.array([np.nan, 0.0]))
    with pytest.raises(ConfigError, match="not set"):
        prob.solve(target=np.zeros(2))
    with pytest.raises(ConfigError, match="not installed"):
        prob.solve("NO_SUCH_SOLVER", target=np.zeros(2), lo=-np.ones(2), hi=np.ones(2))


def test_osqp_refused_for_cone_problem() -> None:
    class Cone(ConvexProblem):
        name = "cone"

        def __init__(self) -> None:
            x = cp.Variable(2)
            t = cp.Parameter(2)
            self._build(cp.Minimize(cp.norm(x - t, 2)), {}, variables={"x": x}, parameters={"t": t})

    with pytest.raises(ConfigError, match="not a QP"):
        Cone().solve("OSQP", t=np.ones(2))


def test_describe_prints_labels_and_checks() -> None:
    text = BoxProjection(2).describe()
    assert "lower:" in text and "upper:" in text
    assert "DPP True" in text and "DCP True" in text
