"""Figures like the paper's, drawn from trajectory records and study results.

Each ``plot_*`` function takes the data and an optional ``ax=`` (python-control style) and
returns the axes; :func:`study_report` assembles a :class:`~helixopt.studio.report.Report` from the
output of :func:`studies.experiments.run_study`. Lengths are shown in µm, angles in degrees.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from helixopt.studio.report import Report, format_cell

__all__ = [
    "plot_camera_frame",
    "plot_inverse_map",
    "plot_step_responses",
    "plot_tracking",
    "plot_distance_error",
    "study_report",
]


def _axes(ax: Any = None, figsize: tuple[float, float] = (5.0, 3.6)) -> Any:
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt

    _, ax = plt.subplots(figsize=figsize)
    return ax


def plot_inverse_map(
    motion: np.ndarray, command: np.ndarray, models: Mapping[str, Any], *, ax: Any = None
) -> Any:
    """Fig. 8: measured (motion, command) pairs and each fitted inverse map."""
    ax = _axes(ax)
    ax.scatter(np.degrees(motion), np.degrees(command), s=12, c="tab:blue", label="data")
    grid = np.linspace(-math.pi, math.pi, 721)
    for name, model in models.items():
        pred = np.unwrap(model.predict(grid))
        ax.plot(np.degrees(grid), np.degrees(pred), lw=1.5, label=name)
    ax.set_xlabel("measured motion direction (deg)")
    ax.set_ylabel("field rotation-axis command (deg)")
    ax.legend(fontsize=8)
    return ax


def plot_step_responses(records: Mapping[str, Any], *, ax: Any = None) -> Any:
    """Fig. 9: the true motion heading of each controller's step test."""
    ax = _axes(ax)
    first = next(iter(records.values()))
    ax.plot(first.t, np.degrees(np.unwrap(first.desired_heading)), "k--", lw=1, label="desired")
    for name, rec in records.items():
        h = np.asarray(rec.true_motion_heading, dtype=float)
        ok = np.isfinite(h)
        ref = np.unwrap(rec.desired_heading)
        shown = ref + (np.angle(np.exp(1j * (h - ref))))
        ax.plot(rec.t[ok], np.degrees(shown[ok]), lw=1.2, label=name)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("motion heading (deg)")
    ax.legend(fontsize=8)
    return ax


def plot_tracking(
    records: Mapping[str, Any], *, obstacles: np.ndarray | None = None, ax: Any = None
) -> Any:
    """Figs. 11, 13, 15: the paths and the true trajectories (µm)."""
    ax = _axes(ax, (5.5, 3.6))
    for name, rec in records.items():
        if len(rec.path):
            ax.plot(rec.path[:, 0] * 1e6, rec.path[:, 1] * 1e6, "k--", lw=0.8)
        ax.plot(rec.x * 1e6, rec.y * 1e6, lw=1.3, label=name)
    if obstacles is not None:
        import matplotlib.patches as mpatches

        for x, y, r in np.asarray(obstacles):
            ax.add_patch(mpatches.Circle((x * 1e6, y * 1e6), r * 1e6, color="0.6", alpha=0.6))
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (µm)")
    ax.set_ylabel("y (µm)")
    ax.legend(fontsize=8)
    return ax


def plot_distance_error(records: Mapping[str, Any], *, ax: Any = None) -> Any:
    """Fig. 12: signed distance error over time (µm)."""
    ax = _axes(ax)
    for name, rec in records.items():
        ax.plot(rec.t, rec.distance_error * 1e6, lw=1.0, label=name)
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("distance error E_d (µm)")
    ax.legend(fontsize=8)
    return ax


def plot_camera_frame(record: Any, tick: int | None = None, *, ax: Any = None) -> Any:
    """A microscope frame of a vision-feedback run, with the tracker's measurement marked.

    The frame is re-rendered from the record's true pose at ``tick`` with the run's camera
    settings (the rotation phase is not recorded, so the helix is drawn at phase 0); the
    cross is the tracker's measured position at that tick, the line the measured heading.
    """
    from helixopt.sim.microscope import MicroscopeRenderer

    cfg = record.info["config"]
    tick = record.n // 2 if tick is None else int(tick)
    w, h, upx = int(cfg["camera_width"]), int(cfg["camera_height"]), float(cfg["um_per_px"])
    if cfg.get("camera_center") is not None:
        center = tuple(float(v) for v in cfg["camera_center"])
    else:
        center = tuple(0.5 * (record.path.min(axis=0) + record.path.max(axis=0)))
    renderer = MicroscopeRenderer(w, h, upx, seed=int(cfg.get("seed", 0)))
    frame = renderer.render(
        float(record.x[tick]),
        float(record.y[tick]),
        float(record.heading[tick]),
        0.0,
        center=center,
    )
    ax = _axes(ax, (6.4, 4.8))
    ax.imshow(frame, cmap="gray", vmin=0, vmax=255)
    u, v = renderer.world_to_pixel(record.meas_x[tick], record.meas_y[tick], center)
    ax.plot(u, v, "r+", ms=14, mew=2, label="tracker")
    hd = float(record.meas_heading[tick])
    if np.isfinite(hd):
        arm = 30.0 / upx  # 30 µm
        ax.plot([u, u + arm * np.cos(hd)], [v, v - arm * np.sin(hd)], "r-", lw=1.5)
    pu, pv = renderer.world_to_pixel(record.path[:, 0], record.path[:, 1], center)
    ax.plot(pu, pv, "y--", lw=0.8, label="path")
    ax.set_title(f"t = {record.t[tick] - record.t[0]:.2f} s, {upx:.2f} µm/px")
    ax.set_axis_off()
    ax.legend(fontsize=8, loc="lower right")
    return ax


def _fig(ax: Any) -> Any:
    return ax.get_figure()


def _rows(table: Mapping[str, Mapping[str, Any]], keys: Sequence[str]) -> list[list[Any]]:
    return [[name] + [row.get(k) for k in keys] for name, row in table.items()]


def study_report(result: Mapping[str, Any], *, title: str) -> Report:
    """Build the Markdown report of a study (see :func:`helixopt.studies.experiments.run_study`).

    Parameters
    ----------
    result : Mapping
        ``metrics``, ``records`` and ``extras`` of the study.
    title : str
        Report title.

    Returns
    -------
    Report
    """
    metrics, records, extras = result["metrics"], result["records"], result.get("extras", {})
    rep = Report(title)
    dsg = extras.get("design")
    d = metrics["design"]
    rep.heading("Design from plant data")
    rep.text(
        f"Robot {d['robot']}: {d['sets']} acquisition sets. Inverse models by grid search and "
        f"cross-validation (test RMSE on held-out sets); selected kernel: "
        f"**{d['kernels']['selected']}**. VRFT θ = {np.round(d['vrft_theta'], 4).tolist()}."
    )
    kern = {k: v for k, v in d["kernels"].items() if k != "selected"}
    rep.table(
        [[k, v["cv_rmse_deg"], v["test_rmse_deg"], str(v["params"])] for k, v in kern.items()],
        ["kernel", "CV RMSE (deg)", "test RMSE (deg)", "grid point"],
    )
    cert = d.get("vrft_certificate", {})
    if cert:
        rep.text("VRFT certificate: " + ", ".join(f"{k} = {v}" for k, v in cert.items()))
    if dsg is not None:
        ax = plot_inverse_map(
            dsg.dataset.motion_angle, dsg.dataset.command_angle, {"selected": dsg.inverse_map}
        )
        rep.figure(_fig(ax), "fig08_inverse_model", "Inverse motion model (Fig. 8)")
    robot = d["robot"]
    if "steps" in metrics:
        rep.heading("Step tests (Fig. 9)")
        keys = ["max_error_deg", "steady_state_error_deg", "settling_time_s", "jitter_deg"]
        rep.table(_rows(metrics["steps"], keys), ["controller", *keys])
        step_recs = {
            k.split("_step_", 1)[1]: v for k, v in records.items() if k.startswith(f"{robot}_step_")
        }
        if step_recs:
            rep.figure(
                _fig(plot_step_responses(step_recs)), "fig09_steps", "Heading step responses"
            )
    track_keys = [
        "mean_abs_distance_um",
        "max_abs_distance_um",
        "mean_abs_distance_pct",
        "mean_abs_yaw_deg",
    ]
    if "tracking" in metrics:
        rep.heading(f"{robot} line and curve tracking (Figs. 11-12)")
        rep.table(_rows(metrics["tracking"], track_keys), ["path", *track_keys])
        recs = {k: records[f"{robot}_{k}"] for k in metrics["tracking"]}
        rep.figure(_fig(plot_tracking(recs)), "fig11_tracking", "Tracking")
        rep.figure(_fig(plot_distance_error(recs)), "fig12_distance_error", "Distance error")
    if "vision" in metrics:
        m = metrics["vision"]
        rep.heading("Line tracking through the camera (vision feedback)")
        rep.text(
            f"Mean distance error {m['mean_abs_distance_um']:.2f} µm "
            f"({m['mean_abs_distance_pct']:.2f} % of the body length), max "
            f"{m['max_abs_distance_um']:.2f} µm; {m['frames']} frames, "
            f"{m['frames_rejected']} rejected by the tracker."
        )
        vis = records.get(f"{robot}_line_vision")
        if vis is not None:
            rep.figure(
                _fig(plot_camera_frame(vis)),
                "camera_frame",
                "A camera frame of the run with the tracker's position and heading",
            )
    if "obstacles" in metrics:
        m = metrics["obstacles"]
        rep.heading("Obstacle avoidance (Fig. 13)")
        rep.text(
            f"Planned clearance {m['planned_clearance_um']:.2f} µm (margin {m['margin_um']:.1f} "
            f"µm), trajectory clearance {m['trajectory_clearance_um']:.2f} µm, mean distance "
            f"error {m['mean_abs_distance_um']:.2f} µm, mean speed {m['mean_speed_um_s']:.1f} µm/s."
        )
        rep.figure(
            _fig(
                plot_tracking({"D2-OIC": records["obstacles"]}, obstacles=extras.get("obstacles"))
            ),
            "fig13_obstacles",
            "Obstacle avoidance",
        )
    if "impurities" in metrics:
        rep.heading("Impurities (Fig. 10)")
        rows = [
            [name, m["mean_abs_distance_um"], m["max_abs_distance_um"],
             100 * m["stuck_fraction"], m["final_progress"]]
            for name, m in metrics["impurities"].items()
        ]  # fmt: skip
        rep.table(
            rows,
            ["line among", "mean abs E_d (µm)", "max abs E_d (µm)", "time stuck (%)", "progress"],
        )
    if "transfer" in metrics:
        t = metrics["transfer"]
        rep.heading("TS → HS transfer (Figs. 14-15)")
        rows = [
            [
                k,
                v["test_rmse_deg"],
                v["steps"]["max_error_deg"],
                v["steps"]["steady_state_error_deg"],
            ]
            for k, v in t["ratios"].items()
        ]
        rows += [
            [
                k,
                v.get("test_rmse_deg"),
                v["steps"]["max_error_deg"],
                v["steps"]["steady_state_error_deg"],
            ]
            for k, v in t["baselines"].items()
        ]
        rep.table(
            rows,
            ["feedforward", "HS test RMSE (deg)", "step max error (deg)", "steady error (deg)"],
        )
        rep.text(
            f"Chosen ratio {t['chosen_ratio']} (the paper's) for HS tracking; the ratio with the "
            f"lowest held-out HS RMSE on this bench is {t['best_ratio_by_test_rmse']}."
        )
        rep.table(_rows(t["tracking"], track_keys), ["path", *track_keys])
        rep.text("Without transfer (TS inverse map, same feedback):")
        rep.table(_rows(t["tracking_without_transfer"], track_keys), ["path", *track_keys])
        hs = {k: v for k, v in records.items() if k in ("HS_line", "HS_curve")}
        if hs:
            rep.figure(_fig(plot_tracking(hs)), "fig15_hs_tracking", "HS tracking")
    if "targets" in metrics:
        rep.heading("Targets")
        rows = []
        for name, v in metrics["targets"].items():
            if "met" in v:
                rows.append(
                    [
                        name,
                        v.get("value_um"),
                        v.get("limit_um", v.get("paper_um")),
                        "yes" if v["met"] else "**no**",
                    ]
                )
            else:
                for key, w in v.items():
                    rows.append(
                        [
                            f"{name}: {key}",
                            w["D2-OIC"],
                            f"PID {format_cell(w['PID'])}, SVR {format_cell(w['SVR'])}",
                            "yes" if w["met"] else "**no**",
                        ]
                    )
        rep.table(rows, ["target", "measured", "reference", "met"])
    return rep
