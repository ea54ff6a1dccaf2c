"""Two simulated microscopes of a 3-D bench: a top view (x–y) and a side view (x–z).

:class:`ViewRenderer` draws one view of a helical microrobot at a 3-D position ``(x, y, z)``
with a 3-D axis direction: the helix's centre line in the body frame
(:func:`helixopt.vision.helix.helix_body_points`) is turned so that its axis is the given
direction, projected orthographically onto the view's image plane (its axes, scale and offset
from a :class:`~helixopt.vision.camera_calibration.ViewCalibration`) and drawn as the 2-D
renderer draws it (an anti-aliased polyline as wide as the wire). Everything else is the 2-D
:class:`~helixopt.sim.microscope.MicroscopeRenderer`, held by composition: its uneven
illumination, sensor noise and impurities give the frame, and the robot's blurred silhouette
takes ``light · silhouette`` off it (the 2-D renderer's ``light · (1 − silhouette) + noise``,
the noise kept unattenuated on the robot as there). An axis tilted towards a view is
foreshortened in it; an axis along the line of sight shows the helix end-on.

:class:`StereoMicroscope` holds the two views; :class:`StereoCamera` renders and tracks
a triggered pair per call (the 3-D loop's camera with vision on); :func:`synthetic_stereo`
renders a 3-D trajectory (a callable ``t ↦ (x, y, z)``) in both views on their own clocks,
with the truth; :func:`helix_trajectory` and :func:`line_trajectory` are two such
trajectories.

Coordinates: world positions in m, ``z`` up (against gravity).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from helixopt.core.checks import finite, positive, positive_int
from helixopt.core.exceptions import ConfigError
from helixopt.sim.microscope import MicroscopeRenderer
from helixopt.vision.blur import blur_reach, gaussian_blur_u8
from helixopt.vision.camera_calibration import StereoCalibration, ViewCalibration
from helixopt.vision.helix import DEFAULT_GEOMETRY, helix_axial_points
from helixopt.vision.helix import helix_geometry as _helix_geometry
from helixopt.vision.stereo_tracker import StereoMeasurement, StereoTracker

__all__ = [
    "StereoCamera",
    "StereoMicroscope",
    "StereoVideo",
    "ViewRenderer",
    "default_cameras",
    "helix_trajectory",
    "line_trajectory",
    "synthetic_stereo",
]

_INV255 = 1.0 / 255.0
#: Pixels added around the drawn silhouette (anti-aliasing and rounding), as the 2-D renderer.
_EXTENT_SLACK_PX = 3
#: Below this |cos| between the axis and ``z`` the lateral direction is ``z × axis``; above
#: it (an axis nearly vertical) it is ``axis × x`` (the body frame stays right-handed).
_VERTICAL = 0.999
#: Time step of the central difference that gives a trajectory's direction of motion, s.
_DIFF_STEP_S = 1e-4


def default_cameras(
    um_per_px: float = 1.0, *, center_um: ArrayLike = (0.0, 0.0, 0.0)
) -> StereoCalibration:
    """A top view (``u = +x``, ``v = -y``) and a side view (``u = +x``, ``v = -z``) on one clock.

    Parameters
    ----------
    um_per_px : float
        Scale of both views, µm per pixel (default 1.0, the 2-D loop's camera).
    center_um : array_like
        World point (µm) at the centre of both images, ``(x, y, z)``.

    Returns
    -------
    StereoCalibration
        Both views, ``t0_s = 0``, no frame rate (the caller's).
    """
    c = np.asarray(center_um, dtype=float)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise ConfigError(f"center_um must be three finite numbers (µm), got {center_um!r}")
    top = ViewCalibration("top", um_per_px, "+x", "-y", (float(c[0]), float(c[1])))
    side = ViewCalibration("side", um_per_px, "+x", "-z", (float(c[0]), float(c[2])))
    return StereoCalibration(top, side)


def body_frame(axis: ArrayLike) -> tuple[NDArray[np.float64], ...]:
    """Unit axis ``a``, lateral ``e1`` (horizontal, to the robot's left) and ``e2 = a × e1``.

    For a level axis at heading ``h`` this is the 2-D renderer's body frame: ``e1 = (−sin h,
    cos h, 0)`` and ``e2 = +z`` (the depth towards the top camera). For an axis within 2.6°
    of vertical, ``e1`` is ``a × x`` normalised instead.

    Parameters
    ----------
    axis : array_like
        The robot's axis direction, a finite non-zero 3-vector (any length).

    Returns
    -------
    tuple of ndarray
        ``a``, ``e1``, ``e2``: an orthonormal right-handed frame, each of shape (3,).

    Raises
    ------
    ConfigError
        If ``axis`` is not a finite non-zero 3-vector.
    """
    try:
        ax, ay, az = (float(c) for c in np.asarray(axis, dtype=float).reshape(3))
    except (TypeError, ValueError):
        raise ConfigError(f"axis must be a finite non-zero 3-vector, got {axis!r}") from None
    n = math.sqrt(ax * ax + ay * ay + az * az)
    if not (math.isfinite(n) and n > 0):
        raise ConfigError(f"axis must be a finite non-zero 3-vector, got {axis!r}")
    ax, ay, az = ax / n, ay / n, az / n
    if abs(az) < _VERTICAL:
        h = math.hypot(ax, ay)
        e1 = (-ay / h, ax / h, 0.0)  # z × a, normalised
    else:
        h = math.hypot(ay, az)
        e1 = (0.0, az / h, -ay / h)  # a × x, normalised
    e2 = (ay * e1[2] - az * e1[1], az * e1[0] - ax * e1[2], ax * e1[1] - ay * e1[0])
    return np.array([ax, ay, az]), np.array(e1), np.array(e2)


class ViewRenderer:
    """One microscope view of a robot in 3-D: a 2-D renderer plus a projected helix.

    Parameters
    ----------
    calibration : ViewCalibration
        The view's scale, axes and offset.
    width, height : int
        Frame size, px.
    **renderer_kwargs
        Passed to :class:`~helixopt.sim.microscope.MicroscopeRenderer` (``seed``, ``noise``,
        ``illumination``, ``blur``, ``brightness``, ``contrast``, ``impurity_contrast``).
    """

    def __init__(
        self,
        calibration: ViewCalibration,
        width: int = 320,
        height: int = 240,
        **renderer_kwargs: Any,
    ) -> None:
        if not isinstance(calibration, ViewCalibration):
            raise ConfigError(
                f"calibration must be a ViewCalibration, got {type(calibration).__name__}"
            )
        self.calibration = calibration
        self.base = MicroscopeRenderer(width, height, calibration.um_per_px, **renderer_kwargs)
        self.width, self.height = self.base.width, self.base.height
        self._light = self.base.background  # the noiseless illumination (fixed)
        self._mask = np.zeros((self.height, self.width), np.uint8)
        self._dark = np.empty((self.height, self.width), np.uint8)
        self._dirty: tuple[int, int, int, int] | None = None
        self._geometry_key: tuple | None = None
        self._geometry: dict = {}
        self._axial: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self._buf: dict[str, Any] = {}
        # world (m) -> pixel · 16: the rows of the view's axes, signed and scaled
        (iu, iv), (su, sv) = calibration.axes, calibration.signs
        cu, cv_ = calibration.center(self.width, self.height)
        k = 16.0 / calibration.m_per_px
        self._proj = np.zeros((2, 3))
        self._proj[0, iu], self._proj[1, iv] = su * k, sv * k
        self._offset = np.array(
            [8.0 * (self.width - 1) - su * k * cu, 8.0 * (self.height - 1) - sv * k * cv_]
        )

    def _set_geometry(self, key: tuple) -> None:
        if key != self._geometry_key:
            self._geometry = _helix_geometry(*key)
            self._axial = helix_axial_points(self._geometry)
            self._geometry_key = key

    def project(self, points: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """World points ``(…, 3)`` (m) → pixel coordinates ``(u, v)`` (columns, rows)."""
        a, b = self.calibration.world_to_plane(points, self.width, self.height)
        s = self.calibration.m_per_px
        return 0.5 * (self.width - 1) + a / s, 0.5 * (self.height - 1) - b / s

    def render(
        self,
        position: ArrayLike,
        axis: ArrayLike,
        phase: float,
        *,
        geometry: dict | None = None,
        com_offset: float = 0.0,
        impurities: ArrayLike | None = None,
        robot: bool = True,
        out: NDArray[np.uint8] | None = None,
    ) -> NDArray[np.uint8]:
        """Render one frame of this view.

        Parameters
        ----------
        position : array_like
            The robot's centre of mass ``(x, y, z)``, m.
        axis : array_like
            Direction of the robot's axis (head), a non-zero 3-vector.
        phase : float
            Rotation phase of the body about its axis, rad.
        geometry : dict, optional
            ``length, radius, pitch, turns, wire_radius`` (m; default the paper's TS).
        com_offset : float
            Centre of mass relative to the helix's centre along the axis, m (+ to the head).
        impurities : array_like, optional
            ``(m, 4)`` rows ``x, y, z, radius`` (m) or ``(m, 5)`` with an absorption in (0, 1]:
            spheres, drawn as discs in both views.
        robot : bool
            If False, draw the impurities only.
        out : ndarray of uint8, optional
            Write the frame into this ``(height, width)`` array.

        Returns
        -------
        ndarray of uint8, shape (height, width)
            The grayscale frame.
        """
        imp2d = None
        if impurities is not None:
            arr = np.asarray(impurities, dtype=float)
            if arr.size:
                if arr.ndim != 2 or arr.shape[1] not in (4, 5):
                    raise ConfigError(
                        f"impurities must have shape (m, 4) or (m, 5), got {arr.shape}"
                    )
                a, b = self.calibration.world_to_plane(arr[:, :3], self.width, self.height)
                imp2d = np.column_stack([a, b, arr[:, 3:]])
        frame = self.base.render(0.0, 0.0, 0.0, 0.0, impurities=imp2d, robot=False, out=out)
        if self._dirty is not None:
            u0, v0, u1, v1 = self._dirty
            self._mask[v0:v1, u0:u1] = 0
            self._dirty = None
        if robot:
            self._draw(frame, position, axis, finite(phase, "phase"), geometry, com_offset)
        return frame

    def _buffers(self, n: int) -> dict[str, NDArray[Any]]:
        """Reused arrays of the drawing for ``n`` centre-line points."""
        buf = self._buf
        if buf.get("n") != n:
            buf.clear()
            buf.update(
                n=n,
                body=np.empty((3, n)),
                tmp=np.empty(n),
                uv=np.empty((2, n)),
                uvt=np.empty((n, 2)),
                ipts=np.empty((n, 2), np.int32),
                frame3=np.empty((3, 3)),
            )
        return buf

    def _draw(
        self,
        frame: NDArray[np.uint8],
        position: ArrayLike,
        axis: ArrayLike,
        phase: float,
        geometry: dict | None,
        com_offset: float,
    ) -> None:
        """Draw the projected helix into the mask, blur it and take its light off ``frame``."""
        g = DEFAULT_GEOMETRY if geometry is None else geometry
        self._set_geometry(
            (g["length"], g["radius"], g["pitch"], g["turns"], g.get("wire_radius", 4e-6))
        )
        p = np.asarray(position, dtype=float).reshape(3)
        px, py, pz = p.tolist()
        if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)):
            raise ConfigError(f"position must be three finite numbers (m), got {position!r}")
        a, e1, e2 = body_frame(axis)
        # the body points (helix_body_points, into reused buffers: the same arithmetic)
        assert self._axial is not None
        s_ax, ang = self._axial
        n = s_ax.shape[0]
        buf = self._buffers(n)
        body, tmp, uv, ipts = buf["body"], buf["tmp"], buf["uv"], buf["ipts"]
        R = self._geometry["radius"]
        np.subtract(s_ax, finite(com_offset, "com_offset"), out=body[0])
        np.add(ang, phase, out=tmp)
        np.cos(tmp, out=body[1])
        body[1] *= R
        np.sin(tmp, out=body[2])
        body[2] *= R
        # pixel = P (p + s a + lat e1 + dep e2) + offset: one (2 × 3) · (3 × n) product, in
        # units of 1/16 px (cv2's fixed-point shift)
        frame3 = buf["frame3"]
        frame3[:, 0], frame3[:, 1], frame3[:, 2] = a, e1, e2
        np.matmul(self._proj @ frame3, body, out=uv)
        uv += (self._proj @ p + self._offset)[:, None]
        lim = 16 * 4 * max(self.width, self.height)
        if max(-float(uv.min()), float(uv.max())) > lim:
            return  # far outside the view: nothing to draw (cv2 works on int32 · 16)
        np.copyto(ipts, np.rint(uv.T, out=buf["uvt"]), casting="unsafe")
        px = self.calibration.m_per_px
        thick = max(1, int(round(2.0 * self._geometry["wire_radius"] / px)))
        level = int(round(255 * self.base.contrast))
        cv2.polylines(self._mask, [ipts], False, level, thick, cv2.LINE_AA, 4)
        grow = thick // 2 + _EXTENT_SLACK_PX + (blur_reach(self.base.blur) if self.base.blur else 0)
        bu, bv, bw, bh = cv2.boundingRect(ipts)
        u0, v0 = max((bu >> 4) - grow, 0), max((bv >> 4) - grow, 0)
        u1 = min(((bu + bw - 1) >> 4) + grow + 1, self.width)
        v1 = min(((bv + bh - 1) >> 4) + grow + 1, self.height)
        if u0 >= u1 or v0 >= v1:
            return
        self._dirty = (u0, v0, u1, v1)
        win = np.s_[v0:v1, u0:u1]
        mask, dark = self._mask[win], self._dark[win]
        if self.base.blur > 0:
            gaussian_blur_u8(mask, self.base.blur, dst=dark)
        else:
            np.copyto(dark, mask)
        cv2.multiply(self._light[win], dark, dst=dark, scale=_INV255)
        cv2.subtract(frame[win], dark, dst=frame[win])


class StereoMicroscope:
    """The top and side microscopes of a 3-D bench.

    Parameters
    ----------
    cameras : StereoCalibration, optional
        Both views' calibration (default :func:`default_cameras`: 1 µm/px, ``x`` shared).
    width, height : int
        Frame size of both views, px (default 320 × 240, the 2-D loop's camera).
    seed : int
        Seed of the top view's sensor noise; the side view uses ``seed + 1``.
    **renderer_kwargs
        Passed to both views' :class:`~helixopt.sim.microscope.MicroscopeRenderer`.
    """

    def __init__(
        self,
        cameras: StereoCalibration | None = None,
        width: int = 320,
        height: int = 240,
        *,
        seed: int = 0,
        **renderer_kwargs: Any,
    ) -> None:
        self.cameras = default_cameras() if cameras is None else cameras
        if not isinstance(self.cameras, StereoCalibration):
            raise ConfigError(
                f"cameras must be a StereoCalibration, got {type(self.cameras).__name__}"
            )
        self.top = ViewRenderer(self.cameras.top, width, height, seed=seed, **renderer_kwargs)
        self.side = ViewRenderer(self.cameras.side, width, height, seed=seed + 1, **renderer_kwargs)

    def render(
        self, position: ArrayLike, axis: ArrayLike, phase: float, **kwargs: Any
    ) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
        """Render both views of one pose (same time); see :meth:`ViewRenderer.render`.

        Returns
        -------
        tuple of ndarray
            The top and the side frame.
        """
        return (
            self.top.render(position, axis, phase, **kwargs),
            self.side.render(position, axis, phase, **kwargs),
        )


class StereoCamera:
    """A simulated triggered pair of cameras: render both views of a pose and track them.

    The 3-D loop's camera with vision on: each :meth:`capture` renders the top and the side
    view (:class:`StereoMicroscope`) into two reused buffers and fuses them with a
    :class:`~helixopt.vision.stereo_tracker.StereoTracker`.

    Parameters
    ----------
    cameras : StereoCalibration, optional
        Both views (default :func:`default_cameras`).
    width, height : int
        Frame size, px.
    fps : float
        Frame rate of the pair, 1/s.
    seed : int
        Seed of the sensor noise (the side view's is ``seed + 1``).
    tracker : dict, optional
        :class:`~helixopt.vision.tracker.RobotTracker` options for both views (geometry,
        ``smoothing``, ...).
    follow_tilt : bool
        Scale each view's expected silhouette to the robot's estimated tilt out of its image
        plane (:class:`~helixopt.vision.stereo_tracker.StereoTracker`; the 3-D loop's camera
        turns it on; off, the result is the offline fusion's of the same frames).
    **renderer_kwargs
        Passed to both views' renderers.
    """

    def __init__(
        self,
        cameras: StereoCalibration | None = None,
        width: int = 320,
        height: int = 240,
        *,
        fps: float = 30.0,
        seed: int = 0,
        tracker: dict[str, Any] | None = None,
        follow_tilt: bool = False,
        **renderer_kwargs: Any,
    ) -> None:
        self.microscope = StereoMicroscope(cameras, width, height, seed=seed, **renderer_kwargs)
        self.tracker = StereoTracker(
            self.microscope.cameras, fps=fps, follow_tilt=follow_tilt, **(tracker or {})
        )
        h, w = self.microscope.top.height, self.microscope.top.width
        self._frames = (np.empty((h, w), np.uint8), np.empty((h, w), np.uint8))

    def capture(
        self, t: float, position: ArrayLike, axis: ArrayLike, phase: float, **kwargs: Any
    ) -> StereoMeasurement:
        """Render and track one pair at time ``t``.

        Parameters
        ----------
        t : float
            Time of the pair, s.
        position, axis, phase
            The robot's pose, see :meth:`ViewRenderer.render`.
        **kwargs
            Further :meth:`ViewRenderer.render` options (``geometry``, ``impurities``, ...).

        Returns
        -------
        StereoMeasurement
            The fused position (NaN unless ``ok``), its status and the disagreement.
        """
        top, side = self._frames
        self.microscope.top.render(position, axis, phase, out=top, **kwargs)
        self.microscope.side.render(position, axis, phase, out=side, **kwargs)
        return self.tracker.update(top, side, t)


@dataclass(frozen=True)
class StereoVideo:
    """Frames of both views of a 3-D trajectory, each on its own clock, with the truth.

    Attributes
    ----------
    top, side : ndarray of uint8, shape (n, H, W)
        The frames.
    t_top, t_side : ndarray, shape (n,)
        Frame times on the common clock, s.
    truth_top, truth_side : ndarray, shape (n, 3)
        True centre-of-mass positions at those times, m.
    fps : float
        Frame rate used where a view's calibration states none, 1/s.
    """

    top: NDArray[np.uint8]
    side: NDArray[np.uint8]
    t_top: NDArray[np.float64]
    t_side: NDArray[np.float64]
    truth_top: NDArray[np.float64]
    truth_side: NDArray[np.float64]
    fps: float


Trajectory = Callable[[NDArray[np.float64]], NDArray[np.float64]]


def _positions(path: Trajectory, t: NDArray[np.float64], name: str = "path") -> NDArray[np.float64]:
    p = np.asarray(path(t), dtype=float)
    if p.shape != (len(t), 3) or not np.all(np.isfinite(p)):
        raise ConfigError(f"{name}(t) must return finite (n, 3) values, got shape {p.shape}")
    return p


def _axes(path: Trajectory, t: NDArray[np.float64]) -> NDArray[np.float64]:
    """Direction of motion (central difference); +x where the robot stands still."""
    d = _positions(path, t + _DIFF_STEP_S) - _positions(path, t - _DIFF_STEP_S)
    n = np.linalg.norm(d, axis=1)
    out = np.tile([1.0, 0.0, 0.0], (len(t), 1))
    moving = n > 0
    out[moving] = d[moving] / n[moving, None]
    return out


def synthetic_stereo(
    path: Trajectory,
    n_frames: int,
    *,
    microscope: StereoMicroscope | None = None,
    fps: float = 30.0,
    rotation_frequency: float = 4.24,
    phase0: float = 0.0,
    axis: Trajectory | None = None,
    **render_kwargs: Any,
) -> StereoVideo:
    """Render a 3-D trajectory in both views, each at its own frame times.

    Parameters
    ----------
    path : callable
        ``t (n,) ↦ positions (n, 3)`` in m; the robot's axis follows its direction of motion.
    n_frames : int
        Frames per view.
    microscope : StereoMicroscope, optional
        The cameras (default ``StereoMicroscope()``).
    fps : float
        Frame rate of a view whose calibration states none, 1/s (the loop's camera: 30).
    rotation_frequency : float
        Body rotation frequency, Hz.
    phase0 : float
        Rotation phase at t = 0, rad.
    axis : callable, optional
        ``t (n,) ↦ (n, 3)`` directions of the robot's axis (default: its direction of
        motion). A robot that swims level while it sinks keeps a level axis.
    **render_kwargs
        Passed to :meth:`ViewRenderer.render` (``geometry``, ``com_offset``, ``impurities``).

    Returns
    -------
    StereoVideo
        Frames, times and truth of both views.
    """
    n = positive_int(n_frames, "n_frames")
    fps = positive(fps, "fps")
    mic = StereoMicroscope() if microscope is None else microscope
    out: dict[str, Any] = {}
    for name, view in (("top", mic.top), ("side", mic.side)):
        t = view.calibration.frame_times(n, fps)
        pos = _positions(path, t)
        ax = _axes(path, t) if axis is None else _positions(axis, t, "axis")
        ph = phase0 + 2.0 * math.pi * rotation_frequency * t
        frames = np.empty((n, view.height, view.width), np.uint8)
        for k in range(n):
            view.render(pos[k], ax[k], float(ph[k]), out=frames[k], **render_kwargs)
        out[name], out[f"t_{name}"], out[f"truth_{name}"] = frames, t, pos
    return StereoVideo(fps=fps, **out)


def helix_trajectory(
    radius: float = 50e-6,
    pitch: float = 100e-6,
    speed: float = 38.5e-6,
    *,
    start: ArrayLike = (0.0, 0.0, 0.0),
    climb: bool = True,
    about: str = "z",
) -> Trajectory:
    """A helix about a world axis, starting at ``start``, at constant speed.

    Parameters
    ----------
    radius, pitch : float
        Helix radius and rise per turn, m.
    speed : float
        Speed along the curve, m/s.
    start : array_like
        Position at t = 0, m.
    climb : bool
        Advance along ``+about`` (True) or ``-about``.
    about : {"z", "x", "y"}
        The helix's axis. About ``z`` (vertical) the robot's axis turns through every
        horizontal direction, so the side view sees it end-on twice a turn; about ``x`` (the
        views' shared axis) neither view does when the pitch is large enough.

    Returns
    -------
    callable
        ``t ↦ (n, 3)`` positions, m.
    """
    r, lam, v = positive(radius, "radius"), positive(pitch, "pitch"), positive(speed, "speed")
    p0 = np.asarray(start, dtype=float).reshape(3)
    order = {"z": (0, 1, 2), "x": (2, 0, 1), "y": (1, 2, 0)}.get(about)
    if order is None:
        raise ConfigError(f"about must be 'x', 'y' or 'z', got {about!r}")
    arc = math.hypot(2 * math.pi * r, lam)  # curve length per turn
    w = 2 * math.pi * v / arc
    rise = (lam * v / arc) * (1.0 if climb else -1.0)

    def f(t: NDArray[np.float64]) -> NDArray[np.float64]:
        t = np.asarray(t, dtype=float)
        th = w * t
        local = np.column_stack([r * np.sin(th), r * (1 - np.cos(th)), rise * t])
        return p0 + local[:, order]

    return f


def line_trajectory(velocity: ArrayLike, *, start: ArrayLike = (0.0, 0.0, 0.0)) -> Trajectory:
    """A straight line at constant velocity from ``start``: e.g. a robot sinking as it swims.

    Parameters
    ----------
    velocity : array_like
        ``(vx, vy, vz)``, m/s.
    start : array_like
        Position at t = 0, m.

    Returns
    -------
    callable
        ``t ↦ (n, 3)`` positions, m.
    """
    vel = np.asarray(velocity, dtype=float).reshape(3)
    p0 = np.asarray(start, dtype=float).reshape(3)
    if not (np.all(np.isfinite(vel)) and np.all(np.isfinite(p0))):
        raise ConfigError("velocity and start must be finite 3-vectors")

    def f(t: NDArray[np.float64]) -> NDArray[np.float64]:
        return p0 + np.asarray(t, dtype=float)[:, None] * vel

    return f
