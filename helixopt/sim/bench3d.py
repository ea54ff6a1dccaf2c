"""The 3-D bench driven by a rig runtime: the simulated camera feeds a :class:`Runtime3D`.

:func:`track_with_runtime3d` is :func:`~helixopt.sim.loop3d.track_path3d` with the runtime in
place of the in-memory controller chain: each control tick the bench's camera
(:class:`~helixopt.sim.loop3d.Camera3D`: the true position plus noise at ``camera_fps``) gives a
position when a frame is due (``None`` otherwise), :meth:`Runtime3D.step` returns the period's
currents, and the bench plays them. A bundle loaded from files thus runs on the same bench, the
same noise draw, as the design it came from (the 3-D counterpart of :mod:`helixopt.sim.bench`).

The simulated 3-D bench also plays the lab workflow's files through the rig's runtime:
:func:`film_acquisition3d` plays an acquisition folder (``Runtime3D.for_acquisition``) and
writes the trajectory as ``helixopt track --top --side`` does (``t_s, x_um, y_um, z_um,
status`` and its manifest; vision off: the camera's noisy frames), :func:`run_directions3d`
runs a bundle on a direction schedule file and :func:`run_path3d` on a path file, each writing
the run log.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from helixopt.control.guidance3d import Path3D
from helixopt.core.datafiles import manifest_path, sha256_file, write_table_atomic
from helixopt.core.jsonio import write_json_atomic
from helixopt.runtime.log3d import read_path3d
from helixopt.runtime.runtime3d import Runtime3D, StepOutput3D
from helixopt.sim.loop3d import Camera3D, LoopConfig3D, Record3D
from helixopt.vision.stereo import MANIFEST_FORMAT, MANIFEST_VERSION, STEREO_STATUSES

__all__ = ["track_with_runtime3d", "film_acquisition3d", "run_directions3d", "run_path3d"]


def track_with_runtime3d(
    plant: Any,
    runtime: Runtime3D,
    path: Path3D,
    config: LoopConfig3D | None = None,
    *,
    max_time: float | None = None,
    trial: int = 0,
    frames: Callable[[int, float, np.ndarray | None], Any] | None = None,
    on_step: Callable[[int, StepOutput3D], None] | None = None,
) -> Record3D:
    """Follow ``path`` on ``plant`` with ``runtime`` in the loop.

    Parameters
    ----------
    plant : object
        ``reset(start, trial=)``, ``state.position`` and ``apply_currents(currents, dt)``
        (:class:`~helixopt.sim.plant3d.Plant3D` or any rig with that interface).
    runtime : Runtime3D
        The runtime (e.g. :meth:`Runtime3D.load` of a bundle); its ``follow_path`` is called.
    path : Path3D
        The path.
    config : LoopConfig3D, optional
        The camera's rate, noise and seed (default: the loop's defaults).
    max_time : float, optional
        Default ``2 × length / speed + 2`` s.
    trial : int, optional
        The noise draw (plant and camera), as :func:`track_path3d`'s.
    frames : callable, optional
        ``frames(tick, t, position or None) -> position or None``: what the rig's tracker
        reports (fault injection); default the camera's frame as it is.
    on_step : callable, optional
        Called with ``(tick, output)`` after each step.

    Returns
    -------
    Record3D
        True positions, measured positions, desired directions, axes and frequencies.
    """
    cfg = LoopConfig3D() if config is None else config
    rt_cfg = runtime.config
    runtime.follow_path(path)
    plant.reset(path.start, trial=trial)
    T = max_time if max_time is not None else 2.0 * path.length / rt_cfg.speed + 2.0
    n_ticks = int(math.ceil(T * rt_cfg.control_rate))
    dtf = 1.0 / rt_cfg.field_rate
    cam = Camera3D(cfg, trial)
    tt, cols, freq = Record3D.buffers(n_ticks)
    finished = False
    state = plant.state
    i = 0
    for i in range(n_ticks):
        t = i / rt_cfg.control_rate
        new = cam.capture(t, state.position)
        pos = cam.position if new else None
        if frames is not None:
            pos = frames(i, t, pos)
        out = runtime.step(t, pos)
        if on_step is not None:
            on_step(i, out)
        tt[i], cols["meas"][i], cols["des"][i] = t, cam.position, out.desired_direction
        cols["mot"][i], cols["axis"][i], freq[i] = out.measured_direction, out.axis, out.frequency
        if out.finished:  # the finish rule: stop driving once the projection reaches the end
            finished = True
            cols["pos"][i] = state.position
            break
        state = plant.apply_currents(out.currents, dtf)
        cols["pos"][i] = state.position
    n = i + 1
    info = {"path": path.name, "controller": "Runtime3D", "status_counts": runtime.status_counts()}
    return Record3D.from_buffers(tt, cols, freq, n, finished, info)


def _play(
    plant: Any, runtime: Runtime3D, cfg: LoopConfig3D, trial: int, max_time: float
) -> tuple[list[float], list[np.ndarray]]:
    """Step ``runtime`` on the bench until it is finished; the camera frames (t, position)."""
    rc = runtime.config
    dtf = 1.0 / rc.field_rate
    cam = Camera3D(cfg, trial)
    ts: list[float] = []
    ps: list[np.ndarray] = []
    for i in range(int(math.ceil(max_time * rc.control_rate)) + 1):
        t = i / rc.control_rate
        new = cam.capture(t, plant.state.position)
        pos = cam.position if new else None
        if pos is not None:
            ts.append(t)
            ps.append(pos.copy())
        out = runtime.step(t, pos)
        if out.finished:
            break
        plant.apply_currents(out.currents, dtf)
    return ts, ps


def film_acquisition3d(
    plant: Any,
    acquisition: str | Path,
    trajectory: str | Path,
    *,
    config: LoopConfig3D | None = None,
    log: str | Path | None = None,
    trial: int = 0,
) -> Path:
    """Play an acquisition folder on the bench through the rig's runtime and film it.

    Parameters
    ----------
    plant : Plant3D
        The bench, from its current state (the robot at the schedule's home).
    acquisition : path
        The folder ``helixopt protocol acquisition`` wrote (``schedule.csv``,
        ``manifest.json``), played by :meth:`Runtime3D.for_acquisition`.
    trajectory : path
        The ``.csv`` trajectory to write: ``t_s, x_um, y_um, z_um, status`` (the columns of
        ``helixopt track --top --side``) and its manifest beside it.
    config : LoopConfig3D, optional
        The camera (frame rate, noise, seed).
    log : path, optional
        Also write the runtime's run log (homing ticks flagged).
    trial : int, optional
        The camera's noise draw.

    Returns
    -------
    pathlib.Path
        The trajectory file.
    """
    cfg = LoopConfig3D() if config is None else config
    rt = Runtime3D.for_acquisition(acquisition)
    assert rt.schedule is not None
    ts, ps = _play(plant, rt, cfg, trial, rt.schedule.duration + 1.0)
    if log is not None:
        rt.write_log(log)
    um = np.asarray(ps).reshape(-1, 3) * 1e6
    cols = {"t_s": np.asarray(ts), "x_um": um[:, 0], "y_um": um[:, 1], "z_um": um[:, 2],
            "status": np.full(len(ts), "ok", dtype=object)}  # fmt: skip
    out = Path(trajectory)
    written = write_table_atomic(out, cols)
    write_json_atomic(
        manifest_path(written),
        {
            "format": MANIFEST_FORMAT,
            "format_version": MANIFEST_VERSION,
            "created_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "trajectory": {
                "path": written.name,
                "sha256": sha256_file(written),
                "columns": list(cols),
                "statuses": list(STEREO_STATUSES),
            },  # fmt: skip
            "source": "the simulated 3-D bench's camera (vision off: true position + noise)",
            "frames": len(ts),
            "status_counts": {"ok": len(ts), "rejected": 0, "gap": 0},
        },
    )
    return written


def run_directions3d(
    plant: Any,
    bundle: str | Path,
    schedule: str | Path,
    log: str | Path,
    *,
    config: LoopConfig3D | None = None,
    trial: int = 0,
) -> Path:
    """Run a bundle (loaded from its folder) on a direction schedule file; write the log.

    The bench is not reset: the run starts where the robot is.
    """
    cfg = LoopConfig3D() if config is None else config
    rt = Runtime3D.load(bundle, n_coils=plant.coils.n_coils)
    rt.follow_directions(schedule)
    assert rt.schedule is not None
    _play(plant, rt, cfg, trial, rt.schedule.duration + 1.0)
    return rt.write_log(log)


def run_path3d(
    plant: Any,
    bundle: str | Path,
    path: str | Path,
    log: str | Path,
    *,
    config: LoopConfig3D | None = None,
    trial: int = 0,
) -> Record3D:
    """Track a path file (``x_um, y_um, z_um``) with a bundle loaded from its folder; write
    the run log. Returns the bench's record (its true positions)."""
    rt = Runtime3D.load(bundle, n_coils=plant.coils.n_coils)
    rec = track_with_runtime3d(plant, rt, read_path3d(path), config, trial=trial)
    rt.write_log(log)
    return rec
