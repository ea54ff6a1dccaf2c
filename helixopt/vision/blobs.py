"""Dark blobs in a thresholded frame: robot candidates, their shape, barycentre and axis.

The tracker (:mod:`helixopt.vision.tracker`) decides which candidate is the robot; this module
measures candidates: area, elongation and solidity from the contour, the expected values of the
robot's silhouette from its geometry, a grey-level barycentre and principal axis, the separation
of a robot merged with impurities, and the centre of a robot cut by the frame border. Pixel
coordinates ``(u, v)``: columns, rows; a window ``roi = (u0, v0, u1, v1)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, cast

import cv2
import numpy as np
from numpy.typing import NDArray

from helixopt.vision.helix import helix_body_points

__all__ = [
    "Candidate",
    "Template",
    "blob_shape",
    "edge_centre",
    "find_candidates",
    "refine",
    "silhouette_template",
    "split_merged",
]

#: Rotation phases of the helix averaged in the expected silhouette.
_TEMPLATE_PHASES = 8
#: Smallest blob counted as foreground (not noise), px; or this fraction of the robot's area.
_NOISE_AREA_PX = 12.0
_NOISE_AREA_FRACTION = 0.01
#: Candidates smaller than this fraction of the robot's expected area are rejected (specks,
#: small impurities, noise).
MIN_AREA_FRACTION = 0.15
#: Diameter of the opening that cuts compact impurities off the thin wire, beyond two wire
#: widths, px; then the opened blobs are grown by ``_GROW_PX`` so no halo is left on the robot.
_SPLIT_MARGIN_PX = 3
_GROW_PX = 5
#: Pixels grown around a candidate's mask for the grey-level barycentre (the blurred edge).
_REFINE_PAD_PX = 2
#: The 3 × 3 structuring element of that growth (made once).
_SQUARE3 = np.ones((3, 3), np.uint8)


@dataclass
class Candidate:
    """A dark blob that may be the robot (pixel units, frame coordinates unless noted)."""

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


@dataclass(frozen=True)
class Template:
    """The robot's expected silhouette (mean over rotation phases), px.

    Attributes
    ----------
    area, elong, solidity : float
        Area (px²), elongation (ratio of principal axes) and solidity (area / hull area).
    wire_px : int
        Width of the drawn wire, px.
    half_px : float
        Half the size of a box that holds the robot at any phase, px.
    half_extent_px : float
        Half the silhouette's length along the axis, px.
    half_width_px : float
        Half the silhouette's width across the axis, px.
    noise_area : float
        Smallest blob counted as foreground, px².
    """

    area: float
    elong: float
    solidity: float
    wire_px: int
    half_px: float
    half_extent_px: float
    half_width_px: float
    noise_area: float


def blob_shape(contour: Any) -> tuple[float, float, float]:
    """Area (px²), elongation and solidity of a contour (area 0, shape 1, 1 when empty)."""
    return _shape(contour, cv2.moments(contour))


def _shape(contour: Any, mo: dict) -> tuple[float, float, float]:
    """:func:`blob_shape` from the contour's moments ``mo`` (computed once by the caller)."""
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


def silhouette_template(geometry: dict, m_per_px: float) -> Template:
    """Expected silhouette of the helix ``geometry`` (m) at the scale ``m_per_px``."""
    g = geometry
    s = m_per_px
    half = (0.5 * g["length"] + g["radius"] + 2 * g["wire_radius"]) / s
    size = int(2 * half + 8)
    thick = max(1, int(round(2 * g["wire_radius"] / s)))
    areas, elongs, sols, exts, wids = [], [], [], [], []
    for ph in np.linspace(0, 2 * np.pi, _TEMPLATE_PHASES, endpoint=False):
        sa, la, _ = helix_body_points(g, float(ph))
        pts = np.rint(np.stack([sa / s + size / 2, la / s + size / 2], 1) * 16).astype(np.int32)
        m = np.zeros((size, size), np.uint8)
        cv2.polylines(m, [pts], False, 255, thick, cv2.LINE_8, 4)
        cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        c = max(cs, key=cv2.contourArea)
        a, e, so = blob_shape(c)
        pc = c.reshape(-1, 2).astype(float)
        exts.append(0.5 * (pc[:, 0].max() - pc[:, 0].min() + 1))
        wids.append(0.5 * (pc[:, 1].max() - pc[:, 1].min() + 1))
        areas.append(a)
        elongs.append(e)
        sols.append(so)
    area = float(np.mean(areas))
    return Template(
        area=area,
        elong=float(np.mean(elongs)),
        solidity=float(np.mean(sols)),
        wire_px=thick,
        half_px=half,
        half_extent_px=float(np.mean(exts)),
        half_width_px=float(np.mean(wids)),
        noise_area=max(_NOISE_AREA_PX, _NOISE_AREA_FRACTION * area),
    )


def find_candidates(
    bw: NDArray[np.uint8],
    roi: tuple[int, int, int, int],
    shape: tuple[int, int],
    min_area: float,
    noise_area: float,
) -> tuple[list[Candidate], int]:
    """Blobs of the binary window ``bw`` (at ``roi`` in a frame of ``shape``) of area ≥ min_area.

    Returns
    -------
    list of Candidate, int
        The candidates, and the number of blobs at least ``noise_area`` px² large (foreground).
    """
    cs, _ = cv2.findContours(bw, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    h, w = shape
    u0, v0, _, _ = roi
    out = []
    blobs = 0
    for c in cs:
        if len(c) < 3:
            continue
        # the contour's area equals its moment m00 to the bit (both the shoelace sum of
        # integer points): most blobs are noise specks, measured no further
        a = cv2.contourArea(c)
        if a >= noise_area:
            blobs += 1
        if a < min_area or a <= 0:
            continue
        mo = cv2.moments(c)
        a, e, so = _shape(c, mo)
        x, y, bw_, bh = cv2.boundingRect(c)
        cu = mo["m10"] / mo["m00"] + u0
        cv_ = mo["m01"] / mo["m00"] + v0
        bx0, by0 = x + u0, y + v0
        edge = bx0 <= 0 or by0 <= 0 or bx0 + bw_ >= w or by0 + bh >= h
        out.append(Candidate(c, a, e, so, cu, cv_, edge, (x, y, bw_, bh)))
    return out, blobs


def split_merged(
    c: Candidate,
    roi: tuple[int, int, int, int],
    shape: tuple[int, int],
    template: Template,
    min_area: float,
) -> list[Candidate]:
    """Separate a robot merged with compact impurities by a morphological opening.

    An opening wider than the wire keeps the compact impurities and removes the thin helix;
    what is left after taking them away is the robot (and other thin pieces).
    """
    x, y, w, h = c.bbox
    m = np.zeros((h, w), np.uint8)
    cv2.drawContours(m, [c.contour], -1, 255, -1, offset=(-x, -y))
    d = 2 * template.wire_px + _SPLIT_MARGIN_PX
    ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (d, d))
    blobs = cv2.morphologyEx(m, cv2.MORPH_OPEN, ker)
    blobs = cv2.dilate(blobs, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (_GROW_PX, _GROW_PX)))
    rest = cv2.bitwise_and(m, cv2.bitwise_not(blobs))
    rest = cv2.morphologyEx(rest, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    rest = cast("NDArray[np.uint8]", rest)  # cv2 types its results MatLike: uint8 in, uint8 out
    sub, _ = find_candidates(
        rest, (roi[0] + x, roi[1] + y, 0, 0), shape, min_area, template.noise_area
    )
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


def refine(
    c: Candidate, dark: NDArray[np.uint8], roi: tuple[int, int, int, int]
) -> tuple[float, float, float]:
    """Sub-pixel barycentre (u, v, px in the frame) and axis angle (image, rad mod π).

    The barycentre and axis are the grey-level moments of the darkness over the candidate's
    mask grown by a few pixels, so the blurred edge counts with its partial darkness.
    """
    x, y, w, h = c.bbox
    pad = _REFINE_PAD_PX
    H, W = dark.shape
    x0, y0 = max(0, x - pad), max(0, y - pad)
    x1, y1 = min(W, x + w + pad), min(H, y + h + pad)
    m = np.zeros((y1 - y0, x1 - x0), np.uint8)
    if c.mask is not None:
        m[y - y0 : y - y0 + h, x - x0 : x - x0 + w] = c.mask
    else:
        cv2.drawContours(m, [c.contour], -1, 255, -1, offset=(-x0, -y0))
    m = cv2.dilate(m, _SQUARE3, iterations=pad)
    wgt = cv2.bitwise_and(dark[y0:y1, x0:x1], m)
    mo = cv2.moments(wgt)
    if mo["m00"] <= 0:
        mo = cv2.moments(c.contour)
        x0 = y0 = 0
    cu = mo["m10"] / mo["m00"] + x0 + roi[0]
    cv_ = mo["m01"] / mo["m00"] + y0 + roi[1]
    ang = 0.5 * math.atan2(2 * mo["mu11"], mo["mu20"] - mo["mu02"])
    return cu, cv_, ang


def edge_centre(
    c: Candidate,
    roi: tuple[int, int, int, int],
    shape: tuple[int, int],
    centre: tuple[float, float],
    ang: float,
    pred: tuple[float, float] | None,
    half_extent_px: float,
) -> tuple[float, float]:
    """Centre of a robot cut by the frame border, from its visible inner end.

    The visible end farthest from the border is a true end of the helix; the centre lies
    ``half_extent_px`` from it along the axis ``ang`` (image frame, rad). The lateral
    coordinate is the prediction's ``pred`` (px) when there is one, else the visible
    barycentre's ``centre`` (px).
    """
    h, w = shape
    cu, cv_ = centre
    pts = c.contour.reshape(-1, 2).astype(float)
    pts = pts + (roi[0] + c.offset[0], roi[1] + c.offset[1])
    au, av = math.cos(ang), math.sin(ang)
    proj = (pts[:, 0] - cu) * au + (pts[:, 1] - cv_) * av
    on_border = (pts[:, 0] <= 0) | (pts[:, 1] <= 0) | (pts[:, 0] >= w - 1) | (pts[:, 1] >= h - 1)
    lo, hi = float(proj.min()), float(proj.max())
    if not on_border.any() or hi - lo >= 2 * half_extent_px - 1:
        return cu, cv_
    if float(proj[on_border].mean()) > 0.5 * (lo + hi):
        shift = lo + half_extent_px  # the +axis end is cut: keep the -axis end
    else:
        shift = hi - half_extent_px
    lat = 0.0
    if pred is not None:
        lat = -(pred[0] - cu) * av + (pred[1] - cv_) * au
    return cu + shift * au - lat * av, cv_ + shift * av + lat * au
