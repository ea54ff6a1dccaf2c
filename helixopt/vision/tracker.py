"""OpenCV tracking of a helical microrobot in microscope frames (paper §V).

The paper's camera runs at 30 frames/s and the robot's barycentre is extracted with the standard
OpenCV library. :class:`RobotTracker` finds the robot in each frame: illumination flattening
(:mod:`helixopt.vision.frames`), threshold (Otsu or adaptive), contours, the robot candidate by
size and shape (area, elongation, solidity; :mod:`helixopt.vision.blobs`) and by distance to the
predicted position (gating against impurities), a sub-pixel barycentre from grey-level moments,
the axis from the principal axes of those moments with the head/tail sign resolved by the
direction of motion, a constant-velocity prediction while the robot is lost, a confidence per
frame and an optional Kalman smoother (:mod:`helixopt.vision.kalman`) that attenuates the false
displacement the rotation phase causes (Fig. 12).

Coordinates: world positions in m with ``x`` to the right and ``y`` up (the dish frame), angles
in rad counter-clockwise from ``+x``. Image rows grow downwards; pixel ``(u, v)`` has its centre
at integer coordinates, and ``center`` is the world point at the image centre
``((W - 1) / 2, (H - 1) / 2)``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from helixopt.core.checks import finite, fraction, positive, positive_int, wrap_angle
from helixopt.core.exceptions import ConfigError
from helixopt.vision.blobs import (
    MIN_AREA_FRACTION,
    Candidate,
    edge_centre,
    find_candidates,
    refine,
    silhouette_template,
    split_merged,
)
from helixopt.vision.frames import VisionError, darkness, illumination, to_gray
from helixopt.vision.helix import check_point, helix_geometry
from helixopt.vision.kalman import CV1D, q_for_bandwidth

__all__ = ["Measurement", "RobotTracker", "STATUSES", "VisionError"]

#: Every status a :class:`Measurement` can carry.
STATUSES: tuple[str, ...] = ("ok", "predicted", "lost", "occluded", "edge", "empty")

# -- the robot candidate's score: size, shape and distance to the prediction, each 1 at best ---
#: Log-s.d. of a candidate's area about the expected area once calibrated: a blob twice or half
#: the robot's area scores exp(−½ (ln 2 / 0.4)²) ≈ 0.22, four times 0.002 (rejects impurities
#: and clusters of another size).
AREA_LOG_SIGMA = 0.4
#: The same before calibration, when the expected area is the geometry's estimate only.
AREA_LOG_SIGMA_UNCALIBRATED = 0.6
#: Log-s.d. of the elongation (ratio of principal axes) about the template's: rejects round
#: impurities and blobs of the robot's size but not its shape.
ELONGATION_LOG_SIGMA = 0.35
#: S.d. of the solidity (area / convex-hull area) about the template's: rejects compact blobs
#: and ragged clusters.
SOLIDITY_SIGMA = 0.2
#: A candidate cut by the frame border shows only part of the robot: its area ratio scores 1
#: anywhere in this range; larger blobs are not the robot, smaller ones barely visible ...
EDGE_AREA_RANGE = (0.25, 1.3)
#: ... and outside it the score is log-normal about this ratio with this log-s.d.
EDGE_AREA_CENTRE = 0.6
EDGE_AREA_LOG_SIGMA = 0.4
#: The gate's score is a Gaussian of the distance to the prediction with an s.d. of this
#: fraction of the gate; beyond the gate the score is 0 (an impurity elsewhere is never taken).
GATE_SIGMA_FRACTION = 0.5
#: Default gate: this fraction of the body length plus the distance covered in
#: ``GATE_FRAMES`` frames at the largest plausible speed.
GATE_BODY_FRACTION = 0.25
GATE_FRAMES = 3

# -- learning the silhouette from the first clean detections ------------------------------------
#: Number of clean detections whose median fixes the expected area, elongation and solidity.
CALIBRATION_DETECTIONS = 5
#: Smallest shape score (elongation × solidity) of a detection used for calibration: rejects
#: detections that do not look like the helix.
CALIBRATION_MIN_SHAPE = 0.5
#: Area ratios (detection / geometric template) accepted for calibration, exclusive: the
#: threshold moves the blurred edge, but not by a factor 2.
CALIBRATION_AREA_RANGE = (0.5, 2.0)

# -- status of a detection ------------------------------------------------------------------
#: A calibrated, uncut blob larger than this ratio of the expected area is the robot merged
#: with an impurity too small to cut off: status "occluded".
OCCLUDED_AREA_RATIO = 1.08
#: Blobs above this ratio (close enough to the prediction) are split by a morphological opening
#: (``blobs.split_merged``); a margin above ``OCCLUDED_AREA_RATIO`` keeps the opening for blobs
#: clearly merged with something.
SPLIT_AREA_RATIO = 1.12
#: ... "close enough": within the gate plus this fraction of the body length.
SPLIT_REACH_BODY_FRACTION = 0.5
#: Clean detections with an area ratio strictly inside this band refine the expected shape
#: (a slowly changing focus or threshold); outside it they might be merged or cut.
ADAPT_AREA_RANGE = (0.92, 1.08)
#: Rate of that refinement per clean detection (a 50-frame memory).
ADAPT_RATE = 0.02
#: A border-cut piece with at least this area ratio gives the axis of a track that does not
#: exist yet; a smaller piece's axis is not trusted.
EDGE_AXIS_AREA = 0.5
#: A border-cut piece with an area ratio below this does not update the heading filter: the
#: axis of a short cut piece of helix is unreliable.
EDGE_HEADING_AREA = 0.8
#: Confidence factors of an occluded and of a border-cut detection.
OCCLUDED_CONFIDENCE = 0.6
EDGE_CONFIDENCE = 0.5
#: Floor of the confidence in the filter's measurement variance (∝ 1 / confidence²): keeps a
#: weak detection's variance finite.
MIN_CONFIDENCE_WEIGHT = 0.05
#: Confidence of a prediction right after the last detection; it decays as exp(−age / horizon).
PREDICTED_CONFIDENCE = 0.3

# -- head/tail sign ---------------------------------------------------------------------------
#: Detections the filter needs before the direction of motion may fix the head/tail sign.
SIGN_MIN_DETECTIONS = 5
#: Consecutive detections moving against the axis that flip the sign (one is noise).
SIGN_FLIP_FRAMES = 3

# -- frames and search windows ------------------------------------------------------------------
#: A frame whose brightest pixel is below this grey level is dark (a dropped frame): "empty".
DARK_FRAME_LEVEL = 8
#: A window in which more than this fraction of the pixels is "dark" means the illumination
#: changed (or a uniform frame): the illumination is re-estimated before searching.
MAX_DARK_FRACTION = 0.5
#: The window around the prediction is searched first only when smaller than this fraction of
#: the frame (else the whole frame is as cheap) ...
MAX_WINDOW_FRACTION = 0.8
#: ... and at least this many px on a side. It holds the silhouette at the predicted heading
#: (its half-length and half-width, rotated) plus ``WINDOW_MARGIN_PX`` plus how far the robot
#: may have strayed from the prediction: ``WINDOW_BODY_FRACTION`` of the body length (TS:
#: 7.5 µm, five times the rotation-phase false displacement) plus the distance covered at the
#: filtered speed in ``GATE_FRAMES`` frames and the time since the last detection, at most the
#: gate. So its area follows the robot's (TS at 0.5 µm/px: about a sixth of 640 × 480), not
#: the frame's; when the robot is not found in it, or the window cuts the best blob, the whole
#: frame is searched (measured: half this reach already needs the whole frame at 250 µm/s).
MIN_WINDOW_SIDE = 8
WINDOW_MARGIN_PX = 4
WINDOW_BODY_FRACTION = 0.1
#: Adaptive threshold: the offset below the local mean is this fraction of ``min_contrast``.
ADAPTIVE_OFFSET_FRACTION = 0.5
#: Bandwidth (Hz) of the predictor when ``smoothing`` is off (the velocity for predictions).
PREDICTOR_BANDWIDTH = 2.0


def _shape_score(elong: float, solidity: float, elong0: float, sol0: float) -> float:
    """Score (0 … 1) of a blob's elongation and solidity against the expected ones."""
    s_el = math.exp(-0.5 * (math.log(elong / elong0) / ELONGATION_LOG_SIGMA) ** 2)
    s_so = math.exp(-0.5 * ((solidity - sol0) / SOLIDITY_SIGMA) ** 2)
    return s_el * s_so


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
        Largest plausible robot speed, m/s; sets the default gate and caps the filtered speed
        that sizes the search window around the prediction.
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
    lateral : {"barycentre", "extent"}
        Across the axis: the barycentre, or the blob's extent's midpoint (which a tilt keeps).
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
        lateral: str = "barycentre",
    ) -> None:
        self.um_per_px = positive(um_per_px, "um_per_px")
        self.fps = positive(fps, "fps")
        self.center = check_point(center, "center")
        self.geometry = helix_geometry(length, radius, pitch, turns, wire_radius)
        if isinstance(threshold, str):
            if threshold not in ("otsu", "adaptive"):
                raise ConfigError(
                    f"threshold must be 'otsu', 'adaptive' or a darkness in (0, 1), "
                    f"got {threshold!r}"
                )
        else:
            tv = fraction(threshold, "threshold")
            if tv <= 0 or tv >= 1:
                raise ConfigError(f"threshold must lie in (0, 1), got {threshold!r}")
            threshold = tv
        self.threshold = threshold
        self.min_contrast = fraction(min_contrast, "min_contrast")
        if not 0 < self.min_contrast < 1:
            raise ConfigError(f"min_contrast must lie in (0, 1), got {min_contrast!r}")
        self.smoothing = None if smoothing is None else positive(smoothing, "smoothing")
        self.measurement_noise = positive(measurement_noise, "measurement_noise")
        self.heading_noise = positive(heading_noise, "heading_noise")
        self.predict_horizon = positive(predict_horizon, "predict_horizon", allow_zero=True)
        self.max_speed = positive(max_speed, "max_speed")
        L = self.geometry["length"]
        self.gate = (
            GATE_BODY_FRACTION * L + GATE_FRAMES * self.max_speed / self.fps
            if gate is None
            else positive(gate, "gate")
        )
        self.com_offset = finite(com_offset, "com_offset")
        self.adapt = bool(adapt)
        self.min_score = fraction(min_score, "min_score")
        self.sign_speed = positive(sign_speed, "sign_speed", allow_zero=True)
        self.background_every = positive_int(background_every, "background_every")
        if lateral not in ("barycentre", "extent"):
            raise ConfigError(f"lateral must be 'barycentre' or 'extent', got {lateral!r}")
        self.lateral = lateral
        self._s = self.um_per_px * 1e-6  # m per px
        self._tmpl = silhouette_template(self.geometry, self._s)
        self._template_shape = (self._tmpl.area, self._tmpl.elong, self._tmpl.solidity)
        self.reset()

    def reset(self) -> None:
        """Forget the track (keeps the configuration and the learned shape)."""
        self._k = -1
        self._bg: NDArray[np.uint8] | None = None
        self._bg_age = 0
        self._t_last: float | None = None
        self._t_found: float | None = None
        r_pos = self.measurement_noise**2
        bw = self.smoothing if self.smoothing is not None else PREDICTOR_BANDWIDTH
        dt = 1.0 / self.fps
        self._fx = CV1D(q_for_bandwidth(bw, r_pos, dt), r_pos)
        self._fy = CV1D(q_for_bandwidth(bw, r_pos, dt), r_pos)
        r_h = self.heading_noise**2
        self._fh = CV1D(q_for_bandwidth(bw, r_h, dt), r_h)
        self._live = False
        self._area0, self._elong0, self._sol0 = self._template_shape
        self._calib: list[tuple[float, float, float]] = []
        self._calibrated = not self.adapt
        self._heading: float | None = None
        self._resolved = False
        self._disagree = 0

    def rescale_shape(self, area: float, elong: float, solidity: float) -> None:
        """Scale the expected silhouette (template, learned) by factors > 0: a view's tilt."""
        fa, fe, fs = (positive(v, "a rescale_shape factor") for v in (area, elong, solidity))
        self._calib = [(a * fa, e * fe, so * fs) for a, e, so in self._calib]
        a0, e0, s0 = self._template_shape
        self._template_shape = (a0 * fa, e0 * fe, s0 * fs)
        self._area0, self._elong0, self._sol0 = self._area0 * fa, self._elong0 * fe, self._sol0 * fs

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

    def _window_half(self, t: float) -> tuple[float, float]:
        """Half-sizes (px, columns and rows) of the window searched first at time ``t``."""
        assert self._t_found is not None
        speed = min(math.hypot(self._fx.v, self._fy.v), self.max_speed)
        frames = GATE_FRAMES + (t - self._t_found) * self.fps
        reach = WINDOW_BODY_FRACTION * self.geometry["length"] + frames * speed / self.fps
        reach = min(reach, self.gate) / self._s + WINDOW_MARGIN_PX
        a = self._tmpl.half_extent_px + abs(self.com_offset) / self._s
        b = self._tmpl.half_width_px
        c, s = abs(math.cos(self._fh.x)), abs(math.sin(self._fh.x))
        return a * c + b * s + reach, a * s + b * c + reach

    def _binary(
        self, gray: NDArray[np.uint8], dark: NDArray[np.uint8], roi: tuple[int, int, int, int]
    ) -> NDArray[np.uint8] | None:
        floor = int(round(255 * self.min_contrast))
        if int(dark.max()) < floor:
            return None
        if self.threshold == "otsu":
            th, bw = cv2.threshold(dark, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
            if th < floor:  # Otsu's cut is below the floor: cut at the floor instead
                _, bw = cv2.threshold(dark, floor, 255, cv2.THRESH_BINARY)
        elif self.threshold == "adaptive":
            u0, v0, u1, v1 = roi
            block = 2 * int(self._tmpl.half_px) + 1
            block = max(3, min(block, 2 * (min(v1 - v0, u1 - u0) // 2) - 1))
            c = 255 * self.min_contrast * ADAPTIVE_OFFSET_FRACTION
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
        return cast("NDArray[np.uint8]", bw)  # cv2 types its results MatLike: uint8 in, uint8 out

    def _score(self, c: Candidate, pred: tuple[float, float] | None) -> float:
        ra = c.area / self._area0
        if c.edge:
            # a partial view: only an upper bound on the area, shape is unreliable
            lo, hi = EDGE_AREA_RANGE
            if lo <= ra <= hi:
                s_area = 1.0
            else:
                s_area = math.exp(
                    -0.5 * (math.log(ra / EDGE_AREA_CENTRE) / EDGE_AREA_LOG_SIGMA) ** 2
                )
            s_shape = 1.0
        else:
            sig = AREA_LOG_SIGMA if self._calibrated else AREA_LOG_SIGMA_UNCALIBRATED
            s_area = math.exp(-0.5 * (math.log(ra) / sig) ** 2)
            s_shape = _shape_score(c.elong, c.solidity, self._elong0, self._sol0)
        s_gate = 1.0
        if pred is not None:
            d = math.hypot(c.cu - pred[0], c.cv - pred[1]) * self._s
            if d > self.gate:
                return 0.0
            s_gate = math.exp(-0.5 * (d / (GATE_SIGMA_FRACTION * self.gate)) ** 2)
        return s_area * s_shape * s_gate

    def _calibrate(self, c: Candidate) -> None:
        """Learn the silhouette's area and shape from the first five clean detections.

        The template's area depends on where the threshold cuts the blurred edge, which the
        geometry alone cannot tell; the median of five detections whose elongation and
        solidity match the template (and whose area is within a factor 2) fixes it.
        """
        a0, e0, s0 = self._template_shape
        lo, hi = CALIBRATION_AREA_RANGE
        if _shape_score(c.elong, c.solidity, e0, s0) < CALIBRATION_MIN_SHAPE or not (
            lo < c.area / a0 < hi
        ):
            return
        self._calib.append((c.area, c.elong, c.solidity))
        if len(self._calib) >= CALIBRATION_DETECTIONS:
            arr = np.median(np.array(self._calib), axis=0)
            self._area0, self._elong0, self._sol0 = (float(q) for q in arr)
            self._calibrated = True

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
        gray = to_gray(frame)
        self._k += 1
        k = self._k
        if t is None:
            t = k / self.fps
        else:
            t = finite(t, "t")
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

        h, w = shape
        full = (0, 0, w, h)
        rois = [full]
        if pred_px is not None:
            ru, rv = self._window_half(t)
            u0 = max(0, int(pred_px[0] - ru))
            v0 = max(0, int(pred_px[1] - rv))
            u1 = min(w, int(pred_px[0] + ru) + 1)
            v1 = min(h, int(pred_px[1] + rv) + 1)
            side = min(u1 - u0, v1 - v0)
            if side >= MIN_WINDOW_SIDE and (u1 - u0) * (v1 - v0) < MAX_WINDOW_FRACTION * w * h:
                rois = [(u0, v0, u1, v1), full]

        # a dropped frame: nothing to see (a bright pixel in the window settles it)
        u0, v0, u1, v1 = rois[0]
        if int(gray[v0:v1, u0:u1].max()) < DARK_FRAME_LEVEL and (
            len(rois) == 1 or int(gray.max()) < DARK_FRAME_LEVEL
        ):
            return self._not_found(t, k, empty=True)

        # illumination: re-estimated periodically, and once more when nothing is found
        old_bg = self._bg
        refreshed = False
        if self._bg is None or self._bg.shape != shape or self._bg_age >= self.background_every:
            self._bg = illumination(gray, self.geometry["radius"], self._s)
            self._bg_age = 0
            refreshed = True
        self._bg_age += 1

        foreground = False
        for _attempt in range(2):
            found, foreground, refreshed = self._search(gray, rois, pred_px, shape, refreshed)
            if found is not None:
                return self._found(*found, t, k, shape)
            if refreshed:
                break
            self._bg = illumination(gray, self.geometry["radius"], self._s)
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
    ) -> tuple[tuple[Candidate, NDArray[np.uint8], tuple[int, int, int, int]] | None, bool, bool]:
        """Look for the robot in the windows ``rois`` (the last is the whole frame)."""
        assert self._bg is not None
        h, w = shape
        full = rois[-1]
        foreground = False
        for roi in rois:
            dark = darkness(gray, self._bg, roi)
            bw = self._binary(gray, dark, roi)
            if bw is not None and not refreshed:
                a_roi = (roi[2] - roi[0]) * (roi[3] - roi[1])
                if cv2.countNonZero(bw) > MAX_DARK_FRACTION * a_roi:
                    # mostly "dark": the illumination changed (or a uniform frame); re-estimate
                    self._bg = illumination(gray, self.geometry["radius"], self._s)
                    self._bg_age = 1
                    refreshed = True
                    dark = darkness(gray, self._bg, roi)
                    bw = self._binary(gray, dark, roi)
            if bw is None:
                continue
            min_area = MIN_AREA_FRACTION * self._area0
            cands, blobs = find_candidates(bw, roi, shape, min_area, self._tmpl.noise_area)
            foreground = foreground or blobs > 0
            if not cands:
                continue
            extra = []
            for c in cands:
                if (
                    self._calibrated
                    and c.area > SPLIT_AREA_RATIO * self._area0
                    and (
                        pred_px is None
                        or math.hypot(c.cu - pred_px[0], c.cv - pred_px[1]) * self._s
                        < self.gate + SPLIT_REACH_BODY_FRACTION * self.geometry["length"]
                    )
                ):
                    extra.extend(split_merged(c, roi, shape, self._tmpl, min_area))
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
        c: Candidate,
        dark: NDArray[np.uint8],
        roi: tuple[int, int, int, int],
        t: float,
        k: int,
        shape: tuple[int, int],
    ) -> Measurement:
        cu, cv_, ang_img = refine(c, dark, roi)
        if self.lateral == "extent" and not c.edge:  # a border-cut blob's extent is partial
            q = c.contour.reshape(-1, 2) @ (nu := -math.sin(ang_img), nv := math.cos(ang_img))
            mid = 0.5 * (float(q.min()) + float(q.max()))
            mid += (roi[0] + c.offset[0] - cu) * nu + (roi[1] + c.offset[1] - cv_) * nv
            cu, cv_ = cu + mid * nu, cv_ + mid * nv
        if c.edge:
            if self._live:
                ang_ref = -self._fh.x
            elif c.area > EDGE_AXIS_AREA * self._area0:
                ang_ref = ang_img
            else:
                ang_ref = None
            if ang_ref is not None:
                pred = self._to_pixel(self._fx.x, self._fy.x, shape) if self._live else None
                half = self._tmpl.half_extent_px
                cu, cv_ = edge_centre(c, roi, shape, (cu, cv_), ang_ref, pred, half)
        x, y = self._to_world(cu, cv_, shape)
        axis = -ang_img  # rows grow downwards: flip to the world's y-up convention
        ra = c.area / self._area0
        if c.split or (self._calibrated and not c.edge and ra > OCCLUDED_AREA_RATIO):
            # separated from an impurity, or merged with one too small to cut off
            status = "occluded"
            conf = OCCLUDED_CONFIDENCE * c.score
        elif c.edge:
            status = "edge"
            conf = EDGE_CONFIDENCE * min(1.0, ra) * c.score
        else:
            status = "ok"
            conf = c.score
            if not self._calibrated:
                self._calibrate(c)
            elif self.adapt and ADAPT_AREA_RANGE[0] < ra < ADAPT_AREA_RANGE[1]:
                self._area0 += ADAPT_RATE * (c.area - self._area0)
                self._elong0 += ADAPT_RATE * (c.elong - self._elong0)
                self._sol0 += ADAPT_RATE * (c.solidity - self._sol0)
        conf = float(min(1.0, max(0.0, conf)))

        # head/tail sign: continuity first, then the direction of motion
        if self._heading is not None:
            ref = self._fh.x if self._live else self._heading
            if math.cos(axis - ref) < 0:
                axis += math.pi
            axis = ref + wrap_angle(axis - ref)
        if self.com_offset:
            x += self.com_offset * math.cos(axis)
            y += self.com_offset * math.sin(axis)

        axis = self._filter(x, y, axis, conf, c.edge and ra < EDGE_HEADING_AREA, t)

        if self.smoothing is not None:
            ox, oy, oh = self._fx.x, self._fy.x, self._fh.x
        else:
            ox, oy, oh = x, y, axis
        return Measurement(
            t=t,
            x=ox,
            y=oy,
            heading=wrap_angle(oh),
            confidence=conf,
            status=status,
            frame=k,
            heading_resolved=self._resolved,
            raw_x=x,
            raw_y=y,
            raw_heading=wrap_angle(axis),
            area=float(c.area),
        )

    def _filter(
        self, x: float, y: float, axis: float, conf: float, hold_heading: bool, t: float
    ) -> float:
        """Feed a detection to the filters, fix the head/tail sign; return the (signed) axis."""
        r_pos = self.measurement_noise**2 / max(conf, MIN_CONFIDENCE_WEIGHT) ** 2
        r_h = self.heading_noise**2 / max(conf, MIN_CONFIDENCE_WEIGHT) ** 2
        if not self._live:
            self._fx.reset(x, r_pos)
            self._fy.reset(y, r_pos)
            self._fh.reset(axis, r_h)
            self._disagree = 0
        else:
            self._fx.update(x, r_pos)
            self._fy.update(y, r_pos)
            if hold_heading:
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
        if self._fx.n >= SIGN_MIN_DETECTIONS and math.hypot(vx, vy) > self.sign_speed:
            if math.cos(self._fh.x - math.atan2(vy, vx)) < 0:
                self._disagree += 1
                if self._disagree >= SIGN_FLIP_FRAMES:
                    self._fh.x += math.pi
                    axis += math.pi
                    self._disagree = 0
                    self._resolved = True
            else:
                self._disagree = 0
                self._resolved = True
        self._heading = self._fh.x

        return axis

    def _not_found(self, t: float, k: int, *, empty: bool) -> Measurement:
        if self._live:
            assert self._t_found is not None
            age = t - self._t_found
            conf = PREDICTED_CONFIDENCE * math.exp(-age / max(self.predict_horizon, 1e-9))
            return Measurement(
                t=t,
                x=self._fx.x,
                y=self._fy.x,
                heading=wrap_angle(self._fh.x),
                confidence=float(conf),
                status="empty" if empty else "predicted",
                frame=k,
                heading_resolved=self._resolved,
            )
        nan = float("nan")
        heading = nan if self._heading is None else wrap_angle(self._heading)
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
