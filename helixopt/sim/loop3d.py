"""The 3-D closed loop: camera → 3-D guidance → controller → rotating field → coils → bench.

Each control tick (default 100 Hz) the loop reads the latest camera frame (the true position
plus Gaussian noise per axis at ``camera_fps``; vision off), estimates the motion direction by a
least-squares velocity over the last ``direction_window`` s of frames, asks the
:class:`~helixopt.control.guidance3d.PathFollower3D` for the desired direction and the
controller for the rotation axis and frequency, generates the field samples of the period
(``field_rate``) rotating about that axis at the robot's measured position, allocates them on the
lab's :class:`~helixopt.hardware.system.CoilSystem` and drives the bench.

The field is phase-continuous: a new axis starts from the last field vector projected on its
rotation plane, so a change of axis never makes the field jump. :class:`FieldAllocator3D`
allocates either the minimum-power currents of :func:`helixopt.allocate` or, with
``zero_gradient=True``, the minimum-power currents whose field gradient at the robot is zero
(the five independent gradient rows of :meth:`CoilSystem.gradient_matrix` added as equality
rows; with eight coils the 8 × 8 system is square and its solution unique), so the pulling force
is removed rather than fought.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from helixopt.control.guidance3d import Path3D, PathFollower3D, check_in_workspace
from helixopt.core.checks import positive
from helixopt.core.exceptions import ConfigError
from helixopt.runtime.field3d import FieldAllocator3D, RotatingField3D

__all__ = [
    "LoopConfig3D",
    "Record3D",
    "Camera3D",
    "StereoCamera3D",
    "check_view",
    "track_path3d",
    "run_schedule",
    "run_directions",
]


@dataclass(frozen=True)
class LoopConfig3D:
    """Rates, field and sensing of the 3-D loop.

    Attributes
    ----------
    control_rate, field_rate, camera_fps : float
        Hz; ``field_rate`` a multiple of ``control_rate``, ``camera_fps`` ≤ ``control_rate``.
    field_magnitude : float
        T.
    speed : float
        Desired speed along the path (the guidance's ``v_f``), m/s.
    guidance_gain : float
        ``k``, 1/s.
    position_noise : float
        Camera noise per axis, m.
    direction_window : float
        Window of frames for the motion direction, s.
    zero_gradient : bool
        Allocate with the gradient at the robot constrained to zero.
    finish_tolerance, search_window : float
        Guidance finish rule and search half-width, m.
    lookahead : float
        The guidance's tangent look-ahead, s (:class:`PathFollower3D`).
    vision : bool
        Measure through two rendered views instead of the noisy true position: a top (x–y) and
        a side (x–z) microscope (:class:`~helixopt.sim.microscope3d.StereoCamera`) render the
        robot's pose at ``vision_fps`` and the stereo tracker fuses them into ``(x, y, z)``
        (:class:`StereoCamera3D`).
    vision_fps : float
        Frame rate of the two views, Hz (vision on; default 30, the 2-D loop's camera;
        ``camera_fps`` is the vision-off camera's).
    camera_width, camera_height : int
        Frame size of both views, px (vision on; default 320 × 240).
    um_per_px : float
        Scale of both views, µm per pixel (vision on; default 1.0, the 2-D loop's camera: a
        320 × 240 µm field of view).
    camera_center : tuple of float or None
        World point at both images' centre, m; ``None``: the path's bounding-box centre.
    exact_field : bool
        Each tick by its separate steps (:meth:`RotatingField3D.samples`, the
        :class:`FieldAllocator3D`, ``plant.apply_currents``) instead of
        :meth:`~helixopt.sim.plant3d.Plant3D.apply_rotating_field`'s one compiled call (equal
        within floating-point rounding, tested; the reference of ``benchmarks/loop.py``).
    seed : int
        Seed of the camera noise.
    """

    control_rate: float = 100.0
    field_rate: float = 1000.0
    camera_fps: float = 50.0
    field_magnitude: float = 10e-3
    speed: float = 120e-6
    guidance_gain: float = 2.0
    position_noise: float = 0.3e-6
    direction_window: float = 0.1
    zero_gradient: bool = True
    finish_tolerance: float = 1e-6
    search_window: float = 40e-6
    lookahead: float = 0.0
    vision: bool = False
    vision_fps: float = 30.0
    camera_width: int = 320
    camera_height: int = 240
    um_per_px: float = 1.0
    camera_center: tuple[float, float, float] | None = None
    exact_field: bool = False
    seed: int = 0

    def __post_init__(self) -> None:
        for key in ("control_rate", "field_rate", "camera_fps", "field_magnitude", "speed"):
            positive(getattr(self, key), key)
        for key in ("guidance_gain", "position_noise", "finish_tolerance"):
            positive(getattr(self, key), key, allow_zero=True)
        positive(self.direction_window, "direction_window")
        ratio = self.field_rate / self.control_rate
        if abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError(
                f"field_rate ({self.field_rate} Hz) must be a multiple of control_rate "
                f"({self.control_rate} Hz)"
            )
        if self.camera_fps > self.control_rate:
            raise ConfigError(f"camera_fps must be <= control_rate, got {self.camera_fps}")
        positive(self.um_per_px, "um_per_px")
        positive(self.vision_fps, "vision_fps")
        if self.vision_fps > self.control_rate:
            raise ConfigError(f"vision_fps must be <= control_rate, got {self.vision_fps}")
        for key in ("camera_width", "camera_height"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int) or v < 16:
                raise ConfigError(f"{key} must be an integer >= 16 px, got {v!r}")
        if self.camera_center is not None:
            c = np.asarray(self.camera_center, dtype=float)
            if c.shape != (3,) or not np.all(np.isfinite(c)):
                raise ConfigError(
                    f"camera_center must be a finite (x, y, z) in m or None, got "
                    f"{self.camera_center!r}"
                )


@dataclass
class Record3D:
    """A closed-loop 3-D run, one row per control tick (SI units, world frame).

    Attributes
    ----------
    t : numpy.ndarray (n,)
    position : numpy.ndarray (n, 3)
        True position (the bench's), m.
    measured : numpy.ndarray (n, 3)
        Latest camera position, m.
    desired : numpy.ndarray (n, 3)
        Desired motion direction.
    motion : numpy.ndarray (n, 3)
        Estimated motion direction (NaN before the first estimate).
    axis : numpy.ndarray (n, 3)
        Commanded propulsion axis.
    frequency : numpy.ndarray (n,)
        Commanded rotation frequency, Hz.
    finished : bool
        The guidance reached the path's end.
    info : dict
        Path name, controller name.
    """

    t: NDArray[np.float64]
    position: NDArray[np.float64]
    measured: NDArray[np.float64]
    desired: NDArray[np.float64]
    motion: NDArray[np.float64]
    axis: NDArray[np.float64]
    frequency: NDArray[np.float64]
    finished: bool
    info: dict[str, Any] = field(default_factory=dict)

    #: The per-tick (n, 3) columns a loop fills, by their buffer names (:meth:`buffers`).
    COLUMNS = ("pos", "meas", "des", "mot", "axis")

    @classmethod
    def buffers(
        cls, n_ticks: int
    ) -> tuple[NDArray[np.float64], dict[str, NDArray[np.float64]], NDArray[np.float64]]:
        """Times (zeros), the :data:`COLUMNS` (NaN, (n, 3)) and frequencies (NaN) a loop of
        ``n_ticks`` ticks fills, for :meth:`from_buffers`."""
        cols = {k: np.full((n_ticks, 3), np.nan) for k in cls.COLUMNS}
        return np.zeros(n_ticks), cols, np.full(n_ticks, np.nan)

    @classmethod
    def from_buffers(
        cls,
        t: NDArray[np.float64],
        cols: dict[str, NDArray[np.float64]],
        frequency: NDArray[np.float64],
        n: int,
        finished: bool,
        info: dict[str, Any],
    ) -> Record3D:
        """The record of the first ``n`` ticks of :meth:`buffers`."""
        pos, meas, des, mot, axis = (cols[k][:n] for k in cls.COLUMNS)
        return cls(t[:n], pos, meas, des, mot, axis, frequency[:n], finished, info)


class Camera3D:
    """Vision off: the true position plus Gaussian noise at ``fps``, and the motion direction.

    Parameters
    ----------
    config : LoopConfig3D
        Frame rate, noise, direction window and seed.
    trial : int, optional
        Run number (fresh noise per trial).
    """

    def __init__(self, config: LoopConfig3D, trial: int = 0) -> None:
        self.cfg = config
        self._rng = np.random.default_rng([config.seed, trial, 3])
        self._period = 1.0 / config.camera_fps
        n = max(3, int(round(config.direction_window * config.camera_fps)) + 1)
        self._t: list[float] = []
        self._p: list[list[float]] = []
        self._n = n
        self._next = 0.0
        self._v_at = math.nan
        self._v: NDArray[np.float64] | None = None
        self.position: NDArray[np.float64] | None = None

    def capture(self, t: float, true_position: NDArray[np.float64]) -> bool:
        """Take a frame if one is due at ``t``; True if a new frame came."""
        if t + 1e-9 < self._next:
            return False
        self._next += self._period
        self._add(t, true_position + self.cfg.position_noise * self._rng.standard_normal(3))
        return True

    def _add(self, t: float, p: NDArray[np.float64]) -> None:
        """A measured frame: the latest position, and into the motion estimate's window."""
        self.position = p
        self._t.append(t)
        self._p.append(p.tolist())
        if len(self._t) > self._n:
            del self._t[0], self._p[0]

    def velocity(self) -> NDArray[np.float64] | None:
        """Least-squares velocity over the window, m/s (None with fewer than 3 frames)."""
        n = len(self._t)
        if n < 3:
            return None
        if self._v_at == self._t[-1]:  # no new frame since the last estimate
            return self._v
        self._v_at = self._t[-1]
        self._v = self._ls(n)
        return self._v

    def _ls(self, n: int) -> NDArray[np.float64]:
        tm = 0.0
        for t in self._t:
            tm += t
        tm /= n
        den = sx = sy = sz = 0.0
        for t, p in zip(self._t, self._p, strict=True):  # sequential sums, in frame order
            d = t - tm
            den += d * d
            sx += d * p[0]
            sy += d * p[1]
            sz += d * p[2]
        return np.array([sx / den, sy / den, sz / den])


class StereoCamera3D(Camera3D):
    """Vision on: the robot rendered in a top and a side view and tracked in both, fused.

    At each due frame (``vision_fps``) the bench's pose (position, body axis, rotation phase)
    is rendered in two ``camera_width × camera_height`` views at ``um_per_px``
    (:class:`~helixopt.sim.microscope3d.StereoCamera`: top ``u = +x, v = −y``, side ``u = +x,
    v = −z``, one trigger) and the stereo tracker fuses them into ``(x, y, z)``, each view's
    expected silhouette following the robot's tilt out of its plane (``follow_tilt``). A frame
    whose views disagree or that either view missed (status ``"rejected"`` / ``"gap"``) gives
    no measurement: the latest one stands and the motion window is not fed. :attr:`status`
    counts the frames by status.

    Parameters
    ----------
    config : LoopConfig3D
        Frame rate (``vision_fps``), size, scale, direction window and seed.
    robot : Robot
        Its geometry is drawn and tracked (length, radius, pitch, turns, filament radius).
    center : array_like (3,)
        World point at both images' centre, m.
    trial : int, optional
        Run number (fresh sensor noise per trial).
    """

    def __init__(self, config: LoopConfig3D, robot: Any, center: ArrayLike, trial: int = 0) -> None:
        from helixopt.sim.microscope3d import StereoCamera, default_cameras

        super().__init__(config, trial)
        self._period = 1.0 / config.vision_fps
        self._n = max(3, int(round(config.direction_window * config.vision_fps)) + 1)
        c = np.asarray(center, dtype=float)
        self.center = c
        self.geometry = {
            "length": float(robot.length),
            "radius": float(robot.radius),
            "pitch": float(robot.pitch),
            "turns": float(robot.turns),
            "wire_radius": float(robot.filament_radius),
        }
        seed = int(np.random.default_rng([config.seed, trial, 5]).integers(2**31 - 2))
        self.stereo = StereoCamera(
            default_cameras(config.um_per_px, center_um=c * 1e6),
            config.camera_width,
            config.camera_height,
            fps=config.vision_fps,
            seed=seed,
            tracker=dict(self.geometry),
            follow_tilt=True,
        )
        self.status: dict[str, int] = {"ok": 0, "rejected": 0, "gap": 0}

    def capture(
        self,
        t: float,
        true_position: NDArray[np.float64],
        axis: NDArray[np.float64] | None = None,
        phase: float = 0.0,
    ) -> bool:
        """Render and track a pair if one is due at ``t``; True if it gave a position."""
        if t + 1e-9 < self._next:
            return False
        self._next += self._period
        ax = np.array([1.0, 0.0, 0.0]) if axis is None else axis
        m = self.stereo.capture(t, true_position, ax, phase, geometry=self.geometry)
        self.status[m.status] = self.status.get(m.status, 0) + 1
        if not m.ok:
            return False
        self._add(t, m.position.copy())
        return True


def check_view(config: LoopConfig3D, path: Path3D, center: ArrayLike, body_length: float) -> None:
    """The whole robot on ``path`` must stay inside both views (top x–y, side x–z).

    Raises
    ------
    ConfigError
        Naming the path, how far it reaches from the centre and the field of view.
    """
    half = 0.5e-6 * config.um_per_px * np.array([config.camera_width, config.camera_height])
    span = np.max(np.abs(path.points - np.asarray(center, dtype=float)), axis=0)
    span = span + 0.75 * body_length
    for view, (a, b) in (("top", (0, 1)), ("side", (0, 2))):
        if span[a] > half[0] or span[b] > half[1]:
            names = "xyz"
            raise ConfigError(
                f"path {path.name!r}: the robot reaches ±{span[a] * 1e6:.0f} µm in "
                f"{names[a]} and ±{span[b] * 1e6:.0f} µm in {names[b]} from the camera centre, "
                f"but the {view} view shows only ±{half[0] * 1e6:.0f} × ±{half[1] * 1e6:.0f} "
                "µm; raise um_per_px or the frame size (camera_width, camera_height), or "
                "shorten the path"
            )


def _direction(v: NDArray[np.float64] | None) -> NDArray[np.float64] | None:
    """The unit direction of a velocity (None for None or zero)."""
    if v is None:
        return None
    x, y, z = v.tolist()
    n = math.sqrt(x * x + y * y + z * z)
    return None if n == 0.0 else v / n


def _tick_currents(
    gen: RotatingField3D,
    alloc: FieldAllocator3D,
    p: NDArray[np.float64],
    axis: NDArray[np.float64],
    frequency: float,
    cfg: LoopConfig3D,
    n: int,
    chirality: int,
) -> NDArray[np.float64]:
    """The period's currents: the field rotating about ``chirality · axis`` at the robot."""
    B = gen.samples(chirality * axis, frequency, cfg.field_magnitude, n, 1.0 / cfg.field_rate)
    return alloc(p, B)


Drive = Callable[[NDArray[np.float64], NDArray[np.float64], float], NDArray[np.float64]]


def _driver(plant: Any, gen: RotatingField3D, alloc: FieldAllocator3D, cfg: LoopConfig3D) -> Drive:
    """``drive(p, axis, f) → position``: one tick's field, currents and plant step.

    On a :class:`~helixopt.sim.plant3d.Plant3D` the tick is
    :meth:`~helixopt.sim.plant3d.Plant3D.apply_rotating_field` (one compiled call with the
    zero-gradient allocation in the averaged mode); on any other bench it is
    :func:`_tick_currents` then ``apply_currents``.
    """
    from helixopt.sim.plant3d import Plant3D

    spp = int(round(cfg.field_rate / cfg.control_rate))
    dtf = 1.0 / cfg.field_rate
    chi = plant.robot.chirality
    mag = cfg.field_magnitude
    if isinstance(plant, Plant3D) and not cfg.exact_field:
        apply = plant.apply_rotating_field

        def drive(p: NDArray[np.float64], axis: NDArray[np.float64], f: float) -> Any:
            apply(gen, alloc, p, chi * axis, f, mag, spp, dtf)
            return plant.position

        return drive

    def drive_any(p: NDArray[np.float64], axis: NDArray[np.float64], f: float) -> Any:
        cur = _tick_currents(gen, alloc, p, axis, f, cfg, spp, chi)
        return plant.apply_currents(cur, dtf).position

    return drive_any


def _camera(cfg: LoopConfig3D, plant: Any, path: Path3D, trial: int) -> Camera3D:
    """The loop's camera: the noisy true position, or with ``vision`` the two rendered views."""
    if not cfg.vision:
        return Camera3D(cfg, trial)
    if not hasattr(plant, "pose"):
        raise ConfigError(
            "vision=True renders the bench's pose: the plant needs a pose property "
            "(position, axis, phase), as Plant3D has"
        )
    if cfg.camera_center is not None:
        center = np.asarray(cfg.camera_center, dtype=float)
    else:
        center = 0.5 * (path.points.min(axis=0) + path.points.max(axis=0))
    check_view(cfg, path, center, float(plant.robot.length))
    return StereoCamera3D(cfg, plant.robot, center, trial)


def track_path3d(
    plant: Any,
    controller: Any,
    path: Path3D,
    config: LoopConfig3D | None = None,
    *,
    max_time: float | None = None,
    trial: int = 0,
) -> Record3D:
    """Follow ``path`` in closed loop on the 3-D bench.

    Parameters
    ----------
    plant : Plant3D
        The bench (reset to the path's start by this call).
    controller : object
        ``reset()`` and ``command(t, desired, motion) → (axis (3,), frequency Hz)``, ``motion``
        the estimated motion direction or None.
    path : Path3D
        Must lie inside the coil system's workspace.
    config : LoopConfig3D, optional
    max_time : float, optional
        Default ``2 × length / speed + 2`` s.
    trial : int, optional
        The run's noise draw (plant and camera).

    Returns
    -------
    Record3D

    Raises
    ------
    ConfigError
        A path point outside the workspace (named).
    """
    cfg = LoopConfig3D() if config is None else config
    check_in_workspace(path, plant.coils)
    plant.reset(path.start, trial=trial)
    follower = PathFollower3D(
        path,
        cfg.guidance_gain,
        speed=cfg.speed,
        finish_tolerance=cfg.finish_tolerance,
        window=cfg.search_window,
        lookahead=cfg.lookahead,
    )
    controller.reset()
    T = max_time if max_time is not None else 2.0 * path.length / cfg.speed + 2.0
    n_ticks = int(math.ceil(T * cfg.control_rate))
    cam = _camera(cfg, plant, path, trial)
    spp, dtf = int(round(cfg.field_rate / cfg.control_rate)), 1.0 / cfg.field_rate
    drive = _driver(
        plant,
        RotatingField3D(),
        FieldAllocator3D(plant.coils, zero_gradient=cfg.zero_gradient),
        cfg,
    )
    tt, cols, freq = Record3D.buffers(n_ticks)
    finished = False
    i = 0
    position = plant.state.position
    for i in range(n_ticks):
        t = i / cfg.control_rate
        if cfg.vision:
            cam.capture(t, *plant.pose)
        else:
            cam.capture(t, position)
        meas = cam.position
        if meas is None:  # vision: no fix yet; the coils stay off until the first one
            position = plant.apply_currents(np.zeros((spp, plant.coils.n_coils)), dtf).position
            tt[i], cols["pos"][i] = t, position
            continue
        g = follower(meas)
        if g.finished:  # the finish rule: stop driving once the projection reaches the end
            finished = True
            tt[i], cols["pos"][i], cols["meas"][i], cols["des"][i] = (
                t,
                position,
                meas,
                g.direction,
            )
            freq[i] = 0.0
            cols["axis"][i] = g.direction
            break
        motion = _direction(cam.velocity())
        axis, f = controller.command(t, g.direction, motion)
        position = drive(meas, axis, f)
        tt[i] = t
        cols["pos"][i] = position
        cols["meas"][i] = meas
        cols["des"][i] = g.direction
        if motion is not None:
            cols["mot"][i] = motion
        cols["axis"][i] = axis
        freq[i] = f
    n = i + 1
    info: dict[str, Any] = {}
    if isinstance(cam, StereoCamera3D):
        info["camera"] = dict(cam.status)
    return Record3D.from_buffers(
        tt,
        cols,
        freq,
        n,
        finished,
        {
            "path": path.name,
            "controller": getattr(controller, "name", type(controller).__name__),
            **info,
        },
    )


def run_schedule(
    plant: Any,
    schedule: Sequence[tuple[ArrayLike, float, float]],
    config: LoopConfig3D | None = None,
    *,
    between: Callable[[Any, Camera3D, RotatingField3D, FieldAllocator3D], None] | None = None,
    trial: int = 0,
) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """Play a schedule of (propulsion axis, frequency Hz, hold s) open loop; log the frames.

    Parameters
    ----------
    plant : Plant3D
        The bench, from its current state.
    schedule : sequence of (axis, frequency, hold)
        Each set is held for ``hold`` s.
    config : LoopConfig3D, optional
        Rates, field magnitude and camera.
    between : callable, optional
        Called before each set with ``(plant, camera, field, allocator)`` (e.g. to steer the
        robot back to the centre by feedback); its frames are not logged.
    trial : int, optional
        Camera noise draw.

    Returns
    -------
    list of (t (m,), positions (m, 3))
        The camera frames of each set.
    """
    cfg = LoopConfig3D() if config is None else config
    cam = Camera3D(cfg, trial)
    gen = RotatingField3D()
    alloc = FieldAllocator3D(plant.coils, zero_gradient=cfg.zero_gradient)
    drive = _driver(plant, gen, alloc, cfg)
    out = []
    for axis, f, hold in schedule:
        if between is not None:
            between(plant, cam, gen, alloc)
        ax = np.asarray(axis, dtype=float)
        ts, ps = [], []
        t0 = plant.t
        for _ in range(int(round(hold * cfg.control_rate))):
            st = plant.state
            if cam.capture(plant.t, st.position):
                assert cam.position is not None
                ts.append(plant.t - t0)
                ps.append(cam.position)
            p = cam.position if cam.position is not None else st.position
            drive(p, ax, f)
        out.append((np.asarray(ts), np.asarray(ps)))
    return out


def run_directions(
    plant: Any,
    controller: Any,
    directions: Callable[[float], ArrayLike],
    duration: float,
    config: LoopConfig3D | None = None,
    *,
    trial: int = 0,
) -> Record3D:
    """Steer by a schedule of desired motion directions (no path), e.g. for VRFT experiments.

    Parameters
    ----------
    plant : Plant3D
        The bench, from its current state (not reset).
    controller : object
        See :func:`track_path3d`.
    directions : callable
        ``t (s) → desired direction (3,)``.
    duration : float
        s.
    config : LoopConfig3D, optional
    trial : int, optional
        Camera noise draw.

    Returns
    -------
    Record3D
    """
    cfg = LoopConfig3D() if config is None else config
    n_ticks = int(math.ceil(positive(duration, "duration") * cfg.control_rate))
    cam = Camera3D(cfg, trial)
    alloc = FieldAllocator3D(plant.coils, zero_gradient=cfg.zero_gradient)
    drive = _driver(plant, RotatingField3D(), alloc, cfg)
    controller.reset()
    _, cols, freq = Record3D.buffers(n_ticks)
    tt = np.arange(n_ticks) / cfg.control_rate
    position = plant.state.position
    for i in range(n_ticks):
        t = float(tt[i])
        cam.capture(t, position)
        meas = cam.position
        assert meas is not None
        d = np.asarray(directions(t), dtype=float)
        d = d / np.linalg.norm(d)
        motion = _direction(cam.velocity())
        axis, f = controller.command(t, d, motion)
        position = drive(meas, axis, f)
        cols["pos"][i], cols["meas"][i], cols["des"][i] = position, meas, d
        if motion is not None:
            cols["mot"][i] = motion
        cols["axis"][i] = axis
        freq[i] = f
    return Record3D.from_buffers(
        tt,
        cols,
        freq,
        n_ticks,
        False,
        {"controller": getattr(controller, "name", type(controller).__name__)},
    )
