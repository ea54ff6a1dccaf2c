"""Monte Carlo sweeps over seeds and disturbance levels, on local cores or a Dask cluster.

A sweep calls one function ``run(seed, level) -> {metric: float}`` for every pair of a seed grid
and a disturbance-level grid, in parallel with joblib (``loky`` processes on this machine, or the
``dask`` back end of a ``distributed.Client`` when a scheduler address is given), and aggregates
each metric over seeds with a Student-t confidence interval.

Examples
--------
>>> def run(seed, level):
...     return {"err": level + 0.01 * seed}
>>> out = run_sweep(run, seeds=range(4), levels=[1.0], n_jobs=1)
>>> round(out["by_level"]["1"]["err"]["mean"], 3)
1.015
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from helixopt.core.cards import Card, load_card
from helixopt.core.exceptions import ConfigError
from helixopt.studies.config import StudyConfig
from helixopt.studies.experiment_cards import ExperimentCard
from helixopt.studies.results import flatten_metrics, jsonable
from helixopt.studies.study import run_study

__all__ = ["run_sweep", "aggregate", "confidence_interval", "sweep"]

RunFunction = Callable[[int, float], Mapping[str, float]]


def confidence_interval(values: Sequence[float], level: float = 0.95) -> tuple[float, float]:
    """Two-sided Student-t confidence interval of the mean.

    Parameters
    ----------
    values : sequence of float
        Samples (NaNs are excluded and counted separately by :func:`aggregate`).
    level : float, optional
        Confidence level in (0, 1).

    Returns
    -------
    tuple of float
        ``(low, high)``; both equal the single value when only one sample is given.
    """
    if not 0.0 < level < 1.0:
        raise ConfigError(f"level must lie in (0, 1), got {level}")
    x = np.asarray(values, dtype=float)
    n = x.size
    if n == 0:
        return (math.nan, math.nan)
    mean = float(x.mean())
    if n == 1:
        return (mean, mean)
    half = float(stats.t.ppf(0.5 + level / 2.0, n - 1) * x.std(ddof=1) / math.sqrt(n))
    return (mean - half, mean + half)


def aggregate(results: Iterable[Mapping[str, float]], level: float = 0.95) -> dict[str, Any]:
    """Aggregate per-run metrics: mean, std, min, max, CI and the count of non-finite runs.

    Parameters
    ----------
    results : iterable of Mapping
        One mapping of metric name to value per run.
    level : float, optional
        Confidence level of the interval.

    Returns
    -------
    dict
        ``{metric: {"mean", "std", "min", "max", "ci_low", "ci_high", "n", "n_nonfinite"}}``;
        the statistics are over the finite values (``n`` of them); ``n_nonfinite`` counts the
        runs whose value was NaN or ±inf (e.g. a step that never settled).
    """
    table: dict[str, list[float]] = {}
    for res in results:
        for key, value in res.items():
            table.setdefault(key, []).append(float(value))
    out: dict[str, Any] = {}
    for key, values in table.items():
        arr = np.asarray(values, dtype=float)
        finite = arr[np.isfinite(arr)]
        low, high = confidence_interval(finite, level) if finite.size else (math.nan, math.nan)
        out[key] = {
            "mean": float(finite.mean()) if finite.size else math.nan,
            "std": float(finite.std(ddof=1)) if finite.size > 1 else 0.0,
            "min": float(finite.min()) if finite.size else math.nan,
            "max": float(finite.max()) if finite.size else math.nan,
            "ci_low": low,
            "ci_high": high,
            "n": int(finite.size),
            "n_nonfinite": int(arr.size - finite.size),
        }
    return out


def run_sweep(
    run: RunFunction,
    *,
    seeds: Iterable[int],
    levels: Iterable[float] = (1.0,),
    n_jobs: int = -1,
    scheduler: str | None = None,
    level: float = 0.95,
    progress: bool = False,
) -> dict[str, Any]:
    """Run ``run(seed, level)`` over a grid and aggregate the metrics per disturbance level.

    Parameters
    ----------
    run : callable
        ``run(seed, level) -> {metric: value}``; must be picklable (a module-level function or a
        ``functools.partial`` of one) so that worker processes can receive it.
    seeds : iterable of int
        Random seeds.
    levels : iterable of float, optional
        Disturbance scale factors (1.0 = the card's disturbances).
    n_jobs : int, optional
        Local worker processes (``-1`` = all cores). Ignored when ``scheduler`` is given.
    scheduler : str, optional
        Address of a Dask scheduler (``"tcp://host:port"``); the runs are then distributed
        over that cluster with joblib's ``dask`` back end.
    level : float, optional
        Confidence level of the reported intervals.
    progress : bool, optional
        Show a progress bar (local runs only).

    Returns
    -------
    dict
        ``{"runs": [...], "by_level": {level: aggregate}, "backend": ...}``.
    """
    from joblib import Parallel, delayed, parallel_config

    seeds = [int(s) for s in seeds]
    levels = [float(v) for v in levels]
    if not seeds:
        raise ConfigError("seeds: need at least one seed")
    if not levels or any(not math.isfinite(v) or v < 0 for v in levels):
        raise ConfigError(f"levels: need finite non-negative disturbance scales, got {levels}")
    grid = [(s, v) for v in levels for s in seeds]
    tasks = (delayed(_run_one)(run, s, v) for s, v in grid)
    if scheduler is not None:
        from distributed import Client

        with Client(scheduler) as client, parallel_config(backend="dask"):
            rows = Parallel()(tasks)
            backend = f"dask ({client.scheduler.address})"
    else:
        if progress:
            from tqdm.auto import tqdm

            tasks = tqdm(list(tasks), desc="sweep", unit="run")
        rows = Parallel(n_jobs=n_jobs)(tasks)
        backend = f"loky (n_jobs={n_jobs})"
    by_level = {
        _key(v): aggregate((r["metrics"] for r in rows if r["level"] == v), level) for v in levels
    }
    return {"runs": rows, "by_level": by_level, "backend": backend, "confidence": level}


def _run_one(run: RunFunction, seed: int, level: float) -> dict[str, Any]:
    metrics = {k: float(v) for k, v in run(seed, level).items()}
    return {"seed": seed, "level": level, "metrics": metrics}


def _key(level: float) -> str:
    return f"{level:g}"


def _sweep_run(
    config: StudyConfig, parts: tuple[str, ...], wanted: tuple[str, ...], seed: int, level: float
) -> dict[str, float]:
    cfg = config.replace(seed=seed, disturbance_level=level)
    flat = flatten_metrics(run_study(cfg, parts=parts)["metrics"])
    flat = {k: v for k, v in flat.items() if not k.startswith("design.")}
    if wanted:
        flat = {k: v for k, v in flat.items() if any(k.startswith(w) for w in wanted)}
    return flat


def sweep(
    card: str | Path | Card,
    *,
    runs: int,
    n_jobs: int = -1,
    scheduler: str | None = None,
    out_dir: Path | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Monte Carlo over seeds (benches) and disturbance levels of an experiment card.

    Parameters
    ----------
    card : path or Card
        An experiment card.
    runs : int
        Seeds per disturbance level.
    n_jobs : int, optional
        Local processes (joblib).
    scheduler : str, optional
        A Dask scheduler address; the runs go to that cluster.
    out_dir : pathlib.Path, optional
        Write ``sweep.json`` there.
    progress : bool, optional
        Show a progress bar.

    Returns
    -------
    dict
        Per level: mean, std, 95 % CI per metric, and the runs.
    """
    loaded = card if isinstance(card, Card) else load_card(card)
    if loaded.kind != "experiment":
        raise ConfigError(
            f'helixopt sweep needs an experiment card (kind = "experiment"), got {loaded.kind!r}'
        )
    handler = ExperimentCard.from_card(loaded)
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise ConfigError(f"runs must be a positive integer, got {runs!r}")
    base = handler.config
    fn = functools.partial(_sweep_run, base, handler.parts, handler.sweep_metrics)
    result = run_sweep(
        fn,
        seeds=range(base.seed, base.seed + runs),
        levels=handler.sweep_levels,
        n_jobs=n_jobs,
        scheduler=scheduler,
        progress=progress,
    )
    result = jsonable(result)
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "sweep.json").write_text(json.dumps(result, indent=2) + "\n")
    return {"by_level": result["by_level"], "backend": result["backend"], "runs": runs}
