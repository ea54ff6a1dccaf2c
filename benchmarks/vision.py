"""Frames per second of the simulated microscope and the robot tracker, on one core.

Usage::

    python benchmarks/vision.py [--frames N] [--repeats R]

Renders 640 × 480 frames (0.5 µm/px, the paper's TS robot swimming at 38.5 µm/s and rotating at
4.24 Hz among 20 drifting impurities, uneven light, blur, noise) and tracks them. Reported:

* render only, track only (steady state: a window around the prediction), render + track,
  and track in acquisition mode (the whole frame every frame, as after a loss);
* the peer: the plain "standard OpenCV barycentre" pipeline (global Otsu on the raw frame,
  largest contour, contour moments, ``cv2.fitEllipse`` axis), timed on the same frames, with
  the position error of both against the truth, so speed is not bought with accuracy;
* ratios: ours / peer, and render + track / the camera's 30 fps (target ≥ 10, i.e. 300 fps).

OpenCV is limited to one thread and, where the OS allows, the process is pinned to one CPU.
The last line printed is one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from helixopt.sim.microscope import MicroscopeRenderer  # noqa: E402
from helixopt.vision.tracker import RobotTracker  # noqa: E402

W, H, UM_PER_PX, FPS = 640, 480, 0.5, 30.0


def _scene(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Poses of a robot on a slow turn and of 20 drifting impurities (world frame, m)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FPS
    # a circle of radius 60 µm about the image centre at 38.5 µm/s: the robot (half-length
    # 41.5 µm with the wire) stays inside the 320 × 240 µm view for any n
    r, v = 60e-6, 38.5e-6
    w = v / r
    hd = 0.3 + w * t
    x = r * np.sin(hd)
    y = -r * np.cos(hd)
    phase = 2 * np.pi * 4.24 * t
    m = 20
    half = np.array([W, H]) * UM_PER_PX * 1e-6 / 2
    pos = rng.uniform(-half, half, (m, 2))
    pos[np.hypot(pos[:, 0], pos[:, 1]) < 120e-6] *= 2.0  # keep them off the robot's loop
    vel = rng.normal(0, 10e-6, (m, 2))
    rad = rng.uniform(2e-6, 7e-6, m)
    imps = []
    for ti in t:
        p = (pos + vel * ti + half) % (2 * half) - half
        imps.append(np.column_stack([p, rad, np.full(m, 0.5)]))
    return {"t": t, "x": x, "y": y, "heading": hd, "phase": phase, "impurities": imps}


def _render_all(cam: MicroscopeRenderer, sc: dict) -> np.ndarray:
    return np.stack(
        [
            cam.render(
                sc["x"][k],
                sc["y"][k],
                sc["heading"][k],
                sc["phase"][k],
                impurities=sc["impurities"][k],
            )
            for k in range(len(sc["t"]))
        ]
    )


def _peer_track(frame: np.ndarray) -> tuple[float, float, float]:
    """The plain OpenCV barycentre: global Otsu, largest contour, moments, ellipse axis."""
    _, bw = cv2.threshold(frame, 0, 255, cv2.THRESH_BINARY_INV | cv2.THRESH_OTSU)
    cs, _ = cv2.findContours(bw, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not cs:
        return math.nan, math.nan, math.nan
    c = max(cs, key=cv2.contourArea)
    mo = cv2.moments(c)
    if mo["m00"] <= 0 or len(c) < 5:
        return math.nan, math.nan, math.nan
    (_, _), (_, _), ang = cv2.fitEllipse(c)
    return mo["m10"] / mo["m00"], mo["m01"] / mo["m00"], math.radians(ang)


def _px_to_world(u, v):
    s = UM_PER_PX * 1e-6
    return (np.asarray(u) - 0.5 * (W - 1)) * s, -(np.asarray(v) - 0.5 * (H - 1)) * s


def _best(fn, repeats: int) -> tuple[float, float]:
    """Best of ``repeats`` runs: (CPU seconds of this process, wall seconds).

    The CPU time is the one-core figure: on a shared machine the wall time also counts the
    time other processes held the core.
    """
    cpu = wall = math.inf
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        fn()
        cpu = min(cpu, time.process_time() - c0)
        wall = min(wall, time.perf_counter() - w0)
    return cpu, wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    n = args.frames

    cv2.setNumThreads(1)
    pinned = False
    if hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
            pinned = True
        except OSError:
            pass

    sc = _scene(n)
    cam = MicroscopeRenderer(W, H, UM_PER_PX, seed=1, noise=4.0, illumination=0.25, blur=1.0)
    frames = _render_all(cam, sc)  # warm-up and the frames for the track-only timings

    t_render = _best(lambda: _render_all(cam, sc), args.repeats)

    def track(**kw):
        tr = RobotTracker(UM_PER_PX, fps=FPS, **kw)
        return [tr.update(f) for f in frames]

    t_track = _best(lambda: track(), args.repeats)
    t_acq = _best(lambda: track(predict_horizon=0.0), args.repeats)

    def render_and_track():
        tr = RobotTracker(UM_PER_PX, fps=FPS)
        for k in range(n):
            f = cam.render(
                sc["x"][k],
                sc["y"][k],
                sc["heading"][k],
                sc["phase"][k],
                impurities=sc["impurities"][k],
            )
            tr.update(f)

    t_both = _best(render_and_track, args.repeats)
    t_peer = _best(lambda: [_peer_track(f) for f in frames], args.repeats)

    # accuracy of both on the same frames (position error against the truth, µm)
    ours = track()
    ex = np.array([m.x for m in ours]) - sc["x"]
    ey = np.array([m.y for m in ours]) - sc["y"]
    e_ours = np.hypot(ex, ey) * 1e6
    ok = np.array([m.status == "ok" for m in ours])
    peer = np.array([_peer_track(f) for f in frames])
    px, py = _px_to_world(peer[:, 0], peer[:, 1])
    e_peer = np.hypot(px - sc["x"], py - sc["y"]) * 1e6
    e_peer = np.where(np.isfinite(e_peer), e_peer, np.inf)

    # the same scene under harsher light (50 % unevenness, noise σ = 8): accuracy only
    cam_h = MicroscopeRenderer(W, H, UM_PER_PX, seed=2, noise=8.0, illumination=0.5, blur=1.5)
    hard = _render_all(cam_h, sc)
    tr_h = RobotTracker(UM_PER_PX, fps=FPS)
    oh = [tr_h.update(f) for f in hard]
    e_ours_h = np.hypot(
        np.array([m.x for m in oh]) - sc["x"], np.array([m.y for m in oh]) - sc["y"]
    )
    e_ours_h = np.where(np.isfinite(e_ours_h), e_ours_h * 1e6, np.inf)
    ph = np.array([_peer_track(f) for f in hard])
    qx, qy = _px_to_world(ph[:, 0], ph[:, 1])
    e_peer_h = np.hypot(qx - sc["x"], qy - sc["y"]) * 1e6
    e_peer_h = np.where(np.isfinite(e_peer_h), e_peer_h, np.inf)

    fig = {
        "frames": n,
        "size": [W, H],
        "um_per_px": UM_PER_PX,
        "threads": 1,
        "pinned_to_one_cpu": pinned,
        "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "render_fps": n / t_render[0],
        "track_fps": n / t_track[0],
        "track_acquisition_fps": n / t_acq[0],
        "render_track_fps": n / t_both[0],
        "peer_track_fps": n / t_peer[0],
        "render_track_wall_fps": n / t_both[1],
        "track_wall_fps": n / t_track[1],
        "peer_track_wall_fps": n / t_peer[1],
        "ratio_track_vs_peer": t_peer[0] / t_track[0],
        "ratio_render_track_vs_camera_30fps": (n / t_both[0]) / FPS,
        "target_render_track_fps": 300.0,
        "meets_target": n / t_both[0] >= 300.0,
        "ours_ok_fraction": float(ok.mean()),
        "ours_error_median_um": float(np.median(e_ours)),
        "ours_error_p95_um": float(np.percentile(e_ours, 95)),
        "ours_error_max_um": float(np.max(e_ours)),
        "peer_error_median_um": float(np.median(e_peer)),
        "peer_error_p95_um": float(np.percentile(e_peer, 95)),
        "peer_error_max_um": float(np.max(e_peer)),
        "hard_light_ours_error_median_um": float(np.median(e_ours_h)),
        "hard_light_ours_error_p95_um": float(np.percentile(e_ours_h, 95)),
        "hard_light_peer_error_median_um": float(np.median(e_peer_h)),
        "hard_light_peer_error_p95_um": float(np.percentile(e_peer_h, 95)),
        "python": platform.python_version(),
        "opencv": cv2.__version__,
    }
    rows = [
        ("render only", fig["render_fps"], ""),
        (
            "track only (windowed, steady state)",
            fig["track_fps"],
            f"wall {fig['track_wall_fps']:.0f}",
        ),
        ("track, whole frame every frame", fig["track_acquisition_fps"], ""),
        (
            "render + track",
            fig["render_track_fps"],
            f"{fig['ratio_render_track_vs_camera_30fps']:.1f}× the 30 fps camera; "
            f"wall {fig['render_track_wall_fps']:.0f}",
        ),
        (
            "peer: plain OpenCV barycentre",
            fig["peer_track_fps"],
            f"ours/peer {fig['ratio_track_vs_peer']:.2f}; wall {fig['peer_track_wall_fps']:.0f}",
        ),
    ]
    print(
        f"vision benchmark: {n} frames {W}×{H} at {UM_PER_PX} µm/px, one thread"
        f"{' pinned to one CPU' if pinned else ''}"
    )
    print(f"load average (1 min): {fig['load_average_1min']}; fps from CPU time (wall noted)")
    print(f"{'stage':40s} {'fps':>9s}  note")
    for name, v, note in rows:
        print(f"{name:40s} {v:9.0f}  {note}")
    print(f"{'position error (µm)':40s} {'median':>9s} {'p95':>8s} {'max':>8s}")
    print(
        f"{'  ours (all frames)':40s} {fig['ours_error_median_um']:9.2f} "
        f"{fig['ours_error_p95_um']:8.2f} {fig['ours_error_max_um']:8.2f}"
    )
    print(
        f"{'  peer (all frames)':40s} {fig['peer_error_median_um']:9.2f} "
        f"{fig['peer_error_p95_um']:8.2f} {fig['peer_error_max_um']:8.2f}"
    )
    print(
        f"{'  ours, hard light (50 %, σ=8)':40s} {fig['hard_light_ours_error_median_um']:9.2f} "
        f"{fig['hard_light_ours_error_p95_um']:8.2f}"
    )
    print(
        f"{'  peer, hard light (50 %, σ=8)':40s} {fig['hard_light_peer_error_median_um']:9.2f} "
        f"{fig['hard_light_peer_error_p95_um']:8.2f}"
    )
    print(json.dumps(fig))


if __name__ == "__main__":
    main()
