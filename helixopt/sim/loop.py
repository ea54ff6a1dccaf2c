"""The multi-rate closed loop of the D²-OIC cascade (DESIGN §2, paper Fig. 5).

One control period (``1/control_rate``, 10 ms by default) of :func:`simulate`:

1. **Camera** (``camera_fps``, 30 fps): if a frame is due, it is taken of the plant's *current*
   state — rendered by :class:`helixopt.vision.tracker.MicroscopeRenderer` and read back by
   :class:`vision.tracker.RobotTracker` when ``vision=True``, otherwise the true position plus
   Gaussian noise of ``position_noise`` (default 0.5 µm per axis ≈ 1 px at 0.5 µm/px, the order
   of the tracker's barycentre error). Frame ``k`` is due at ``k / camera_fps`` and taken at
   the first control tick at or after that time, stamped with that tick's time (so frames come
   every 30 or 40 ms, 30 fps on average). Between frames the last measurement is held.
2. **Heading measurement**: the motion direction from the measured positions of the frames in
   the last ``heading_window`` seconds — a least-squares velocity fit (``heading_estimator=
   "ls"``, default) or the paper's two-point difference ``P_{j−2} → P_j`` of eq. 11
   (``"two_point"``). Never the plant's hidden state.
3. **Outer loop**: :class:`control.guidance.PathFollower` turns the measured position into the
   desired heading ``θ_r = n*`` (or ``θ_r`` comes from a heading schedule, for step tests).
4. **Inner loop**: the heading controller gives the field rotation-axis angle ``u``.
5. **Field and currents** (``field_rate``, 1 kHz): the samples of ``B(t) = R(e(u), 2π f t)
   B_ini`` over the period at absolute times (phase-continuous across axis changes), all
   allocated in one call with the MODEL coils (:class:`helixopt.solvers.allocator.Allocator`).
6. **Plant**: one ``plant.apply_currents(currents, dt_field)`` call integrates the period.

The result is a :class:`TrajectoryRecord` at the control rate, saved as NPZ (no pickle).
:func:`step_test` runs the heading-step experiment of Fig. 9 and :func:`step_metrics` scores it.
"""

from __future__ import annotations

import json
import math
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path as FsPath
from typing import Any

import numpy as np

from helixopt.control.controllers import HeadingController
from helixopt.control.guidance import Path, PathFollower, wrap_angle
from helixopt.core.exceptions import ConfigError

__all__ = [
    "LoopConfig",
    "TrajectoryRecord",
    "StepMetrics",
    "StepResult",
    "simulate",
    "track_path",
    "step_test",
    "step_metrics",
    "motion_headings",
    "MEAS_STATUS",
]

#: Codes of ``TrajectoryRecord.meas_status``: what the camera delivered on each control tick.
MEAS_STATUS: Mapping[str, int] = {
    "held": 0,  # no frame this tick; the last measurement is held
    "ok": 1,  # a frame with a detection (tracker status ok, occluded or edge)
    "predicted": 2,  # the tracker predicted the position (robot not found)
    "rejected": 3,  # a frame without a usable position (lost, empty, occluded, edge)
}

#: Tracker statuses that carry a detection of the robot (``Measurement.found``).
_FOUND = ("ok", "occluded", "edge")

_PI = math.pi
_TWO_PI = 2.0 * math.pi


def _wrap(a: float) -> float:
    return _PI - (_PI - a) % _TWO_PI


@dataclass(frozen=True)
class LoopConfig:
    """Rates, field, sensing and guidance settings of the closed loop.

    Attributes
    ----------
    control_rate : float
        Controller and guidance rate, Hz (paper: 0.01 s).
    field_rate : float
        Field-sample and allocation rate, Hz; a multiple of ``control_rate``. The plant is driven
        with these samples (``dt_field = 1 / field_rate``).
    camera_fps : float
        Camera frame rate, Hz (≤ ``control_rate``).
    field_frequency : float
        Rotation frequency of the field, Hz. Default 4.25 Hz ≈ 38.5 µm/s for TS (9.07 µm/rev),
        the paper's tracking speed.
    field_magnitude : float
        Field magnitude, T.
    allocation_policy : str
        Policy for fields beyond reach: ``"raise"``, ``"scale"`` or ``"least_squares"``.
    vision : bool
        Measure through the rendered microscope and the OpenCV tracker.
    position_noise : float
        Standard deviation of the direct measurement per axis, m (vision off).
    heading_window : float
        Window of measured positions for the motion direction, s.
    heading_estimator : str
        ``"ls"`` (least-squares velocity over the window) or ``"two_point"`` (first and last
        frame in the window; eq. 11 with a 3-frame window).
    guidance_gain : float
        ``k`` of the guiding direction (1/s for the arctan form).
    guidance_form : str
        ``"arctan"`` (eq. 13) or ``"unit"`` (eq. 17 as printed).
    speed : float or None
        ``v_f`` for the arctan form, m/s; ``None``: the robot's nominal speed at
        ``field_frequency`` (``max_speed · f / f_step-out``, below step-out).
    finish_tolerance : float
        Stop once the projection is this close (m of arclength) to the path's end.
    stop_when_finished : bool
        End the run when the path is finished.
    camera_width, camera_height : int
        Frame size, px (vision on). Default 320 × 240.
    um_per_px : float
        Image scale, µm per pixel (vision on). Default 1.0 µm/px — the coarse end of the
        paper's 0.3–1 µm/px; the field of view (320 × 240 µm) equals the renderer's default
        640 × 480 px at 0.5 µm/px, the tracker's barycentre error in closed loop was the same
        (median ≈ 1.5 µm, set by the rotation-phase false displacement) and a frame costs about
        half as much (``benchmarks/loop.py``).
    camera_center : tuple of float or None
        World point at the image centre, m; ``None``: the path's bounding-box centre (or the
        start position without a path).
    accept_predicted : bool
        Use the tracker's predicted positions (status ``"predicted"``) as measurements.
    tracker_smoothing : float or None
        ``smoothing`` bandwidth (Hz) of :class:`helixopt.vision.tracker.RobotTracker` (``None``: raw
        barycentre).
    exact_field : bool
        Call :func:`helixopt.hardware.coils.rotating_field` every period (``True``) instead of the
        equivalent inlined formula for in-plane axes (tested equal to 1e-15 T).
    seed : int
        Seed of the measurement noise (the plant and renderer have their own seeds).
    """

    control_rate: float = 100.0
    field_rate: float = 1000.0
    camera_fps: float = 30.0
    field_frequency: float = 4.25
    field_magnitude: float = 10e-3
    allocation_policy: str = "raise"
    vision: bool = False
    position_noise: float = 0.5e-6
    heading_window: float = 0.2
    heading_estimator: str = "ls"
    guidance_gain: float = 1.0
    guidance_form: str = "arctan"
    speed: float | None = None
    finish_tolerance: float = 1e-6
    stop_when_finished: bool = True
    camera_width: int = 320
    camera_height: int = 240
    um_per_px: float = 1.0
    camera_center: tuple[float, float] | None = None
    accept_predicted: bool = False
    tracker_smoothing: float | None = None
    exact_field: bool = False
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("control_rate", "field_rate", "camera_fps", "field_frequency", "um_per_px"):
            _pos(getattr(self, name), name)
        _pos(self.field_magnitude, "field_magnitude")
        _pos(self.heading_window, "heading_window")
        _nonneg(self.position_noise, "position_noise")
        _nonneg(self.guidance_gain, "guidance_gain")
        _nonneg(self.finish_tolerance, "finish_tolerance")
        ratio = self.field_rate / self.control_rate
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(
                f"field_rate ({self.field_rate} Hz) must be an integer multiple of control_rate "
                f"({self.control_rate} Hz)"
            )
        if self.camera_fps > self.control_rate + 1e-9:
            raise ConfigError(
                f"camera_fps ({self.camera_fps}) must not exceed control_rate ({self.control_rate})"
            )
        if self.allocation_policy not in ("raise", "scale", "least_squares"):
            raise ConfigError(
                "allocation_policy must be 'raise', 'scale' or 'least_squares', "
                f"got {self.allocation_policy!r}"
            )
        if self.heading_estimator not in ("ls", "two_point"):
            raise ConfigError(
                f"heading_estimator must be 'ls' or 'two_point', got {self.heading_estimator!r}"
            )
        if self.guidance_form not in ("arctan", "unit"):
            raise ConfigError(
                f"guidance_form must be 'arctan' or 'unit', got {self.guidance_form!r}"
            )
        if self.speed is not None:
            _pos(self.speed, "speed")
        for name in ("camera_width", "camera_height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 16:
                raise ConfigError(f"{name} must be an integer >= 16 px, got {v!r}")
        if self.camera_center is not None:
            c = np.asarray(self.camera_center, dtype=float)
            if c.shape != (2,) or not np.all(np.isfinite(c)):
                raise ConfigError(f"camera_center must be an (x, y) pair in m, got {c!r}")

    @property
    def samples_per_period(self) -> int:
        """int: Field samples per control period."""
        return int(round(self.field_rate / self.control_rate))

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> LoopConfig:
        """Build from a mapping; unknown keys raise :class:`ConfigError`."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(
                f"unknown LoopConfig keys: {', '.join(unknown)}; known: {sorted(known)}"
            )
        vals = dict(values)
        if vals.get("camera_center") is not None:
            vals["camera_center"] = tuple(float(v) for v in vals["camera_center"])
        return cls(**vals)


def _pos(v: Any, name: str) -> None:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
        raise ConfigError(f"{name} must be a finite number > 0, got {v!r}")


def _nonneg(v: Any, name: str) -> None:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
        raise ConfigError(f"{name} must be a finite number >= 0, got {v!r}")


# ------------------------------------------------------------------------------------------------
# Record
# ------------------------------------------------------------------------------------------------
_ARRAY_FIELDS = (
    "t",
    "x",
    "y",
    "heading",
    "motion_heading",
    "true_motion_heading",
    "meas_x",
    "meas_y",
    "meas_heading",
    "desired_heading",
    "command_angle",
    "u_nl",
    "u_lin",
    "currents",
    "current_peak",
    "distance_error",
    "yaw_error",
    "distance_error_measured",
    "arclength",
    "stepped_out",
    "in_dish",
    "stuck",
    "meas_status",
    "path",
)


@dataclass(frozen=True, eq=False)
class TrajectoryRecord:
    """One closed-loop run at the control rate (n ticks), SI units.

    Attributes
    ----------
    t : numpy.ndarray (n,)
        Tick times, s (the state is the one at ``t``, before the period's field is applied).
    x, y : numpy.ndarray (n,)
        True position, m.
    heading : numpy.ndarray (n,)
        True robot axis angle, rad.
    motion_heading : numpy.ndarray (n,)
        The plant's instantaneous motion direction, rad.
    true_motion_heading : numpy.ndarray (n,)
        Motion direction from the *true* positions over the same window as the measurement
        (least squares, causal), rad — what a perfect camera would report; used by the metrics.
    meas_x, meas_y : numpy.ndarray (n,)
        Measured (held) position, m (``nan`` before the first frame).
    meas_heading : numpy.ndarray (n,)
        Measured motion direction fed to the controller, rad (``nan`` until two frames).
    desired_heading : numpy.ndarray (n,)
        ``θ_r``, rad.
    command_angle : numpy.ndarray (n,)
        Field rotation-axis angle ``u``, rad.
    u_nl, u_lin : numpy.ndarray (n,)
        Feedforward and feedback parts of ``u`` (from ``controller.last``; ``nan`` if absent).
    currents : numpy.ndarray (n, 8)
        Coil currents at the first field sample of each period, A.
    current_peak : numpy.ndarray (n,)
        Largest ``|I|`` over all coils and samples of the period, A.
    distance_error : numpy.ndarray (n,)
        Signed ``E_d`` of the true position to the globally nearest segment, m (``nan``
        without a path).
    yaw_error : numpy.ndarray (n,)
        ``E_θ = wrap(true_motion_heading − path tangent)``, rad (``nan`` without a path).
    distance_error_measured : numpy.ndarray (n,)
        ``E_d`` the guidance saw (measured position), m.
    arclength : numpy.ndarray (n,)
        Arclength of the true position's projection, m.
    stepped_out, in_dish, stuck : numpy.ndarray (n,) of bool
        Plant flags.
    meas_status : numpy.ndarray (n,) of int8
        Camera outcome per tick, see :data:`MEAS_STATUS`.
    path : numpy.ndarray (k, 2)
        The path's points, m ((0, 2) for a step test).
    body_length : float
        Robot length, m (for errors in % of body length).
    meta : str
        JSON: configuration, controller, robot, termination reason, wall time.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    motion_heading: np.ndarray
    true_motion_heading: np.ndarray
    meas_x: np.ndarray
    meas_y: np.ndarray
    meas_heading: np.ndarray
    desired_heading: np.ndarray
    command_angle: np.ndarray
    u_nl: np.ndarray
    u_lin: np.ndarray
    currents: np.ndarray
    current_peak: np.ndarray
    distance_error: np.ndarray
    yaw_error: np.ndarray
    distance_error_measured: np.ndarray
    arclength: np.ndarray
    stepped_out: np.ndarray
    in_dish: np.ndarray
    stuck: np.ndarray
    meas_status: np.ndarray
    path: np.ndarray
    body_length: float
    meta: str = "{}"

    def __post_init__(self) -> None:
        n = np.shape(self.t)[0] if np.ndim(self.t) == 1 else -1
        if n < 0:
            raise ConfigError("t must be a 1-D array")
        for name in _ARRAY_FIELDS:
            arr = np.asarray(getattr(self, name))
            if name == "currents":
                ok = arr.ndim == 2 and arr.shape[0] == n
            elif name == "path":
                ok = arr.ndim == 2 and arr.shape[1] == 2
            else:
                ok = arr.shape == (n,)
            if not ok:
                raise ConfigError(f"TrajectoryRecord.{name} has shape {arr.shape}; n = {n}")
            arr = np.array(arr, copy=True)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if not (math.isfinite(self.body_length) and self.body_length > 0):
            raise ConfigError(f"body_length must be > 0 m, got {self.body_length!r}")
        try:
            json.loads(self.meta)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"meta must be a JSON string: {exc}") from exc

    @property
    def n(self) -> int:
        """int: Number of control ticks."""
        return int(self.t.shape[0])

    @property
    def info(self) -> dict[str, Any]:
        """dict: The decoded ``meta``."""
        return json.loads(self.meta)

    @property
    def duration(self) -> float:
        """float: Simulated time, s."""
        return float(self.t[-1] - self.t[0]) if self.n > 1 else 0.0

    def to_npz(self, path: str | FsPath) -> None:
        """Save as a compressed NPZ (plain arrays, no pickle)."""
        data = {name: getattr(self, name) for name in _ARRAY_FIELDS}
        data["body_length"] = np.array(self.body_length)
        data["meta"] = np.array(self.meta)
        data["format"] = np.array("helixopt.TrajectoryRecord/1")
        np.savez_compressed(path, **data)

    @classmethod
    def from_npz(cls, path: str | FsPath) -> TrajectoryRecord:
        """Load a record written by :meth:`to_npz` (validated; ``allow_pickle=False``)."""
        with np.load(path, allow_pickle=False) as f:
            keys = set(f.files)
            need = set(_ARRAY_FIELDS) | {"body_length", "meta", "format"}
            missing = sorted(need - keys)
            if missing:
                raise ConfigError(f"{path}: not a TrajectoryRecord NPZ; missing {missing}")
            if str(f["format"]) != "helixopt.TrajectoryRecord/1":
                raise ConfigError(f"{path}: unknown format {str(f['format'])!r}")
            kw = {name: f[name] for name in _ARRAY_FIELDS}
            return cls(**kw, body_length=float(f["body_length"]), meta=str(f["meta"]))

    def metrics(self, *, skip: float = 0.0) -> dict[str, float]:
        """Tracking metrics (true errors), after discarding the first ``skip`` seconds.

        Returns
        -------
        dict
            ``mean_abs_distance_um``, ``max_abs_distance_um``, ``rms_distance_um``,
            ``mean_abs_distance_pct`` and ``max_abs_distance_pct`` (of body length),
            ``mean_abs_yaw_deg``, ``max_abs_yaw_deg``, ``duration_s``, ``final_progress``
            (arclength / path length), ``frames``, ``frames_rejected``, ``stepped_out_fraction``,
            ``stuck_fraction``.
        """
        sel = self.t >= self.t[0] + skip
        d = np.abs(self.distance_error[sel])
        yaw = np.abs(self.yaw_error[sel])
        d_f = d[np.isfinite(d)]
        y_f = yaw[np.isfinite(yaw)]
        nan = math.nan
        path_len = (
            float(np.sum(np.linalg.norm(np.diff(self.path, axis=0), axis=1)))
            if len(self.path) > 1
            else nan
        )
        out = {
            "mean_abs_distance_um": float(d_f.mean() * 1e6) if d_f.size else nan,
            "max_abs_distance_um": float(d_f.max() * 1e6) if d_f.size else nan,
            "rms_distance_um": float(np.sqrt(np.mean(d_f**2)) * 1e6) if d_f.size else nan,
            "mean_abs_distance_pct": float(d_f.mean() / self.body_length * 100)
            if d_f.size
            else nan,
            "max_abs_distance_pct": float(d_f.max() / self.body_length * 100) if d_f.size else nan,
            "mean_abs_yaw_deg": float(np.rad2deg(y_f.mean())) if y_f.size else nan,
            "max_abs_yaw_deg": float(np.rad2deg(y_f.max())) if y_f.size else nan,
            "duration_s": self.duration,
            "final_progress": float(self.arclength[-1] / path_len) if path_len == path_len else nan,
            "frames": int(np.sum(self.meas_status > 0)),
            "frames_rejected": int(np.sum(self.meas_status == MEAS_STATUS["rejected"])),
            "stepped_out_fraction": float(np.mean(self.stepped_out)),
            "stuck_fraction": float(np.mean(self.stuck)),
        }
        return out


# ------------------------------------------------------------------------------------------------
# Heading estimation
# ------------------------------------------------------------------------------------------------
def _ls_heading(ts: Any, xs: Any, ys: Any) -> float:
    """Direction of the least-squares velocity through (t, x, y) samples (sequences), rad."""
    n = len(ts)
    tm = sum(ts) / n
    xm = sum(xs) / n
    ym = sum(ys) / n
    den = 0.0
    vx = 0.0
    vy = 0.0
    for ti, xi, yi in zip(ts, xs, ys, strict=True):
        dt = ti - tm
        den += dt * dt
        vx += dt * (xi - xm)
        vy += dt * (yi - ym)
    if den <= 0.0 or (vx == 0.0 and vy == 0.0):
        return math.nan
    return math.atan2(vy, vx)


def motion_headings(
    t: np.ndarray, x: np.ndarray, y: np.ndarray, window: float, *, estimator: str = "ls"
) -> np.ndarray:
    """Causal motion direction at each sample from the positions in the last ``window`` s.

    Parameters
    ----------
    t, x, y : numpy.ndarray (n,)
        Times (s, increasing) and positions (m); ``nan`` positions are ignored.
    window : float
        Window length, s (samples with ``t_i ≥ t − window − 1e-9`` are used).
    estimator : {"ls", "two_point"}
        Least-squares velocity direction, or the direction from the oldest to the newest sample.

    Returns
    -------
    numpy.ndarray (n,)
        Angles in rad; ``nan`` where fewer than two samples are available.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if estimator not in ("ls", "two_point"):
        raise ConfigError(f"estimator must be 'ls' or 'two_point', got {estimator!r}")
    out = np.full(t.shape, np.nan)
    ok = np.isfinite(x) & np.isfinite(y)
    n = t.shape[0]
    if n < 2:
        return out
    dts = np.diff(t)
    uniform = estimator == "ls" and np.allclose(dts, dts[0], rtol=1e-9, atol=1e-12)
    lo = np.searchsorted(t, t - window - 1e-9, side="left")
    if uniform:
        # fixed-length windows: vectorised weighted least squares (weights 0 for NaN samples)
        w = int(np.max(np.arange(n) - lo)) + 1
        pad = w - 1
        tp = np.concatenate([np.full(pad, t[0]), t])
        xp = np.concatenate([np.zeros(pad), np.where(ok, x, 0.0)])
        yp = np.concatenate([np.zeros(pad), np.where(ok, y, 0.0)])
        mp = np.concatenate([np.zeros(pad), ok.astype(float)])
        # exclude padding and samples older than the window
        idx = np.arange(n)[:, None] + np.arange(w)[None, :]  # rows of padded indices
        valid = (idx - pad) >= lo[:, None]
        m = mp[idx] * valid
        tw = tp[idx] - t[:, None]
        s0 = m.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            tm = (m * tw).sum(axis=1) / s0
            xm = (m * xp[idx]).sum(axis=1) / s0
            ym = (m * yp[idx]).sum(axis=1) / s0
            dt = (tw - tm[:, None]) * m
            vx = (dt * (xp[idx] - xm[:, None])).sum(axis=1)
            vy = (dt * (yp[idx] - ym[:, None])).sum(axis=1)
        good = (s0 >= 2) & ((vx != 0) | (vy != 0))
        out[good] = np.arctan2(vy[good], vx[good])
        return out
    for i in range(n):
        sel = slice(lo[i], i + 1)
        mm = ok[sel]
        if np.count_nonzero(mm) < 2:
            continue
        ts, xs, ys = t[sel][mm], x[sel][mm], y[sel][mm]
        if estimator == "ls":
            out[i] = _ls_heading(list(ts), list(xs), list(ys))
        else:
            out[i] = math.atan2(ys[-1] - ys[0], xs[-1] - xs[0])
    return out


class _Camera:
    """Sample-and-hold camera: direct noisy measurement or rendered frames + tracker."""

    def __init__(self, cfg: LoopConfig, plant: Any, center: np.ndarray) -> None:
        self.cfg = cfg
        self.rng = np.random.default_rng(cfg.seed)
        self.period = 1.0 / cfg.camera_fps
        self.next_k = 0
        self.times: deque[float] = deque()
        self.xs: deque[float] = deque()
        self.ys: deque[float] = deque()
        self.x = math.nan
        self.y = math.nan
        self.heading = math.nan
        self.plant = plant
        self.center = center
        if cfg.vision:
            from helixopt.vision.tracker import MicroscopeRenderer, RobotTracker

            robot = plant.robot
            self._geom = {
                "length": float(robot.length),
                "radius": float(robot.radius),
                "pitch": float(robot.pitch),
                "turns": float(robot.turns),
            }
            wire = getattr(robot, "filament_radius", None)
            if wire is not None:
                self._geom["wire_radius"] = float(wire)
            self.renderer = MicroscopeRenderer(
                cfg.camera_width, cfg.camera_height, cfg.um_per_px, seed=cfg.seed
            )
            self.tracker = RobotTracker(
                cfg.um_per_px,
                fps=cfg.camera_fps,
                center=(float(center[0]), float(center[1])),
                smoothing=cfg.tracker_smoothing,
                **self._geom,
            )

    def due(self, t_rel: float) -> bool:
        """A frame is due at ``t_rel`` (s since the run started)."""
        return t_rel + 1e-9 >= self.next_k * self.period

    def capture(self, t_rel: float, t: float, state: Any) -> int:
        """Take a frame of ``state`` at time ``t``; return its MEAS_STATUS code."""
        while self.next_k * self.period <= t_rel + 1e-9:
            self.next_k += 1
        cfg = self.cfg
        if not cfg.vision:
            sigma = cfg.position_noise
            mx = float(state.x) + (sigma * self.rng.standard_normal() if sigma else 0.0)
            my = float(state.y) + (sigma * self.rng.standard_normal() if sigma else 0.0)
            code = MEAS_STATUS["ok"]
        else:
            frame = self.renderer.render(
                float(state.x),
                float(state.y),
                float(state.heading),
                float(state.phase),
                impurities=getattr(self.plant, "impurities", None),
                center=(float(self.center[0]), float(self.center[1])),
                **self._geom,
            )
            m = self.tracker.update(frame, t=t)
            status = str(m.status)
            if status in _FOUND or (status == "predicted" and cfg.accept_predicted):
                mx, my = float(m.x), float(m.y)
                code = MEAS_STATUS["ok"] if status in _FOUND else MEAS_STATUS["predicted"]
            else:
                return (
                    MEAS_STATUS["predicted"] if status == "predicted" else MEAS_STATUS["rejected"]
                )
            if not (math.isfinite(mx) and math.isfinite(my)):
                return MEAS_STATUS["rejected"]
        self.x, self.y = mx, my
        self.times.append(t)
        self.xs.append(mx)
        self.ys.append(my)
        horizon = t - cfg.heading_window - 1e-9
        while self.times and self.times[0] < horizon:
            self.times.popleft()
            self.xs.popleft()
            self.ys.popleft()
        if len(self.times) >= 2:
            if cfg.heading_estimator == "ls":
                h = _ls_heading(self.times, self.xs, self.ys)
            else:
                h = math.atan2(self.ys[-1] - self.ys[0], self.xs[-1] - self.xs[0])
            if math.isfinite(h):
                self.heading = h
        return code


def _fast_in_plane_field(angle: float, freq: float, mag: float, t: np.ndarray) -> np.ndarray:
    """``rotating_field(in_plane_axis(angle), freq, mag, ...)`` for the sample times ``t``.

    For a horizontal axis e = (cos a, sin a, 0) the default ``B_ini`` is +z and
    ``e × z = (sin a, −cos a, 0)``, so ``B = mag (sin θ sin a, −sin θ cos a, cos θ)``.
    """
    th = _TWO_PI * freq * t
    s = np.sin(th)
    out = np.empty((t.shape[0], 3))
    out[:, 0] = mag * math.sin(angle) * s
    out[:, 1] = -mag * math.cos(angle) * s
    out[:, 2] = mag * np.cos(th)
    return out


def _nominal_speed(robot: Any, frequency: float, field: float | None = None) -> float:
    mean_speed = getattr(robot, "mean_speed", None)
    if callable(mean_speed):
        return float(mean_speed(frequency, field))
    try:
        f_so = float(robot.step_out_frequency)
        v_max = float(robot.max_speed)
    except AttributeError as exc:
        raise ConfigError(
            "LoopConfig.speed is None and the robot has no step_out_frequency/max_speed; "
            "give speed= (m/s)"
        ) from exc
    r = frequency / f_so
    if r <= 1.0:
        return v_max * r
    return v_max * (r - math.sqrt(r * r - 1.0))


# ------------------------------------------------------------------------------------------------
# Simulation
# ------------------------------------------------------------------------------------------------
def simulate(
    plant: Any,
    controller: HeadingController,
    duration: float,
    *,
    path: Path | None = None,
    heading: float | Callable[[float], float] | None = None,
    config: LoopConfig | None = None,
    coils: Any = None,
    progress: Callable[[float], None] | None = None,
) -> TrajectoryRecord:
    """Run the closed loop for ``duration`` seconds (or until the path is finished).

    Parameters
    ----------
    plant : helixopt.sim.plant.Plant
        The simulated system (its current state is the start; it is not reset here). Only its
        public interface is used: ``apply_currents``, ``state``, ``robot``, ``impurities``.
    controller : HeadingController
        The inner-loop controller; its ``dt`` must equal ``1 / config.control_rate``. It is
        reset at the start.
    duration : float
        Maximum simulated time, s.
    path : Path, optional
        Path to track (outer loop on). Give exactly one of ``path`` and ``heading``.
    heading : float or callable, optional
        Desired heading schedule ``θ_r(t)`` in rad (outer loop off), e.g. for step tests.
    config : LoopConfig, optional
        Rates and settings (defaults: :class:`LoopConfig`).
    coils : EightCoilSystem, optional
        The MODEL coils used for allocation; default: ``plant.coils`` if the plant has it, else
        ``EightCoilSystem()``.
    progress : callable, optional
        Called with the fraction done (0..1) about every simulated second.

    Returns
    -------
    TrajectoryRecord
    """
    from helixopt.solvers.allocator import Allocator

    cfg = LoopConfig() if config is None else config
    if not isinstance(cfg, LoopConfig):
        raise ConfigError(f"config must be a LoopConfig, got {type(cfg).__name__}")
    if not isinstance(controller, HeadingController):
        raise ConfigError(
            f"controller must be a helixopt.control.controllers.HeadingController, got "
            f"{type(controller).__name__}"
        )
    _pos(duration, "duration")
    if (path is None) == (heading is None):
        raise ConfigError("give exactly one of path= (tracking) or heading= (heading schedule)")
    if path is not None and not isinstance(path, Path):
        raise ConfigError(
            f"path must be a helixopt.control.guidance.Path, got {type(path).__name__}"
        )
    t_ctrl = 1.0 / cfg.control_rate
    if not math.isclose(controller.dt, t_ctrl, rel_tol=1e-9):
        raise ConfigError(
            f"controller.dt = {controller.dt} s but the control period is {t_ctrl} s; "
            "build the controller with dt=1/control_rate"
        )
    if heading is not None and not callable(heading):
        value = float(heading)
        if not math.isfinite(value):
            raise ConfigError(f"heading must be finite (rad), got {heading!r}")

        def schedule(_t: float, _v: float = value) -> float:
            return _v
    else:
        schedule = heading  # type: ignore[assignment]

    robot = plant.robot
    body_length = float(robot.length)
    if coils is None:
        coils = getattr(plant, "coils", None)
        if coils is None:
            from helixopt.hardware.coils import EightCoilSystem

            coils = EightCoilSystem()
    allocator = Allocator(coils, policy=cfg.allocation_policy)
    speed = (
        cfg.speed
        if cfg.speed is not None
        else _nominal_speed(robot, cfg.field_frequency, cfg.field_magnitude)
    )

    follower = None
    if path is not None:
        follower = PathFollower(
            path,
            cfg.guidance_gain,
            speed=speed,
            form=cfg.guidance_form,
            finish_tolerance=cfg.finish_tolerance,
            window=2.0 * body_length + 1.0 * speed,
        )
    state = plant.state
    if cfg.camera_center is not None:
        center = np.asarray(cfg.camera_center, dtype=float)
    elif path is not None:
        center = 0.5 * (path.points.min(axis=0) + path.points.max(axis=0))
    else:
        center = np.array([float(state.x), float(state.y)])
    if cfg.vision and path is not None:
        half = 0.5 * np.array([cfg.camera_width, cfg.camera_height]) * cfg.um_per_px * 1e-6
        # the whole body (half a length either side of the path) must stay in view
        span = np.max(np.abs(path.points - center), axis=0) + 0.75 * body_length
        if np.any(span > half):
            raise ConfigError(
                f"the robot on this path reaches {span.max() * 1e6:.0f} um from the camera "
                f"centre but the field of view is only ±{half[0] * 1e6:.0f} x "
                f"±{half[1] * 1e6:.0f} um; raise um_per_px or the frame size"
            )
    camera = _Camera(cfg, plant, center)
    controller.reset()

    n_max = int(math.floor(duration * cfg.control_rate + 1e-9))
    spp = cfg.samples_per_period
    dt_field = 1.0 / cfg.field_rate
    offsets = np.arange(spp) / cfg.field_rate
    cols = {
        name: np.full(n_max, np.nan)
        for name in _ARRAY_FIELDS
        if name not in ("currents", "path", "stepped_out", "in_dish", "stuck", "meas_status")
    }
    currents_rec = np.full((n_max, coils.n_coils), np.nan)
    flags = {k: np.zeros(n_max, dtype=bool) for k in ("stepped_out", "in_dish", "stuck")}
    meas_status = np.zeros(n_max, dtype=np.int8)
    termination = "duration"
    t0 = float(state.t)
    finished = False
    e_meas = math.nan
    # before the first frame: head along the first segment
    theta_r = float(path.tangent_angles[0]) if path is not None else 0.0
    wall0 = time.perf_counter()
    next_progress = 1.0
    n = 0
    from helixopt.hardware.coils import in_plane_axis, rotating_field

    for i in range(n_max):
        t = t0 + i * t_ctrl
        t_rel = i * t_ctrl
        code = camera.capture(t_rel, t, state) if camera.due(t_rel) else MEAS_STATUS["held"]
        if follower is not None:
            if code == MEAS_STATUS["ok"] or code == MEAS_STATUS["predicted"]:
                if math.isfinite(camera.x):  # new measured position: new guidance
                    g = follower((camera.x, camera.y))
                    theta_r, e_meas, finished = g.desired_heading, g.distance, g.finished
            # otherwise the last guidance is held with the held measurement
            cols["distance_error_measured"][i] = e_meas
        else:
            theta_r = float(schedule(t - t0))
        u = controller(t, theta_r, camera.heading)
        if cfg.exact_field:
            _, B = rotating_field(
                in_plane_axis(u),
                cfg.field_frequency,
                cfg.field_magnitude,
                rate=cfg.field_rate,
                n=spp,
                t0=t,
            )
        else:
            B = _fast_in_plane_field(u, cfg.field_frequency, cfg.field_magnitude, t + offsets)
        currents = np.asarray(allocator(B))
        # record the state at t (before this period)
        cols["t"][i] = t
        cols["x"][i] = state.x
        cols["y"][i] = state.y
        cols["heading"][i] = state.heading
        cols["motion_heading"][i] = state.motion_heading
        cols["meas_x"][i] = camera.x
        cols["meas_y"][i] = camera.y
        cols["meas_heading"][i] = camera.heading
        cols["desired_heading"][i] = theta_r
        cols["command_angle"][i] = u
        last = controller.last
        cols["u_nl"][i] = last.get("u_nl", math.nan)
        cols["u_lin"][i] = last.get("u_lin", math.nan)
        currents_rec[i] = currents[0]
        cols["current_peak"][i] = float(np.abs(currents).max())
        flags["stepped_out"][i] = bool(state.stepped_out)
        flags["in_dish"][i] = bool(state.in_dish)
        flags["stuck"][i] = bool(state.stuck)
        meas_status[i] = code
        n = i + 1
        if not bool(state.in_dish):
            termination = "left_dish"
            break
        if finished and cfg.stop_when_finished:
            termination = "finished"
            break
        state = plant.apply_currents(currents, dt_field)
        if progress is not None and (i + 1) * t_ctrl >= next_progress:
            progress(min((i + 1) / n_max, 1.0))
            next_progress += 1.0
    wall = time.perf_counter() - wall0

    data = {k: v[:n] for k, v in cols.items()}
    data["true_motion_heading"] = motion_headings(
        data["t"], data["x"], data["y"], cfg.heading_window, estimator="ls"
    )
    if path is not None:
        # true errors, vectorised after the run (global nearest segment)
        e_d, seg, arc = path.nearest_many(np.column_stack([data["x"], data["y"]]))
        data["distance_error"] = e_d
        data["arclength"] = arc
        tangent = np.where(seg >= 0, path.tangent_angles[np.maximum(seg, 0)], np.nan)
        data["yaw_error"] = np.asarray(
            wrap_angle(data["true_motion_heading"] - tangent), dtype=float
        ).reshape(-1)
    meta = {
        "config": asdict(cfg),
        "controller": type(controller).__name__,
        "robot": getattr(robot, "name", type(robot).__name__),
        "termination": termination,
        "wall_time_s": wall,
        "speed_used_m_per_s": speed,
        "path_length_m": path.length if path is not None else None,
    }
    return TrajectoryRecord(
        **data,
        currents=currents_rec[:n],
        stepped_out=flags["stepped_out"][:n],
        in_dish=flags["in_dish"][:n],
        stuck=flags["stuck"][:n],
        meas_status=meas_status[:n],
        path=path.points if path is not None else np.zeros((0, 2)),
        body_length=body_length,
        meta=json.dumps(meta, default=_json_default),
    )


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def track_path(
    plant: Any,
    controller: HeadingController,
    path: Path,
    *,
    duration: float | None = None,
    config: LoopConfig | None = None,
    coils: Any = None,
    progress: Callable[[float], None] | None = None,
) -> TrajectoryRecord:
    """Track ``path`` until its end (or ``duration``; default 3× the nominal travel time).

    See :func:`simulate` for the parameters.
    """
    cfg = LoopConfig() if config is None else config
    if duration is None:
        speed = (
            cfg.speed
            if cfg.speed is not None
            else _nominal_speed(plant.robot, cfg.field_frequency, cfg.field_magnitude)
        )
        duration = 3.0 * path.length / speed + 1.0
    return simulate(
        plant, controller, duration, path=path, config=cfg, coils=coils, progress=progress
    )


# ------------------------------------------------------------------------------------------------
# Step tests (Fig. 9)
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StepMetrics:
    """Scores of a heading step response (errors of the true motion direction).

    Attributes
    ----------
    max_error : float
        Largest ``|e|`` after ``t_step + transient``, rad.
    steady_state_error : float
        ``|circular mean of e|`` over the steady window (the last ``steady`` seconds), rad.
    settling_time : float
        Time after the step from which ``|e|`` stays within ``band``, s (``inf`` if never).
    jitter : float
        Standard deviation of ``e`` over the steady window, rad.
    band : float
        Settling band, rad.
    """

    max_error: float
    steady_state_error: float
    settling_time: float
    jitter: float
    band: float

    def to_dict(self, *, degrees: bool = True) -> dict[str, float | None]:
        """As a JSON-safe dict (angles in degrees by default; ``inf`` settling → ``None``)."""
        f = math.degrees if degrees else float
        unit = "_deg" if degrees else "_rad"
        return {
            "max_error" + unit: f(self.max_error),
            "steady_state_error" + unit: f(self.steady_state_error),
            "settling_time_s": None if math.isinf(self.settling_time) else self.settling_time,
            "jitter" + unit: f(self.jitter),
            "band" + unit: f(self.band),
        }


@dataclass(frozen=True)
class StepResult:
    """A step test's record and metrics."""

    record: TrajectoryRecord
    metrics: StepMetrics
    t_step: float
    initial: float
    final: float


def step_metrics(
    record: TrajectoryRecord,
    t_step: float,
    target: float,
    *,
    band: float = math.radians(10.0),
    transient: float = 1.0,
    steady: float | None = None,
    heading: str = "true",
) -> StepMetrics:
    """Score a heading step from ``record`` (see :class:`StepMetrics`).

    Parameters
    ----------
    record : TrajectoryRecord
        The run.
    t_step : float
        Step time, s (relative to the record's start).
    target : float
        Heading after the step, rad.
    band : float, optional
        Settling band, rad (default 10°).
    transient : float, optional
        Time after the step excluded from ``max_error``, s.
    steady : float, optional
        Length of the steady window at the end of the run, s; default: the last 40 % of the
        post-step interval.
    heading : {"true", "measured"}
        Score the true motion direction (positions over the loop's window) or the measured one.
    """
    t = record.t - record.t[0]
    h = record.true_motion_heading if heading == "true" else record.meas_heading
    if heading not in ("true", "measured"):
        raise ConfigError(f"heading must be 'true' or 'measured', got {heading!r}")
    post = t >= t_step
    if not np.any(post):
        raise ConfigError(f"t_step {t_step} s lies beyond the record ({t[-1]} s)")
    e = np.asarray(wrap_angle(target - h), dtype=float)
    tail = t[-1] - t_step
    sw = 0.4 * tail if steady is None else float(steady)
    steady_sel = (t >= t[-1] - sw) & np.isfinite(e)
    after = (t >= t_step + transient) & np.isfinite(e)
    max_err = float(np.max(np.abs(e[after]))) if np.any(after) else math.nan
    es = e[steady_sel]
    if es.size:
        c, s = np.mean(np.cos(es)), np.mean(np.sin(es))
        sse = abs(math.atan2(s, c))
        mean = math.atan2(s, c)
        jitter = float(np.sqrt(np.mean(np.asarray(wrap_angle(es - mean)) ** 2)))
    else:
        sse = jitter = math.nan
    pe = e[post]
    tp = t[post]
    outside = ~(np.abs(pe) <= band)  # nan counts as outside
    if not outside.any():
        settle = 0.0
    elif outside[-1]:
        settle = math.inf
    else:
        last_out = int(np.flatnonzero(outside)[-1])
        settle = float(tp[last_out + 1] - t_step)
    return StepMetrics(max_err, float(sse), settle, jitter, float(band))


def step_test(
    plant: Any,
    controller: HeadingController,
    *,
    initial: float = 0.0,
    final: float = math.pi / 2,
    t_step: float = 2.0,
    duration: float = 8.0,
    config: LoopConfig | None = None,
    coils: Any = None,
    band: float = math.radians(10.0),
    transient: float = 1.0,
) -> StepResult:
    """Command a step of the desired heading from ``initial`` to ``final`` at ``t_step`` (Fig. 9).

    Parameters
    ----------
    plant, controller, config, coils
        As in :func:`simulate` (no path: the outer loop is off).
    initial, final : float
        Desired heading before and after the step, rad.
    t_step : float
        Step time, s.
    duration : float
        Run length, s.
    band, transient : float
        Passed to :func:`step_metrics`.

    Returns
    -------
    StepResult
    """
    _pos(duration, "duration")
    if not (0 <= t_step < duration):
        raise ConfigError(f"t_step must lie in [0, duration), got {t_step!r}")
    a, b = float(initial), float(final)

    def schedule(t: float) -> float:
        return a if t < t_step else b

    rec = simulate(plant, controller, duration, heading=schedule, config=config, coils=coils)
    return StepResult(
        rec, step_metrics(rec, t_step, b, band=band, transient=transient), t_step, a, b
    )
