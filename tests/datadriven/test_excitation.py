"""VRFT refuses data that are not persistently exciting, instead of certifying a controller.

Before issue 21, a constant input (no excitation) returned θ and ``small_gain: true``.
"""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

import helixopt
from helixopt.core.exceptions import ConfigError, ExcitationError
from helixopt.datadriven.vrft import DEFAULTS, ExtendedPID, vrft
from helixopt.datadriven.vrft_signals import check_excitation, check_regressor_rank

P = ct.tf([0.5], [1, -0.9], 1.0)
M = ct.tf([0.6], [1, -0.4], 1.0)


def simulate(u: np.ndarray) -> np.ndarray:
    return ct.forced_response(P, U=u).outputs


def test_excitation_error_is_a_public_config_error() -> None:
    assert helixopt.ExcitationError is ExcitationError
    assert issubclass(ExcitationError, ConfigError)


@pytest.mark.parametrize("level", [1.0, 3.0, -2e-4, 5e6])
@pytest.mark.parametrize("stability", [None, 0.5])
def test_a_constant_input_is_refused(level: float, stability: float | None) -> None:
    u = np.full(500, level)
    with pytest.raises(ExcitationError, match="not persistently exciting: u is constant"):
        vrft(u, simulate(u), M, ExtendedPID(order=1), stability=stability)


def test_an_all_zero_input_is_refused() -> None:
    with pytest.raises(ExcitationError, match="u is constant"):
        vrft(np.zeros(300), np.zeros(300), M, ExtendedPID(order=1))


@pytest.mark.parametrize("scale", [1e-6, 1.0, 1e6])
def test_a_single_sinusoid_cannot_tune_three_parameters(scale: float) -> None:
    # a sinusoid is persistently exciting of order 2: two parameters, not three (any scale)
    t = np.arange(600)
    u = scale * np.sin(0.2 * t)
    res = vrft(u, simulate(u), M, ExtendedPID(order=1))  # 2 parameters: fine
    assert res.solve_report.ok
    if scale == 1.0:  # (the solver's absolute tolerances blur the 1e-6 case at 1e-5)
        np.testing.assert_allclose(res.theta, [1.2, -1.08], rtol=1e-8)
    with pytest.raises(ExcitationError, match="not persistently exciting of order 3"):
        vrft(u, simulate(u), M, ExtendedPID(order=2))


def test_an_exciting_input_passes_the_checks(rng: np.random.Generator) -> None:
    u = rng.normal(size=400)
    check_excitation(u, u, 6)
    # two sinusoids are exciting of order 4
    t = np.arange(400)
    two = np.sin(0.3 * t) + np.sin(1.1 * t)
    check_excitation(two, two, 4)
    with pytest.raises(ExcitationError, match="order 5"):
        check_excitation(two, two, 5)


def test_the_regressor_rank_test_is_scale_invariant(rng: np.random.Generator) -> None:
    R = np.triu(rng.normal(size=(3, 3))) + 3 * np.eye(3)
    deficient = R.copy()
    deficient[:, 2] = deficient[:, 0] + deficient[:, 1]  # rank 2
    for scale in (1e-9, 1.0, 1e9):
        check_regressor_rank(scale * R, None)
        with pytest.raises(ExcitationError, match="rank deficient"):
            check_regressor_rank(scale * deficient, None)
    assert DEFAULTS.rank_tol > 0 and DEFAULTS.excitation_tol > 0


# ---------------------------------------------------------------- degenerate heading windows
@pytest.mark.parametrize(
    ("ts", "xs", "ys"),
    [
        ([], [], []),
        ([0.5], [1e-4], [2e-4]),
        # nothing moved: the float means used to leave ~1e-20 residues, hence an angle
        ([0.013 * k + 0.7 for k in range(8)], [3.661760038669141e-4] * 8, [-3.01802e-4] * 8),
        # all times equal
        ([45.679667089555906] * 6, [0.1, 0.4, 0.2, 0.9, 0.3, 0.5], [0.3, 0.1, 0.8, 0.2, 0.6, 0.4]),
    ],
)
def test_ls_heading_is_nan_on_a_degenerate_window(ts: list, xs: list, ys: list) -> None:
    from helixopt.runtime.heading import ls_heading

    assert np.isnan(ls_heading(ts, xs, ys))


def test_ls_heading_of_a_moving_window(rng: np.random.Generator) -> None:
    from helixopt.runtime.heading import ls_heading

    t = np.arange(10) * 0.02
    h = ls_heading(t, 1e-3 + 5e-6 * t, 2e-3 - 5e-6 * t)
    assert h == pytest.approx(-np.pi / 4, abs=1e-9)
