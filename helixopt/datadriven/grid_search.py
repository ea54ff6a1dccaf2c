"""One grid search with k-fold cross-validation, for the inverse map and for the SVR card.

Scoring, as scikit-learn's ``GridSearchCV`` with an RMSE scorer: for each grid point, the error
of each held-out fold (per target), averaged over the folds; the best point has the smallest
mean over targets, and ties go to the first in the grid's order. With ``standardise=True`` the
features are standardised inside each training fold (the scikit-learn ``Pipeline`` idiom), so
no held-out row's statistics reach the model that is scored on it.

The fits are independent, so ``n_jobs`` worker processes (joblib's loky pool, started once and
reused by every later search) may run them; each fit is the same computation as in the serial
loop, and the fold errors are gathered in the grid's order, so the scores, the ranking and the
tie-breaking are bit for bit the serial ones. ``n_jobs=None`` takes :func:`default_n_jobs` (the
environment variable ``HELIXOPT_N_JOBS``, else every CPU this process may use); a search of
fewer than :data:`MIN_PARALLEL_FITS` fits runs serially. Warnings raised inside a worker's fit
are re-issued in the calling process, in grid order.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from numbers import Integral
from typing import Any, Protocol

import numpy as np
from sklearn.model_selection import KFold

from helixopt.core.exceptions import ConfigError

__all__ = [
    "MIN_PARALLEL_FITS",
    "N_JOBS_ENV",
    "WORKER_IDLE_TIMEOUT",
    "CVPoint",
    "Standardiser",
    "available_cpus",
    "default_jobs",
    "default_n_jobs",
    "grid_search_cv",
    "resolve_n_jobs",
    "rmse_columns",
    "warm_pool",
]

#: Environment variable that sets the default number of worker processes of the grid searches.
N_JOBS_ENV = "HELIXOPT_N_JOBS"
#: A search with fewer fits (grid points × folds) than this runs in the calling process.
MIN_PARALLEL_FITS = 8
#: Seconds an idle worker of the pool waits for the next search before it exits.
WORKER_IDLE_TIMEOUT = 300


class Regressor(Protocol):
    """What the grid search fits: ``fit(X, y, sample_weight=)`` and ``predict(X)``."""

    def fit(self, X: Any, y: Any, sample_weight: Any = None) -> Any: ...  # noqa: D102

    def predict(self, X: Any) -> Any: ...  # noqa: D102


@dataclass(frozen=True)
class CVPoint:
    """One grid point's cross-validation score.

    Attributes
    ----------
    params : dict
        The grid point.
    fold_errors : numpy.ndarray (n_folds, n_targets)
        The error of each held-out fold, per target.
    """

    params: dict[str, Any]
    fold_errors: np.ndarray

    @property
    def cv_error(self) -> np.ndarray:
        """Mean over folds, per target."""
        return self.fold_errors.mean(axis=0)

    @property
    def score(self) -> float:
        """Mean over folds and targets (smaller is better)."""
        return float(self.fold_errors.mean())


@dataclass(frozen=True)
class Standardiser:
    """Feature standardisation fitted on training rows: ``(X − mean) / scale``."""

    mean: np.ndarray
    scale: np.ndarray

    @classmethod
    def fit(cls, X: np.ndarray, *, names: Sequence[str] | None = None) -> Standardiser:
        """The mean and standard deviation of each column of ``X``.

        Raises
        ------
        ConfigError
            A column is constant on these rows (it cannot be standardised).
        """
        X = np.asarray(X, dtype=float).reshape(len(X), -1)
        scale = X.std(axis=0)
        if np.any(scale == 0):
            j = int(np.argmin(scale))
            col = names[j] if names is not None else f"column {j}"
            raise ConfigError(
                f"feature {col!r} is constant on {len(X)} training rows; drop it or give rows "
                "where it varies"
            )
        return cls(X.mean(axis=0), scale)

    @classmethod
    def identity(cls, n_features: int) -> Standardiser:
        """No scaling."""
        return cls(np.zeros(n_features), np.ones(n_features))

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """The standardised features."""
        X = np.asarray(X, dtype=float).reshape(len(X), -1)
        return (X - self.mean) / self.scale


def rmse_columns(pred: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Root-mean-square error of each column (target)."""
    pred = np.asarray(pred, dtype=float).reshape(len(truth), -1)
    truth = np.asarray(truth, dtype=float).reshape(len(truth), -1)
    return np.sqrt(np.mean((pred - truth) ** 2, axis=0))


def available_cpus() -> int:
    """The CPUs this process may use (affinity and cgroup quotas, through joblib/loky)."""
    from joblib import cpu_count

    return max(1, int(cpu_count()))


#: The default set by :func:`default_jobs` in this context (None: not set).
_CONTEXT_JOBS: ContextVar[int | None] = ContextVar("helixopt_default_jobs", default=None)


@contextmanager
def default_jobs(n_jobs: int) -> Iterator[int]:
    """Within the block, searches not given ``n_jobs`` use ``n_jobs`` workers.

    The demo runs its two parts (the study and the lab workflow) side by side, one per CPU,
    and their grid searches serially (``default_jobs(1)``) rather than four processes on two
    CPUs. The results do not depend on it (bit for bit).

    Yields
    ------
    int
        The number of workers, resolved (:func:`resolve_n_jobs`).
    """
    token = _CONTEXT_JOBS.set(resolve_n_jobs(n_jobs))
    try:
        yield _CONTEXT_JOBS.get() or 1
    finally:
        _CONTEXT_JOBS.reset(token)


def default_n_jobs() -> int:
    """The number of worker processes a search uses when ``n_jobs`` is not given.

    The value of an enclosing :func:`default_jobs` block, else ``HELIXOPT_N_JOBS`` if set (a
    positive integer, or -1 for every CPU), else every CPU this process may use.

    Raises
    ------
    ConfigError
        ``HELIXOPT_N_JOBS`` is set to something else.
    """
    context = _CONTEXT_JOBS.get()
    if context is not None:
        return context
    text = os.environ.get(N_JOBS_ENV, "").strip()
    if not text:
        return available_cpus()
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value == -1:
        return available_cpus()
    if value < 1:
        raise ConfigError(
            f"environment variable {N_JOBS_ENV}={text!r}: give a positive number of worker "
            "processes (1 = serial) or -1 for every CPU"
        )
    return value


def resolve_n_jobs(n_jobs: int | None, *, name: str = "n_jobs") -> int:
    """The number of worker processes for ``n_jobs``: ``None`` → :func:`default_n_jobs`,
    ``-1`` → every CPU, else the positive integer itself.

    Raises
    ------
    ConfigError
        ``n_jobs`` is not None, -1 or a positive integer (``name`` is the argument named).
    """
    if n_jobs is None:
        return default_n_jobs()
    if isinstance(n_jobs, bool) or not isinstance(n_jobs, Integral):
        raise ConfigError(
            f"{name} must be an integer (1 = serial, -1 = every CPU) or None, got {n_jobs!r}"
        )
    if n_jobs == -1:
        return available_cpus()
    if n_jobs < 1:
        raise ConfigError(
            f"{name} = {n_jobs}: give a positive number of worker processes (1 = serial), -1 "
            "for every CPU, or None for the default"
        )
    return int(n_jobs)


def _import_worker_modules() -> int:
    """Run in a worker: import what the fits need, so the first real task does not pay it."""
    import helixopt.datadriven.inverse_model  # noqa: F401
    import helixopt.datadriven.svr  # noqa: F401

    return os.getpid()


#: The workers' environment: OpenBLAS's idle threads stop spinning at once (2⁴ cycles, not its
#: default 2²⁸), so a worker's idle BLAS threads do not take the CPU from the other workers.
#: It changes no result (the thread counts are the caller's, see :func:`_fold_error_recorded`).
_WORKER_ENV = {"OPENBLAS_THREAD_TIMEOUT": "4", "GOTO_THREAD_TIMEOUT": "4"}


#: The grid search's own worker pools by size (not loky's process-wide reusable executor, which
#: joblib's ``Parallel`` also hands out: sharing it broke a sweep run after a grid search).
_POOLS: dict[int, Any] = {}


def _executor(n_jobs: int) -> Any:
    """The loky pool of ``n_jobs`` workers: started on first use, then reused by every search
    with the same ``n_jobs``; an idle worker exits after :data:`WORKER_IDLE_TIMEOUT` s (loky's
    default, 10 s, would restart the pool, imports and all, between the demo's searches)."""
    from joblib.externals.loky.process_executor import ProcessPoolExecutor

    pool = _POOLS.get(n_jobs)
    if pool is None or pool._flags.shutdown or pool._flags.broken:
        pool = ProcessPoolExecutor(max_workers=n_jobs, timeout=WORKER_IDLE_TIMEOUT, env=_WORKER_ENV)
        _POOLS[n_jobs] = pool
    return pool


def warm_pool(n_jobs: int | None = None) -> None:
    """Start the worker pool (and its imports) now, in the background, without waiting.

    A caller that will run a grid search after other work (the demo: the acquisition first)
    lets the workers start meanwhile. Nothing happens for one worker.

    Raises
    ------
    ConfigError
        A bad ``n_jobs`` (see :func:`resolve_n_jobs`).
    """
    n = resolve_n_jobs(n_jobs)
    if n > 1:
        executor = _executor(n)
        for _ in range(n):
            executor.submit(_import_worker_modules)


def _fold_error(
    make_model: Callable[[Mapping[str, Any]], Regressor],
    params: Mapping[str, Any],
    X: np.ndarray,
    y: np.ndarray,
    w: np.ndarray,
    tr_i: np.ndarray,
    va_i: np.ndarray,
    error: Callable[[Any, Any], Any],
    standardise: bool,
) -> np.ndarray:
    """One fit on the training rows ``tr_i`` and its per-target error on ``va_i``."""
    scale = Standardiser.fit(X[tr_i]) if standardise else None
    Xtr = scale(X[tr_i]) if scale is not None else X[tr_i]
    Xva = scale(X[va_i]) if scale is not None else X[va_i]
    model = make_model(params)
    model.fit(Xtr, y[tr_i], sample_weight=w[tr_i])
    return np.atleast_1d(error(model.predict(Xva), y[va_i]))


def _thread_counts() -> dict[str, int]:
    """The calling process's native thread pools (BLAS, OpenMP): library prefix → threads."""
    from threadpoolctl import threadpool_info

    return {str(d["prefix"]): int(d["num_threads"]) for d in threadpool_info()}


def _fold_error_recorded(
    threads: dict[str, int], *args: Any
) -> tuple[np.ndarray, list[tuple[Any, ...]]]:
    """:func:`_fold_error` in a worker, with the warnings it raised (to re-issue them).

    The worker's BLAS runs with the caller's thread counts (``threads``): OpenBLAS's threaded
    kernels split some sums by thread, so another count changes the last bits of a fit.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=threads), warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        err = _fold_error(*args)
    return err, [(c.message, c.category, c.filename, c.lineno) for c in caught]


def _parallel_errors(tasks: list[tuple[Any, ...]], n_jobs: int) -> list[np.ndarray]:
    """The fold errors of ``tasks`` from ``n_jobs`` loky workers, in the tasks' order."""
    executor = _executor(n_jobs)
    threads = _thread_counts()
    futures = [executor.submit(_fold_error_recorded, threads, *task) for task in tasks]
    errs = []
    for future in futures:  # in the tasks' (the grid's) order
        err, caught = future.result()
        for message, category, filename, lineno in caught:
            warnings.warn_explicit(message, category, filename, lineno)
        errs.append(err)
    return errs


def grid_search_cv(
    make_model: Callable[[Mapping[str, Any]], Regressor],
    grid: Sequence[Mapping[str, Any]],
    X: np.ndarray,
    y: np.ndarray,
    *,
    folds: int,
    seed: int,
    sample_weight: np.ndarray | None = None,
    rows: np.ndarray | None = None,
    error: Callable[[Any, Any], Any] = rmse_columns,
    standardise: bool = False,
    n_jobs: int | None = None,
) -> list[CVPoint]:
    """Score every grid point by k-fold cross-validation; best first.

    Parameters
    ----------
    make_model : callable
        ``make_model(params)`` → an unfitted regressor with ``fit(X, y, sample_weight=)`` and
        ``predict(X)``.
    grid : sequence of dict
        The grid points, in the order that breaks ties.
    X, y : numpy.ndarray
        Features and targets (all rows; ``rows`` selects those the search may use).
    folds : int
        k of the k-fold split (at most the number of rows).
    seed : int
        Seed of the shuffled split.
    sample_weight : numpy.ndarray, optional
        Per-row weights passed to each fit.
    rows : numpy.ndarray of int, optional
        The rows to split into folds (default: all); the others (a test set) are never seen.
    error : callable, optional
        ``error(pred, truth)`` → per-target error of one fold (default RMSE).
    standardise : bool, optional
        Standardise the features inside each training fold.
    n_jobs : int, optional
        Worker processes for the fits: 1 runs them here, one after the other; -1 uses every
        CPU; ``None`` (default) takes :func:`default_n_jobs`. A search of fewer than
        :data:`MIN_PARALLEL_FITS` fits runs here whatever ``n_jobs`` says. The result does not
        depend on it (bit for bit). ``make_model`` and ``error`` must be picklable by
        cloudpickle (lambdas and closures are) when it is above 1.

    Returns
    -------
    list of CVPoint
        Sorted by ``score``, ties in grid order.

    Raises
    ------
    ConfigError
        An empty grid, fewer rows than two folds need, or an ``n_jobs`` that is not None, -1
        or a positive integer.
    """
    jobs = resolve_n_jobs(n_jobs)
    if not grid:
        raise ConfigError("grid_search_cv: the grid is empty; give at least one grid point")
    rows = np.arange(len(X)) if rows is None else np.asarray(rows)
    if rows.size < 2 or folds < 2:
        raise ConfigError(
            f"grid_search_cv: {rows.size} rows and folds = {folds}; k-fold CV needs at least "
            "two rows and two folds"
        )
    w = np.ones(len(X)) if sample_weight is None else np.asarray(sample_weight, dtype=float)
    split = list(KFold(min(folds, rows.size), shuffle=True, random_state=seed).split(rows))
    tasks = [
        (make_model, params, X, y, w, rows[tr], rows[va], error, standardise)
        for params in grid
        for tr, va in split
    ]
    if jobs > 1 and len(tasks) >= MIN_PARALLEL_FITS:
        errs = _parallel_errors(tasks, jobs)
    else:
        errs = [_fold_error(*task) for task in tasks]
    k = len(split)
    points = [
        CVPoint(dict(params), np.asarray(errs[i * k : (i + 1) * k], dtype=float))
        for i, params in enumerate(grid)
    ]
    return sorted(points, key=lambda p: p.score)
