"""Tests of the Monte Carlo sweep machinery (helixopt.studies.sweep)."""

from __future__ import annotations

import functools
import math
import os
import re
import socket
import time
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from helixopt.core.exceptions import ConfigError
from helixopt.studies.sweep import (
    RUNS_FILE,
    SweepError,
    aggregate,
    confidence_interval,
    run_sweep,
)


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


# -- a sweep that loses its cluster: clear errors, finished runs kept, resume completes -----------
def _closed_port() -> str:
    """A loopback address nobody listens on (a port just bound and released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"tcp://127.0.0.1:{port}"


def test_unreachable_scheduler_is_one_clear_error_naming_the_address() -> None:
    pytest.importorskip("distributed")
    address = _closed_port()
    t0 = time.perf_counter()
    with pytest.raises(SweepError, match=re.escape(address)) as info:
        run_sweep(_noisy_metric, seeds=range(3), scheduler=address, connect_timeout=1.0)
    assert time.perf_counter() - t0 < 15.0
    assert "\n" not in str(info.value) and "cannot reach the Dask scheduler" in str(info.value)


def test_a_worker_killed_mid_sweep_keeps_the_finished_runs_and_resume_completes(
    tmp_path: Path,
) -> None:
    distributed = pytest.importorskip("distributed")
    dask = pytest.importorskip("dask")
    marker = tmp_path / "kill-the-worker-once"
    marker.write_text("armed")

    def run(seed: int, level: float) -> dict[str, float]:
        if seed == 3 and marker.exists():  # the worker process dies in the middle of the sweep
            marker.unlink()
            os._exit(1)
        return _noisy_metric(seed, level)

    kept: list[dict] = []
    with (
        dask.config.set({"distributed.scheduler.allowed-failures": 0}),
        distributed.LocalCluster(
            n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
            dashboard_address=None,
        ) as cluster,
    ):  # fmt: skip
        address = cluster.scheduler_address
        with pytest.raises(SweepError, match=re.escape(address)) as info:
            run_sweep(run, seeds=range(6), scheduler=address, on_row=kept.append)
        assert "failed mid-sweep" in str(info.value) and "KilledWorker" in str(info.value)
        assert not marker.exists() and all(r["seed"] != 3 for r in kept)
        again: list[dict] = []
        done = run_sweep(run, seeds=range(6), scheduler=address, done=kept, on_row=again.append)
    # the resumed sweep ran exactly the runs that were missing, and nothing twice
    assert sorted(r["seed"] for r in kept + again) == list(range(6))
    full = run_sweep(_noisy_metric, seeds=range(6), n_jobs=1)
    assert done["by_level"] == full["by_level"] and len(done["runs"]) == 6


def test_card_sweep_keeps_runs_on_disk_and_resume_skips_them(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The card-level sweep: runs file, a lost scheduler's message, ``--resume``."""
    import helixopt.studies.sweep as sweep_module
    from helixopt.studio.cli import main

    calls: list[int] = []
    failed: list[int] = []

    def cheap(config, parts, wanted, seed, level):  # noqa: ANN001 - stand-in for a whole study
        calls.append(seed)
        if seed == 2 and not failed:
            failed.append(seed)
            raise SweepError("the Dask cluster at tcp://stand-in failed mid-sweep (test)")
        return {"steps.D2-OIC.jitter_deg": 1.0 + seed, "never_settled": math.inf}

    monkeypatch.setattr(sweep_module, "_sweep_run", cheap)
    card = tmp_path / "card.toml"
    card.write_text('[card]\nkind = "experiment"\n[experiment]\nparts = ["steps"]\nfast = true\n')
    out = tmp_path / "out"
    with pytest.raises(SweepError, match="2 of 5 runs kept in .*sweep_runs.jsonl; rerun with"):
        sweep_module.sweep(card, runs=5, n_jobs=1, out_dir=out, progress=False)
    assert len((out / RUNS_FILE).read_text().splitlines()) == 2
    calls.clear()
    result = sweep_module.sweep(card, runs=5, n_jobs=1, out_dir=out, progress=False, resume=True)
    assert sorted(calls) == [2, 3, 4]  # seeds 0 and 1 were not run again
    agg = result["by_level"]["1"]["steps.D2-OIC.jitter_deg"]
    assert agg["n"] == 5 and agg["mean"] == pytest.approx(3.0)
    assert result["by_level"]["1"]["never_settled"]["n_nonfinite"] == 5  # inf survived the file
    # an unreachable scheduler through the command line: exit 2 and one line naming the address
    address = _closed_port()
    argv = ["-q", "sweep", str(card), "--runs", "2", "--out", str(out), "--scheduler", address]
    assert main([*argv, "--timeout", "1"]) == 2
    with pytest.raises(ConfigError, match="resume needs"):
        sweep_module.sweep(card, runs=1, resume=True)


def test_a_corners_card_sweeps_its_summary_and_targets(tmp_path: Path) -> None:
    """A ``corners`` experiment through the card sweep (one fast bench): the corner family's
    summary and its targets are sweep metrics, the per-path lists are not."""
    import helixopt.studies.sweep as sweep_module

    card = tmp_path / "corners.toml"
    card.write_text(
        '[card]\nkind = "experiment"\n[experiment]\nparts = ["corners"]\nfast = true\n'
        '[study]\nseed = 1\n[sweep]\nmetrics = ["corners.summary.D2-OIC", "targets"]\n'
    )
    out = sweep_module.sweep(card, runs=1, n_jobs=1, progress=False)
    agg = out["by_level"]["1"]
    worst = agg["corners.summary.D2-OIC.corners.worst_mean_um"]
    assert worst["n"] == 1 and 0.0 < worst["mean"] < 3.0
    assert agg["targets.TS_corners_end_within_5um.met"]["mean"] == 1.0
    assert agg["targets.TS_smooth_mean_distance_below_4pct.met"]["mean"] == 1.0
    assert not any(k.startswith(("corners.families", "corners.turns_deg")) for k in agg)
