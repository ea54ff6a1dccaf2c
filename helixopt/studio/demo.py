"""The demo and the experiment-card runs: a study, then its outputs on disk and a short summary.

:func:`write_outputs` writes ``metrics.json``, one NPZ per trajectory and ``report.md`` with its
figures; :func:`demo` runs the default study and writes them; :func:`headline_table` is the
compact table of the headline figures that ``helixopt demo`` prints;
:class:`ExperimentReportCard` is the handler of ``kind = "experiment"`` cards for
``helixopt run`` (the study of :class:`~helixopt.studies.experiment_cards.ExperimentCard`, plus
the report).
"""

from __future__ import annotations

import math
import multiprocessing
import os
import sys
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from helixopt.core.atomic import write_text_atomic
from helixopt.core.jsonio import dumps, jsonable
from helixopt.datadriven.grid_search import (
    N_JOBS_ENV,
    available_cpus,
    default_jobs,
    default_n_jobs,
)
from helixopt.lab.bench import bench_workflow
from helixopt.studies.config import StudyConfig
from helixopt.studies.design_workflow import design_study
from helixopt.studies.experiment_cards import ExperimentCard
from helixopt.studies.study import PARTS, finish_study, progress_printer, run_parts, run_study
from helixopt.studio import kernel_warmup
from helixopt.studio.report import format_cell, study_report

__all__ = [
    "ExperimentReportCard",
    "demo",
    "headline_table",
    "lab_part",
    "three_d_part",
    "write_metrics",
    "write_outputs",
]

DEMO_TITLE = "helixopt demo: D²-OIC design, validation, transfer"


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)


def write_outputs(
    result: Mapping[str, Any], out_dir: str | Path, *, title: str, metrics: bool = True
) -> Path:
    """Write ``metrics.json``, one NPZ per trajectory and ``report.md`` with figures.

    Parameters
    ----------
    result : Mapping
        The output of :func:`helixopt.studies.study.run_study`.
    out_dir : str or pathlib.Path
        The folder (created if missing).
    title : str
        The report's title.
    metrics : bool, optional
        Also write ``metrics.json`` (the demo writes it last, once the lab workflow is in).

    Returns
    -------
    pathlib.Path
        The report's path.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if metrics:
        write_metrics(result["metrics"], out_dir)
    traj = out_dir / "trajectories"
    traj.mkdir(exist_ok=True)
    for name, rec in result["records"].items():
        rec.to_npz(traj / f"{_slug(name)}.npz")
    return study_report(result, title=title).write(out_dir)


def write_metrics(metrics: Mapping[str, Any], out_dir: str | Path) -> Path:
    """Write ``metrics.json`` into ``out_dir`` (atomically)."""
    return write_text_atomic(Path(out_dir) / "metrics.json", dumps(metrics, indent=2) + "\n")


def _with_blas_threads(threads: int, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)`` with BLAS limited to ``threads`` threads in this process.

    The demo's two parts run side by side, one process each: with OpenBLAS's default of one
    thread per CPU in both, four busy BLAS threads share two CPUs and each part slows by a
    third (measured: 18.8 s against 16.0 s for the whole demo). Each part gets its share.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=threads, user_api="blas"):
        return fn(*args, **kwargs)


def lab_part(cfg: StudyConfig, out_dir: str | Path, progress: bool, n_jobs: int) -> dict[str, Any]:
    """The demo's lab workflow (:func:`~helixopt.lab.bench.bench_workflow`), its metrics as
    JSON values; ``n_jobs`` workers for its grid searches. Run in a process of its own."""
    with default_jobs(n_jobs):
        lab = bench_workflow(cfg, out_dir, progress=progress_printer(progress))
    return jsonable(lab)


#: The demo's 3-D section (``helixopt demo --3d``): the smallest design that holds the targets.
DEMO_3D_STUDY = {"n_axes": 24, "frequencies": (10.0, 16.0), "vrft_duration": 20.0}
#: Its paths (:func:`helixopt.studies.three_d.paths`).
DEMO_3D_PATHS = ("level", "helix")


def three_d_part(progress: bool) -> dict[str, Any]:
    """The demo's 3-D section: D²-OIC-3D designed from one simulated bench's data on the
    bundled OctoMag calibration, against open loop, PID and Mahoney's oracle, on the level
    line and the helix (:func:`~helixopt.studies.three_d.run_experiments` with
    :meth:`Study3D.fast` and :data:`DEMO_3D_STUDY`).

    Returns
    -------
    dict
        ``rows`` (one per path × controller), ``summary`` (``"path / controller"`` → means),
        ``table`` (text), ``level_tilt_deg`` (the learned feedforward's axis elevation for
        the level line beside the oracle's: gravity learned from data), ``certificates``
        (both loops' headlines) and the settings.
    """
    from helixopt.hardware.system import CoilSystem
    from helixopt.sim.plant3d import Plant3D
    from helixopt.studies.three_d import (
        Study3D,
        learned_tilt,
        metrics_table,
        oracle_tilt,
        run_experiments,
        summary,
    )

    say = progress_printer(progress)
    say("3-D: D2-OIC-3D on the OctoMag from one bench's data, against open loop, PID, oracle")
    study = Study3D.fast(**DEMO_3D_STUDY)
    system = CoilSystem.from_file("octomag")
    rows, designs = run_experiments(
        {"OctoMag": system}, [0], study, path_names=DEMO_3D_PATHS, progress=say
    )
    design = designs[("OctoMag", 0)]
    speed = study.loop.speed
    learned = float(learned_tilt(design, speed)[0])
    oracle = oracle_tilt(Plant3D(coils=system, seed=0), speed)
    return jsonable(
        {
            "settings": {
                **DEMO_3D_STUDY,
                "system": "OctoMag",
                "bench_seed": 0,
                "paths": list(DEMO_3D_PATHS),
            },  # fmt: skip
            "rows": rows,
            "summary": {f"{p} / {c}": m for (p, c), m in summary(rows).items()},
            "table": metrics_table(rows),
            "level_tilt_deg": {
                "learned": math.degrees(learned),
                "oracle": math.degrees(oracle),
                "cv_error_deg": design.scores.get("cv_rmse_deg"),
            },
            "certificates": {
                "azimuth": design.azimuth_loop.certificate.headline(),
                "elevation": design.elevation_loop.certificate.headline(),
            },
        }
    )


#: The study's parts that the demo runs in a third process (forked once the design is done),
#: beside the rest of the study and the lab workflow: the corner experiment, the longest
#: (~2.5 s of the ~6 s of parts).
SIDE_PARTS = ("corners",)


def _lab_parts(
    blas: int, cfg: StudyConfig, out_dir: Path, progress: bool, n_jobs: int, three_d: bool
) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """The demo's second process: the lab workflow, then the 3-D section if asked."""
    lab = _with_blas_threads(blas, lab_part, cfg, out_dir, progress, n_jobs)
    part3d = _with_blas_threads(blas, three_d_part, progress) if three_d else None
    return lab, part3d


def _side_parts(blas: int, dsg: Any, say: Callable[[str], None]) -> dict[str, Any]:
    """The demo's third process: :data:`SIDE_PARTS` of the design it inherited (a fork)."""
    run = _with_blas_threads(blas, run_parts, dsg, SIDE_PARTS, progress=say)
    return {"metrics": run["metrics"], "records": run["records"]}  # (the maps stay here)


class _Child:
    """``fn(*args)`` in a child process, its result (or its error) sent back through a pipe."""

    def __init__(self, ctx: Any, fn: Callable[..., Any], *args: Any) -> None:
        """Start ``fn(*args)`` in a process of ``ctx`` (a multiprocessing context)."""
        receive, send = ctx.Pipe(duplex=False)
        self._conn = receive
        self._proc = ctx.Process(target=_child_main, args=(send, fn, args), name="helixopt-demo")
        self._proc.start()
        send.close()

    def result(self) -> Any:
        """Wait for the child's result; re-raise its error."""
        try:
            status, value = self._conn.recv()
        except EOFError:
            self._proc.join()
            raise RuntimeError(
                f"a demo process ended without its result (exit code {self._proc.exitcode})"
            ) from None
        self._proc.join()
        if status == "error":
            raise value
        return value

    def close(self) -> None:
        """Stop the child if it still runs (the parent failed) and release the pipe."""
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join()
        self._conn.close()


def _child_main(conn: Any, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
    try:
        out: tuple[str, Any] = ("ok", fn(*args))
    except BaseException as exc:  # sent to the parent, which raises it
        out = ("error", exc)
    try:
        conn.send(out)
    except OSError:  # the parent is gone (it failed, or was interrupted): nobody to tell
        pass
    except Exception as exc:  # an error that does not pickle: its text
        conn.send(("error", RuntimeError(f"in a demo process: {out[1]!r} ({exc})")))
    conn.close()


def demo(
    out_dir: str | Path, *, fast: bool = False, progress: bool = True, three_d: bool = False
) -> dict[str, Any]:
    """The default design study: TS design and validation, then transfer to HS; then the lab
    workflow's seven steps through files on the same bench (``lab_workflow/``).

    The two parts are independent (the lab workflow reads only its own files), so with two or
    more CPUs the lab workflow runs in a second process while this one runs the study and
    writes its report, and once the design is done a third process (a fork, where the
    platform has one) runs the study's :data:`SIDE_PARTS`. Each part's grid searches get half
    the CPUs (``HELIXOPT_N_JOBS`` workers each, if set), and so does its BLAS. The metrics are
    those of running everything one after the other, bit for bit (every part has its own
    seeds).

    Parameters
    ----------
    out_dir : str or pathlib.Path
        Folder for ``metrics.json``, the trajectories and ``report.md``.
    fast : bool, optional
        Use :meth:`StudyConfig.fast`.
    progress : bool, optional
        Print the stages as they run.
    three_d : bool, optional
        Add the 3-D section (:func:`three_d_part`, metrics ``three_d``; about 13 s of CPU,
        run in the second process after the lab workflow). The 2-D metrics do not change.

    Returns
    -------
    dict
        The metrics (also in ``metrics.json``).
    """
    cfg = StudyConfig.fast() if fast else StudyConfig()
    say = progress_printer(progress)
    lab_dir = Path(out_dir) / "lab_workflow"
    cpus = available_cpus()
    # each part's grid-search workers: HELIXOPT_N_JOBS if set, else half the CPUs
    jobs = default_n_jobs() if os.environ.get(N_JOBS_ENV, "").strip() else max(1, cpus // 2)
    say("compiled kernels: loading (a first run compiles them, once)")
    kernel_warmup.start(cpus)  # (already started by the command line: nothing here)
    kernel_warmup.finish()
    blas = max(1, cpus // 2)  # each part's BLAS threads, side by side or one after the other
    if cpus < 2:  # one CPU: one part after the other
        with default_jobs(1):
            result = _with_blas_threads(blas, run_study, cfg, progress=say)
        path = write_outputs(result, out_dir, title=DEMO_TITLE, metrics=False)
        lab, part3d = _lab_parts(blas, cfg, lab_dir, progress, 1, three_d)
    else:
        result, path, (lab, part3d) = _side_by_side(
            cfg, out_dir, lab_dir, say, progress, jobs, blas, three_d
        )
    result["metrics"]["lab_workflow"] = lab
    if part3d is not None:
        result["metrics"]["three_d"] = part3d
    write_metrics(result["metrics"], out_dir)
    if progress:
        print(f"wrote {path}")
    return result["metrics"]


def _side_by_side(
    cfg: StudyConfig,
    out_dir: str | Path,
    lab_dir: Path,
    say: Callable[[str], None],
    progress: bool,
    jobs: int,
    blas: int,
    three_d: bool,
) -> tuple[dict[str, Any], Path, tuple[dict[str, Any], dict[str, Any] | None]]:
    """The demo's parts in three processes: the lab workflow (and the 3-D section) in one, the
    study's :data:`SIDE_PARTS` in one forked once the design is done, the rest here.

    Returns the study's result, the report's path and what :func:`_lab_parts` returned.
    """
    t0 = time.perf_counter()
    # the lab workflow through files: the same bench, crossed as a lab's rig would be
    lab = _Child(_process_context(), _lab_parts, blas, cfg, lab_dir, progress, jobs, three_d)
    side: _Child | None = None
    try:
        with default_jobs(jobs):
            dsg = _with_blas_threads(blas, design_study, cfg, progress=say)
            ctx = _process_context()
            if ctx.get_start_method() == "fork":  # the child inherits the design
                side = _Child(ctx, _side_parts, blas, dsg, say)
            mine = [p for p in PARTS if side is None or p not in SIDE_PARTS]
            runs = [_with_blas_threads(blas, run_parts, dsg, mine, progress=say)]
            if side is not None:
                runs.append(side.result())
        result = finish_study(dsg, runs, t0=t0)
        path = write_outputs(result, out_dir, title=DEMO_TITLE, metrics=False)
        return result, path, lab.result()
    finally:  # (a part failed: stop the others rather than leave them running)
        if side is not None:
            side.close()
        lab.close()


def _process_context() -> multiprocessing.context.BaseContext:
    """How the demo starts its second process: a fork of this one on Linux when no other
    thread runs (no imports again, ~3 s), else a fresh interpreter (``spawn``)."""
    sys.stdout.flush()  # a fork must not inherit unwritten output (it would be written twice)
    sys.stderr.flush()
    if sys.platform == "linux" and threading.active_count() == 1:
        return multiprocessing.get_context("fork")
    return multiprocessing.get_context("spawn")


def _cell(value: Any) -> str:
    return "–" if value is None else format_cell(value)


def headline_table(metrics: Mapping[str, Any]) -> str:
    """The headline figures of a study as a fixed-width text table.

    Parameters
    ----------
    metrics : Mapping
        A study's metrics (``metrics.json``), with its ``targets``.

    Returns
    -------
    str
        Columns metric, D²-OIC, PID, SVR, target, met: one row per step metric (D²-OIC against
        the hand-tuned PID and the SVR alone) and per tracking target (mean distance error; for
        the corner family and the smooth paths of the ``corners`` part, the worst path's mean
        distance error and end error).
    """
    rows = [["metric", "D²-OIC", "PID", "SVR", "target", "met"]]
    for name, v in metrics.get("targets", {}).items():
        if "met" not in v:  # a comparison of step metrics, one row per metric
            for key, w in v.items():
                rows.append(
                    [key, _cell(w["D2-OIC"]), _cell(w["PID"]), _cell(w["SVR"]), "< PID, SVR"]
                    + ["yes" if w["met"] else "NO"]
                )
            continue
        if "limit_um" in v:
            target = f"< {format_cell(v['limit_um'])} um"
        else:
            target = f"<= {format_cell(v['paper_um'])} um (paper)"
        label = name.split("_mean_distance")[0].split("_at_or_below")[0]
        peers = ["–", "–"]
        if "family" in v:  # a path family of the corners part: its worst path, each controller
            end = "_end_within" in name
            key = "worst_end_um" if end else "worst_mean_um"
            summary = metrics.get("corners", {}).get("summary", {})
            peers = [
                _cell(summary.get(c, {}).get(v["family"], {}).get(key)) for c in ("PID", "SVR")
            ]
            what = "worst end error (um)" if end else "worst mean |E_d| (um)"
            label = f"{name.split('_end_within')[0]} {what}" if end else f"{label} {what}"
        else:
            label = f"{label} mean |E_d| (um)"
        rows.append([label, _cell(v["value_um"]), *peers, target, "yes" if v["met"] else "NO"])
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


class ExperimentReportCard(ExperimentCard):
    """Handler of ``kind = "experiment"`` cards: the card's study, its outputs and report."""

    def run(self, out_dir: str | Path, *, progress: bool = True) -> dict[str, Any]:
        """Run the study and write ``metrics.json``, trajectories and ``report.md``.

        Parameters
        ----------
        out_dir : str or pathlib.Path
            Output folder.
        progress : bool, optional
            Print the stages as they run.

        Returns
        -------
        dict
            The metrics.
        """
        result = self.study(progress=progress_printer(progress))
        write_outputs(result, out_dir, title=f"helixopt: {self.card.name}")
        return result["metrics"]
