"""The grid search's worker processes: the same scores as the serial loop, ties, n_jobs checks."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pytest

from helixopt.core.exceptions import ConfigError
from helixopt.datadriven import grid_search
from helixopt.datadriven.grid_search import (
    MIN_PARALLEL_FITS,
    N_JOBS_ENV,
    default_n_jobs,
    grid_search_cv,
    resolve_n_jobs,
)
from helixopt.datadriven.inverse_fit import InverseMapSearch, fit_inverse_map
from helixopt.datadriven.inverse_model import DirectionInverseMap


class _Mean:
    """Predicts the training targets' weighted mean (the same for every grid point)."""

    def __init__(self, params: Any) -> None:
        self.params = dict(params)

    def fit(self, X: Any, y: Any, sample_weight: Any = None) -> _Mean:
        self.mean_ = np.average(np.asarray(y, dtype=float), axis=0, weights=sample_weight)
        return self

    def predict(self, X: Any) -> np.ndarray:
        return np.broadcast_to(self.mean_, (len(X),) + np.shape(self.mean_)).copy()


class _WarningMean(_Mean):
    def fit(self, X: Any, y: Any, sample_weight: Any = None) -> _WarningMean:
        warnings.warn(f"fit with a = {self.params['a']}", UserWarning, stacklevel=1)
        return super().fit(X, y, sample_weight)


def _angles(n: int = 40, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    motion = np.linspace(-np.pi, np.pi, n, endpoint=False)
    command = motion + 0.2 * np.sin(motion) + 0.02 * rng.standard_normal(n)
    return motion, np.angle(np.exp(1j * command))


def _svr_search(motion: np.ndarray, command: np.ndarray, n_jobs: int) -> list[Any]:
    grid = [{"C": C, "gamma": g, "epsilon": 0.01} for C in (1.0, 10.0) for g in (0.5, 2.0)]
    return grid_search_cv(
        lambda p: DirectionInverseMap(kernel="rbf", **p),
        grid,
        motion,
        command,
        folds=3,
        seed=1,
        n_jobs=n_jobs,
    )


def test_workers_give_the_serial_scores_bit_for_bit() -> None:
    motion, command = _angles()
    serial = _svr_search(motion, command, n_jobs=1)
    parallel = _svr_search(motion, command, n_jobs=2)
    assert len(serial) == 4 and 4 * 3 >= MIN_PARALLEL_FITS  # 12 fits: the workers ran
    assert [p.params for p in parallel] == [p.params for p in serial]
    for a, b in zip(serial, parallel, strict=True):
        # the same computation in another process: equal bit for bit, by the design's contract
        assert a.fold_errors.tobytes() == b.fold_errors.tobytes()
        assert a.score == b.score


def test_fit_inverse_map_same_model_serial_and_parallel() -> None:
    motion, command = _angles(n=30)
    search = InverseMapSearch(C=(1.0, 10.0), gamma=(1.0,), epsilon=(0.01, 0.05), cv_folds=3)
    m1, s1 = fit_inverse_map(motion, command, search, n_jobs=1)
    m2, s2 = fit_inverse_map(motion, command, search, n_jobs=2)
    assert s1 == s2
    probe = np.linspace(-3.0, 3.0, 25)
    assert np.asarray(m1.predict(probe)).tobytes() == np.asarray(m2.predict(probe)).tobytes()


@pytest.mark.parametrize("n_jobs", [1, 2])
def test_ties_go_to_the_first_grid_point(n_jobs: int) -> None:
    X = np.arange(20.0).reshape(-1, 1)
    y = np.sin(X[:, 0])
    grid = [{"a": a} for a in (3, 1, 2, 0)]  # every point scores the same
    points = grid_search_cv(_Mean, grid, X, y, folds=4, seed=0, n_jobs=n_jobs)
    assert [p.params["a"] for p in points] == [3, 1, 2, 0]
    assert len({p.score for p in points}) == 1


def test_workers_warnings_are_reissued_in_grid_order() -> None:
    X = np.arange(12.0).reshape(-1, 1)
    y = X[:, 0] ** 2
    grid = [{"a": a} for a in range(4)]
    caught = {}
    for n_jobs in (1, 2):
        with warnings.catch_warnings(record=True) as rec:
            warnings.simplefilter("always")
            grid_search_cv(_WarningMean, grid, X, y, folds=3, seed=0, n_jobs=n_jobs)
        caught[n_jobs] = [str(w.message) for w in rec if w.category is UserWarning]
    assert caught[1] == [f"fit with a = {a}" for a in range(4) for _ in range(3)]
    assert caught[2] == caught[1]


def test_a_tiny_grid_runs_serially(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*_a: Any, **_k: Any) -> None:
        raise AssertionError("a search under MIN_PARALLEL_FITS fits started the workers")

    monkeypatch.setattr(grid_search, "_parallel_errors", refuse)
    X = np.arange(10.0).reshape(-1, 1)
    points = grid_search_cv(_Mean, [{"a": 0}], X, X[:, 0], folds=2, seed=0, n_jobs=2)
    assert points[0].fold_errors.shape == (2, 1)
    assert np.all(np.isfinite(points[0].fold_errors))


@pytest.mark.parametrize("bad", [0, -2, 1.5, True, "2"])
def test_bad_n_jobs_is_a_config_error_naming_it(bad: Any) -> None:
    X = np.arange(10.0).reshape(-1, 1)
    with pytest.raises(ConfigError, match="n_jobs"):
        grid_search_cv(_Mean, [{"a": 0}], X, X[:, 0], folds=2, seed=0, n_jobs=bad)
    with pytest.raises(ConfigError, match="n_jobs"):
        fit_inverse_map(
            X[:, 0], X[:, 0], InverseMapSearch(C=(1.0,), gamma=(1.0,), epsilon=(0.1,)), n_jobs=bad
        )


def test_n_jobs_default_and_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(N_JOBS_ENV, raising=False)
    cpus = resolve_n_jobs(-1)
    assert cpus >= 1
    assert default_n_jobs() == cpus
    assert resolve_n_jobs(None) == cpus
    assert resolve_n_jobs(3) == 3
    monkeypatch.setenv(N_JOBS_ENV, "1")
    assert resolve_n_jobs(None) == 1
    monkeypatch.setenv(N_JOBS_ENV, "-1")
    assert resolve_n_jobs(None) == cpus
    for bad in ("0", "two", "-3"):
        monkeypatch.setenv(N_JOBS_ENV, bad)
        with pytest.raises(ConfigError, match=N_JOBS_ENV):
            resolve_n_jobs(None)


def test_default_jobs_sets_the_default_within_its_block(monkeypatch) -> None:
    """default_jobs(n) is the default of searches not given n_jobs, inside the block only;
    it wins over HELIXOPT_N_JOBS and is checked as n_jobs is."""
    from helixopt.core.exceptions import ConfigError
    from helixopt.datadriven.grid_search import N_JOBS_ENV, default_jobs, default_n_jobs

    monkeypatch.setenv(N_JOBS_ENV, "3")
    assert default_n_jobs() == 3
    with default_jobs(1) as n:
        assert n == 1 and default_n_jobs() == 1
    assert default_n_jobs() == 3
    with pytest.raises(ConfigError, match="n_jobs"), default_jobs(0):
        pass
