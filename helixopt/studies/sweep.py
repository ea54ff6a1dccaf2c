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
import hashlib
import json
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from helixopt.core.atomic import write_text_atomic
from helixopt.core.cards import Card, load_card
from helixopt.core.checks import positive
from helixopt.core.exceptions import ConfigError, HelixoptError
from helixopt.core.jsonio import dumps, jsonable
from helixopt.studies.config import StudyConfig
from helixopt.studies.experiment_cards import ExperimentCard
from helixopt.studies.results import flatten_metrics
from helixopt.studies.study import run_study

__all__ = [
    "CONNECT_TIMEOUT_S",
    "RUNS_FILE",
    "SweepError",
    "aggregate",
    "confidence_interval",
    "run_sweep",
    "sweep",
]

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


class SweepError(HelixoptError, RuntimeError):
    """A sweep stopped before its end (scheduler unreachable or lost, a worker died).

    The message names the scheduler's address and says how many runs were kept.
    """


#: Seconds to wait for a Dask scheduler to answer before giving up (a closed port or a wrong
#: address otherwise hangs for distributed's default 30 s).
CONNECT_TIMEOUT_S = 10.0

#: Errors of a Dask cluster that stop a sweep (not errors raised by the run function itself).
_CLUSTER_ERRORS: tuple[type[BaseException], ...] = (OSError, TimeoutError)


def _grid(seeds: Iterable[int], levels: Iterable[float]) -> list[tuple[int, float]]:
    seeds = [int(s) for s in seeds]
    levels = [float(v) for v in levels]
    if not seeds:
        raise ConfigError("seeds: need at least one seed")
    if not levels or any(not math.isfinite(v) or v < 0 for v in levels):
        raise ConfigError(f"levels: need finite non-negative disturbance scales, got {levels}")
    return [(s, v) for v in levels for s in seeds]


def _run_local(
    run: RunFunction,
    todo: list[tuple[int, float]],
    n_jobs: int,
    progress: bool,
    on_row: Callable[[dict[str, Any]], None],
) -> None:
    from joblib import Parallel, delayed

    tasks = (delayed(_run_one)(run, s, v) for s, v in todo)
    rows = Parallel(n_jobs=n_jobs, return_as="generator_unordered")(tasks)
    if progress:
        from tqdm.auto import tqdm

        rows = tqdm(rows, total=len(todo), desc="sweep", unit="run")
    for row in rows:
        on_row(row)


def _run_dask(
    run: RunFunction,
    todo: list[tuple[int, float]],
    scheduler: str,
    on_row: Callable[[dict[str, Any]], None],
    connect_timeout: float,
) -> str:
    from distributed import Client, as_completed
    from distributed.client import FutureCancelledError
    from distributed.scheduler import KilledWorker

    try:
        client = Client(scheduler, timeout=f"{connect_timeout}s")
    except _CLUSTER_ERRORS as exc:
        raise SweepError(
            f"cannot reach the Dask scheduler at {scheduler} within {connect_timeout:g} s "
            f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else 'no answer'}); "
            "start it (dask scheduler) or check the address"
        ) from None
    with client:
        futures = {client.submit(_run_one, run, s, v, pure=False): (s, v) for s, v in todo}
        try:
            for fut in as_completed(futures):
                on_row(fut.result())
        except (KilledWorker, FutureCancelledError, *_CLUSTER_ERRORS) as exc:
            raise SweepError(
                f"the Dask cluster at {scheduler} failed mid-sweep ({type(exc).__name__}: "
                f"{str(exc).splitlines()[0] if str(exc) else 'lost'})"
            ) from None
        return f"dask ({client.scheduler.address})"


def run_sweep(
    run: RunFunction,
    *,
    seeds: Iterable[int],
    levels: Iterable[float] = (1.0,),
    n_jobs: int = -1,
    scheduler: str | None = None,
    level: float = 0.95,
    progress: bool = False,
    done: Sequence[Mapping[str, Any]] = (),
    on_row: Callable[[dict[str, Any]], None] | None = None,
    connect_timeout: float = CONNECT_TIMEOUT_S,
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
        Address of a Dask scheduler (``"tcp://host:port"``); the runs are then submitted to that
        cluster.
    level : float, optional
        Confidence level of the reported intervals.
    progress : bool, optional
        Show a progress bar (local runs only).
    done : sequence of Mapping, optional
        Runs finished earlier (``{"seed", "level", "metrics"}``): they are not run again.
    on_row : callable, optional
        Called with each run as soon as it finishes (to keep it on disk).
    connect_timeout : float, optional
        Seconds to wait for the scheduler.

    Returns
    -------
    dict
        ``{"runs": [...], "by_level": {level: aggregate}, "backend": ...}``.

    Raises
    ------
    SweepError
        The scheduler cannot be reached, or the cluster fails mid-sweep; the runs finished
        before have been passed to ``on_row``.
    """
    grid = _grid(seeds, levels)
    rows = [dict(r) for r in done]
    finished = {(int(r["seed"]), float(r["level"])) for r in rows}
    todo = [(s, v) for s, v in grid if (s, v) not in finished]

    def keep(row: dict[str, Any]) -> None:
        rows.append(row)
        if on_row is not None:
            on_row(row)

    if not todo:
        backend = "none (all runs done)"
    elif scheduler is not None:
        backend = _run_dask(run, todo, scheduler, keep, positive(connect_timeout, "timeout"))
    else:
        _run_local(run, todo, n_jobs, progress, keep)
        backend = f"loky (n_jobs={n_jobs})"
    order = {key: i for i, key in enumerate(grid)}
    rows = sorted(
        (r for r in rows if (int(r["seed"]), float(r["level"])) in order),
        key=lambda r: order[(int(r["seed"]), float(r["level"]))],
    )
    levels_ = sorted({v for _, v in grid}, key=[v for _, v in grid].index)
    by_level = {
        _key(v): aggregate((r["metrics"] for r in rows if r["level"] == v), level) for v in levels_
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


#: The file of a sweep's output folder that keeps each finished run, one JSON object a line.
RUNS_FILE = "sweep_runs.jsonl"


def _fingerprint(handler: ExperimentCard) -> str:
    text = repr((handler.config, handler.parts, handler.sweep_metrics))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _load_runs(path: Path, fingerprint: str) -> list[dict[str, Any]]:
    """The runs kept in ``path`` by an earlier sweep of the same card (non-finite restored)."""
    if not path.exists():
        return []
    rows = []
    for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
            seed, lvl, metrics = int(row["seed"]), float(row["level"]), dict(row["metrics"])
        except (ValueError, KeyError, TypeError) as exc:
            raise ConfigError(f"{path}:{i}: not a sweep run ({exc}); delete the line") from None
        if row.get("card") != fingerprint:
            raise ConfigError(
                f"{path}:{i}: kept by a sweep of another card or configuration; use another "
                "--out folder, or delete the file to start over"
            )
        restored = {k: math.nan if v is None else float(v) for k, v in metrics.items()}
        rows.append({"seed": seed, "level": lvl, "metrics": restored})
    return rows


def sweep(
    card: str | Path | Card,
    *,
    runs: int,
    n_jobs: int = -1,
    scheduler: str | None = None,
    out_dir: str | Path | None = None,
    progress: bool = True,
    resume: bool = False,
    connect_timeout: float = CONNECT_TIMEOUT_S,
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
    out_dir : str or pathlib.Path, optional
        Write ``sweep.json`` there, and keep each run in :data:`RUNS_FILE` as soon as it ends.
    progress : bool, optional
        Show a progress bar.
    resume : bool, optional
        Skip the runs already kept in ``out_dir`` (needs ``out_dir``).
    connect_timeout : float, optional
        Seconds to wait for the scheduler.

    Returns
    -------
    dict
        Per level: mean, std, 95 % CI per metric, and the runs.

    Raises
    ------
    SweepError
        The scheduler cannot be reached or the cluster fails: the message names the address and
        how many runs were kept for ``resume``.
    """
    loaded = card if isinstance(card, Card) else load_card(card)
    if loaded.kind != "experiment":
        raise ConfigError(
            f'helixopt sweep needs an experiment card (kind = "experiment"), got {loaded.kind!r}'
        )
    handler = ExperimentCard.from_card(loaded)
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise ConfigError(f"runs must be a positive integer, got {runs!r}")
    if resume and out_dir is None:
        raise ConfigError("resume needs the output folder of the sweep to resume (--out DIR)")
    base = handler.config
    fn = functools.partial(_sweep_run, base, handler.parts, handler.sweep_metrics)
    fingerprint = _fingerprint(handler)
    runs_path = None if out_dir is None else Path(out_dir) / RUNS_FILE
    done: list[dict[str, Any]] = []
    if runs_path is not None:
        runs_path.parent.mkdir(parents=True, exist_ok=True)
        if resume:
            done = _load_runs(runs_path, fingerprint)
        else:
            runs_path.write_text("")
    kept = [len(done)]

    def keep(row: dict[str, Any]) -> None:
        kept[0] += 1
        if runs_path is not None:
            with runs_path.open("a", encoding="utf-8") as f:
                f.write(dumps({"card": fingerprint, **row}) + "\n")

    try:
        result = run_sweep(
            fn,
            seeds=range(base.seed, base.seed + runs),
            levels=handler.sweep_levels,
            n_jobs=n_jobs,
            scheduler=scheduler,
            progress=progress,
            done=done,
            on_row=keep,
            connect_timeout=connect_timeout,
        )
    except SweepError as exc:
        where = f"kept in {runs_path}; rerun with --resume" if runs_path else "not kept (no --out)"
        total = runs * len(handler.sweep_levels)
        raise SweepError(f"{exc}; {kept[0]} of {total} runs {where}") from None
    result = jsonable(result)
    if out_dir is not None:
        write_text_atomic(Path(out_dir) / "sweep.json", dumps(result, indent=2) + "\n")
    return {"by_level": result["by_level"], "backend": result["backend"], "runs": runs}
