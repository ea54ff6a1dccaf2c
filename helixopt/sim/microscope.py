"""The simulated microscope: bright-field frames of a helical microrobot among impurities.

:class:`MicroscopeRenderer` draws grayscale frames as a bright-field microscope sees them: the
dark silhouette of a helix of length ``L``, radius ``R``, pitch ``λ`` and ``N`` turns, projected
onto the image plane at its current rotation phase (so the outline, and with it the barycentre,
changes as the robot spins), uneven illumination, blur, sensor noise, moving impurities and
impurities stuck to the robot (Fig. 10). :func:`synthetic_video` renders a sequence with its
ground truth (:class:`SyntheticVideo`). This is the simulated world; the tracker that reads the
frames (:mod:`helixopt.vision.tracker`) runs unchanged on real videos.

Coordinates: world positions in m with ``x`` to the right and ``y`` up (the dish frame), angles
in rad counter-clockwise from ``+x``. Image rows grow downwards; pixel ``(u, v)`` has its centre
at integer coordinates, and ``center`` is the world point at the image centre
``((W - 1) / 2, (H - 1) / 2)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, cast

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from helixopt.core.checks import finite, fraction, positive
from helixopt.core.exceptions import ConfigError
from helixopt.sim.sensor_noise import rounded_gaussian_parts
from helixopt.vision.blur import blur_reach, gaussian_blur_u8
from helixopt.vision.helix import (
    check_point,
    helix_axial_points,
    helix_body_points,
    helix_geometry,
)

__all__ = ["MicroscopeRenderer", "SyntheticVideo", "synthetic_video"]

#: Noise banks: this many pre-drawn Gaussian fields, each larger than the frame by ...
NOISE_BANKS = 4
#: ... this many pixels, so a random crop of a bank is a fresh-looking noise field.
NOISE_PAD_PX = 32
#: Noisy backgrounds (the illumination plus a crop of a bank) kept ready: the frame outside the
#: drawn objects is one of them, picked at random per frame.
NOISY_BACKGROUNDS = 16
_INV255 = 1.0 / 255.0
_POSE_NAMES = ("x", "y", "heading", "phase", "wobble", "com_offset")
#: Pixels added around an object's analytic extent (anti-aliasing and rounding).
_EXTENT_SLACK_PX = 3
#: Composing one more region costs about as much as this many pixels of a region: the regions
#: are packed into one buffer and composed at once (≈ 2.5-3 ns per pixel), and copying a region
#: in and out costs ≈ 9 µs (measured: TS robot and 20 impurities at 640 × 480).
_REGION_COST_PX = 3000
#: When the regions around the drawn objects would cost more than composing this fraction of
#: the frame, the frame is composed as a whole (a pack costs a little more per pixel).
_WHOLE_FRAME_FRACTION = 0.8


def _blur_drawn(mask: NDArray[np.uint8], sigma: float) -> NDArray[np.uint8]:
    """Gaussian blur of a mask that is zero except where something was drawn.

    Only the bounding box of the drawn pixels, grown by the kernel radius, is filtered: outside
    it the full-frame blur is zero anyway, and inside it the result is the same to the bit
    (the margin holds zeros, so the border rule does not matter). A robot fills a few percent
    of a 640×480 frame, so this is several times cheaper than blurring the frame.
    """
    box = cv2.boundingRect(mask)
    if box[2] == 0 or box[3] == 0:
        return mask
    r = int(math.ceil(4.0 * sigma)) + 2
    x0, y0 = max(box[0] - r, 0), max(box[1] - r, 0)
    x1 = min(box[0] + box[2] + r, mask.shape[1])
    y1 = min(box[1] + box[3] + r, mask.shape[0])
    if (x1 - x0) * (y1 - y0) > 0.5 * mask.size:
        return gaussian_blur_u8(mask, sigma)
    out = np.zeros_like(mask)
    gaussian_blur_u8(mask[y0:y1, x0:x1], sigma, dst=out[y0:y1, x0:x1])
    return out


def _merge_regions(
    boxes: list[tuple[int, int, int, int]], grow: int, width: int, height: int
) -> list[tuple[int, int, int, int]]:
    """Grow the boxes ``(u0, v0, u1, v1)`` by ``grow`` px, clip them to the frame, merge overlaps.

    Returns disjoint regions that hold every drawn pixel plus ``grow`` px of margin, or the
    whole frame when composing them would cost more than ``_WHOLE_FRAME_FRACTION`` of it
    (each region counted ``_REGION_COST_PX`` more). Boxes that overlap or touch are merged
    into their bounding box; passes over the boxes sorted by ``u0`` repeat until none merges,
    so the result is disjoint.
    """
    rs = []
    for u0, v0, u1, v1 in boxes:
        b = (max(u0 - grow, 0), max(v0 - grow, 0), min(u1 + grow, width), min(v1 + grow, height))
        if b[0] < b[2] and b[1] < b[3]:
            rs.append(b)
    merged = len(rs) > 1
    while merged:
        merged = False
        rs.sort()
        out: list[list[int]] = []
        for u0, v0, u1, v1 in rs:
            for r in out:  # kept boxes start left of u0: test their right end first
                if r[2] >= u0 and r[0] <= u1 and r[1] <= v1 and v0 <= r[3]:
                    r[1], r[2], r[3] = min(r[1], v0), max(r[2], u1), max(r[3], v1)
                    merged = True
                    break
            else:
                out.append([u0, v0, u1, v1])
        rs = [(a, b, c, d) for a, b, c, d in out]
    cost = sum((r[2] - r[0]) * (r[3] - r[1]) for r in rs) + _REGION_COST_PX * len(rs)
    if cost > _WHOLE_FRAME_FRACTION * width * height:
        return [(0, 0, width, height)]
    return rs


def _shelves(sizes: list[tuple[int, int]], width: int) -> tuple[list[tuple[int, int]], int, int]:
    """Pack boxes of ``sizes`` (w, h) on shelves at most ``width`` wide (or the widest box).

    Returns the offset ``(x, y)`` of each box and the height and width of the pack. Boxes go
    tallest first, left to right; a shelf is as tall as its first box.
    """
    limit = max(width, max(w for w, _ in sizes))
    place = [(0, 0)] * len(sizes)
    x = y = shelf = pw = 0
    for i in sorted(range(len(sizes)), key=lambda i: -sizes[i][1]):
        w, h = sizes[i]
        if x + w > limit:
            x, y, shelf = 0, y + shelf, 0
        place[i] = (x, y)
        x += w
        shelf = max(shelf, h)
        pw = max(pw, x)
    return place, y + shelf, pw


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
        frame). If False (default), noise comes from pre-drawn fields with the same per-pixel
        statistics, and the cost of a frame scales with the area of the drawn objects: around
        each object (robot, impurity; its extent plus the blur's reach) the frame is composed
        with a random crop of one of ``NOISE_BANKS`` noise fields, re-drawn for every frame;
        elsewhere it is one of ``NOISY_BACKGROUNDS`` pre-composed noisy backgrounds, picked at
        random per frame. Every pixel of every frame carries N(0, noise²) noise (rounded); the
        noise of the empty background repeats among those frames, the noise on and around the
        robot does not.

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
        self.um_per_px = positive(um_per_px, "um_per_px")
        self.noise = positive(noise, "noise", allow_zero=True)
        self.illumination = fraction(illumination, "illumination")
        if self.illumination >= 1:
            raise ConfigError("illumination must be < 1 (1 would make parts of the frame black)")
        self.blur = positive(blur, "blur", allow_zero=True)
        self.brightness = positive(brightness, "brightness")
        if self.brightness > 255:
            raise ConfigError(f"brightness must be ≤ 255 grey levels, got {brightness!r}")
        self.contrast = fraction(contrast, "contrast")
        self.impurity_contrast = fraction(impurity_contrast, "impurity_contrast")
        self.fresh_noise = bool(fresh_noise)
        self.seed = int(seed)
        self._rng = np.random.default_rng(self.seed)
        self._background = self._make_background()
        self._mask = np.zeros((self.height, self.width), np.uint8)
        self._dirty: list[tuple[int, int, int, int]] = []  # mask windows drawn in the last frame
        self._scratch = np.empty((self.height, self.width), np.uint8)  # a region's blurred mask
        self._pack = np.zeros((4, 0, 0), np.uint8)  # packed regions: mask, light, noise + and −
        self._geometry_key: tuple | None = None
        self._geometry: dict = {}
        self._center: tuple[float, float] = (0.0, 0.0)
        self._noise_pos: NDArray[np.uint8] | None = None
        self._noise_neg: NDArray[np.uint8] | None = None
        self._noisy: NDArray[np.uint8] | None = None
        if self.noise > 0 and not self.fresh_noise:
            pad, h, w = NOISE_PAD_PX, self.height, self.width
            self._noise_pos, self._noise_neg = rounded_gaussian_parts(
                self._rng, self.noise, (NOISE_BANKS, h + pad, w + pad)
            )
            self._noisy = np.empty((NOISY_BACKGROUNDS, h, w), np.uint8)
            for i in range(NOISY_BACKGROUNDS):
                self._noisy[i] = self._add_noise(self._background, self._crop(), (0, 0, w, h))

    @property
    def background(self) -> NDArray[np.uint8]:
        """The noiseless illumination field (grey levels), a read-only copy."""
        out = self._background.copy()
        out.flags.writeable = False
        return out

    def _make_background(self) -> NDArray[np.uint8]:
        h, w = self.height, self.width
        # off-centre hot spot (35 %, 40 % of the frame) with quadratic fall-off to the far corner
        cu, cv_ = 0.35 * (w - 1), 0.40 * (h - 1)
        du2 = (np.arange(w, dtype=np.float64) - cu) ** 2
        dv2 = (np.arange(h, dtype=np.float64) - cv_) ** 2
        bg = du2[None, :] + dv2[:, None]  # r², then in place (the same operations, no copies)
        bg /= bg.max()
        bg *= self.illumination
        np.subtract(1.0, bg, out=bg)
        bg *= self.brightness
        return np.clip(np.rint(bg, out=bg), 0, 255, out=bg).astype(np.uint8)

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
        out: NDArray[np.uint8] | None = None,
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
        out : ndarray of uint8, shape (height, width), optional
            Write the frame into this array (a caller that keeps no frames saves allocating
            one per frame); by default a new array.

        Returns
        -------
        ndarray of uint8, shape (height, width)
            The grayscale frame (``out`` when given).
        """
        key = (length, radius, pitch, turns, wire_radius)
        if key != self._geometry_key:  # checked once per geometry, not once per frame
            self._geometry = helix_geometry(length, radius, pitch, turns, wire_radius)
            self._geometry_key = key
            self._axial = helix_axial_points(self._geometry)
            self._pts_f = np.empty((len(self._axial[0]), 2))
            self._pts = np.empty((len(self._axial[0]), 2), np.int32)
        x, y, heading, phase, wobble, com_offset = (
            v if type(v) is float and v - v == 0.0 else finite(v, n)  # finite floats pass
            for v, n in zip((x, y, heading, phase, wobble, com_offset), _POSE_NAMES, strict=True)
        )
        if type(center) is not tuple or center != self._center:
            self._center = check_point(center, "center")
        center = self._center
        mask = self._mask
        for u0, v0, u1, v1 in self._dirty:  # the mask is zero except where the last frame drew
            mask[v0:v1, u0:u1] = 0
        boxes: list[tuple[int, int, int, int]] = []  # drawn extents, px (u0, v0, u1, v1)
        if impurities is not None:
            imp = self._impurity_array("impurities", impurities)
            if len(imp):
                self._draw_discs(mask, imp[:, 0], imp[:, 1], imp[:, 2], imp[:, 3], center, boxes)
        if robot and attached is not None:
            att = self._impurity_array("attached", attached)
            ch, sh = math.cos(heading), math.sin(heading)
            ax = x + att[:, 0] * ch - att[:, 1] * sh
            ay = y + att[:, 0] * sh + att[:, 1] * ch
            self._draw_discs(mask, ax, ay, att[:, 2], att[:, 3], center, boxes)
        if robot:
            # drawn last: where it overlaps an impurity, its own absorption shows
            self._draw_robot(mask, (x, y, heading, phase, wobble, com_offset), center, boxes)

        if self.fresh_noise:
            self._dirty = [(0, 0, self.width, self.height)]
            frame = self._compose_whole(mask)
            return frame if out is None else self._frame_buffer(out, frame)
        grow = int(math.ceil(4.0 * self.blur)) + 3 if self.blur > 0 else 0
        regions = _merge_regions(boxes, grow, self.width, self.height)
        self._dirty = regions
        if self._noisy is None:
            frame = self._frame_buffer(out, self._background)
            crop = None
        else:
            frame = self._frame_buffer(out, self._noisy[int(self._rng.integers(NOISY_BACKGROUNDS))])
            crop = self._crop()
        if len(regions) > 1:
            self._compose_packed(frame, mask, regions, crop)
        elif regions:
            self._compose_region(frame, mask, regions[0], crop)
        return frame

    def _draw_robot(
        self,
        mask: NDArray[np.uint8],
        pose: tuple[float, float, float, float, float, float],
        center: tuple[float, float],
        boxes: list[tuple[int, int, int, int]],
    ) -> None:
        """Draw the helix at ``pose`` (x, y, heading, phase, wobble, com_offset) into ``mask``."""
        x, y, heading, phase, wobble, com_offset = pose
        g = self._geometry
        # body frame -> world: rotate by the wobble cone about the lateral/depth axes, then
        # by the heading about z; keep x, y (orthographic projection along z).
        s, lat, dep = helix_body_points(g, phase, axial=self._axial)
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
        ch, sh = math.cos(heading), math.sin(heading)
        u, v = self.world_to_pixel(x + bx * ch - by * sh, y + bx * sh + by * ch, center)
        buf, pts = self._pts_f, self._pts
        np.multiply(u, 16.0, out=buf[:, 0])
        np.multiply(v, 16.0, out=buf[:, 1])
        np.copyto(pts, np.rint(buf, out=buf), casting="unsafe")
        thick = max(1, int(round(2.0 * g["wire_radius"] / (self.um_per_px * 1e-6))))
        cv2.polylines(mask, [pts], False, int(round(255 * self.contrast)), thick, cv2.LINE_AA, 4)
        e = thick // 2 + _EXTENT_SLACK_PX
        bu, bv, bw, bh = cv2.boundingRect(pts)  # of the points: their min and max (px · 16)
        lo_u, lo_v, hi_u, hi_v = bu >> 4, bv >> 4, (bu + bw - 1) >> 4, (bv + bh - 1) >> 4
        boxes.append((lo_u - e, lo_v - e, hi_u + e + 1, hi_v + e + 1))

    def _compose_region(
        self,
        frame: NDArray[np.uint8],
        mask: NDArray[np.uint8],
        box: tuple[int, int, int, int],
        crop: tuple[int, int, int] | None,
    ) -> None:
        """Write the window ``box`` of ``frame``: light through the blurred mask, plus noise."""
        u0, v0, u1, v1 = box
        noise = None if crop is None else self._noise_window(crop, box)
        win = np.s_[v0:v1, u0:u1]
        self._compose(frame[win], mask[win], self._background[win], noise)

    def _compose(
        self,
        out: NDArray[np.uint8],
        mask: NDArray[np.uint8],
        light: NDArray[np.uint8],
        noise: tuple[NDArray[np.uint8], NDArray[np.uint8]] | None,
    ) -> None:
        """``out = light · (1 − blur(mask) / 255) + noise`` (saturated) on same-shaped views.

        OpenCV works on views of preallocated buffers (``dst=``): no copies, no allocations.
        """
        h, w = mask.shape
        m = self._scratch[:h, :w]
        if self.blur > 0:
            gaussian_blur_u8(mask, self.blur, dst=m)
            cv2.bitwise_not(m, dst=m)
        else:
            cv2.bitwise_not(mask, dst=m)
        if noise is None:
            cv2.multiply(light, m, dst=out, scale=_INV255)
            return
        cv2.multiply(light, m, dst=m, scale=_INV255)
        cv2.add(m, noise[0], dst=m)
        cv2.subtract(m, noise[1], dst=out)

    def _compose_packed(
        self,
        frame: NDArray[np.uint8],
        mask: NDArray[np.uint8],
        boxes: list[tuple[int, int, int, int]],
        crop: tuple[int, int, int] | None,
    ) -> None:
        """Compose several regions at once, packed side by side into one buffer.

        Composing a region has a fixed cost (several OpenCV calls); copying a region into a
        pack costs little. The result is the same to the bit: every drawn pixel lies at least
        ``grow`` (more than the blur's reach) inside its region's inner sides, so the blur
        near them reads zeros whether beyond is the region's reflection or the pack; sides on
        the frame's border get the reflection the frame's blur uses (reflect-101), and a gap
        of the blur's reach keeps that from the neighbours.
        """
        reach = blur_reach(self.blur) if self.blur > 0 else 0
        w_, h_ = self.width, self.height
        pads = [
            (reach * (v0 == 0), reach * (v1 == h_), reach * (u0 == 0), reach * (u1 == w_))
            for u0, v0, u1, v1 in boxes
        ]
        sizes = [
            (u1 - u0 + p[2] + p[3] + reach, v1 - v0 + p[0] + p[1] + reach)
            for (u0, v0, u1, v1), p in zip(boxes, pads, strict=True)
        ]
        place, ph, pw = _shelves(sizes, self.width)
        if self._pack.shape[1] < ph or self._pack.shape[2] < pw:
            shape = (4, max(ph, self._pack.shape[1]), max(pw, self._pack.shape[2]))
            self._pack = np.zeros(shape, np.uint8)
            self._scratch = np.empty(
                (max(shape[1], self.height), max(shape[2], self.width)), np.uint8
            )
        pm, pl, pp, pn = self._pack[:, :ph, :pw]
        pm.fill(0)  # the gaps between regions hold no drawing
        inner = []
        for (u0, v0, u1, v1), (x, y), (top, bot, left, right) in zip(
            boxes, place, pads, strict=True
        ):
            win = np.s_[y + top : y + top + v1 - v0, x + left : x + left + u1 - u0]
            inner.append(win)
            if top or bot or left or right:
                block = np.s_[y : y + top + v1 - v0 + bot, x : x + left + u1 - u0 + right]
                pm[block] = cv2.copyMakeBorder(
                    mask[v0:v1, u0:u1], top, bot, left, right, cv2.BORDER_REFLECT_101
                )
            else:
                pm[win] = mask[v0:v1, u0:u1]
            pl[win] = self._background[v0:v1, u0:u1]
            if crop is not None:
                pp[win], pn[win] = self._noise_window(crop, (u0, v0, u1, v1))
        res = self._pack[0, :ph, :pw]  # the mask is blurred into the scratch: reuse its buffer
        self._compose(res, pm, pl, None if crop is None else (pp, pn))
        for (u0, v0, u1, v1), win in zip(boxes, inner, strict=True):
            frame[v0:v1, u0:u1] = res[win]

    def _frame_buffer(
        self, out: NDArray[np.uint8] | None, src: NDArray[np.uint8]
    ) -> NDArray[np.uint8]:
        """A copy of ``src``: into ``out`` (checked) when given, else a new array."""
        if out is None:
            return src.copy()
        if (
            not isinstance(out, np.ndarray)
            or out.dtype != np.uint8
            or out.shape != src.shape
            or not out.flags.writeable
        ):
            raise ConfigError(
                f"out must be a writeable uint8 array of shape {src.shape}, got "
                f"{getattr(out, 'dtype', type(out).__name__)} {getattr(out, 'shape', '')}"
            )
        np.copyto(out, src)
        return out

    def _crop(self) -> tuple[int, int, int]:
        """A random noise field: bank index and crop offsets (rows, columns)."""
        k = int(self._rng.integers(NOISE_BANKS))
        dy, dx = (int(q) for q in self._rng.integers(0, NOISE_PAD_PX, 2))
        return k, dy, dx

    def _add_noise(
        self, img: NDArray[np.uint8], crop: tuple[int, int, int], box: tuple[int, int, int, int]
    ) -> NDArray[np.uint8]:
        """``img`` (the frame's window ``box``) plus the noise field ``crop``, saturated."""
        pos, neg = self._noise_window(crop, box)
        # cv2 types its results MatLike: uint8 in, uint8 out
        return cast("NDArray[np.uint8]", cv2.subtract(cv2.add(img, pos), neg))

    def _noise_window(
        self, crop: tuple[int, int, int], box: tuple[int, int, int, int]
    ) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
        """The positive and negative noise parts for the frame's window ``box`` (views)."""
        assert self._noise_pos is not None and self._noise_neg is not None
        k, dy, dx = crop
        u0, v0, u1, v1 = box
        sl = (k, slice(dy + v0, dy + v1), slice(dx + u0, dx + u1))
        return self._noise_pos[sl], self._noise_neg[sl]

    def _compose_whole(self, mask: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """The whole frame with fresh noise for every pixel (``fresh_noise=True``)."""
        if self.blur > 0:
            mask = _blur_drawn(mask, self.blur)
        # cv2 types its results MatLike: uint8 in, uint8 out
        frame = cast(
            "NDArray[np.uint8]",
            cv2.multiply(self._background, cv2.bitwise_not(mask), scale=_INV255),
        )
        if self.noise > 0:
            n = np.rint(self._rng.normal(0.0, self.noise, frame.shape))
            frame = np.clip(frame + n, 0, 255).astype(np.uint8)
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

    def _draw_discs(
        self,
        mask: NDArray[np.uint8],
        x: ArrayLike,
        y: ArrayLike,
        r: ArrayLike,
        absorb: ArrayLike,
        center: tuple[float, float],
        boxes: list[tuple[int, int, int, int]],
    ) -> None:
        u, v = self.world_to_pixel(x, y, center)
        rp = np.asarray(r) / (self.um_per_px * 1e-6)
        lim = 4 * max(self.width, self.height)
        keep = ~((np.abs(u) > lim) | (np.abs(v) > lim) | (u + rp < -2) | (v + rp < -2))
        cu = np.rint(u[keep] * 16).astype(np.int64)
        cv_ = np.rint(v[keep] * 16).astype(np.int64)
        cr = np.maximum(1, np.rint(rp[keep] * 16).astype(np.int64))
        level = np.rint(255 * np.asarray(absorb)[keep]).astype(np.int64)
        for a, b, c, g in zip(cu.tolist(), cv_.tolist(), cr.tolist(), level.tolist(), strict=True):
            cv2.circle(mask, (a, b), c, g, -1, cv2.LINE_AA, 4)
        e = (cr >> 4) + _EXTENT_SLACK_PX
        bu, bv = cu >> 4, cv_ >> 4
        ext = ((bu - e).tolist(), (bv - e).tolist(), (bu + e + 1).tolist(), (bv + e + 1).tolist())
        boxes.extend(zip(*ext, strict=True))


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
    fps = positive(fps, "fps")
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
