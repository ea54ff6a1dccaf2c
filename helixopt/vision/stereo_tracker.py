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
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from helixopt.core.checks import finite
from helixopt.core.exceptions import ConfigError
from helixopt.vision.camera_calibration import StereoCalibration
from helixopt.vision.tracker import Measurement, RobotTracker

__all__ = ["StereoMeasurement", "StereoTracker"]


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
    **tracker
        Further :class:`~helixopt.vision.tracker.RobotTracker` options for both views
        (geometry, ``smoothing`` — overriding the card's —, ...).
    """

    def __init__(self, cameras: StereoCalibration, fps: float = 30.0, **tracker: Any) -> None:
        if not isinstance(cameras, StereoCalibration):
            raise ConfigError(f"cameras must be a StereoCalibration, got {type(cameras).__name__}")
        for key in ("um_per_px", "center", "fps"):
            if key in tracker:
                raise ConfigError(f"{key} comes from the camera calibration, not tracker options")
        if cameras.tracker_smoothing_hz is not None:
            tracker.setdefault("smoothing", cameras.tracker_smoothing_hz)
        self.cameras = cameras
        self._trk = {
            name: RobotTracker(cameras.view(name).um_per_px, fps=fps, center=(0.0, 0.0), **tracker)
            for name in ("top", "side")
        }
        self._t_last: float | None = None

    def reset(self) -> None:
        """Forget both tracks (keeps the configuration)."""
        for trk in self._trk.values():
            trk.reset()
        self._t_last = None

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
