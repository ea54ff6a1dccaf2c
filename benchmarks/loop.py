"""Benchmark: closed-loop simulated seconds per wall second, vision off and on (one core).

The D²-OIC cascade (guidance → D²-OIC heading controller → rotating field → allocation →
plant, camera at 30 fps) tracks a long straight line with the TS robot under the ``"bench"``
plant. Timed side by side in one run:

* vision off, the loop's fast path (inlined in-plane rotating field) — target ≥ 150× real
  time; the allocator takes its own least-norm path for batches where no limit binds; the
  loop runs through :class:`helixopt.runtime.Runtime`, the code a rig runs;
* vision off, the bare cascade (the same guidance, estimator, controller, allocator and plant
  calls inlined, nothing recorded) — the peer that shows what the runtime and record cost;
* vision off, the reference path (``hardware.coils.rotating_field`` every period) — the peer
  the fast path must equal;
* vision on, 320 × 240 px at 1 µm/px (the loop's default camera) and 640 × 480 px at
  0.5 µm/px (the renderer's default; same field of view) — target ≥ 25× real time at
  640 × 480; each run includes setting up its camera (the renderer's noise banks, ≈ 5 ms at
  640 × 480; the noise level's look-up tables, ≈ 1.5 ms, are made once per process and kept,
  for any renderer of the same noise level, and numba's compiled kernels load at the warm-up
  — what a user's second run in a process gets too);
* the components per simulated second: plant (100 ``apply_currents`` calls of 10 samples),
  allocation (100 batches of 10), render + track (30 frames of the TS robot, wire radius
  4 µm, on a plain background; the loop's robot has a 5 µm wire, whose drawing costs more).

The camera's cost follows the robot's pixel area, not the frame's: the renderer composes only
the region around the drawn robot (blur, illumination, noise from pre-drawn banks), and the
tracker searches a window around its prediction that holds the silhouette at the predicted
heading plus a tenth of a body length and three frames at the filtered speed.

OpenCV runs on one thread, as in ``benchmarks/vision.py``: every figure is one core's (on a
shared machine OpenCV's worker threads otherwise wait for the other cores).

The 3-D loop (issue 26), in the same run: :func:`helixopt.sim.loop3d.track_path3d` with
D²-OIC-3D (a feedforward tabulated over the sphere, fitted on synthetic lattice data — a
look-up costs the same whatever the data — and two PI loops) follows a one-turn helix (radius
50 µm, pitch 100 µm: it stays in both 320 × 240 µm views) on the bench's
:class:`~helixopt.sim.plant3d.Plant3D` (``"bench"`` disturbances) with the loop's defaults
(100 Hz control, 1 kHz field samples, zero-gradient allocation, 50 fps camera), on the bundled
OctoMag calibration and on the eight coils:

* vision off (the noisy true position), the loop's fast path (one compiled call per tick:
  field samples, zero-gradient currents, plant) — target ≥ 100× real time;
* vision off, the reference path (``LoopConfig3D(exact_field=True)``: the three steps called
  one by one) — the peer the fast path must equal (its trajectory is compared too);
* two 320 × 240 views at 1 µm/px (``LoopConfig3D(vision=True)``: both views rendered every
  camera frame — ``vision_fps``, by default 30 fps, the 2-D loop's camera —, tracked, fused
  into (x, y, z), fed to the controller) — target ≥ 15×; its tracking error beside the
  vision-off run's; and the same at 50 fps (the vision-off camera's rate), for scale.

The 3-D figures are the median of five runs (two with vision), the cases interleaved, from
this process's CPU time (the wall-clock figure beside it): on a shared machine the wall clock
also counts the time other processes held the core.

Prints a table; the last line is one JSON object with the figures and ratios.

Run::

    python benchmarks/loop.py
    HELIXOPT_FAST=1 python benchmarks/loop.py     # shorter runs
"""

from __future__ import annotations

import json
import os
import platform
import time

import control
import cv2
import numpy as np

from helixopt.control.controllers import D2OIC
from helixopt.control.paths import ReferencePath
from helixopt.hardware.coils import in_plane_axis, rotating_field
from helixopt.sim.loop import LoopConfig, simulate
from helixopt.sim.plant import Plant
from helixopt.solvers.allocator import Allocator

FAST = os.environ.get("HELIXOPT_FAST", "") not in ("", "0")
DURATION = 3.0 if FAST else 20.0
UM = 1e-6
#: Targets, × real time: vision off (fast paths) and vision on at 640 × 480 px.
TARGET_VISION_OFF = 150.0
TARGET_VISION_ON = 25.0
#: Targets of the 3-D loop, × real time: vision off, and two 320 × 240 views (issue 26).
TARGET_3D_VISION_OFF = 100.0
TARGET_3D_TWO_VIEWS = 15.0


class _Inverse:
    """A smooth stand-in inverse map with ``.predict`` (the loop tabulates it once)."""

    def predict(self, a):
        a = np.asarray(a, dtype=float)
        return a - 0.3 * np.sin(a + 0.4) - 0.1


def _controller() -> D2OIC:
    return D2OIC(_Inverse(), control.tf([0.3, -0.25], [1, -1], 0.01), dt=0.01)


def _run(cfg: LoopConfig, duration: float, path: ReferencePath) -> tuple[float, float]:
    start = (float(path.start[0]), float(path.start[1]), float(path.tangent_angles[0]))
    plant = Plant("TS", "bench", seed=1, start=start)
    t0 = time.perf_counter()
    rec = simulate(plant, _controller(), duration, path=path, config=cfg)
    wall = time.perf_counter() - t0
    return rec.duration, wall


def _bare_run(duration: float, path: ReferencePath) -> tuple[float, float]:
    """The peer: the same cascade inlined — no runtime object, no record, no camera model
    beyond the same noisy position every third tick — to show what the runtime costs."""
    from helixopt.control.guidance import PathFollower
    from helixopt.runtime.heading import MotionEstimator
    from helixopt.runtime.runtime import in_plane_field

    start = (float(path.start[0]), float(path.start[1]), float(path.tangent_angles[0]))
    plant = Plant("TS", "bench", seed=1, start=start)
    ctrl = _controller()
    cfg = LoopConfig().runtime_config(plant.robot)
    alloc = Allocator(plant.coils)
    follow = PathFollower(path, cfg.guidance_gain, speed=cfg.speed, window=2 * 75e-6 + cfg.speed)
    est = MotionEstimator(cfg.heading_window)
    rng = np.random.default_rng(0)
    offsets = np.arange(10) / 1e3
    theta = float(path.tangent_angles[0])
    n = int(duration * 100)
    t0 = time.perf_counter()
    state = plant.state
    for i in range(n):
        t = i * 0.01
        if i % 3 == 0:
            x = state.x + 0.5e-6 * rng.standard_normal()
            y = state.y + 0.5e-6 * rng.standard_normal()
            est.update(t, x, y)
            theta = follow((x, y)).desired_heading
        u = ctrl(t, theta, est.heading)
        state = plant.apply_currents(alloc(in_plane_field(u, 4.25, 10e-3, t + offsets)), 1e-3)
    return n * 0.01, time.perf_counter() - t0


def _three_d_controller(speed: float):
    from helixopt.control.baselines3d import D2OIC3D
    from helixopt.datadriven.inverse_map3d import InverseMap3D, fibonacci_axes

    cmd = fibonacci_axes(120)
    f = np.linspace(8.0, 17.0, 120)
    ff = InverseMap3D().fit(cmd, 9e-6 * f, cmd, f)
    pi = control.tf([0.3, -0.29], [1.0, -1.0], 0.01)
    return D2OIC3D(ff, pi, pi, speed=speed, reference_delay=5)


def three_d_rows() -> tuple[list[tuple], dict[str, float]]:
    """The 3-D loop's rows: (name, sim s, CPU s, wall s, × CPU, × wall, mean error µm)."""
    from helixopt.control.guidance3d import helix_path
    from helixopt.hardware.calibration import load_system
    from helixopt.hardware.coils import EightCoilSystem
    from helixopt.sim.loop3d import LoopConfig3D, track_path3d
    from helixopt.sim.plant3d import Plant3D
    from helixopt.studies.three_d import path_metrics

    path = helix_path(turns=1.0)
    systems = {"OctoMag": load_system("octomag"), "eight coils": EightCoilSystem()}
    cases = {
        "vision off": (LoopConfig3D(), 5),
        "vision off, reference path": (LoopConfig3D(exact_field=True), 5),
        "two 320x240 views": (LoopConfig3D(vision=True), 2),
        "two 320x240 views at 50 fps": (LoopConfig3D(vision=True, vision_fps=50.0), 1),
    }
    rows, figs = [], {}
    for sname, coils in systems.items():
        plant = Plant3D(coils=coils, seed=0)
        ctl = _three_d_controller(LoopConfig3D().speed)
        track_path3d(plant, ctl, path, LoopConfig3D(vision=True), max_time=0.3)  # warm-up
        runs: dict[str, list[tuple[float, float]]] = {c: [] for c in cases}
        recs = {}
        for rep in range(5):  # the cases interleaved: a change of load hits them alike
            for cname, (cfg, reps) in cases.items():
                if rep >= reps:
                    continue
                c0, w0 = time.process_time(), time.perf_counter()
                recs[cname] = track_path3d(plant, ctl, path, cfg, trial=1)
                runs[cname].append((time.process_time() - c0, time.perf_counter() - w0))
        for cname in cases:
            rec = recs[cname]
            cpu = float(np.median([r[0] for r in runs[cname]]))
            wall = float(np.median([r[1] for r in runs[cname]]))
            sim = float(rec.t[-1])
            err = path_metrics(rec, path, plant.robot.length)["mean_um"]
            name = f"3-D {cname}, {sname}"
            rows.append((name, sim, cpu, wall, sim / cpu, sim / wall, err))
            figs[name] = sim / cpu
            figs[name + " (wall)"] = sim / wall
            figs[name + " mean error um"] = err
        fast, ref = recs["vision off"], recs["vision off, reference path"]
        n = min(len(fast.t), len(ref.t))
        figs[f"3-D fast vs reference max position difference m, {sname}"] = float(
            np.abs(fast.position[:n] - ref.position[:n]).max()
        )
        figs[f"3-D two views camera status, {sname}"] = recs["two 320x240 views"].info.get(
            "camera", {}
        )
    return rows, figs


def main() -> None:
    cv2.setNumThreads(1)
    long_line = ReferencePath.line((0, 0), (5e-3, 0), 101)  # never finished within the run
    # a circle of radius 60 µm (≈ 9.8 s at ≈ 39 µm/s) stays in the 320 × 240 µm view
    short_line = ReferencePath.arc((0, 0), 60 * UM, -np.pi / 2, 1.5 * np.pi, 200)
    vision_duration = min(DURATION, 9.0)
    # warm-up: numba compilation of the plant, OpenCV initialisation
    _run(LoopConfig(), 0.5, long_line)
    _run(LoopConfig(vision=True), 0.2, short_line)

    rows = []
    cases = [
        ("vision off, fast paths", LoopConfig(), DURATION, long_line),
        (
            "vision off, reference paths",
            LoopConfig(exact_field=True),
            DURATION,
            long_line,
        ),
        (
            "vision on, 640x480 @ 0.5 um/px",
            LoopConfig(vision=True, camera_width=640, camera_height=480, um_per_px=0.5),
            vision_duration,
            short_line,
        ),
        (
            "vision on, 320x240 @ 1.0 um/px (default)",
            LoopConfig(vision=True),
            vision_duration,
            short_line,
        ),
    ]
    figures: dict[str, float] = {}
    for name, cfg, dur, path in cases:
        sim, wall = min((_run(cfg, dur, path) for _ in range(2)), key=lambda r: r[1] / r[0])
        rows.append((name, sim, wall, sim / wall))
        figures[name] = sim / wall
    name = "vision off, bare cascade (peer: no runtime)"
    sim, wall = min((_bare_run(DURATION, long_line) for _ in range(2)), key=lambda r: r[1] / r[0])
    rows.insert(1, (name, sim, wall, sim / wall))
    figures[name] = sim / wall

    # components per simulated second
    plant = Plant("TS", "bench", seed=2)
    alloc = Allocator(plant.coils)
    _, B = rotating_field(in_plane_axis(0.3), 4.25, 10e-3, n=10, t0=0.0)
    cur = alloc(B)
    reps = 300
    t0 = time.perf_counter()
    for _ in range(reps):
        plant.apply_currents(cur, 1e-3)
    plant_ms = (time.perf_counter() - t0) / reps * 100 * 1e3
    t0 = time.perf_counter()
    for _ in range(reps):
        alloc(B)
    alloc_ms = (time.perf_counter() - t0) / reps * 100 * 1e3
    pinv_t = alloc.pinv.T.copy()
    t0 = time.perf_counter()
    for _ in range(reps):
        c = B @ pinv_t
        bool(np.all(np.abs(c) <= 8.0))
    lsq_ms = (time.perf_counter() - t0) / reps * 100 * 1e3
    from helixopt.sim.microscope import MicroscopeRenderer
    from helixopt.vision.tracker import RobotTracker

    vis = {}
    for w, h, s in ((640, 480, 0.5), (320, 240, 1.0)):
        r, tr = MicroscopeRenderer(w, h, s), RobotTracker(s)
        frames = 60
        t0 = time.perf_counter()
        for k in range(frames):
            tr.update(r.render(k * 1e-6, 0.0, 0.0, 0.9 * k), t=k / 30)
        vis[f"{w}x{h}"] = (time.perf_counter() - t0) / frames * 30 * 1e3

    print(
        f"closed loop, TS robot, bench plant, D2-OIC; {platform.processor() or platform.machine()}"
    )
    print(f"{'case':<42} {'sim s':>7} {'wall s':>8} {'x real time':>12}")
    for name, sim, wall, rt in rows:
        print(f"{name:<42} {sim:7.2f} {wall:8.3f} {rt:12.1f}")
    print()
    print("components, ms of wall time per simulated second")
    print(f"  plant.apply_currents (100 x 10 samples)   {plant_ms:8.2f}")
    print(f"  Allocator (100 batches of 10)             {alloc_ms:8.2f}")
    print(f"  least-norm fast path (100 batches)        {lsq_ms:8.2f}")
    for k, v in vis.items():
        print(f"  render + track {k:<9} (30 frames)      {v:8.2f}")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    rows3, f3 = three_d_rows()
    print()
    print(
        "3-D loop, D2-OIC-3D, one-turn helix, bench plant (median; x from CPU time, wall "
        f"beside; load average {load:.1f} on {os.cpu_count()} CPUs)"
    )
    print(
        f"{'case':<46} {'sim s':>7} {'CPU s':>8} {'x real time':>12} {'x wall':>8} {'mean um':>8}"
    )
    for name, sim, cpu, _wall, xc, xw, err in rows3:
        print(f"{name:<46} {sim:7.2f} {cpu:8.3f} {xc:12.1f} {xw:8.1f} {err:8.2f}")
    off = figures["vision off, fast paths"]
    on = figures["vision on, 640x480 @ 0.5 um/px"]
    print()
    for what, value, target in (
        ("vision off", off, TARGET_VISION_OFF),
        ("vision on, 640x480", on, TARGET_VISION_ON),
    ):
        met = "met" if value >= target else "NOT met"
        print(f"target {what}: >= {target:g}x real time: {value:.1f}x {met}")
    sys3 = ("OctoMag", "eight coils")
    for what, key, target in (
        ("3-D vision off", "vision off", TARGET_3D_VISION_OFF),
        ("3-D two 320x240 views", "two 320x240 views", TARGET_3D_TWO_VIEWS),
    ):
        for sname in sys3:
            value = f3[f"3-D {key}, {sname}"]
            met = "met" if value >= target else "NOT met"
            print(f"target {what}, {sname}: >= {target:g}x real time: {value:.1f}x {met}")
    ref = figures["vision off, reference paths"]
    bare = figures["vision off, bare cascade (peer: no runtime)"]
    out = {
        "benchmark": "loop",
        "fast": FAST,
        "realtime_factor_vision_off": round(off, 2),
        "realtime_factor_vision_off_reference_paths": round(ref, 2),
        "ratio_fast_vs_reference_paths": round(off / ref, 3),
        "realtime_factor_bare_cascade": round(bare, 2),
        "ratio_runtime_loop_vs_bare_cascade": round(off / bare, 3),
        "realtime_factor_vision_on_640x480": round(on, 2),
        "realtime_factor_vision_on_320x240": round(
            figures["vision on, 320x240 @ 1.0 um/px (default)"], 2
        ),
        "target_vision_off": TARGET_VISION_OFF,
        "target_vision_on": TARGET_VISION_ON,
        "ms_per_sim_s_plant": round(plant_ms, 3),
        "ms_per_sim_s_allocator": round(alloc_ms, 3),
        "ms_per_sim_s_least_norm": round(lsq_ms, 3),
        "ratio_allocator_vs_least_norm": round(alloc_ms / lsq_ms, 2),
        "ms_per_sim_s_vision_640x480": round(vis["640x480"], 2),
        "ms_per_sim_s_vision_320x240": round(vis["320x240"], 2),
        "target_3d_vision_off": TARGET_3D_VISION_OFF,
        "target_3d_two_views": TARGET_3D_TWO_VIEWS,
        "load_average_1min_at_3d": round(load, 2),
    }
    for sname, tag in (("OctoMag", "octomag"), ("eight coils", "eight_coils")):
        fast = f3[f"3-D vision off, {sname}"]
        ref3 = f3[f"3-D vision off, reference path, {sname}"]
        two = f3[f"3-D two 320x240 views, {sname}"]
        out[f"realtime_factor_3d_vision_off_{tag}"] = round(fast, 2)
        out[f"realtime_factor_3d_vision_off_wall_{tag}"] = round(
            f3[f"3-D vision off, {sname} (wall)"], 2
        )
        out[f"realtime_factor_3d_reference_path_{tag}"] = round(ref3, 2)
        out[f"ratio_3d_fast_vs_reference_path_{tag}"] = round(fast / ref3, 3)
        out[f"max_position_difference_3d_fast_vs_reference_m_{tag}"] = f3[
            f"3-D fast vs reference max position difference m, {sname}"
        ]
        out[f"realtime_factor_3d_two_views_{tag}"] = round(two, 2)
        out[f"realtime_factor_3d_two_views_wall_{tag}"] = round(
            f3[f"3-D two 320x240 views, {sname} (wall)"], 2
        )
        out[f"ratio_3d_two_views_vs_vision_off_{tag}"] = round(two / fast, 4)
        out[f"mean_error_um_3d_vision_off_{tag}"] = round(
            f3[f"3-D vision off, {sname} mean error um"], 3
        )
        out[f"mean_error_um_3d_two_views_{tag}"] = round(
            f3[f"3-D two 320x240 views, {sname} mean error um"], 3
        )
        out[f"camera_status_3d_two_views_{tag}"] = f3[f"3-D two views camera status, {sname}"]
        out[f"realtime_factor_3d_two_views_50fps_{tag}"] = round(
            f3[f"3-D two 320x240 views at 50 fps, {sname}"], 2
        )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
