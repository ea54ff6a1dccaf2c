"""Microscope frames and OpenCV tracking of a helical microrobot (paper §V, DESIGN.md §6).

The paper's camera runs at 30 frames/s and the robot's barycentre is extracted with the standard
OpenCV library. This module provides both sides of that step:

* :class:`MicroscopeRenderer` draws grayscale frames as a bright-field microscope sees them: the
  dark silhouette of a helix of length ``L``, radius ``R``, pitch ``λ`` and ``N`` turns, projected
  onto the image plane at its current rotation phase (so the outline, and with it the barycentre,
  changes as the robot spins), uneven illumination, blur, sensor noise, moving impurities and
  impurities stuck to the robot (Fig. 10).
* :class:`RobotTracker` finds the robot in each frame: illumination flattening, threshold (Otsu
  or adaptive), contours, the robot candidate by size and shape (area, elongation, solidity) and
  by distance to the predicted position (gating against impurities), a sub-pixel barycentre from
  grey-level moments, the axis from the principal axes of those moments with the head/tail sign
  resolved by the direction of motion, a constant-velocity prediction while the robot is lost,
  a confidence per frame and an optional Kalman smoother that attenuates the false displacement
  the rotation phase causes (Fig. 12).
* :func:`track_video` runs the tracker over any video OpenCV can read and writes the trajectory
  (CSV and/or NPZ, units in the column names) for SVR and VRFT training; :func:`write_video`
  writes frames to a file (MJPG in ``.avi``, which works with ``opencv-python-headless``).

Coordinates: world positions in m with ``x`` to the right and ``y`` up (the dish frame), angles
in rad counter-clockwise from ``+x``. Image rows grow downwards; pixel ``(u, v)`` has its centre
at integer coordinates, and ``center`` is the world point at the image centre
``((W - 1) / 2, (H - 1) / 2)``.
"""

from __future__ import annotations

import csv
import math
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from helixopt.core.exceptions import ConfigError, HelixoptError

__all__ = [
    "VisionError",
    "MicroscopeRenderer",
    "RobotTracker",
    "Measurement",
    "SyntheticVideo",
    "synthetic_video",
    "track_video",
    "write_video",
    "read_track",
    "STATUSES",
    "TRACK_COLUMNS",
]

#: Every status a :class:`Measurement` can carry.
STATUSES: tuple[str, ...] = ("ok", "predicted", "lost", "occluded", "edge", "empty")

#: Column names of a written trajectory (units in the names; status is a string).
TRACK_COLUMNS: tuple[str, ...] = (
    "frame",
    "t_s",
    "x_um",
    "y_um",
    "heading_rad",
    "heading_resolved",
    "confidence",
    "status",
)

# TS robot of the paper (§V-A): L = 75 µm, R = 15.75 µm, pitch 30 µm, 2.5 turns.
_DEFAULT_GEOMETRY = {
    "length": 75e-6,
    "radius": 15.75e-6,
    "pitch": 30e-6,
    "turns": 2.5,
    "wire_radius": 4e-6,
}


class VisionError(HelixoptError, ValueError):
    """A frame or video cannot be used: unreadable, corrupt, or of an unsupported format.

    The message names the file or argument at fault and what to try instead.
    """


# --------------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------------


def _positive(name: str, value: Any, *, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        bound = "≥ 0" if allow_zero else "> 0"
        raise ConfigError(f"{name} must be finite and {bound}, got {value!r}")
    return v


def _fraction(name: str, value: Any) -> float:
    v = _positive(name, value, allow_zero=True)
    if v > 1:
        raise ConfigError(f"{name} must lie in [0, 1], got {value!r}")
    return v


def _finite(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ConfigError(f"{name} must be finite, got {value!r}")
    return v


def _point(name: str, value: Any) -> tuple[float, float]:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a pair (x, y) in m, got {value!r}") from None
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} must be a finite pair (x, y) in m, got {value!r}")
    return float(arr[0]), float(arr[1])


def _geometry(length: Any, radius: Any, pitch: Any, turns: Any, wire_radius: Any) -> dict:
    g = {
        "length": _positive("length", length),
        "radius": _positive("radius", radius),
        "pitch": _positive("pitch", pitch),
        "turns": _positive("turns", turns),
        "wire_radius": _positive("wire_radius", wire_radius),
    }
    span = g["pitch"] * g["turns"]
    if abs(span - g["length"]) > 0.02 * g["length"]:
        raise ConfigError(
            f"length ({g['length'] * 1e6:.2f} µm) must equal pitch × turns "
            f"({g['pitch'] * 1e6:.2f} µm × {g['turns']:g} = {span * 1e6:.2f} µm) within 2 %; "
            "pass a consistent helix (the helix spans its whole length)"
        )
    return g


def _helix_body_points(
    geometry: dict, phase: float, n_per_turn: int = 48
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Centre line of the helix wire in the body frame (m): axial s, lateral l, depth z."""
    L, R, lam = geometry["length"], geometry["radius"], geometry["pitch"]
    n = max(16, int(math.ceil(geometry["turns"] * n_per_turn)) + 1)
    s = np.linspace(-0.5 * L, 0.5 * L, n)
    ang = 2.0 * math.pi * s / lam + phase
    return s, R * np.cos(ang), R * np.sin(ang)


# --------------------------------------------------------------------------------------------
# renderer
# --------------------------------------------------------------------------------------------


def _blur_drawn(mask: NDArray[np.uint8], sigma: float) -> NDArray[np.uint8]:
    """Gaussian blur of a mask that is zero except where something was drawn.

    Only the bounding box of the drawn pixels, grown by the kernel radius, is filtered: outside
    it the full-frame blur is zero anyway, and inside it the result is the same to the bit
    (the margin holds zeros, so the border rule does not matter). A robot fills a few percent
    of a 640×480 frame, so this is several times cheaper than blurring the frame.
    """
    import cv2

    box = cv2.boundingRect(mask)
    if box[2] == 0 or box[3] == 0:
        return mask
    r = int(math.ceil(4.0 * sigma)) + 2
    x0, y0 = max(box[0] - r, 0), max(box[1] - r, 0)
    x1 = min(box[0] + box[2] + r, mask.shape[1])
    y1 = min(box[1] + box[3] + r, mask.shape[0])
    if (x1 - x0) * (y1 - y0) > 0.5 * mask.size:
        return cv2.GaussianBlur(mask, (0, 0), sigma)
    out = np.zeros_like(mask)
    out[y0:y1, x0:x1] = cv2.GaussianBlur(np.ascontiguousarray(mask[y0:y1, x0:x1]), (0, 0), sigma)
    return out


class MicroscopeRenderer:
    """Bright-field microscope frames of a helical microrobot among impurities.

    Parameters
    ----------
    width, height : int
        Frame size in pixels (default 640 × 480).
    um_per_px : float
        Image scale in µm per pixel (the paper's 65–75 µm scale bars imply ≈ 0.3–1 µm/px).
    seed : int
        Seed of the sensor-noise generator.
    noise : float
        Standard deviation of the additive Gaussian sensor noise, in grey levels (0 = none).
    illumination : float
        Relative peak-to-peak unevenness of the illumination in [0, 1): an off-centre hot spot
        with vignetting towards the corners (0 = flat).
    blur : float
        Standard deviation of the optical (Gaussian) blur, in pixels (0 = none).
    brightness : float
        Grey level of the background at the hot spot, in (0, 255].
    contrast : float
        Fraction of the light the robot absorbs, in (0, 1].
    impurity_contrast : float
        Default fraction of the light an impurity absorbs, in (0, 1].
    fresh_noise : bool
        If True, draw new noise for every pixel of every frame (slow: ≈ 1 ms per 640 × 480
        frame). If False (default), crop a random window of a pre-drawn bank of four noise
        fields, which is ten times faster and has the same per-pixel statistics.

    Notes
    -----
    The helix is the centre line ``s ↦ (s, R cos(2πs/λ + φ), R sin(2πs/λ + φ))`` in the body
    frame, ``s ∈ [-L/2, L/2]``, tilted by the wobble cone, rotated to the heading and projected
    orthographically onto the image plane; the wire is drawn as an anti-aliased polyline of
    width ``2 · wire_radius``. Overlapping parts of the wire form one opaque silhouette.
    """

    def __init__(
        self,
        width: int = 640,
        height: int = 480,
        um_per_px: float = 0.5,
        *,
        seed: int = 0,
        noise: float = 3.0,
        illumination: float = 0.25,
        blur: float = 1.0,
        brightness: float = 200.0,
        contrast: float = 0.75,
        impurity_contrast: float = 0.55,
        fresh_noise: bool = False,
    ) -> None:
        if isinstance(width, bool) or not isinstance(width, int | np.integer) or width < 16:
            raise ConfigError(f"width must be an integer ≥ 16 pixels, got {width!r}")
        if isinstance(height, bool) or not isinstance(height, int | np.integer) or height < 16:
            raise ConfigError(f"height must be an integer ≥ 16 pixels, got {height!r}")
        self.width = int(width)
        self.height = int(height)
        self.um_per_px = _positive("um_per_px", um_per_px)
        self.noise = _positive("noise", noise, allow_zero=True)
        self.illumination = _fraction("illumination", illumination)
        if self.illumination >= 1:
            raise ConfigError("illumination must be < 1 (1 would make parts of the frame black)")
        self.blur = _positive("blur", blur, allow_zero=True)
        self.brightness = _positive("brightness", brightness)
        if self.brightness > 255:
            raise ConfigError(f"brightness must be ≤ 255 grey levels, got {brightness!r}")
        self.contrast = _fraction("contrast", contrast)
        self.impurity_contrast = _fraction("impurity_contrast", impurity_contrast)
        self.fresh_noise = bool(fresh_noise)
        self.seed = int(seed)
        self._rng = np.random.default_rng(self.seed)
        self._background = self._make_background()
        self._mask = np.zeros((self.height, self.width), np.uint8)
        self._noise_pos: NDArray[np.uint8] | None = None
        self._noise_neg: NDArray[np.uint8] | None = None
        if self.noise > 0 and not self.fresh_noise:
            pad = 32
            bank = self._rng.normal(0.0, self.noise, (4, self.height + pad, self.width + pad))
            bank = np.rint(bank)
            self._noise_pos = np.clip(bank, 0, 255).astype(np.uint8)
            self._noise_neg = np.clip(-bank, 0, 255).astype(np.uint8)

    @property
    def background(self) -> NDArray[np.uint8]:
        """The noiseless illumination field (grey levels), a read-only copy."""
        out = self._background.copy()
        out.flags.writeable = False
        return out

    def _make_background(self) -> NDArray[np.uint8]:
        h, w = self.height, self.width
        v, u = np.mgrid[0:h, 0:w].astype(np.float64)
        # off-centre hot spot (35 %, 40 % of the frame) with quadratic fall-off to the far corner
        cu, cv_ = 0.35 * (w - 1), 0.40 * (h - 1)
        r2 = (u - cu) ** 2 + (v - cv_) ** 2
        r2 /= r2.max()
        bg = self.brightness * (1.0 - self.illumination * r2)
        return np.clip(np.rint(bg), 0, 255).astype(np.uint8)

    def world_to_pixel(
        self, x: ArrayLike, y: ArrayLike, center: tuple[float, float] = (0.0, 0.0)
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Map world positions (m) to pixel coordinates ``(u, v)`` (columns, rows).

        Parameters
        ----------
        x, y : array_like
            World positions in m.
        center : tuple of float
            World point (m) at the image centre.

        Returns
        -------
        tuple of ndarray
            Column ``u`` and row ``v`` coordinates in pixels.
        """
        s = self.um_per_px * 1e-6
        u = 0.5 * (self.width - 1) + (np.asarray(x, float) - center[0]) / s
        v = 0.5 * (self.height - 1) - (np.asarray(y, float) - center[1]) / s
        return u, v

    def render(
        self,
        x: float,
        y: float,
        heading: float,
        phase: float,
        *,
        length: float = 75e-6,
        radius: float = 15.75e-6,
        pitch: float = 30e-6,
        turns: float = 2.5,
        wire_radius: float = 4e-6,
        impurities: ArrayLike | None = None,
        attached: ArrayLike | None = None,
        center: tuple[float, float] = (0.0, 0.0),
        wobble: float = 0.0,
        com_offset: float = 0.0,
        robot: bool = True,
    ) -> NDArray[np.uint8]:
        """Render one frame.

        Parameters
        ----------
        x, y : float
            Robot position (its centre of mass) in the world frame, m.
        heading : float
            Direction of the robot axis, rad (counter-clockwise from +x).
        phase : float
            Rotation phase of the body about its axis, rad.
        length, radius, pitch, turns : float
            Helix length L (m), radius R (m), pitch λ (m) and number of turns N; L must equal
            λ·N within 2 %. Defaults: the paper's TS robot.
        wire_radius : float
            Radius of the helix wire (m); the silhouette is ``2 · wire_radius`` wide.
        impurities : array_like, optional
            ``(m, 3)`` rows ``x, y, radius`` (m, world frame) of free impurities, or ``(m, 4)``
            with a fourth column, the fraction of light each absorbs in (0, 1].
        attached : array_like, optional
            ``(k, 3)`` or ``(k, 4)`` impurities stuck to the robot, in the body frame: axial
            offset from the centre of mass (m), lateral offset (m, to the robot's left), radius
            (m) [, absorption]. They move and turn with the robot.
        center : tuple of float
            World point (m) at the image centre.
        wobble : float
            Half-angle (rad) of the cone the body axis precesses on at the rotation phase
            (spin-top motion); 0 = a perfectly aligned body.
        com_offset : float
            Position of the centre of mass along the axis relative to the geometric centre of
            the helix (m, + towards the head): uneven mass makes the imaged centre differ from
            the true one (paper Fig. 12 discussion).
        robot : bool
            If False, draw the impurities only (a frame where the robot is missing).

        Returns
        -------
        ndarray of uint8, shape (height, width)
            The grayscale frame.
        """
        import cv2

        g = _geometry(length, radius, pitch, turns, wire_radius)
        x = _finite("x", x)
        y = _finite("y", y)
        heading = _finite("heading", heading)
        phase = _finite("phase", phase)
        wobble = _finite("wobble", wobble)
        com_offset = _finite("com_offset", com_offset)
        center = _point("center", center)
        s_px = self.um_per_px * 1e-6
        mask = self._mask
        mask.fill(0)

        ch, sh = math.cos(heading), math.sin(heading)
        if impurities is not None:
            imp = self._impurity_array("impurities", impurities)
            self._draw_discs(mask, imp[:, 0], imp[:, 1], imp[:, 2], imp[:, 3], center)
        if robot and attached is not None:
            att = self._impurity_array("attached", attached)
            ax = x + att[:, 0] * ch - att[:, 1] * sh
            ay = y + att[:, 0] * sh + att[:, 1] * ch
            self._draw_discs(mask, ax, ay, att[:, 2], att[:, 3], center)
        if robot:
            # the robot is drawn last: where it overlaps an impurity, its own absorption shows
            # body frame -> world: rotate by the wobble cone about the lateral/depth axes, then
            # by the heading about z; keep x, y (orthographic projection along z).
            s, lat, dep = _helix_body_points(g, phase)
            s = s - com_offset
            if wobble != 0.0:
                cw, sw = math.cos(wobble), math.sin(wobble)
                cp_, sp_ = math.cos(phase), math.sin(phase)
                # axis a' = (cw, sw cp, sw sp); e1' = (-sw cp, cw, 0)/|.|-ish Gram-Schmidt
                a = np.array([cw, sw * cp_, sw * sp_])
                e1 = np.array([0.0, 1.0, 0.0]) - a[1] * a
                e1 /= np.linalg.norm(e1)
                e2 = np.cross(a, e1)
                bx = s * a[0] + lat * e1[0] + dep * e2[0]
                by = s * a[1] + lat * e1[1] + dep * e2[1]
            else:
                bx, by = s, lat
            wx = x + bx * ch - by * sh
            wy = y + bx * sh + by * ch
            u, v = self.world_to_pixel(wx, wy, center)
            pts = np.rint(np.stack([u, v], axis=1) * 16.0).astype(np.int32)
            thick = max(1, int(round(2.0 * g["wire_radius"] / s_px)))
            level = int(round(255 * self.contrast))
            cv2.polylines(mask, [pts], False, level, thick, cv2.LINE_AA, 4)

        if self.blur > 0:
            mask = _blur_drawn(mask, self.blur)
        frame = cv2.multiply(self._background, cv2.bitwise_not(mask), scale=1.0 / 255.0)
        if self.noise > 0:
            if self.fresh_noise:
                n = np.rint(self._rng.normal(0.0, self.noise, frame.shape))
                frame = np.clip(frame + n, 0, 255).astype(np.uint8)
            else:
                assert self._noise_pos is not None and self._noise_neg is not None
                k = int(self._rng.integers(4))
                dy, dx = (int(q) for q in self._rng.integers(0, 32, 2))
                sl = (k, slice(dy, dy + self.height), slice(dx, dx + self.width))
                frame = cv2.add(frame, self._noise_pos[sl])
                frame = cv2.subtract(frame, self._noise_neg[sl])
        return frame

    def empty(self) -> NDArray[np.uint8]:
        """A frame with illumination and noise but no objects (e.g. a robot-free view)."""
        return self.render(0.0, 0.0, 0.0, 0.0, robot=False)

    def _impurity_array(self, name: str, value: ArrayLike) -> NDArray[np.float64]:
        arr = np.asarray(value, dtype=float)
        if arr.size == 0:
            return np.zeros((0, 4))
        if arr.ndim != 2 or arr.shape[1] not in (3, 4):
            raise ConfigError(f"{name} must have shape (m, 3) or (m, 4), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ConfigError(f"{name} must be finite")
        if np.any(arr[:, 2] <= 0):
            raise ConfigError(f"{name}: every radius (column 2) must be > 0 m")
        if arr.shape[1] == 3:
            arr = np.column_stack([arr, np.full(len(arr), self.impurity_contrast)])
        elif np.any((arr[:, 3] <= 0) | (arr[:, 3] > 1)):
            raise ConfigError(f"{name}: absorption (column 3) must lie in (0, 1]")
        return arr

    def _draw_discs(self, mask, x, y, r, absorb, center) -> None:
        import cv2

        u, v = self.world_to_pixel(x, y, center)
        rp = np.asarray(r) / (self.um_per_px * 1e-6)
        lim = 4 * max(self.width, self.height)
        for ui, vi, ri, ai in zip(u, v, rp, absorb, strict=True):
            if abs(ui) > lim or abs(vi) > lim or ui + ri < -2 or vi + ri < -2:
                continue
            cv2.circle(
                mask,
                (int(round(ui * 16)), int(round(vi * 16))),
                max(1, int(round(ri * 16))),
                int(round(255 * ai)),
                -1,
                cv2.LINE_AA,
                4,
            )


# --------------------------------------------------------------------------------------------
# synthetic sequences with known truth
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SyntheticVideo:
    """A rendered sequence and its ground truth.

    Attributes
    ----------
    frames : ndarray of uint8, shape (n, H, W)
    t : ndarray, shape (n,)
        Frame times, s.
    x, y : ndarray, shape (n,)
        True centre-of-mass positions, m (world frame).
    heading : ndarray, shape (n,)
        True axis direction, rad.
    phase : ndarray, shape (n,)
        Body rotation phase, rad.
    impurities : tuple of ndarray
        Free impurities of each frame, ``(m, 4)`` rows ``x, y, radius, absorption`` (m).
    um_per_px, fps : float
        Image scale (µm/px) and frame rate (1/s).
    center : tuple of float
        World point at the image centre, m.
    """

    frames: NDArray[np.uint8]
    t: NDArray[np.float64]
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    heading: NDArray[np.float64]
    phase: NDArray[np.float64]
    impurities: tuple[NDArray[np.float64], ...]
    um_per_px: float
    fps: float
    center: tuple[float, float] = (0.0, 0.0)


def synthetic_video(
    n_frames: int = 90,
    *,
    renderer: MicroscopeRenderer | None = None,
    fps: float = 30.0,
    start: tuple[float, float] = (0.0, 0.0),
    heading: float = 0.0,
    speed: float = 38.5e-6,
    turn_rate: float = 0.0,
    rotation_frequency: float = 4.24,
    phase0: float = 0.0,
    n_impurities: int = 0,
    impurity_radius: tuple[float, float] = (2e-6, 8e-6),
    impurity_speed: float = 15e-6,
    attached: ArrayLike | None = None,
    seed: int = 0,
    **render_kwargs: Any,
) -> SyntheticVideo:
    """Render a sequence of a robot swimming among moving impurities, with its truth.

    Parameters
    ----------
    n_frames : int
        Number of frames.
    renderer : MicroscopeRenderer, optional
        The camera (default ``MicroscopeRenderer(seed=seed)``: 640 × 480 px, 0.5 µm/px).
    fps : float
        Frame rate, 1/s (the paper: 30).
    start : tuple of float
        Initial position, m.
    heading : float
        Initial axis direction, rad; the robot swims along its axis.
    speed : float
        Swimming speed, m/s (the paper tracks at ≈ 38.5 µm/s).
    turn_rate : float
        Constant rate of change of the heading, rad/s.
    rotation_frequency : float
        Body rotation frequency, Hz (TS: 9.07 µm per turn, so 38.5 µm/s ↔ 4.24 Hz).
    phase0 : float
        Rotation phase at t = 0, rad.
    n_impurities : int
        Number of free impurities, placed uniformly over the view (at least 1.5 body lengths
        from the robot's start) and drifting with random velocities of scale
        ``impurity_speed`` (m/s); they wrap around the view.
    impurity_radius : tuple of float
        Range (m) of impurity radii, drawn uniformly.
    attached : array_like, optional
        Impurities stuck to the robot, see :meth:`MicroscopeRenderer.render`.
    seed : int
        Seed of the impurity layout and motion.
    **render_kwargs
        Passed to :meth:`MicroscopeRenderer.render` (geometry, ``wobble``, ``com_offset``).

    Returns
    -------
    SyntheticVideo
        Frames and truth.
    """
    if isinstance(n_frames, bool) or not isinstance(n_frames, int | np.integer) or n_frames < 1:
        raise ConfigError(f"n_frames must be an integer ≥ 1, got {n_frames!r}")
    fps = _positive("fps", fps)
    cam = renderer if renderer is not None else MicroscopeRenderer(seed=seed)
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / fps
    hd = heading + turn_rate * t
    if turn_rate == 0:
        x = start[0] + speed * t * math.cos(heading)
        y = start[1] + speed * t * math.sin(heading)
    else:
        x = start[0] + speed / turn_rate * (np.sin(hd) - math.sin(heading))
        y = start[1] - speed / turn_rate * (np.cos(hd) - math.cos(heading))
    ph = phase0 + 2.0 * math.pi * rotation_frequency * t
    center = render_kwargs.pop("center", (0.0, 0.0))
    s = cam.um_per_px * 1e-6
    half_w, half_h = 0.5 * cam.width * s, 0.5 * cam.height * s
    length = float(render_kwargs.get("length", 75e-6))
    imp_list: list[NDArray[np.float64]] = []
    if n_impurities > 0:
        pos = np.empty((n_impurities, 2))
        for i in range(n_impurities):
            for _ in range(200):
                p = rng.uniform([-half_w, -half_h], [half_w, half_h]) + np.asarray(center)
                if math.hypot(p[0] - start[0], p[1] - start[1]) > 1.5 * length:
                    break
            pos[i] = p
        rad = rng.uniform(impurity_radius[0], impurity_radius[1], n_impurities)
        absorb = rng.uniform(0.35, 0.7, n_impurities)
        vel = rng.normal(0.0, impurity_speed, (n_impurities, 2))
    frames = np.empty((n_frames, cam.height, cam.width), np.uint8)
    for k in range(n_frames):
        imp = None
        if n_impurities > 0:
            cur = pos + vel * t[k]
            cur[:, 0] = (cur[:, 0] - center[0] + half_w) % (2 * half_w) - half_w + center[0]
            cur[:, 1] = (cur[:, 1] - center[1] + half_h) % (2 * half_h) - half_h + center[1]
            imp = np.column_stack([cur, rad, absorb])
            imp_list.append(imp)
        else:
            imp_list.append(np.zeros((0, 4)))
        frames[k] = cam.render(
            x[k],
            y[k],
            hd[k],
            ph[k],
            impurities=imp,
            attached=attached,
            center=center,
            **render_kwargs,
        )
    return SyntheticVideo(
        frames=frames,
        t=t,
        x=x,
        y=y,
        heading=hd,
        phase=ph,
        impurities=tuple(imp_list),
        um_per_px=cam.um_per_px,
        fps=fps,
        center=(float(center[0]), float(center[1])),
    )


# --------------------------------------------------------------------------------------------
# tracker
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Measurement:
    """The tracker's output for one frame.

    Attributes
    ----------
    t : float
        Frame time, s.
    x, y : float
        Robot position in the world frame, m (NaN when ``status == "lost"`` or before the
        first detection).
    heading : float
        Robot axis direction, rad in (-π, π] (NaN when unknown).
    confidence : float
        0 … 1: how well the detection matches the expected robot (size, shape, distance to the
        prediction), reduced for partial views and decaying while predicted; 0 when lost.
    status : str
        ``"ok"`` clean detection; ``"occluded"`` the robot touches an impurity: it was
        separated from it by a morphological opening, or the merged blob is more than 8 %
        larger than the robot (an impurity too small to cut off); ``"edge"`` the robot
        touches the frame border, and its centre is placed half a silhouette length from its
        visible inner end (lateral position and heading from the track); ``"predicted"`` not
        found, the position
        is a constant-velocity prediction; ``"lost"`` not found for longer than the prediction
        horizon; ``"empty"`` the frame shows nothing (blank, dark or uniform).
    frame : int
        Index of the frame in the sequence (0-based).
    heading_resolved : bool
        True once the head/tail sign of the axis has been fixed by the direction of motion;
        before that ``heading`` is known modulo π only.
    raw_x, raw_y, raw_heading : float
        The unsmoothed barycentre (m) and axis (rad) of this frame's detection (NaN when there
        was none); equal to ``x, y, heading`` when smoothing is off.
    area : float
        Area of the detected silhouette, px (0 when none).
    """

    t: float
    x: float
    y: float
    heading: float
    confidence: float
    status: str
    frame: int = 0
    heading_resolved: bool = False
    raw_x: float = float("nan")
    raw_y: float = float("nan")
    raw_heading: float = float("nan")
    area: float = 0.0

    @property
    def found(self) -> bool:
        """True when this frame carried a detection (``ok``, ``occluded`` or ``edge``)."""
        return self.status in ("ok", "occluded", "edge")


class _CV1D:
    """A constant-velocity Kalman filter for one coordinate (white-acceleration model)."""

    __slots__ = ("q", "r", "x", "v", "p11", "p12", "p22", "n")

    def __init__(self, q: float, r: float) -> None:
        self.q = q  # acceleration PSD (unit²/s³)
        self.r = r  # measurement variance (unit²)
        self.n = 0
        self.x = self.v = 0.0
        self.p11 = self.p12 = self.p22 = 0.0

    def reset(self, x0: float, r0: float) -> None:
        self.x, self.v, self.n = x0, 0.0, 1
        self.p11, self.p12 = r0, 0.0
        self.p22 = 1e6 * r0 + 1.0  # velocity unknown

    def predict(self, dt: float) -> None:
        if dt <= 0:
            return
        q = self.q
        self.x += self.v * dt
        p11 = self.p11 + 2 * dt * self.p12 + dt * dt * self.p22 + q * dt**3 / 3
        p12 = self.p12 + dt * self.p22 + q * dt * dt / 2
        self.p22 += q * dt
        self.p11, self.p12 = p11, p12

    def update(self, z: float, r: float) -> None:
        s = self.p11 + r
        k1, k2 = self.p11 / s, self.p12 / s
        e = z - self.x
        self.x += k1 * e
        self.v += k2 * e
        p11, p12, p22 = self.p11, self.p12, self.p22
        self.p11 = (1 - k1) * p11
        self.p12 = (1 - k1) * p12
        self.p22 = p22 - k2 * p12
        self.n += 1


def _q_for_bandwidth(bandwidth_hz: float, r: float, dt: float) -> float:
    """Acceleration PSD giving a steady-state CV Kalman filter of natural frequency ≈ bandwidth.

    For the continuous-time white-acceleration model with measurement PSD ``r·dt`` the
    steady-state filter is second order with ``ω_n = (q / (r dt))^(1/4)`` and damping 1/√2.
    """
    w = 2.0 * math.pi * bandwidth_hz
    return w**4 * r * dt


@dataclass
class _Candidate:
    contour: Any
    area: float
    elong: float
    solidity: float
    cu: float
    cv: float
    edge: bool
    bbox: tuple[int, int, int, int]
    mask: Any = None  # for split candidates: a uint8 mask of the bbox
    split: bool = False
    score: float = 0.0
    offset: tuple[int, int] = (0, 0)  # contour origin in ROI coordinates (split candidates)


class RobotTracker:
    """Find a helical microrobot in microscope frames and report its pose per frame.

    Parameters
    ----------
    um_per_px : float
        Image scale, µm per pixel.
    fps : float
        Frame rate (1/s), used for frame times when :meth:`update` gets no ``t``.
    center : tuple of float
        World point (m) at the image centre.
    length, radius, pitch, turns, wire_radius : float
        Expected robot geometry (m; default the paper's TS). Used for the expected silhouette
        area and elongation; ``adapt`` refines them from clean detections.
    threshold : {"otsu", "adaptive"} or float
        Foreground rule on the illumination-flattened darkness image: Otsu's threshold (never
        below ``min_contrast``), OpenCV's adaptive mean threshold on the raw frame, or a fixed
        darkness in (0, 1).
    min_contrast : float
        Smallest darkness (fraction of the local background brightness, in (0, 1)) that counts
        as foreground; a frame with no pixel this dark is reported ``"empty"``.
    smoothing : float, optional
        Bandwidth (Hz) of a constant-velocity Kalman smoother applied to position and heading.
        None (default) reports the raw barycentre. The steady-state filter is second order
        (ζ = 1/√2, ω_n = 2π·bandwidth) with gain ``|H(f)| ≈ √2·bandwidth/f`` for
        ``f ≫ bandwidth``, so the rotation-phase false displacement (at the rotation frequency
        and its double, *aliased by the frame rate*: 28 Hz at 30 fps looks like 2 Hz) is
        attenuated by that factor; constant velocity is followed without lag, a turn of
        curvature κ with a lag of about ``v² κ / ω_n²``. The filter also provides the
        velocity for the prediction while the robot is lost (at 2 Hz when smoothing is off).
    measurement_noise : float
        Standard deviation (m) of a raw barycentre for the filter (default 1.5 µm, about the
        rotation-phase false displacement of the TS).
    heading_noise : float
        Standard deviation (rad) of a raw axis angle for the filter.
    predict_horizon : float
        How long (s) to keep predicting with constant velocity while the robot is not found,
        before reporting ``"lost"``.
    gate : float, optional
        Largest distance (m) between the prediction and a detection accepted as the robot
        (default: a quarter body length plus 3 frames at 300 µm/s). Beyond the horizon the
        gate opens to the whole frame.
    max_speed : float
        Largest plausible robot speed, m/s; sets the default gate and the search window.
    com_offset : float
        Known offset (m, + towards the head) of the centre of mass from the geometric centre of
        the silhouette, added along the heading (uneven mass, Fig. 12).
    adapt : bool
        Refine the expected area and elongation from clean detections (for videos whose robot
        differs from the nominal geometry).
    min_score : float
        Smallest shape/size/gate score (0 … 1) for a detection to be accepted.
    sign_speed : float
        Smallest filtered speed (m/s) at which the direction of motion fixes the head/tail sign.
    background_every : int
        Re-estimate the illumination field every this many frames.
    """

    def __init__(
        self,
        um_per_px: float,
        *,
        fps: float = 30.0,
        center: tuple[float, float] = (0.0, 0.0),
        length: float = 75e-6,
        radius: float = 15.75e-6,
        pitch: float = 30e-6,
        turns: float = 2.5,
        wire_radius: float = 4e-6,
        threshold: str | float = "otsu",
        min_contrast: float = 0.15,
        smoothing: float | None = None,
        measurement_noise: float = 1.5e-6,
        heading_noise: float = 0.05,
        predict_horizon: float = 0.5,
        gate: float | None = None,
        max_speed: float = 300e-6,
        com_offset: float = 0.0,
        adapt: bool = True,
        min_score: float = 0.05,
        sign_speed: float = 5e-6,
        background_every: int = 30,
    ) -> None:
        self.um_per_px = _positive("um_per_px", um_per_px)
        self.fps = _positive("fps", fps)
        self.center = _point("center", center)
        self.geometry = _geometry(length, radius, pitch, turns, wire_radius)
        if isinstance(threshold, str):
            if threshold not in ("otsu", "adaptive"):
                raise ConfigError(
                    f"threshold must be 'otsu', 'adaptive' or a darkness in (0, 1), "
                    f"got {threshold!r}"
                )
        else:
            tv = _fraction("threshold", threshold)
            if tv <= 0 or tv >= 1:
                raise ConfigError(f"threshold must lie in (0, 1), got {threshold!r}")
            threshold = tv
        self.threshold = threshold
        self.min_contrast = _fraction("min_contrast", min_contrast)
        if not 0 < self.min_contrast < 1:
            raise ConfigError(f"min_contrast must lie in (0, 1), got {min_contrast!r}")
        self.smoothing = None if smoothing is None else _positive("smoothing", smoothing)
        self.measurement_noise = _positive("measurement_noise", measurement_noise)
        self.heading_noise = _positive("heading_noise", heading_noise)
        self.predict_horizon = _positive("predict_horizon", predict_horizon, allow_zero=True)
        self.max_speed = _positive("max_speed", max_speed)
        L = self.geometry["length"]
        self.gate = (
            0.25 * L + 3 * self.max_speed / self.fps if gate is None else _positive("gate", gate)
        )
        self.com_offset = _finite("com_offset", com_offset)
        self.adapt = bool(adapt)
        self.min_score = _fraction("min_score", min_score)
        self.sign_speed = _positive("sign_speed", sign_speed, allow_zero=True)
        if (
            isinstance(background_every, bool)
            or not isinstance(background_every, int | np.integer)
            or background_every < 1
        ):
            raise ConfigError(f"background_every must be an integer ≥ 1, got {background_every!r}")
        self.background_every = int(background_every)
        self._s = self.um_per_px * 1e-6  # m per px
        self._template()
        self.reset()

    # -- set-up -----------------------------------------------------------------------------

    def _template(self) -> None:
        """Expected silhouette area, elongation and solidity from the geometry (8 phases)."""
        import cv2

        g = self.geometry
        s = self._s
        half = (0.5 * g["length"] + g["radius"] + 2 * g["wire_radius"]) / s
        size = int(2 * half + 8)
        thick = max(1, int(round(2 * g["wire_radius"] / s)))
        areas, elongs, sols, exts = [], [], [], []
        for ph in np.linspace(0, 2 * np.pi, 8, endpoint=False):
            sa, la, _ = _helix_body_points(g, float(ph))
            pts = np.rint(np.stack([sa / s + size / 2, la / s + size / 2], 1) * 16).astype(np.int32)
            m = np.zeros((size, size), np.uint8)
            cv2.polylines(m, [pts], False, 255, thick, cv2.LINE_8, 4)
            cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            c = max(cs, key=cv2.contourArea)
            a, e, so = self._shape(c)
            pc = c.reshape(-1, 2)[:, 0].astype(float)
            exts.append(0.5 * (pc.max() - pc.min() + 1))
            areas.append(a)
            elongs.append(e)
            sols.append(so)
        self._area0 = float(np.mean(areas))
        self._elong0 = float(np.mean(elongs))
        self._sol0 = float(np.mean(sols))
        self._wire_px = thick
        self._half_px = half
        self._half_extent_px = float(np.mean(exts))  # half the silhouette's length, px
        self._noise_area = max(12.0, 0.01 * self._area0)  # smallest blob that is not noise
        self._template_shape = (self._area0, self._elong0, self._sol0)

    @staticmethod
    def _shape(contour: Any) -> tuple[float, float, float]:
        import cv2

        mo = cv2.moments(contour)
        a = mo["m00"]
        if a <= 0:
            return 0.0, 1.0, 1.0
        mu20, mu02, mu11 = mo["mu20"] / a, mo["mu02"] / a, mo["mu11"] / a
        tr = 0.5 * (mu20 + mu02)
        dif = math.sqrt(0.25 * (mu20 - mu02) ** 2 + mu11 * mu11)
        l1, l2 = tr + dif, max(tr - dif, 1e-9)
        hull = cv2.convexHull(contour)
        ha = cv2.contourArea(hull)
        sol = a / ha if ha > 0 else 1.0
        return float(a), math.sqrt(l1 / l2), float(sol)

    def reset(self) -> None:
        """Forget the track (keeps the configuration and the learned shape)."""
        self._k = -1
        self._bg: NDArray[np.uint8] | None = None
        self._bg_age = 0
        self._t_last: float | None = None
        self._t_found: float | None = None
        r_pos = self.measurement_noise**2
        bw = self.smoothing if self.smoothing is not None else 2.0
        dt = 1.0 / self.fps
        self._fx = _CV1D(_q_for_bandwidth(bw, r_pos, dt), r_pos)
        self._fy = _CV1D(_q_for_bandwidth(bw, r_pos, dt), r_pos)
        r_h = self.heading_noise**2
        self._fh = _CV1D(_q_for_bandwidth(bw, r_h, dt), r_h)
        self._live = False
        self._blobs = 0
        self._area0, self._elong0, self._sol0 = self._template_shape
        self._calib: list[tuple[float, float, float]] = []
        self._calibrated = not self.adapt
        self._heading: float | None = None
        self._resolved = False
        self._disagree = 0

    # -- geometry helpers -------------------------------------------------------------------

    def _to_world(self, u: float, v: float, shape: tuple[int, int]) -> tuple[float, float]:
        h, w = shape
        return (
            self.center[0] + (u - 0.5 * (w - 1)) * self._s,
            self.center[1] - (v - 0.5 * (h - 1)) * self._s,
        )

    def _to_pixel(self, x: float, y: float, shape: tuple[int, int]) -> tuple[float, float]:
        h, w = shape
        return (
            0.5 * (w - 1) + (x - self.center[0]) / self._s,
            0.5 * (h - 1) - (y - self.center[1]) / self._s,
        )

    # -- frame handling ---------------------------------------------------------------------

    @staticmethod
    def _gray(frame: Any) -> NDArray[np.uint8]:
        import cv2

        arr = np.asarray(frame)
        if arr.ndim == 3 and arr.shape[2] == 1:
            arr = arr[:, :, 0]
        if arr.ndim == 3 and arr.shape[2] in (3, 4):
            if arr.dtype != np.uint8:
                raise VisionError(f"colour frames must be uint8, got {arr.dtype}")
            code = cv2.COLOR_BGR2GRAY if arr.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
            return cv2.cvtColor(arr, code)
        if arr.ndim != 2:
            raise VisionError(
                f"frame must be a 2-D grayscale or (H, W, 3) BGR image, got shape {arr.shape}"
            )
        if arr.shape[0] < 8 or arr.shape[1] < 8:
            raise VisionError(f"frame is too small ({arr.shape}); need at least 8 × 8 pixels")
        if arr.dtype == np.uint8:
            return np.ascontiguousarray(arr)
        if arr.dtype == np.uint16:
            return (arr >> 8).astype(np.uint8)
        if np.issubdtype(arr.dtype, np.floating):
            if not np.all(np.isfinite(arr)) or arr.min() < 0 or arr.max() > 1:
                raise VisionError(
                    "float frames must be finite with values in [0, 1]; convert to uint8 first"
                )
            return np.rint(arr * 255).astype(np.uint8)
        raise VisionError(f"frame dtype must be uint8, uint16 or float in [0, 1], got {arr.dtype}")

    def _background(self, gray: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """Illumination field: a grey closing of a ×8 reduced frame removes dark objects."""
        import cv2

        h, w = gray.shape
        f = 8 if min(h, w) >= 64 else 2
        small = cv2.resize(gray, (max(1, w // f), max(1, h // f)), interpolation=cv2.INTER_AREA)
        # remove dark objects up to ~2 body widths across
        k = 2 * int(math.ceil((self.geometry["radius"] * 2 + 20e-6) / self._s / f / 2)) + 1
        # grey closing (dilation, then erosion): removes dark objects narrower than the kernel
        # and, unlike a dilation alone, leaves a smooth illumination gradient in place
        ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
        small = cv2.morphologyEx(small, cv2.MORPH_CLOSE, ker, borderType=cv2.BORDER_REPLICATE)
        small = cv2.blur(small, (3, 3))
        bg = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
        return np.maximum(bg, 1)

    def _darkness(
        self, gray: NDArray[np.uint8], bg: NDArray[np.uint8], roi: tuple[int, int, int, int]
    ) -> NDArray[np.uint8]:
        import cv2

        u0, v0, u1, v1 = roi
        ratio = cv2.divide(gray[v0:v1, u0:u1], bg[v0:v1, u0:u1], scale=255)
        return cv2.bitwise_not(ratio)  # 255 - 255 I / bg, saturated at 0

    def _binary(
        self, gray: NDArray[np.uint8], dark: NDArray[np.uint8], roi: tuple[int, int, int, int]
    ) -> NDArray[np.uint8] | None:
        import cv2

        floor = int(round(255 * self.min_contrast))
        if int(dark.max()) < floor:
            return None
        if self.threshold == "otsu":
            th, _ = cv2.threshold(dark, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
            th = max(th, floor)
            _, bw = cv2.threshold(dark, th, 255, cv2.THRESH_BINARY)
        elif self.threshold == "adaptive":
            u0, v0, u1, v1 = roi
            block = 2 * int(self._half_px) + 1
            block = max(3, min(block, 2 * (min(v1 - v0, u1 - u0) // 2) - 1))
            c = 255 * self.min_contrast * 0.5
            bw = cv2.adaptiveThreshold(
                gray[v0:v1, u0:u1],
                255,
                cv2.ADAPTIVE_THRESH_MEAN_C,
                cv2.THRESH_BINARY_INV,
                block,
                c,
            )
            # the floor still applies: pixels must be darker than min_contrast
            bw = cv2.bitwise_and(bw, cv2.threshold(dark, floor - 1, 255, cv2.THRESH_BINARY)[1])
        else:
            _, bw = cv2.threshold(dark, int(round(255 * float(self.threshold))), 255, 0)
        return bw

    def _candidates(
        self, bw: NDArray[np.uint8], roi: tuple[int, int, int, int], shape: tuple[int, int]
    ) -> list[_Candidate]:
        import cv2

        cs, _ = cv2.findContours(bw, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        h, w = shape
        u0, v0, _, _ = roi
        out = []
        amin = 0.15 * self._area0
        self._blobs = 0
        for c in cs:
            if len(c) < 3:
                continue
            a, e, so = self._shape(c)
            if a >= self._noise_area:
                self._blobs += 1
            if a < amin:
                continue
            x, y, bw_, bh = cv2.boundingRect(c)
            mo = cv2.moments(c)
            cu = mo["m10"] / mo["m00"] + u0
            cv_ = mo["m01"] / mo["m00"] + v0
            bx0, by0 = x + u0, y + v0
            edge = bx0 <= 0 or by0 <= 0 or bx0 + bw_ >= w or by0 + bh >= h
            out.append(_Candidate(c, a, e, so, cu, cv_, edge, (x, y, bw_, bh)))
        return out

    def _score(self, c: _Candidate, pred: tuple[float, float] | None) -> float:
        ra = c.area / self._area0
        if c.edge:
            # a partial view: only an upper bound on the area, shape is unreliable
            s_area = 1.0 if 0.25 <= ra <= 1.3 else math.exp(-0.5 * (math.log(ra / 0.6) / 0.4) ** 2)
            s_shape = 1.0
        else:
            s_area = math.exp(-0.5 * (math.log(ra) / (0.4 if self._calibrated else 0.6)) ** 2)
            s_el = math.exp(-0.5 * (math.log(c.elong / self._elong0) / 0.35) ** 2)
            s_so = math.exp(-0.5 * ((c.solidity - self._sol0) / 0.2) ** 2)
            s_shape = s_el * s_so
        s_gate = 1.0
        if pred is not None:
            d = math.hypot(c.cu - pred[0], c.cv - pred[1]) * self._s
            if d > self.gate:
                return 0.0
            s_gate = math.exp(-0.5 * (d / (0.5 * self.gate)) ** 2)
        return s_area * s_shape * s_gate

    def _split(
        self,
        c: _Candidate,
        dark: NDArray[np.uint8],
        bw: NDArray[np.uint8],
        roi: tuple[int, int, int, int],
        shape: tuple[int, int],
    ) -> list[_Candidate]:
        """Separate a robot merged with compact impurities by a morphological opening."""
        import cv2

        x, y, w, h = c.bbox
        m = np.zeros((h, w), np.uint8)
        cv2.drawContours(m, [c.contour], -1, 255, -1, offset=(-x, -y))
        d = 2 * self._wire_px + 3
        ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (d, d))
        blobs = cv2.morphologyEx(m, cv2.MORPH_OPEN, ker)
        blobs = cv2.dilate(blobs, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)))
        rest = cv2.bitwise_and(m, cv2.bitwise_not(blobs))
        rest = cv2.morphologyEx(rest, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        sub = self._candidates(rest, (roi[0] + x, roi[1] + y, 0, 0), shape)
        out = []
        for s_ in sub:
            sx, sy, sw, sh = s_.bbox
            mm = np.zeros((sh, sw), np.uint8)
            cv2.drawContours(mm, [s_.contour], -1, 255, -1, offset=(-sx, -sy))
            s_.bbox = (sx + x, sy + y, sw, sh)
            s_.mask = mm
            s_.split = True
            s_.offset = (x, y)
            s_.edge = s_.edge or c.edge
            out.append(s_)
        return out

    def _refine(
        self, c: _Candidate, dark: NDArray[np.uint8], roi: tuple[int, int, int, int]
    ) -> tuple[float, float, float]:
        """Sub-pixel barycentre (u, v, px in the frame) and axis angle (image, rad mod π)."""
        import cv2

        x, y, w, h = c.bbox
        pad = 2
        H, W = dark.shape
        x0, y0 = max(0, x - pad), max(0, y - pad)
        x1, y1 = min(W, x + w + pad), min(H, y + h + pad)
        m = np.zeros((y1 - y0, x1 - x0), np.uint8)
        if c.mask is not None:
            m[y - y0 : y - y0 + h, x - x0 : x - x0 + w] = c.mask
        else:
            cv2.drawContours(m, [c.contour], -1, 255, -1, offset=(-x0, -y0))
        m = cv2.dilate(m, np.ones((3, 3), np.uint8), iterations=pad)
        wgt = cv2.bitwise_and(dark[y0:y1, x0:x1], m)
        mo = cv2.moments(wgt)
        if mo["m00"] <= 0:
            mo = cv2.moments(c.contour)
            x0 = y0 = 0
        cu = mo["m10"] / mo["m00"] + x0 + roi[0]
        cv_ = mo["m01"] / mo["m00"] + y0 + roi[1]
        ang = 0.5 * math.atan2(2 * mo["mu11"], mo["mu20"] - mo["mu02"])
        return cu, cv_, ang

    def _calibrate(self, c: _Candidate) -> None:
        """Learn the silhouette's area and shape from the first five clean detections.

        The template's area depends on where the threshold cuts the blurred edge, which the
        geometry alone cannot tell; the median of five detections whose elongation and
        solidity match the template (and whose area is within a factor 2) fixes it.
        """
        a0, e0, s0 = self._template_shape
        s_el = math.exp(-0.5 * (math.log(c.elong / e0) / 0.35) ** 2)
        s_so = math.exp(-0.5 * ((c.solidity - s0) / 0.2) ** 2)
        if s_el * s_so < 0.5 or not 0.5 < c.area / a0 < 2.0:
            return
        self._calib.append((c.area, c.elong, c.solidity))
        if len(self._calib) >= 5:
            arr = np.median(np.array(self._calib), axis=0)
            self._area0, self._elong0, self._sol0 = (float(q) for q in arr)
            self._calibrated = True

    def _edge_centre(
        self,
        c: _Candidate,
        roi: tuple[int, int, int, int],
        shape: tuple[int, int],
        cu: float,
        cv_: float,
        ang: float,
        pred: tuple[float, float] | None,
    ) -> tuple[float, float]:
        """Centre of a robot cut by the frame border, from its visible inner end.

        The visible end farthest from the border is a true end of the helix; the centre lies
        half a silhouette length from it along the axis ``ang`` (image frame, rad). The lateral
        coordinate is the prediction's ``pred`` (px) when there is one, else the visible
        barycentre's.
        """
        h, w = shape
        pts = c.contour.reshape(-1, 2).astype(float)
        pts = pts + (roi[0] + c.offset[0], roi[1] + c.offset[1])
        au, av = math.cos(ang), math.sin(ang)
        proj = (pts[:, 0] - cu) * au + (pts[:, 1] - cv_) * av
        on_border = (
            (pts[:, 0] <= 0) | (pts[:, 1] <= 0) | (pts[:, 0] >= w - 1) | (pts[:, 1] >= h - 1)
        )
        lo, hi = float(proj.min()), float(proj.max())
        if not on_border.any() or hi - lo >= 2 * self._half_extent_px - 1:
            return cu, cv_
        if float(proj[on_border].mean()) > 0.5 * (lo + hi):
            shift = lo + self._half_extent_px  # the +axis end is cut: keep the -axis end
        else:
            shift = hi - self._half_extent_px
        lat = 0.0
        if pred is not None:
            lat = -(pred[0] - cu) * av + (pred[1] - cv_) * au
        return cu + shift * au - lat * av, cv_ + shift * av + lat * au

    # -- the public step --------------------------------------------------------------------

    def update(self, frame: ArrayLike, t: float | None = None) -> Measurement:
        """Track the robot in one frame.

        Parameters
        ----------
        frame : array_like
            A grayscale ``(H, W)`` uint8 frame (uint16, float in [0, 1] and BGR ``(H, W, 3)``
            uint8 are converted).
        t : float, optional
            Frame time, s (default ``frame_index / fps``). Must not decrease.

        Returns
        -------
        Measurement
            Position, heading, confidence and status of this frame.

        Raises
        ------
        VisionError
            If the frame is not an image.
        ConfigError
            If ``t`` is not finite or goes backwards.
        """
        gray = self._gray(frame)
        self._k += 1
        k = self._k
        if t is None:
            t = k / self.fps
        else:
            t = _finite("t", t)
        if self._t_last is not None and t < self._t_last:
            raise ConfigError(f"t must not decrease: got {t} s after {self._t_last} s")
        dt = 0.0 if self._t_last is None else t - self._t_last
        self._t_last = t
        shape = gray.shape

        # prediction
        pred_px: tuple[float, float] | None = None
        if self._live:
            for f in (self._fx, self._fy, self._fh):
                f.predict(dt)
            assert self._t_found is not None
            if t - self._t_found > self.predict_horizon:
                self._live = False
            else:
                pred_px = self._to_pixel(self._fx.x, self._fy.x, shape)

        if int(gray.max()) < 8:  # a dark (dropped) frame: nothing to see
            return self._not_found(t, k, empty=True)

        # illumination: re-estimated periodically, and once more when nothing is found
        old_bg = self._bg
        refreshed = False
        if self._bg is None or self._bg.shape != shape or self._bg_age >= self.background_every:
            self._bg = self._background(gray)
            self._bg_age = 0
            refreshed = True
        self._bg_age += 1

        h, w = shape
        full = (0, 0, w, h)
        rois = [full]
        if pred_px is not None:
            r = self._half_px + self.gate / self._s + 4
            u0 = max(0, int(pred_px[0] - r))
            v0 = max(0, int(pred_px[1] - r))
            u1 = min(w, int(pred_px[0] + r) + 1)
            v1 = min(h, int(pred_px[1] + r) + 1)
            if u1 - u0 >= 8 and v1 - v0 >= 8 and (u1 - u0) * (v1 - v0) < 0.8 * w * h:
                rois = [(u0, v0, u1, v1), full]

        foreground = False
        for _attempt in range(2):
            found, foreground, refreshed = self._search(gray, rois, pred_px, shape, refreshed)
            if found is not None:
                return self._found(*found, t, k, shape)
            if refreshed:
                break
            self._bg = self._background(gray)
            self._bg_age = 1
            refreshed = True
        if old_bg is not None and old_bg.shape == shape:
            # nothing found with a background from this frame: it may be blank or uniform,
            # so keep the previous illumination estimate for the frames to come
            self._bg = old_bg
        return self._not_found(t, k, empty=not foreground)

    def _search(
        self,
        gray: NDArray[np.uint8],
        rois: list[tuple[int, int, int, int]],
        pred_px: tuple[float, float] | None,
        shape: tuple[int, int],
        refreshed: bool,
    ) -> tuple[tuple | None, bool, bool]:
        """Look for the robot in the windows ``rois`` (the last is the whole frame)."""
        import cv2

        assert self._bg is not None
        h, w = shape
        full = rois[-1]
        foreground = False
        for roi in rois:
            dark = self._darkness(gray, self._bg, roi)
            bw = self._binary(gray, dark, roi)
            if bw is not None and not refreshed:
                a_roi = (roi[2] - roi[0]) * (roi[3] - roi[1])
                if cv2.countNonZero(bw) > 0.5 * a_roi:
                    # mostly "dark": the illumination changed (or a uniform frame); re-estimate
                    self._bg = self._background(gray)
                    self._bg_age = 1
                    refreshed = True
                    dark = self._darkness(gray, self._bg, roi)
                    bw = self._binary(gray, dark, roi)
            if bw is None:
                continue
            cands = self._candidates(bw, roi, shape)
            foreground = foreground or self._blobs > 0
            if not cands:
                continue
            extra = []
            for c in cands:
                if (
                    self._calibrated
                    and c.area > 1.12 * self._area0
                    and (
                        pred_px is None
                        or math.hypot(c.cu - pred_px[0], c.cv - pred_px[1]) * self._s
                        < self.gate + 0.5 * self.geometry["length"]
                    )
                ):
                    extra.extend(self._split(c, dark, bw, roi, shape))
            cands.extend(extra)
            for c in cands:
                c.score = self._score(c, pred_px)
            best = max(cands, key=lambda c: c.score)
            if best.score < self.min_score:
                continue
            if roi is not full:
                bx, by, bw_, bh = best.bbox
                ru0, rv0, ru1, rv1 = roi
                touches_roi = (
                    (bx <= 0 and ru0 > 0)
                    or (by <= 0 and rv0 > 0)
                    or (bx + bw_ >= ru1 - ru0 and ru1 < w)
                    or (by + bh >= rv1 - rv0 and rv1 < h)
                )
                if touches_roi:
                    continue  # the window cut the blob: look at the whole frame
            return (best, dark, roi), foreground, refreshed
        return None, foreground, refreshed

    def _found(
        self,
        c: _Candidate,
        dark: NDArray[np.uint8],
        roi: tuple[int, int, int, int],
        t: float,
        k: int,
        shape: tuple[int, int],
    ) -> Measurement:
        cu, cv_, ang_img = self._refine(c, dark, roi)
        if c.edge:
            if self._live:
                ang_ref = -self._fh.x
            elif c.area > 0.5 * self._area0:
                ang_ref = ang_img
            else:
                ang_ref = None
            if ang_ref is not None:
                pred = self._to_pixel(self._fx.x, self._fy.x, shape) if self._live else None
                cu, cv_ = self._edge_centre(c, roi, shape, cu, cv_, ang_ref, pred)
        x, y = self._to_world(cu, cv_, shape)
        axis = -ang_img  # rows grow downwards: flip to the world's y-up convention
        ra = c.area / self._area0
        if c.split or (self._calibrated and not c.edge and ra > 1.08):
            # separated from an impurity, or merged with one too small to cut off
            status = "occluded"
            conf = 0.6 * c.score
        elif c.edge:
            status = "edge"
            conf = 0.5 * min(1.0, ra) * c.score
        else:
            status = "ok"
            conf = c.score
            if not self._calibrated:
                self._calibrate(c)
            elif self.adapt and 0.92 < ra < 1.08:
                self._area0 += 0.02 * (c.area - self._area0)
                self._elong0 += 0.02 * (c.elong - self._elong0)
                self._sol0 += 0.02 * (c.solidity - self._sol0)
        conf = float(min(1.0, max(0.0, conf)))

        # head/tail sign: continuity first, then the direction of motion
        if self._heading is not None:
            ref = self._fh.x if self._live else self._heading
            if math.cos(axis - ref) < 0:
                axis += math.pi
            axis = ref + _wrap(axis - ref)
        if self.com_offset:
            x += self.com_offset * math.cos(axis)
            y += self.com_offset * math.sin(axis)

        r_pos = self.measurement_noise**2 / max(conf, 0.05) ** 2
        r_h = self.heading_noise**2 / max(conf, 0.05) ** 2
        if not self._live:
            self._fx.reset(x, r_pos)
            self._fy.reset(y, r_pos)
            self._fh.reset(axis, r_h)
            self._disagree = 0
        else:
            self._fx.update(x, r_pos)
            self._fy.update(y, r_pos)
            if c.edge and ra < 0.8:
                # the axis of a short cut piece of helix is unreliable: hold the last heading
                self._fh.v = 0.0
                axis = self._fh.x
            else:
                self._fh.update(axis, r_h)
            # no robot swims faster than max_speed: a jump after a gap is not a velocity
            sp = math.hypot(self._fx.v, self._fy.v)
            if sp > self.max_speed:
                self._fx.v *= self.max_speed / sp
                self._fy.v *= self.max_speed / sp
        self._live = True
        self._t_found = t

        vx, vy = self._fx.v, self._fy.v
        if self._fx.n >= 5 and math.hypot(vx, vy) > self.sign_speed:
            if math.cos(self._fh.x - math.atan2(vy, vx)) < 0:
                self._disagree += 1
                if self._disagree >= 3:
                    self._fh.x += math.pi
                    axis += math.pi
                    self._disagree = 0
                    self._resolved = True
            else:
                self._disagree = 0
                self._resolved = True
        self._heading = self._fh.x

        if self.smoothing is not None:
            ox, oy, oh = self._fx.x, self._fy.x, self._fh.x
        else:
            ox, oy, oh = x, y, axis
        return Measurement(
            t=t,
            x=ox,
            y=oy,
            heading=_wrap(oh),
            confidence=conf,
            status=status,
            frame=k,
            heading_resolved=self._resolved,
            raw_x=x,
            raw_y=y,
            raw_heading=_wrap(axis),
            area=float(c.area),
        )

    def _not_found(self, t: float, k: int, *, empty: bool) -> Measurement:
        if self._live:
            assert self._t_found is not None
            age = t - self._t_found
            conf = 0.3 * math.exp(-age / max(self.predict_horizon, 1e-9))
            return Measurement(
                t=t,
                x=self._fx.x,
                y=self._fy.x,
                heading=_wrap(self._fh.x),
                confidence=float(conf),
                status="empty" if empty else "predicted",
                frame=k,
                heading_resolved=self._resolved,
            )
        nan = float("nan")
        heading = nan if self._heading is None else _wrap(self._heading)
        return Measurement(
            t=t,
            x=nan,
            y=nan,
            heading=heading,
            confidence=0.0,
            status="empty" if empty else "lost",
            frame=k,
            heading_resolved=self._resolved,
        )

    def track(
        self, frames: Iterable[ArrayLike], t: Sequence[float] | None = None
    ) -> list[Measurement]:
        """Track a sequence of frames.

        Parameters
        ----------
        frames : iterable of array_like
            Frames as accepted by :meth:`update`.
        t : sequence of float, optional
            Frame times, s (default ``frame_index / fps``).

        Returns
        -------
        list of Measurement
            One per frame.
        """
        if t is None:
            return [self.update(f) for f in frames]
        return [self.update(f, ti) for f, ti in zip(frames, t, strict=True)]


def _wrap(a: float) -> float:
    """Wrap an angle to (-π, π]."""
    w = math.remainder(a, 2 * math.pi)
    return math.pi if w == -math.pi else w


# --------------------------------------------------------------------------------------------
# video files
# --------------------------------------------------------------------------------------------

_CODECS = {".avi": "MJPG", ".mp4": "mp4v"}


def write_video(
    frames: Iterable[ArrayLike] | NDArray[np.uint8], path: str | PathLike, fps: float = 30.0
) -> Path:
    """Write grayscale (or BGR) uint8 frames to a video file.

    Parameters
    ----------
    frames : iterable of ndarray
        ``(H, W)`` grayscale or ``(H, W, 3)`` BGR uint8 frames, all the same size.
    path : str or path-like
        Output file; ``.avi`` (Motion-JPEG) or ``.mp4`` (MPEG-4 part 2), the codecs
        ``opencv-python-headless`` ships.
    fps : float
        Frame rate written into the file, 1/s.

    Returns
    -------
    pathlib.Path
        The written file.

    Raises
    ------
    ConfigError
        If the suffix, fps or a frame is unsupported.
    VisionError
        If OpenCV cannot open a writer for the file.
    """
    import cv2

    path = Path(path)
    codec = _CODECS.get(path.suffix.lower())
    if codec is None:
        raise ConfigError(f"path must end in .avi or .mp4 (got {path.name!r})")
    fps = _positive("fps", fps)
    writer = None
    n = 0
    try:
        for i, f in enumerate(frames):
            arr = np.asarray(f)
            if (
                arr.dtype != np.uint8
                or arr.ndim not in (2, 3)
                or (arr.ndim == 3 and arr.shape[2] != 3)
            ):
                raise ConfigError(
                    f"frame {i} must be (H, W) or (H, W, 3) uint8, got {arr.shape} {arr.dtype}"
                )
            if writer is None:
                size = (arr.shape[1], arr.shape[0])
                is_color = arr.ndim == 3
                writer = cv2.VideoWriter(
                    str(path), cv2.VideoWriter_fourcc(*codec), fps, size, is_color
                )
                if not writer.isOpened():
                    raise VisionError(f"OpenCV cannot write {codec} video to {path}")
            if (arr.shape[1], arr.shape[0]) != size or (arr.ndim == 3) != is_color:
                raise ConfigError(f"frame {i} has shape {arr.shape}, unlike frame 0")
            writer.write(np.ascontiguousarray(arr))
            n += 1
    finally:
        if writer is not None:
            writer.release()
    if n == 0:
        raise ConfigError("frames is empty: nothing to write")
    return path


def _write_track(rows: list[Measurement], path: Path, meta: dict) -> None:
    cols = {
        "frame": np.array([m.frame for m in rows], dtype=np.int64),
        "t_s": np.array([m.t for m in rows], dtype=float),
        "x_um": np.array([m.x for m in rows], dtype=float) * 1e6,
        "y_um": np.array([m.y for m in rows], dtype=float) * 1e6,
        "heading_rad": np.array([m.heading for m in rows], dtype=float),
        "heading_resolved": np.array([m.heading_resolved for m in rows], dtype=bool),
        "confidence": np.array([m.confidence for m in rows], dtype=float),
        "status": np.array([m.status for m in rows], dtype="<U9"),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".npz":
        np.savez(
            path,
            **cols,
            um_per_px=np.float64(meta["um_per_px"]),
            fps=np.float64(meta["fps"]),
            source=np.str_(meta["source"]),
        )
    else:
        with path.open("w", newline="", encoding="utf-8") as fh:
            wr = csv.writer(fh)
            wr.writerow(TRACK_COLUMNS)
            for i in range(len(rows)):
                wr.writerow(
                    [
                        int(cols["frame"][i]),
                        repr(float(cols["t_s"][i])),
                        repr(float(cols["x_um"][i])),
                        repr(float(cols["y_um"][i])),
                        repr(float(cols["heading_rad"][i])),
                        int(cols["heading_resolved"][i]),
                        repr(float(cols["confidence"][i])),
                        cols["status"][i],
                    ]
                )


def read_track(path: str | PathLike) -> dict[str, NDArray]:
    """Read a trajectory written by :func:`track_video` (CSV or NPZ).

    Parameters
    ----------
    path : str or path-like
        A ``.csv`` or ``.npz`` file.

    Returns
    -------
    dict of str to ndarray
        The columns of :data:`TRACK_COLUMNS` (positions in µm, as in the file).

    Raises
    ------
    VisionError
        If the file is missing, of another format, or lacks a column.
    """
    path = Path(path)
    if not path.is_file():
        raise VisionError(f"no trajectory file at {path}")
    suffix = path.suffix.lower()
    try:
        if suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                out = {c: z[c] for c in TRACK_COLUMNS}
        elif suffix == ".csv":
            with path.open(encoding="utf-8") as fh:
                lines = [ln for ln in fh if not ln.startswith("#")]
            rd = csv.DictReader(lines)
            if rd.fieldnames is None or any(c not in rd.fieldnames for c in TRACK_COLUMNS):
                raise VisionError(f"{path} lacks the columns {TRACK_COLUMNS}")
            rows = list(rd)
            out = {
                "frame": np.array([int(r["frame"]) for r in rows], dtype=np.int64),
                "status": np.array([r["status"] for r in rows], dtype="<U9"),
                "heading_resolved": np.array(
                    [bool(int(r["heading_resolved"])) for r in rows], dtype=bool
                ),
            }
            for c in ("t_s", "x_um", "y_um", "heading_rad", "confidence"):
                out[c] = np.array([float(r[c]) for r in rows], dtype=float)
        else:
            raise VisionError(f"trajectory files are .csv or .npz, got {path.name!r}")
    except (KeyError, ValueError, OSError) as exc:
        if isinstance(exc, VisionError):
            raise
        raise VisionError(f"cannot read trajectory {path}: {exc}") from exc
    return {c: out[c] for c in TRACK_COLUMNS}


def _write_all(rows: list[Measurement], outs: list[Path], um_per_px: float, fps, src) -> None:
    meta = {"um_per_px": um_per_px, "fps": fps, "source": src.name}
    for o in outs:
        _write_track(rows, o, meta)


def track_video(
    path: str | PathLike,
    *,
    um_per_px: float,
    fps: float | None = None,
    out: str | PathLike | Sequence[str | PathLike],
    progress: bool = True,
    center: tuple[float, float] = (0.0, 0.0),
    max_frames: int | None = None,
    tracker: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Track a robot in a video file and write its trajectory.

    Parameters
    ----------
    path : str or path-like
        Any video OpenCV can read.
    um_per_px : float
        Image scale, µm per pixel.
    fps : float, optional
        Frame rate, 1/s (default: read from the file; an error if the file has none).
    out : path or sequence of paths
        Trajectory file(s): ``.csv`` and/or ``.npz``. Columns: ``frame, t_s, x_um, y_um,
        heading_rad, heading_resolved, confidence, status`` (see :class:`Measurement`). For
        SVR/VRFT training keep the rows whose status is ``"ok"``.
    progress : bool
        Show a tqdm progress bar on stderr.
    center : tuple of float
        World point (m) at the image centre.
    max_frames : int, optional
        Stop after this many frames.
    tracker : dict, optional
        Further keyword arguments of :class:`RobotTracker` (geometry, ``smoothing``, ...).

    Returns
    -------
    dict
        Summary: ``frames`` tracked, ``frames_expected`` (from the container, may be 0),
        ``fps``, ``um_per_px``, ``duration_s``, ``status_counts``, ``ok_fraction``,
        ``complete`` (False when decoding stopped early), ``error`` (the reason or None),
        ``out`` (written files), ``columns``.

    Raises
    ------
    VisionError
        If the file is missing, cannot be opened or holds no decodable frame.
    ConfigError
        If an argument is invalid (scale, fps, output suffix, tracker options).
    """
    import cv2

    um_per_px = _positive("um_per_px", um_per_px)
    outs = [Path(out)] if isinstance(out, str | PathLike) else [Path(o) for o in out]
    if not outs:
        raise ConfigError("out must name at least one .csv or .npz file")
    for o in outs:
        if o.suffix.lower() not in (".csv", ".npz"):
            raise ConfigError(f"out must end in .csv or .npz, got {o.name!r}")
    if max_frames is not None and (not isinstance(max_frames, int) or max_frames < 1):
        raise ConfigError(f"max_frames must be a positive integer, got {max_frames!r}")
    src = Path(path)
    if not src.is_file():
        raise VisionError(f"no video file at {src}")
    cap = cv2.VideoCapture(str(src))
    interrupted = False
    rows: list[Measurement] = []
    try:
        if not cap.isOpened():
            raise VisionError(
                f"OpenCV cannot open {src} as a video (corrupt or unsupported format); "
                "re-encode it, e.g. ffmpeg -i in -c:v mjpeg out.avi"
            )
        file_fps = cap.get(cv2.CAP_PROP_FPS)
        if fps is None:
            if not (math.isfinite(file_fps) and file_fps > 0):
                raise ConfigError(f"{src} does not state its frame rate: pass fps (--fps)")
            fps = float(file_fps)
        else:
            fps = _positive("fps", fps)
        expected = int(max(0, cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0))
        trk = RobotTracker(um_per_px, fps=fps, center=center, **(tracker or {}))
        error: str | None = None
        from tqdm.auto import tqdm

        total = expected if expected > 0 else None
        if max_frames is not None and total is not None:
            total = min(total, max_frames)
        with tqdm(total=total, disable=not progress, unit="frame", desc=src.name) as bar:
            while max_frames is None or len(rows) < max_frames:
                try:
                    ok, frame = cap.read()
                except cv2.error as exc:  # a decoder failure mid-file
                    error = f"decoding stopped at frame {len(rows)}: {exc}"
                    break
                if not ok or frame is None:
                    if expected and len(rows) < expected:
                        error = (
                            f"decoding stopped at frame {len(rows)} of {expected} "
                            "(truncated or corrupt file)"
                        )
                    break
                try:
                    m = trk.update(frame, t=len(rows) / fps)
                except Exception as exc:  # keep what was tracked; the summary says why
                    error = f"frame {len(rows)} unusable: {type(exc).__name__}: {exc}"
                    warnings.warn(
                        f"{src}: {error}; writing the {len(rows)} frames before it",
                        RuntimeWarning,
                        stacklevel=2,
                    )
                    break
                rows.append(m)
                bar.update(1)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        cap.release()
    if interrupted and rows:
        _write_all(rows, outs, um_per_px, fps, src)
        raise KeyboardInterrupt(f"interrupted after {len(rows)} frames; written to {outs}")
    if not rows:
        raise VisionError(f"{src} holds no decodable frame" + (f" ({error})" if error else ""))
    _write_all(rows, outs, um_per_px, fps, src)
    counts = {s: 0 for s in STATUSES}
    for m in rows:
        counts[m.status] += 1
    return {
        "video": str(src),
        "frames": len(rows),
        "frames_expected": expected,
        "fps": fps,
        "um_per_px": um_per_px,
        "duration_s": len(rows) / fps,
        "status_counts": counts,
        "ok_fraction": counts["ok"] / len(rows),
        "complete": error is None,
        "error": error,
        "out": [str(o) for o in outs],
        "columns": list(TRACK_COLUMNS),
    }
