"""Frames per second of two cameras: render, track and fuse a top and a side view, on one core.

Usage::

    python benchmarks/stereo.py [--frames N] [--repeats R]

Renders the paper's TS robot on a 3-D helix about ``x`` (radius 25 µm, pitch 100 µm, 38.5 µm/s,
rotating at 4.24 Hz) in two 320 × 240 views at 1 µm/px (the 2-D loop's camera,
``helixopt.sim.loop.LoopConfig``: 320 × 240, 1 µm/px, 30 frames/s), with uneven light, blur and
noise; the side view's clock runs half a frame behind the top's. Each frame pair is rendered
(:class:`helixopt.sim.microscope3d.StereoMicroscope`), tracked in both views
(:func:`helixopt.vision.stereo.track_view`) and fused into ``(x, y, z)``
(:func:`helixopt.vision.stereo.fuse_views`). Reported:

* frame pairs per second: render only, track + fuse only, and all three; and all three as a
  multiple of real time at the loop's 30 fps camera (target ≥ 15×, issue 26); and the same
  per call, as a closed loop would use it (``StereoCamera.capture``, a triggered pair);
* the fused trajectory's accuracy against the truth (3-D RMS, per-axis RMS, worst frame) and
  its status counts.

The closed loop with both views (render, track and fuse every camera frame, feed the 3-D
controller: ``LoopConfig3D(vision=True)``) is timed end to end in ``benchmarks/loop.py``.

Figures come from CPU time (best of ``--repeats``; wall time noted). OpenCV is limited to one
thread and, where the OS allows, the process is pinned to one CPU. The last line printed is one
JSON object with every figure.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from collections.abc import Callable
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from helixopt.sim.loop import LoopConfig  # noqa: E402
from helixopt.sim.microscope3d import (  # noqa: E402
    StereoCamera,
    StereoMicroscope,
    helix_trajectory,
    synthetic_stereo,
)
from helixopt.vision.camera_calibration import StereoCalibration, ViewCalibration  # noqa: E402
from helixopt.vision.stereo import fuse_views, track_view  # noqa: E402

#: The real-time multiple the issue asks of two 320 × 240 views.
TARGET_REAL_TIME = 15.0


def _best(fn: Callable[[], Any], repeats: int) -> tuple[float, float, Any]:
    """Best of ``repeats`` runs: (CPU seconds, wall seconds, the last result)."""
    cpu = wall = math.inf
    out = None
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        out = fn()
        cpu = min(cpu, time.process_time() - c0)
        wall = min(wall, time.perf_counter() - w0)
    return cpu, wall, out


def _cameras(cfg: LoopConfig) -> StereoCalibration:
    s = cfg.um_per_px
    half = 0.5 / cfg.camera_fps  # the side view half a frame late
    top = ViewCalibration("top", s, "+x", "-y", (0.0, 25.0), fps=cfg.camera_fps)
    side = ViewCalibration("side", s, "+x", "-z", (0.0, 25.0), t0_s=half, fps=cfg.camera_fps)
    return StereoCalibration(top, side)


def main() -> None:
    """Run the benchmark and print its table and JSON line."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=150, help="frame pairs (default 150 = 5 s)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    pinned = False
    if hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
            pinned = True
        except OSError:
            pass
    cfg = LoopConfig()
    fps, w, h = cfg.camera_fps, cfg.camera_width, cfg.camera_height
    cams = _cameras(cfg)
    path = helix_trajectory(25e-6, 100e-6, 38.5e-6, about="x", start=(-60e-6, 0.0, 0.0))
    n = args.frames

    def render() -> Any:
        mic = StereoMicroscope(cams, w, h, seed=3)
        return synthetic_stereo(path, n, microscope=mic, fps=fps)

    def track_fuse(v: Any) -> Any:
        top = track_view(v.top, cams.top, times=v.t_top)
        side = track_view(v.side, cams.side, times=v.t_side)
        return fuse_views(top, side, cams)

    t_on = np.arange(n) / fps
    d = path(t_on + 1e-4) - path(t_on - 1e-4)
    poses = (path(t_on), d / np.linalg.norm(d, axis=1)[:, None], 2 * np.pi * 4.24 * t_on)
    sync = StereoCalibration(cams.top, ViewCalibration("side", cfg.um_per_px, "+x", "-z",
                                                       (0.0, 25.0), fps=fps))  # fmt: skip

    def online() -> list:
        cam = StereoCamera(sync, w, h, fps=fps, seed=3)
        return [cam.capture(t_on[k], poses[0][k], poses[1][k], poses[2][k]) for k in range(n)]

    t_render = _best(render, args.repeats)
    t_online = _best(online, args.repeats)
    video = t_render[2]
    t_track = _best(lambda: track_fuse(video), args.repeats)
    t_all = _best(lambda: track_fuse(render()), args.repeats)
    fused = t_track[2]
    ok = fused.status == "ok"
    e = (fused.position[ok] - path(fused.t[ok])) * 1e6
    e3 = np.sqrt(np.sum(e**2, axis=1))
    all_fps = n / t_all[0]
    fig = {
        "frame_pairs": n,
        "size": [w, h],
        "um_per_px": cfg.um_per_px,
        "camera_fps": fps,
        "threads": 1,
        "pinned_to_one_cpu": pinned,
        "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "render_fps": n / t_render[0],
        "track_fuse_fps": n / t_track[0],
        "render_track_fuse_fps": all_fps,
        "render_track_fuse_wall_fps": n / t_all[1],
        "real_time_multiple": all_fps / fps,
        "online_capture_fps": n / t_online[0],
        "online_real_time_multiple": n / t_online[0] / fps,
        "real_time_multiple_wall": n / t_all[1] / fps,
        "target_real_time_multiple": TARGET_REAL_TIME,
        "meets_target": all_fps / fps >= TARGET_REAL_TIME,
        "ok_fraction": float(ok.mean()),
        "status_counts": fused.summary["status_counts"],
        "error_3d_rms_um": float(np.sqrt(np.mean(e3**2))),
        "error_3d_max_um": float(np.max(e3)),
        "error_axis_rms_um": np.sqrt(np.mean(e**2, axis=0)).tolist(),
        "shared_axis_disagreement_rms_um": fused.summary["disagreement"]["rms_um"],
        "python": platform.python_version(),
        "opencv": cv2.__version__,
    }
    print(
        f"stereo benchmark: {n} frame pairs, two {w}×{h} views at {cfg.um_per_px} µm/px, "
        f"camera {fps:g} fps, one thread{' pinned to one CPU' if pinned else ''}"
    )
    print(f"load average (1 min): {fig['load_average_1min']}; fps from CPU time (wall noted)")
    print(f"{'stage':34s} {'pairs/s':>9s} {'× real time':>12s}")
    for name, v in (
        ("render both views", fig["render_fps"]),
        ("track both + fuse", fig["track_fuse_fps"]),
        ("render + track + fuse", all_fps),
        ("online: StereoCamera.capture", fig["online_capture_fps"]),
    ):
        print(f"{name:34s} {v:9.0f} {v / fps:12.1f}")
    print(
        f"{'render + track + fuse (wall)':34s} {fig['render_track_fuse_wall_fps']:9.0f} "
        f"{fig['real_time_multiple_wall']:12.1f}"
    )
    print(
        f"target ≥ {TARGET_REAL_TIME:g}× real time: {'met' if fig['meets_target'] else 'NOT met'}"
    )
    ax = ", ".join(f"{q:.2f}" for q in fig["error_axis_rms_um"])
    print(
        f"fused accuracy: 3-D RMS {fig['error_3d_rms_um']:.2f} µm (x, y, z: {ax}), "
        f"max {fig['error_3d_max_um']:.2f} µm; ok {fig['ok_fraction']:.0%} "
        f"{fig['status_counts']}"
    )
    print(json.dumps(fig))


if __name__ == "__main__":
    main()
