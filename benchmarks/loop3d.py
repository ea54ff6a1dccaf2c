"""Benchmark: the 3-D closed loop by controller and by component, vision off (one core).

The headline 3-D rows (vision off and two 320 × 240 views, OctoMag and eight coils, beside
the 2-D loop's rows and the reference path) are in ``benchmarks/loop.py``; this one breaks the
vision-off loop down by controller and by per-tick component.

The 3-D cascade (camera → 3-D guidance → controller → phase-continuous rotating field →
zero-gradient allocation → :class:`helixopt.sim.plant3d.Plant3D`, averaged mode, 100 Hz control,
1 kHz field samples, 50 fps camera) follows the helix and the level line of the 3-D study on
the bundled OctoMag calibration with each controller; D²-OIC-3D uses a feedforward fitted on
synthetic lattice data (the cost of a look-up does not depend on the data) and two PI loops.
Target: ≥ 100× real time. The components are timed per control tick too. The best of three runs
is reported, against the wall clock and against this process's CPU time (on a shared machine
the wall clock also counts the time other processes held the core).

Run::

    python benchmarks/loop3d.py
    PYTHONPATH=/path/to/other/tree python benchmarks/loop3d.py   # another source tree
"""

from __future__ import annotations

import json
import time
import timeit

import control
import numpy as np

from helixopt.control.baselines3d import D2OIC3D, PID3D, OpenLoop3D, Oracle3D
from helixopt.control.guidance3d import PathFollower3D, helix_path, level_line
from helixopt.datadriven.inverse_map3d import InverseMap3D, fibonacci_axes
from helixopt.hardware.calibration import load_system
from helixopt.runtime.field3d import FieldAllocator3D, RotatingField3D
from helixopt.sim.loop3d import (
    Camera3D,
    LoopConfig3D,
    track_path3d,
)
from helixopt.sim.plant3d import Plant3D


def _feedforward() -> InverseMap3D:
    cmd = fibonacci_axes(120)
    f = np.linspace(8.0, 17.0, 120)
    return InverseMap3D().fit(cmd, 9e-6 * f, cmd, f)


def main() -> dict:
    """Run the benchmark, print a table and return the figures."""
    cfg = LoopConfig3D()
    coils = load_system("octomag")
    plant = Plant3D(coils=coils, seed=0)
    f0 = cfg.speed / plant.robot.distance_per_revolution
    pi = control.tf([0.3, -0.29], [1.0, -1.0], 0.01)
    ctrls = {
        "open loop": OpenLoop3D(f0),
        "oracle": Oracle3D(plant.oracle_parameters(), cfg.speed, cfg.field_magnitude),
        "PID": PID3D(f0, reference_delay=5),
        "D2-OIC-3D": D2OIC3D(_feedforward(), pi, pi, speed=cfg.speed, reference_delay=5),
    }
    track_path3d(plant, ctrls["PID"], level_line(), cfg)  # compile the kernels
    out: dict = {}
    print(f"{'controller':<12}{'path':<12}{'sim s':>8}{'× wall':>9}{'× CPU':>9}")
    for name, ctl in ctrls.items():
        for path in (helix_path(), level_line()):
            best, best_cpu = 0.0, 0.0
            for _ in range(3):
                t0, c0 = time.perf_counter(), time.process_time()
                rec = track_path3d(plant, ctl, path, cfg)
                best = max(best, rec.t[-1] / (time.perf_counter() - t0))
                best_cpu = max(best_cpu, rec.t[-1] / (time.process_time() - c0))
            out[f"{name} / {path.name}"] = best
            out[f"{name} / {path.name} (CPU)"] = best_cpu
            print(f"{name:<12}{path.name:<12}{rec.t[-1]:8.2f}{best:9.1f}{best_cpu:9.1f}")
    # per tick components, µs
    gen, alloc = RotatingField3D(), FieldAllocator3D(coils, zero_gradient=True)
    B = gen.samples((1.0, 0.0, 0.0), f0, cfg.field_magnitude, 10, 1e-3)
    cur = alloc(np.zeros(3), B)
    fol = PathFollower3D(helix_path(), 2.0, speed=cfg.speed, window=cfg.search_window)
    cam = Camera3D(cfg)
    for i in range(8):
        cam.capture(0.02 * i, np.full(3, 1e-6 * i))
    d2 = ctrls["D2-OIC-3D"]
    gen2, alloc2 = RotatingField3D(), FieldAllocator3D(coils, zero_gradient=True)
    plant2 = Plant3D(coils=coils, seed=0)  # 2000 ticks: ~20 s of swimming, inside the coils
    pos2 = np.zeros(3)

    def fused() -> None:
        plant2.apply_rotating_field(gen2, alloc2, pos2, B[0], f0, cfg.field_magnitude, 10, 1e-3)

    parts = {
        "plant (10 samples)": lambda: plant.apply_currents(cur, 1e-3),
        "field samples": lambda: gen.samples((1.0, 0.0, 0.0), f0, cfg.field_magnitude, 10, 1e-3),
        "allocation": lambda: alloc(np.zeros(3), B),
        "guidance": lambda: fol(np.array([50e-6, 0.0, -100e-6])),
        "motion estimate": cam.velocity,
        "D2-OIC-3D": lambda: d2.command(0.0, np.array([1.0, 0.0, 0.0]), np.array([0.9, 0.1, 0.0])),
    }
    if hasattr(plant2, "apply_rotating_field"):  # (a source tree from before it: skipped)
        parts = {"fused tick (samples, allocation, plant)": fused, **parts}
    for k, fn in parts.items():
        us = timeit.timeit(fn, number=2000) / 2000 * 1e6
        out[f"tick: {k} (µs)"] = us
        print(f"  {k:<42}{us:8.1f} µs")
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
