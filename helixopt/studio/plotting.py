"""Figures like the paper's, drawn from trajectory records and study results.

Each ``plot_*`` function takes the data and an optional ``ax=`` (python-control style) and
returns the axes (:func:`helixopt.studio.report.study_report` puts them in a study's report).
Lengths are shown in µm, angles in degrees.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = [
    "plot_camera_frame",
    "plot_inverse_map",
    "plot_step_responses",
    "plot_tracking",
    "plot_distance_error",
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
        c = cfg["camera_center"]
    else:
        c = 0.5 * (record.path.min(axis=0) + record.path.max(axis=0))
    center = (float(c[0]), float(c[1]))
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
