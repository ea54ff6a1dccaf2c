"""A whole study: the design, then the requested validation protocols, with their targets."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from helixopt.core.exceptions import ConfigError
from helixopt.core.jsonio import jsonable
from helixopt.sim.record import TrajectoryRecord
from helixopt.studies.config import StudyConfig
from helixopt.studies.design_workflow import Design, design_study
from helixopt.studies.protocols import (
    run_corners,
    run_impurities,
    run_obstacle_avoidance,
    run_step_tests,
    run_tracking,
    run_transfer,
    run_vision_tracking,
)

__all__ = [
    "END_LIMIT_UM",
    "PARTS",
    "check_parts",
    "finish_study",
    "progress_printer",
    "run_parts",
    "run_study",
    "targets",
]

PARTS = (
    "design",
    "steps",
    "tracking",
    "corners",
    "vision",
    "obstacles",
    "impurities",
    "transfer",
)

#: Issue 25's targets on every path of the ``corners`` experiment (corner family and smooth
#: paths): mean distance error below 4 % of the 75 µm body, end reached within this, µm.
END_LIMIT_UM = 5.0


def run_study(
    cfg: StudyConfig,
    *,
    parts: Sequence[str] = PARTS,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Design, then the requested validation experiments.

    Parameters
    ----------
    cfg : StudyConfig
        Settings.
    parts : sequence of str, optional
        Any of ``"design"``, ``"steps"``, ``"tracking"``, ``"corners"`` (the corner family and
        the smooth paths, each controller), ``"vision"``, ``"obstacles"``, ``"impurities"``,
        ``"transfer"`` (the design always runs).
    progress : callable, optional
        Called with a short message at each stage.

    Returns
    -------
    dict
        ``metrics`` (JSON-safe), ``records`` (name → TrajectoryRecord), ``design``, ``targets``.
    """
    check_parts(parts)
    t0 = time.perf_counter()
    dsg = design_study(cfg, progress=progress)
    return finish_study(dsg, [run_parts(dsg, parts, progress=progress)], t0=t0)


def check_parts(parts: Sequence[str]) -> None:
    """Refuse unknown study parts (:data:`PARTS`), naming them and the choices."""
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        raise ConfigError(f"unknown study part(s) {unknown}; choose from {list(PARTS)}")


def run_parts(
    dsg: Design,
    parts: Sequence[str],
    *,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """The validation experiments ``parts`` of a design, in :data:`PARTS` order.

    Every part has its own seeds, so a part's results do not depend on which other parts run
    before it, or in which process (the demo runs some of them side by side).

    Parameters
    ----------
    dsg : Design
        The design (:func:`~helixopt.studies.design_workflow.design_study`).
    parts : sequence of str
        Which of :data:`PARTS` to run (``"design"`` is ignored: the design is done).
    progress : callable, optional
        Called with a short message at each stage.

    Returns
    -------
    dict
        ``metrics`` (part → metrics), ``records`` (name → TrajectoryRecord) and ``extras``
        (what the report draws besides: the obstacles, the transfer's maps).
    """
    check_parts(parts)
    cfg = dsg.config
    say = progress or (lambda _m: None)
    metrics: dict[str, Any] = {}
    records: dict[str, TrajectoryRecord] = {}
    extras: dict[str, Any] = {}
    if "steps" in parts:
        say("step tests (Fig. 9)")
        res = run_step_tests(dsg)
        metrics["steps"] = res["metrics"]
        records.update({f"{cfg.robot}_step_{k}": v for k, v in res["records"].items()})
    if "tracking" in parts:
        say("line and curve tracking (Figs. 11-12)")
        res = run_tracking(dsg)
        metrics["tracking"] = res["metrics"]
        records.update({f"{cfg.robot}_{k}": v for k, v in res["records"].items()})
    if "corners" in parts:
        say("corner family and smooth paths, each controller (issue 25)")
        res = run_corners(dsg)
        metrics["corners"] = {k: res[k] for k in ("metrics", "summary", "families", "turns_deg")}
        records.update({f"{cfg.robot}_corners_{k}": v for k, v in res["records"].items()})
    if "obstacles" in parts:
        say("obstacle avoidance (Fig. 13)")
        res = run_obstacle_avoidance(dsg)
        metrics["obstacles"] = res["metrics"]
        records.update(res["records"])
        extras["obstacles"] = res["obstacles"]
    if "vision" in parts:
        say("line tracking through the microscope camera and the OpenCV tracker")
        res = run_vision_tracking(dsg)
        metrics["vision"] = res["metrics"]
        records.update(res["records"])
    if "impurities" in parts:
        say("tracking among impurities (Fig. 10)")
        res = run_impurities(dsg)
        metrics["impurities"] = res["metrics"]
        records.update(res["records"])
    if "transfer" in parts:
        res = run_transfer(dsg, progress=say)
        metrics["transfer"] = {k: v for k, v in res.items() if k not in ("records", "maps")}
        records.update(res["records"])
        extras["transfer"] = res
    return {"metrics": metrics, "records": records, "extras": extras}


def finish_study(dsg: Design, runs: Sequence[Mapping[str, Any]], *, t0: float) -> dict[str, Any]:
    """A study's result from its design and the :func:`run_parts` results of its parts.

    Parameters
    ----------
    dsg : Design
        The design.
    runs : sequence of Mapping
        :func:`run_parts` results of disjoint sets of parts.
    t0 : float
        ``time.perf_counter()`` when the study started (for ``wall_time_s``).

    Returns
    -------
    dict
        As :func:`run_study`: the metrics in :data:`PARTS` order, then ``targets`` and
        ``wall_time_s``.
    """
    merged: dict[str, Any] = {}
    records: dict[str, TrajectoryRecord] = {}
    extras: dict[str, Any] = {"design": dsg}
    for run in runs:
        merged.update(run["metrics"])
        records.update(run["records"])
        extras.update(run.get("extras", {}))
    metrics: dict[str, Any] = {"design": dsg.summary()}
    metrics.update({p: merged[p] for p in PARTS if p in merged})
    metrics["targets"] = targets(metrics, dsg)
    metrics["wall_time_s"] = time.perf_counter() - t0
    return {"metrics": jsonable(metrics), "records": records, "extras": extras}


def targets(metrics: Mapping[str, Any], dsg: Design) -> dict[str, Any]:
    """Check the issue's targets against the measured metrics (pass/fail, with numbers)."""
    out: dict[str, Any] = {}
    limit_um = 0.04 * 75.0
    if "tracking" in metrics:
        for shape, m in metrics["tracking"].items():
            out[f"{dsg.robot}_{shape}_mean_distance_below_4pct"] = {
                "value_um": m["mean_abs_distance_um"],
                "limit_um": limit_um,
                "met": bool(m["mean_abs_distance_um"] < limit_um),
            }
    if "corners" in metrics:
        rows = metrics["corners"]["metrics"]["D2-OIC"]
        for fam, shapes in metrics["corners"]["families"].items():
            worst = max(shapes, key=lambda p: rows[p]["mean_abs_distance_um"])
            far = max(shapes, key=lambda p: rows[p]["end_error_um"])
            out[f"{dsg.robot}_{fam}_mean_distance_below_4pct"] = {
                "value_um": rows[worst]["mean_abs_distance_um"],
                "limit_um": limit_um,
                "path": worst,
                "family": fam,
                "met": bool(all(rows[p]["mean_abs_distance_um"] < limit_um for p in shapes)),
            }
            out[f"{dsg.robot}_{fam}_end_within_5um"] = {
                "value_um": rows[far]["end_error_um"],
                "limit_um": END_LIMIT_UM,
                "path": far,
                "family": fam,
                "met": bool(all(rows[p]["end_error_um"] < END_LIMIT_UM for p in shapes)),
            }
    if "steps" in metrics:
        st = metrics["steps"]
        better = {}
        for key in st["D2-OIC"]:
            ours = st["D2-OIC"][key]
            better[key] = {
                "D2-OIC": ours,
                "PID": st["PID"][key],
                "SVR": st["SVR"][key],
                "met": bool(ours < st["PID"][key] and ours < st["SVR"][key]),
            }
        out["steps_D2OIC_better_than_PID_and_SVR"] = better
    if "transfer" in metrics:
        paper = {"line": 2.9, "curve": 1.5}
        for shape, m in metrics["transfer"]["tracking"].items():
            out[f"HS_{shape}_at_or_below_paper"] = {
                "value_um": m["mean_abs_distance_um"],
                "paper_um": paper[shape],
                "met": bool(m["mean_abs_distance_um"] <= paper[shape]),
            }
    return out


def progress_printer(enabled: bool) -> Callable[[str], None]:
    """A ``progress`` callback that prints each stage with the seconds since it was made."""
    t0 = time.perf_counter()

    def say(message: str) -> None:
        if enabled:  # one write per line: the demo's processes share the terminal, and a
            # line written in two pieces (print's text, then its newline) can be split by another's
            sys.stdout.write(f"[{time.perf_counter() - t0:7.1f} s] {message}\n")
            sys.stdout.flush()

    return say
