"""Two views, frame by frame: the 3-D tracker of a closed loop.

:class:`StereoTracker` is the online counterpart of :func:`helixopt.vision.stereo.fuse_views`
for a *triggered pair*: both cameras expose at the same instant (one trigger line, or the
simulated bench), so no interpolation is needed and no latency is added. Each
:meth:`StereoTracker.update` runs the 2-D tracker on both frames, maps their positions to world
coordinates with the views' calibrations and combines them exactly as the offline fusion does
(:func:`~helixopt.vision.stereo.combine_views`): the shared axis weighted by the views' scales,
a frame whose views disagree beyond ``shared_tolerance_um`` ``"rejected"``, a frame either view
missed a ``"gap"``; the position is NaN unless the status is ``"ok"``.

Cameras on free-running clocks are fused offline (:func:`~helixopt.vision.stereo.track_stereo`),
where the later view's frame is available to interpolate.

**A robot tilted out of a view's image plane.** Both views' trackers place the robot across its
projected axis at the midpoint of the silhouette's extent (``RobotTracker(lateral="extent")``):
a helix seen obliquely projects its wire bunched on one side of its axis and stretched on the
other, which moved the grey-level barycentre 2–3 µm sideways at 0.1–0.5 rad of tilt (the fused
position read −2.6 µm in ``y`` at +0.3 rad of elevation), while the extent stays ±(radius +
wire) about the axis at any tilt. The tilt also changes the silhouette itself (TS, 1 µm/px:
area × 0.90 at 0.3 rad, × 1.3 at 1 rad, elongation × 0.68 and solidity × 1.65 at 1 rad), which
a tracker that learned it on a level robot took for an impurity merged with it
(``"occluded"``, and a morphological split every frame) or missed. So after each pair the two
views' projected axes give the robot's 3-D axis (the intersection of the two planes that
contain a view's projected axis and its line of sight; the median of the last five pairs'),
hence its tilt out of each image plane, and each tracker's expected silhouette is scaled by
the ratio of the geometric silhouettes at the new and the previous tilt
(:func:`silhouette_factors`, tabulated per degree) for the next frame (``follow_tilt``, on in
the 3-D loop's camera).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from helixopt.core.checks import finite, positive
from helixopt.core.exceptions import ConfigError
from helixopt.vision.blobs import blob_shape
from helixopt.vision.camera_calibration import StereoCalibration
from helixopt.vision.helix import helix_body_points
from helixopt.vision.tracker import Measurement, RobotTracker

__all__ = ["StereoMeasurement", "StereoTracker", "axis_from_views", "silhouette_factors"]

#: How both views' trackers place the robot across its axis (``RobotTracker(lateral=...)``):
#: the midpoint of the silhouette's extent, which a tilt out of the image plane does not move.
STEREO_LATERAL = "extent"
#: The expected silhouette is tabulated per this step of tilt out of the image plane, rad.
TILT_STEP = math.radians(1.0)
#: The silhouettes follow the tilt of the median 3-D axis of this many pairs (the projected
#: axis of a tilted helix wobbles with its rotation phase by several degrees).
TILT_FRAMES = 5
#: ... unless the newest pair's axis is this far from that median (a real turn, rad).
TILT_JUMP = math.radians(15.0)
#: Rotation phases averaged in a tilted silhouette (as :func:`~helixopt.vision.blobs.
#: silhouette_template`).
_PHASES = 8
#: Below this sine between the planes the two projected axes give no 3-D axis (a robot nearly
#: perpendicular to the shared axis: both planes nearly hold the two other axes).
_MIN_PLANE_SINE = 0.2


@functools.lru_cache(maxsize=2048)
def _tilted_shape(geometry: tuple[float, ...], m_per_px: float, k: int) -> tuple[float, ...]:
    """Area, elongation and solidity of the helix at tilt ``k · TILT_STEP`` (phase mean)."""
    L, R, lam, turns, wire = geometry
    g = {"length": L, "radius": R, "pitch": lam, "turns": turns, "wire_radius": wire}
    c, s_ = math.cos(k * TILT_STEP), math.sin(k * TILT_STEP)
    half = (0.5 * L + R + 2 * wire) / m_per_px
    size = int(2 * half + 8)
    thick = max(1, int(round(2 * wire / m_per_px)))
    shapes = []
    for ph in np.linspace(0, 2 * np.pi, _PHASES, endpoint=False):
        ax, lat, dep = helix_body_points(g, float(ph))
        # the axis tilted by the angle out of the image plane: depth mixes into the image axis
        u = (ax * c - dep * s_) / m_per_px + size / 2
        pts = np.rint(np.stack([u, lat / m_per_px + size / 2], 1) * 16).astype(np.int32)
        m = np.zeros((size, size), np.uint8)
        cv2.polylines(m, [pts], False, 255, thick, cv2.LINE_8, 4)
        cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        shapes.append(blob_shape(max(cs, key=cv2.contourArea)))
    return tuple(float(v) for v in np.mean(shapes, axis=0))


def silhouette_factors(geometry: dict, m_per_px: float, tilt: float) -> tuple[float, float, float]:
    """Area, elongation and solidity of a tilted helix's silhouette relative to a level one's.

    The silhouette is drawn as the 2-D tracker's expected one
    (:func:`~helixopt.vision.blobs.silhouette_template`: the centre line as wide as the wire,
    averaged over eight rotation phases) with the axis turned ``tilt`` out of the image plane,
    at the nearest whole degree (tabulated once per geometry, scale and degree).

    Parameters
    ----------
    geometry : dict
        ``length, radius, pitch, turns, wire_radius`` (m).
    m_per_px : float
        Image scale, m per px.
    tilt : float
        Angle between the robot's axis and the image plane, rad (its sign does not matter).

    Returns
    -------
    tuple of float
        The three ratios (1, 1, 1 at zero tilt).
    """
    key = tuple(
        positive(geometry[k], k) for k in ("length", "radius", "pitch", "turns", "wire_radius")
    )
    s = positive(m_per_px, "m_per_px")
    k = int(round(min(abs(finite(tilt, "tilt")), 0.5 * math.pi) / TILT_STEP))
    level, tilted = _tilted_shape(key, s, 0), _tilted_shape(key, s, k)
    return tilted[0] / level[0], tilted[1] / level[1], tilted[2] / level[2]


def axis_from_views(
    cameras: StereoCalibration, top_heading: float, side_heading: float
) -> NDArray[np.float64] | None:
    """The robot's 3-D axis (unit, sign arbitrary) from its projected axis in both views.

    Each view's projected axis and its line of sight span a plane that holds the axis; the two
    planes meet along it.

    Parameters
    ----------
    cameras : StereoCalibration
        Both views' axes and signs.
    top_heading, side_heading : float
        Each tracker's axis angle in its image plane (``Measurement.heading``), rad.

    Returns
    -------
    ndarray, shape (3,), or None
        None when a heading is NaN or the two planes nearly coincide (a robot nearly
        perpendicular to the shared axis).
    """
    normals = []
    for name, h in (("top", top_heading), ("side", side_heading)):
        if not math.isfinite(h):
            return None
        cal = cameras.view(name)
        (iu, iv), (su, sv) = cal.axes, cal.signs
        d = [0.0, 0.0, 0.0]
        d[iu], d[iv] = su * math.cos(h), -sv * math.sin(h)  # as _world_xy maps a position
        normals.append(_cross(d, [1.0 if i == 3 - iu - iv else 0.0 for i in range(3)]))
    a = _cross(*normals)
    n = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    return np.array(a) / n if n >= _MIN_PLANE_SINE else None


def _cross(p: list[float], q: list[float]) -> list[float]:
    """``p × q`` of two 3-vectors (floats: a closed loop calls this every frame)."""
    return [p[1] * q[2] - p[2] * q[1], p[2] * q[0] - p[0] * q[2], p[0] * q[1] - p[1] * q[0]]


@dataclass(frozen=True)
class StereoMeasurement:
    """The 3-D tracker's output for one triggered pair of frames.

    Attributes
    ----------
    t : float
        Time of the pair, s.
    position : ndarray, shape (3,)
        ``(x, y, z)``, m; NaN unless ``status == "ok"``.
    status : str
        ``"ok"``, ``"rejected"`` (the views disagree on the shared axis) or ``"gap"`` (a view
        did not detect the robot).
    disagreement : float
        Top minus side on the shared axis, m (NaN unless both views detected the robot).
    top, side : Measurement
        The two 2-D trackers' measurements (image-plane coordinates about the image centre).
    """

    t: float
    position: NDArray[np.float64]
    status: str
    disagreement: float
    top: Measurement
    side: Measurement

    @property
    def ok(self) -> bool:
        """True when the position is a fused measurement."""
        return self.status == "ok"


class StereoTracker:
    """Track a robot in a triggered pair of views (top and side) and fuse it, frame by frame.

    Parameters
    ----------
    cameras : StereoCalibration
        Both views' scale, axes and offset, the shared-axis tolerance and the trackers'
        ``tracker_smoothing_hz``.
    fps : float
        Frame rate of the pair, 1/s (sizes the trackers' gates and filter steps).
    follow_tilt : bool
        Scale each view's expected silhouette to the robot's tilt out of its image plane,
        estimated from the previous pair (see the module docstring). Off by default: the
        offline fusion (:func:`~helixopt.vision.stereo.track_stereo`, each view tracked alone)
        cannot, and the two then give the same result; the 3-D loop's camera turns it on.
    **tracker
        Further :class:`~helixopt.vision.tracker.RobotTracker` options for both views
        (geometry, ``smoothing`` — overriding the card's —, ``lateral`` — default
        :data:`STEREO_LATERAL` —, ...).
    """

    def __init__(
        self,
        cameras: StereoCalibration,
        fps: float = 30.0,
        *,
        follow_tilt: bool = False,
        **tracker: Any,
    ) -> None:
        if not isinstance(cameras, StereoCalibration):
            raise ConfigError(f"cameras must be a StereoCalibration, got {type(cameras).__name__}")
        for key in ("um_per_px", "center", "fps"):
            if key in tracker:
                raise ConfigError(f"{key} comes from the camera calibration, not tracker options")
        if cameras.tracker_smoothing_hz is not None:
            tracker.setdefault("smoothing", cameras.tracker_smoothing_hz)
        tracker.setdefault("lateral", STEREO_LATERAL)
        self.cameras = cameras
        self._trk = {
            name: RobotTracker(cameras.view(name).um_per_px, fps=fps, center=(0.0, 0.0), **tracker)
            for name in ("top", "side")
        }
        self._t_last: float | None = None
        if not isinstance(follow_tilt, bool):
            raise ConfigError(f"follow_tilt must be True or False, got {follow_tilt!r}")
        self.follow_tilt = follow_tilt
        #: Each view's tilt bin its tracker's expected silhouette is scaled to (0: level).
        self._tilt_bin = {"top": 0, "side": 0}
        self._axes: list[NDArray[np.float64]] = []
        self._factor_table: dict[str, dict[int, tuple[float, float, float]]] = {
            "top": {},
            "side": {},
        }

    def reset(self) -> None:
        """Forget both tracks (keeps the configuration and each view's tilted silhouette)."""
        for trk in self._trk.values():
            trk.reset()
        self._t_last = None
        self._axes = []

    def _follow_tilt(self, mt: Measurement, ms: Measurement) -> None:
        """Scale each tracker's expected silhouette to the tilt of the smoothed 3-D axis."""
        found = {"top": mt.found, "side": ms.found}
        new_axis = None
        if mt.found and ms.found:
            new_axis = axis_from_views(self.cameras, mt.heading, ms.heading)
        if new_axis is not None:
            # the median of the last few pairs' axes, each turned to the newest's side of the
            # line (the views' headings do not tell head from tail); a turn beyond the jitter
            # starts the median afresh
            axes = [v if float(v @ new_axis) >= 0 else -v for v in self._axes[1 - TILT_FRAMES :]]
            if axes and float(np.median(axes, axis=0) @ new_axis) < math.cos(TILT_JUMP):
                axes = []
            self._axes = [*axes, new_axis]
        a = np.median(self._axes, axis=0) if self._axes else None
        for name, trk in self._trk.items():
            if not found[name] or a is None:
                # a view that lost the robot looks for it again as the 2-D tracker would (its
                # silhouette as learned, brought back to level): its tilt is not known
                k = 0
                self._axes = []
            else:
                iu, iv = self.cameras.view(name).axes
                tilt = math.asin(min(1.0, abs(float(a[3 - iu - iv]))))
                k = int(round(tilt / TILT_STEP))
            if k != self._tilt_bin[name]:
                new, old = self._factors(name, k), self._factors(name, self._tilt_bin[name])
                trk.rescale_shape(new[0] / old[0], new[1] / old[1], new[2] / old[2])
                self._tilt_bin[name] = k

    def _factors(self, name: str, k: int) -> tuple[float, float, float]:
        """:func:`silhouette_factors` of a view's tracker at tilt bin ``k`` (kept per view)."""
        table = self._factor_table[name]
        if k not in table:
            trk = self._trk[name]
            table[k] = silhouette_factors(trk.geometry, trk.um_per_px * 1e-6, k * TILT_STEP)
        return table[k]

    def update(self, top: ArrayLike, side: ArrayLike, t: float) -> StereoMeasurement:
        """Track one triggered pair of frames taken at ``t``.

        Parameters
        ----------
        top, side : array_like
            The two frames, as :meth:`RobotTracker.update` accepts them.
        t : float
            Time both frames were exposed, s (must not decrease).

        Returns
        -------
        StereoMeasurement
            The fused position, its status and the shared-axis disagreement.
        """
        t = finite(t, "t")
        if self._t_last is not None and t < self._t_last:
            raise ConfigError(f"t must not decrease: got {t} s after {self._t_last} s")
        self._t_last = t
        mt = self._trk["top"].update(top, t)
        ms = self._trk["side"].update(side, t)
        if self.follow_tilt:
            self._follow_tilt(mt, ms)
        pos, status, dis = self._combine(
            self._world_xy("top", mt, top), self._world_xy("side", ms, side), mt.found and ms.found
        )
        return StereoMeasurement(t, pos, status, dis, mt, ms)

    def _world_xy(self, name: str, m: Measurement, frame: ArrayLike) -> tuple[float, float]:
        """World coordinates (m) of the view's two axes (``plane_to_world``'s arithmetic)."""
        h, w = np.shape(frame)[:2]
        cal = self.cameras.view(name)
        su, sv = cal.signs
        cu, cv_ = cal.center(w, h)
        return cu + su * float(m.x), cv_ - sv * float(m.y)

    def _combine(
        self, ref: tuple[float, float], oth: tuple[float, float], both: bool
    ) -> tuple[NDArray[np.float64], str, float]:
        """:func:`~helixopt.vision.stereo.combine_views` of one frame, in floats (same result)."""
        cam = self.cameras
        sa = cam.shared_axis
        (ta, tb), (oa, ob) = cam.top.axes, cam.side.axes
        pos = [math.nan, math.nan, math.nan]
        pos[ta], pos[tb] = ref
        for col, ax in enumerate((oa, ob)):
            if ax != sa:
                pos[ax] = oth[col]
        r_sh = ref[(ta, tb).index(sa)]
        o_sh = oth[(oa, ob).index(sa)]
        dis = r_sh - o_sh if both else math.nan
        wr, wo = 1.0 / cam.top.um_per_px**2, 1.0 / cam.side.um_per_px**2
        pos[sa] = (wr * r_sh + wo * o_sh) / (wr + wo)
        if not both:
            status = "gap"
        elif abs(0.0 if math.isnan(dis) else dis) > cam.shared_tolerance_um * 1e-6:
            status = "rejected"
        else:
            status = "ok"
        out = np.array(pos) if status == "ok" else np.full(3, math.nan)
        return out, status, dis
