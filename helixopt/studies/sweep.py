"""Monte Carlo sweeps over seeds and disturbance levels, on local cores or a Dask cluster.

A sweep calls one function ``run(seed, level) -> {metric: float}`` for every pair of a seed grid
and a disturbance-level grid, in parallel with joblib (``loky`` processes on this machine, or the
``dask`` back end of a ``distributed.Client`` when a scheduler address is given), and aggregates
each metric over seeds with a Student-t confidence interval.

A 3-D card (``kind = "three_d"``) is swept over benches by :func:`sweep_benches3d`: each run is
one bench (a seed) on every coil system of the card, designed from its own data and run on
every path with every controller by :func:`~helixopt.studies.three_d.run_experiments`;
:func:`monte_carlo3d` reports the mean, std and worst over benches, the success rate and how
often D²-OIC-3D beats PID and the oracle.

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
from helixopt.hardware.calibration import load_system
from helixopt.hardware.coils import EightCoilSystem
from helixopt.studies.config import StudyConfig
from helixopt.studies.experiment_cards import SYSTEMS_3D, ExperimentCard, ThreeDCard
from helixopt.studies.results import flatten_metrics
from helixopt.studies.study import run_study
from helixopt.studies.three_d import Study3D, run_experiments

__all__ = [
    "CONNECT_TIMEOUT_S",
    "KEY_SEP",
    "MC_METRICS",
    "RUNS_FILE",
    "SweepError",
    "aggregate",
    "confidence_interval",
    "monte_carlo3d",
    "monte_carlo_table",
    "rows_from_runs",
    "run_sweep",
    "sweep",
    "sweep_benches3d",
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


def _kept_sweep(
    fn: RunFunction,
    *,
    seeds: Sequence[int],
    levels: Sequence[float],
    fingerprint: str,
    out_dir: str | Path | None,
    resume: bool,
    **options: Any,
) -> dict[str, Any]:
    """:func:`run_sweep` keeping each finished run in ``out_dir``/:data:`RUNS_FILE`.

    With ``resume`` the runs kept there by a sweep of the same ``fingerprint`` are not run
    again; a :class:`SweepError` says how many runs were kept.
    """
    if resume and out_dir is None:
        raise ConfigError("resume needs the output folder of the sweep to resume (--out DIR)")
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
        result = run_sweep(fn, seeds=seeds, levels=levels, done=done, on_row=keep, **options)
    except SweepError as exc:
        where = f"kept in {runs_path}; rerun with --resume" if runs_path else "not kept (no --out)"
        total = len(seeds) * len(levels)
        raise SweepError(f"{exc}; {kept[0]} of {total} runs {where}") from None
    return jsonable(result)


def _runs_count(runs: object) -> int:
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise ConfigError(f"runs must be a positive integer, got {runs!r}")
    return runs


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
    """Monte Carlo over seeds (benches) and disturbance levels of an experiment or 3-D card.

    Parameters
    ----------
    card : path or Card
        An experiment card, or a 3-D card (``kind = "three_d"``: ``runs`` benches, in place of
        its ``[monte_carlo] benches``; see :func:`sweep_benches3d`).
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
        Per level: mean, std, 95 % CI per metric, and the runs; for a 3-D card the
        ``monte_carlo`` statistics of :func:`monte_carlo3d`.

    Raises
    ------
    SweepError
        The scheduler cannot be reached or the cluster fails: the message names the address and
        how many runs were kept for ``resume``.
    """
    loaded = card if isinstance(card, Card) else load_card(card)
    options = dict(n_jobs=n_jobs, scheduler=scheduler, progress=progress)
    options["connect_timeout"] = connect_timeout
    if loaded.kind == "three_d":
        out = sweep_benches3d(
            ThreeDCard.from_card(loaded), benches=_runs_count(runs), out_dir=out_dir,
            resume=resume, **options,
        )  # fmt: skip
        if out_dir is not None:
            write_text_atomic(Path(out_dir) / "sweep.json", dumps(out, indent=2) + "\n")
        return {"monte_carlo": out["monte_carlo"], "backend": out["backend"], "runs": runs}
    if loaded.kind != "experiment":
        raise ConfigError(
            'helixopt sweep needs an experiment card (kind = "experiment") or a 3-D card '
            f'(kind = "three_d"), got {loaded.kind!r}'
        )
    handler = ExperimentCard.from_card(loaded)
    _runs_count(runs)
    base = handler.config
    fn = functools.partial(_sweep_run, base, handler.parts, handler.sweep_metrics)
    result = _kept_sweep(
        fn, seeds=range(base.seed, base.seed + runs), levels=handler.sweep_levels,
        fingerprint=_fingerprint(handler), out_dir=out_dir, resume=resume, **options,
    )  # fmt: skip
    if out_dir is not None:
        write_text_atomic(Path(out_dir) / "sweep.json", dumps(result, indent=2) + "\n")
    return {"by_level": result["by_level"], "backend": result["backend"], "runs": runs}


# --- the 3-D study over benches (kind = "three_d" cards) -------------------------------------

#: Joins the parts of a 3-D bench run's flat metric keys: ``system|path|controller|metric``
#: (``system|design|score`` for the design's scores).
KEY_SEP = "|"
_ROW_KEYS = ("system", "seed", "path", "controller")
#: The Monte Carlo statistics of :func:`monte_carlo3d`, per path and controller.
MC_METRICS = ("mean_um", "end_gap_um", "altitude_mean_um", "max_um", "mean_bl")


def _system3d(name: str) -> Any:
    """A 3-D card's coil system by name (built in each worker, not pickled)."""
    if name == "octomag":
        return load_system("octomag")
    if name == "eight coils":
        return EightCoilSystem()
    raise ConfigError(f"no 3-D coil system named {name!r}; choose from {list(SYSTEMS_3D)}")


def _design_scores(design: Any) -> dict[str, float]:
    cv, az, el = design.scores["cv_rmse_deg"], design.azimuth_loop, design.elevation_loop

    def flag(cert: Any) -> float:
        return math.nan if cert.certified is None else float(cert.certified)

    return {
        "n_sets": float(design.scores["n"]),
        "cv_azimuth_deg": float(cv["azimuth"]),
        "cv_elevation_deg": float(cv["elevation"]),
        "cv_frequency_hz": float(design.scores["cv_rmse"]["frequency"]),
        "certified_azimuth": flag(az.certificate),
        "certified_elevation": flag(el.certificate),
    }


def _bench_run3d(
    study: Study3D,
    systems: tuple[str, ...],
    path_names: tuple[str, ...],
    controllers: tuple[str, ...],
    disturbances: str,
    seed: int,
    level: float,
) -> dict[str, float]:
    """One bench (``seed``) on every system: :func:`~helixopt.studies.three_d.run_experiments`,
    its rows and design scores flattened to ``system|path|controller|metric`` keys."""
    if level != 1.0:
        raise ConfigError(f"a 3-D sweep has no disturbance levels (got level {level})")
    flat: dict[str, float] = {}
    for sname in systems:
        rows, designs = run_experiments(
            {sname: _system3d(sname)}, [seed], study, plant_options={"disturbances": disturbances},
            path_names=path_names, controller_names=controllers,
        )  # fmt: skip
        for row in rows:
            head = KEY_SEP.join((sname, row["path"], row["controller"]))
            flat.update({f"{head}{KEY_SEP}{k}": float(v) for k, v in row.items()
                         if k not in _ROW_KEYS})  # fmt: skip
        for design in designs.values():
            scores = _design_scores(design)
            flat.update({KEY_SEP.join((sname, "design", k)): v for k, v in scores.items()})
    return flat


def rows_from_runs(
    runs: Sequence[Mapping[str, Any]],
) -> tuple[list[dict[str, Any]], dict[str, dict[str, float]]]:
    """The rows of :func:`~helixopt.studies.three_d.run_experiments` back from a 3-D sweep's runs.

    Returns
    -------
    rows : list of dict
        ``system``, ``seed``, ``path``, ``controller`` and the path metrics, bench by bench.
    designs : dict
        ``"system|seed"`` → the design's CV errors and certificate flags.
    """
    rows: dict[tuple[str, int, str, str], dict[str, Any]] = {}
    designs: dict[str, dict[str, float]] = {}
    for run in runs:
        seed = int(run["seed"])
        for key, value in run["metrics"].items():
            parts = key.split(KEY_SEP)
            if len(parts) == 3 and parts[1] == "design":
                designs.setdefault(f"{parts[0]}{KEY_SEP}{seed}", {})[parts[2]] = float(value)
                continue
            if len(parts) != 4:
                raise ConfigError(f"not a 3-D sweep metric: {key!r}")
            system, path, ctrl, metric = parts
            row = rows.setdefault((system, seed, path, ctrl), dict(zip(_ROW_KEYS,
                                  (system, seed, path, ctrl), strict=True)))  # fmt: skip
            row[metric] = float(value)
    return list(rows.values()), designs


def monte_carlo3d(rows: Sequence[Mapping[str, Any]], success_end_gap: float) -> dict[str, Any]:
    """Statistics over benches (and coil systems) of the 3-D study, per path and controller.

    Parameters
    ----------
    rows : sequence of Mapping
        :func:`~helixopt.studies.three_d.run_experiments`' rows (or :func:`rows_from_runs`').
    success_end_gap : float
        A run succeeds when its end gap is at most this, m (5 µm: issue 26's target).

    Returns
    -------
    dict
        ``by_path[path][controller]``: for each of :data:`MC_METRICS` the ``mean``, ``std``
        (ddof 1), ``worst`` (largest) and 95 % CI over the runs, ``success_rate`` and ``n``;
        ``wins[path]``: over the (system, bench) pairs, how often D²-OIC-3D's mean 3-D error is
        below PID's, the oracle's, and both (where those controllers ran).
    """
    gap_um = positive(success_end_gap, "success_end_gap") * 1e6
    by_path: dict[str, dict[str, Any]] = {}
    for path in dict.fromkeys(r["path"] for r in rows):
        for ctrl in dict.fromkeys(r["controller"] for r in rows if r["path"] == path):
            sel = [r for r in rows if (r["path"], r["controller"]) == (path, ctrl)]
            agg = aggregate({m: r[m] for m in MC_METRICS} for r in sel)
            entry: dict[str, Any] = {
                m: {"mean": a["mean"], "std": a["std"], "worst": a["max"],
                    "ci_low": a["ci_low"], "ci_high": a["ci_high"]}
                for m, a in agg.items()
            }  # fmt: skip
            entry["success_rate"] = float(np.mean([r["end_gap_um"] <= gap_um for r in sel]))
            entry["n"] = len(sel)
            by_path.setdefault(path, {})[ctrl] = entry
    wins: dict[str, dict[str, int]] = {}
    for path in by_path:
        mean = {(r["system"], r["seed"], r["controller"]): r["mean_um"]
                for r in rows if r["path"] == path}  # fmt: skip
        benches = sorted({(s, b) for s, b, c in mean if c == "D2-OIC-3D"})
        count = {"benches": len(benches)}
        for name, rivals in (("beats_pid", ("PID",)), ("beats_oracle", ("oracle",)),
                             ("beats_both", ("PID", "oracle"))):  # fmt: skip
            if all((b[0], b[1], c) in mean for b in benches for c in rivals):
                count[name] = sum(all(mean[(*b, "D2-OIC-3D")] < mean[(*b, c)] for c in rivals)
                                  for b in benches)  # fmt: skip
        if benches:
            wins[path] = count
    return {"by_path": by_path, "wins": wins, "success_end_gap_um": gap_um}


def monte_carlo_table(mc: Mapping[str, Any]) -> str:
    """A text table of :func:`monte_carlo3d` (µm): mean ± std and worst, success, wins."""
    head = (
        f"{'path':<14}{'controller':<12}{'mean±std':>13}{'worst':>7}{'end':>7}{'w.end':>7}"
        f"{'alt':>7}{'succ':>6}"
    )
    lines = [head, "-" * len(head)]
    for path, ctrls in mc["by_path"].items():
        for ctrl, m in ctrls.items():
            d, e, a = m["mean_um"], m["end_gap_um"], m["altitude_mean_um"]
            lines.append(
                f"{path:<14}{ctrl:<12}{d['mean']:7.2f}±{d['std']:<5.2f}{d['worst']:7.2f}"
                f"{e['mean']:7.2f}{e['worst']:7.2f}{a['mean']:7.2f}{m['success_rate']:6.0%}"
            )
    for path, w in mc["wins"].items():
        rivals = {"beats_pid": "PID", "beats_oracle": "the oracle", "beats_both": "both"}
        told = ", ".join(f"below {rivals[k]} on {v}" for k, v in w.items() if k in rivals)
        lines.append(f"{path}: D2-OIC-3D's mean error {told or 'alone'} of {w['benches']} benches")
    return "\n".join(lines)


def _fingerprint3d(handler: ThreeDCard) -> str:
    what = (handler.study, handler.systems, handler.paths, handler.controllers,
            handler.disturbances)  # fmt: skip
    return hashlib.sha256(repr(what).encode()).hexdigest()[:16]


def sweep_benches3d(
    handler: ThreeDCard,
    *,
    benches: int | None = None,
    n_jobs: int | None = None,
    scheduler: str | None = None,
    out_dir: str | Path | None = None,
    progress: bool = False,
    resume: bool = False,
    connect_timeout: float = CONNECT_TIMEOUT_S,
) -> dict[str, Any]:
    """The 3-D study over benches: each bench designs from its own data on every coil system.

    Each bench is one run of :func:`run_sweep` (local processes or a Dask cluster), drawn as
    :func:`~helixopt.studies.three_d.run_experiments` draws it (``Plant3D(coils, seed)``).

    Parameters
    ----------
    handler : ThreeDCard
        The validated 3-D card.
    benches : int, optional
        Bench count (default the card's ``[monte_carlo] benches``); seeds from ``first_seed``.
    n_jobs : int, optional
        Local processes (default the card's ``jobs``).
    scheduler, out_dir, progress, resume, connect_timeout :
        As in :func:`sweep` (each bench kept in ``out_dir``/:data:`RUNS_FILE` as it ends).

    Returns
    -------
    dict
        ``settings`` (:meth:`ThreeDCard.settings`, with the bench count run), ``rows``,
        ``designs``, ``monte_carlo`` (:func:`monte_carlo3d`), ``backend``.
    """
    count = handler.benches if benches is None else _runs_count(benches)
    fn = functools.partial(_bench_run3d, handler.study, handler.systems, handler.paths,
                           handler.controllers, handler.disturbances)  # fmt: skip
    result = _kept_sweep(
        fn, seeds=range(handler.first_seed, handler.first_seed + count), levels=(1.0,),
        fingerprint=_fingerprint3d(handler), out_dir=out_dir, resume=resume,
        n_jobs=handler.jobs if n_jobs is None else n_jobs, scheduler=scheduler,
        progress=progress, connect_timeout=connect_timeout,
    )  # fmt: skip
    rows, designs = rows_from_runs(result["runs"])
    settings = handler.settings()
    settings["monte_carlo"]["benches"] = count
    return jsonable({
        "settings": settings,
        "rows": rows,
        "designs": designs,
        "monte_carlo": monte_carlo3d(rows, handler.success_end_gap),
        "backend": result["backend"],
    })  # fmt: skip
