"""Tests of the Monte Carlo sweep machinery (helixopt.studies.sweep)."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from scipy import stats

from helixopt.core.exceptions import ConfigError
from helixopt.studies.sweep import aggregate, confidence_interval, run_sweep


def _noisy_metric(seed: int, level: float, *, offset: float = 0.0) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    return {"err": offset + level * (1.0 + 0.1 * rng.normal()), "const": 2.0}


def test_confidence_interval_matches_scipy() -> None:
    x = np.random.default_rng(1).normal(size=30)
    low, high = confidence_interval(x, 0.9)
    ref = stats.t.interval(0.9, len(x) - 1, loc=x.mean(), scale=stats.sem(x))
    np.testing.assert_allclose((low, high), ref, rtol=1e-12)


def test_aggregate_counts_failed_runs() -> None:
    out = aggregate([{"a": 1.0}, {"a": float("nan")}, {"a": 3.0}, {"a": float("inf")}])
    assert out["a"]["n"] == 2 and out["a"]["n_nonfinite"] == 2
    assert out["a"]["mean"] == pytest.approx(2.0)


def test_local_sweep_is_deterministic_per_seed_and_levels_separate() -> None:
    run = functools.partial(_noisy_metric, offset=0.5)
    a = run_sweep(run, seeds=range(6), levels=[0.0, 1.0], n_jobs=2)
    b = run_sweep(run, seeds=range(6), levels=[0.0, 1.0], n_jobs=1)
    assert a["by_level"] == b["by_level"]
    assert a["by_level"]["0"]["err"]["mean"] == pytest.approx(0.5)
    lvl1 = a["by_level"]["1"]["err"]
    assert lvl1["ci_low"] < lvl1["mean"] < lvl1["ci_high"]
    assert len(a["runs"]) == 12


def test_sweep_on_dask_local_cluster_matches_local() -> None:
    distributed = pytest.importorskip("distributed")
    run = functools.partial(_noisy_metric, offset=0.0)
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster:
        remote = run_sweep(run, seeds=range(4), levels=[1.0], scheduler=cluster.scheduler_address)
    local = run_sweep(run, seeds=range(4), levels=[1.0], n_jobs=1)
    assert remote["backend"].startswith("dask")
    assert remote["by_level"] == local["by_level"]


def test_bad_sweep_arguments() -> None:
    with pytest.raises(ConfigError, match="seeds"):
        run_sweep(_noisy_metric, seeds=[], levels=[1.0])
    with pytest.raises(ConfigError, match="levels"):
        run_sweep(_noisy_metric, seeds=[1], levels=[-1.0])
