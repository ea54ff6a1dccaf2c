"""Paths, tracking errors, the guiding direction n*, and an obstacle-avoiding planner.

This is the outer loop of the paper's cascade (§IV-A, IV-B, eqs. 10–17, Fig. 4): a path is a
sequence of points ``R_1 … R_k`` (metres, world frame, dish centre at the origin); at each tick
the robot's measured position ``P`` is projected onto the nearest segment ``R_j R_{j+1}``
(projection ``D``), which gives

* the yaw error ``E_θ`` (eq. 11): the angle between the segment direction and the measured
  motion direction ``P_{j-2} → P_j``. Eq. 11 as printed (an arccos) is unsigned; here it is
  **signed**, ``E_θ = wrap(θ_motion − θ_segment)``, positive when the motion is turned
  counter-clockwise from the path, so ``|E_θ|`` equals eq. 11;
* the signed distance error ``E_d`` (eq. 12): ``|P D|`` with the sign of the cross product of
  the segment direction and ``P − R_j`` — positive when the robot is on the **left** of the path;
* the guiding direction ``n*`` (eqs. 13 and 17), the desired motion heading handed to the inner
  (heading) loop.

Two forms of ``n*`` are offered (:func:`guiding_direction`):

``"arctan"`` (default)
    Eq. 13: ``θ* = θ_segment − arctan(k E_d / v_f)``, with gain ``k`` (1/s) and propulsion speed
    ``v_f`` (m/s). This is the form whose convergence the paper proves: with it
    ``Ė_d = −k E_d / sqrt(1 + (k E_d / v_f)²)`` (eq. 16), i.e. ``E_d(t) = E_d(0) e^{−kt}`` for
    small errors, and the correction saturates smoothly at 90° far from the path. It is smooth
    at ``E_d = 0``, so measurement noise is not amplified into heading chatter. It is the
    vector ``t̂ + (k / v_f) · P D`` (eq. 17 with ``P D`` *not* normalised).
``"unit"``
    Eq. 17 exactly as printed: ``n* = t̂ + k · P D / ‖P D‖`` with a dimensionless ``k``. The
    correction angle is ``arctan k`` for *any* non-zero distance (45° at ``k = 1``), so the
    distance error decays linearly and the heading chatters across the path; an optional
    ``boundary`` (m) replaces ``‖P D‖`` by ``max(‖P D‖, boundary)`` — a boundary layer inside
    which the correction is proportional.

The obstacle-avoiding planner of Fig. 13 is :mod:`helixopt.control.planner`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from helixopt.control.paths import PathPoint, ReferencePath
from helixopt.core.checks import wrap_angle
from helixopt.core.exceptions import ConfigError

__all__ = ["GuidanceOutput", "PathFollower", "errors", "guiding_direction"]


def _motion_angle(motion_direction: ArrayLike | float | None) -> float:
    if motion_direction is None:
        return math.nan
    m = np.asarray(motion_direction, dtype=float)
    if m.ndim == 0:
        return float(m)
    if m.shape != (2,):
        raise ConfigError(
            f"motion_direction must be an angle (rad) or a (dx, dy) vector, got shape {m.shape}"
        )
    if not np.any(m):
        return math.nan
    return math.atan2(float(m[1]), float(m[0]))


def errors(
    path: ReferencePath,
    position: ArrayLike,
    motion_direction: ArrayLike | float | None,
    *,
    hint: float | None = None,
    window: float | None = None,
) -> tuple[float, float, int]:
    """Yaw error ``E_θ`` (eq. 11) and signed distance error ``E_d`` (eq. 12).

    Parameters
    ----------
    path : ReferencePath
        The path.
    position : array_like
        Measured position ``P_j`` in m.
    motion_direction : float or array_like or None
        Measured motion direction, as an angle (rad) or a displacement vector
        ``P_{j-2} → P_j`` (m). ``None`` or a zero vector gives ``E_θ = nan``.
    hint, window : float, optional
        Restrict the nearest-segment search (see :meth:`ReferencePath.nearest`).

    Returns
    -------
    E_theta : float
        ``wrap(θ_motion − θ_segment)`` in rad (signed; ``|E_θ|`` is eq. 11).
    E_d : float
        Signed distance to the nearest segment, m; positive on the left of the path.
    segment : int
        Index ``j`` of the nearest segment.
    """
    if not isinstance(path, ReferencePath):
        raise ConfigError(
            f"path must be a helixopt.control.guidance.ReferencePath, got {type(path).__name__}"
        )
    pp = path.nearest(position, hint=hint, window=window)
    heading = _motion_angle(motion_direction)
    e_theta = wrap_angle(heading - pp.tangent) if math.isfinite(heading) else math.nan
    return e_theta, pp.distance, pp.segment


_FORMS = ("arctan", "unit")


def _direction_from(
    pp: PathPoint,
    position: np.ndarray,
    k: float,
    form: str,
    speed: float | None,
    boundary: float,
) -> float:
    if form == "arctan":
        assert speed is not None
        return wrap_angle(pp.tangent - math.atan(k * pp.distance / speed))
    # eq. 17 as printed: t_hat + k * PD / |PD|
    pd = pp.projection - position
    norm = math.hypot(pd[0], pd[1])
    denom = max(norm, boundary)
    vx, vy = math.cos(pp.tangent), math.sin(pp.tangent)
    if denom > 0.0:
        vx += k * pd[0] / denom
        vy += k * pd[1] / denom
    if vx == 0.0 and vy == 0.0:  # k = 1 exactly opposite: fall back to the tangent
        return pp.tangent
    return math.atan2(vy, vx)


def _check_guidance(k: float, form: str, speed: float | None, boundary: float | None) -> float:
    if not (isinstance(k, int | float) and math.isfinite(k) and k >= 0):
        raise ConfigError(f"k must be a finite gain >= 0, got {k!r}")
    if form not in _FORMS:
        raise ConfigError(f"form must be one of {_FORMS}, got {form!r}")
    if form == "arctan":
        if speed is None or not (math.isfinite(speed) and speed > 0):
            raise ConfigError(
                "form='arctan' (eq. 13) needs the propulsion speed v_f > 0 in m/s via speed=...; "
                "or use form='unit' (eq. 17 as printed)"
            )
    b = 0.0 if boundary is None else float(boundary)
    if not (math.isfinite(b) and b >= 0):
        raise ConfigError(f"boundary must be >= 0 (m), got {boundary!r}")
    return b


def guiding_direction(
    path: ReferencePath,
    position: ArrayLike,
    k: float = 1.0,
    *,
    form: str = "arctan",
    speed: float | None = None,
    boundary: float | None = None,
    hint: float | None = None,
    window: float | None = None,
) -> float:
    """Desired motion heading ``n*`` at ``position`` (eqs. 13 and 17).

    Parameters
    ----------
    path : ReferencePath
        The path.
    position : array_like
        Measured position in m.
    k : float, optional
        Gain: 1/s for ``form="arctan"`` (the distance error decays as ``e^{−kt}``, eq. 16);
        dimensionless for ``form="unit"``.
    form : {"arctan", "unit"}, optional
        ``"arctan"``: eq. 13, ``θ* = θ_seg − arctan(k E_d / v_f)`` (default; see the module
        notes for why). ``"unit"``: eq. 17 as printed, ``t̂ + k · PD/‖PD‖``.
    speed : float, optional
        Propulsion speed ``v_f`` in m/s (required by ``"arctan"``).
    boundary : float, optional
        For ``"unit"``: boundary-layer width in m (``PD/max(‖PD‖, boundary)``); default 0.
    hint, window : float, optional
        Restrict the nearest-segment search (see :meth:`ReferencePath.nearest`).

    Returns
    -------
    float
        The desired heading in rad, (−π, π].
    """
    b = _check_guidance(k, form, speed, boundary)
    p = np.asarray(position, dtype=float)
    pp = path.nearest(p, hint=hint, window=window)
    return _direction_from(pp, p, float(k), form, speed, b)


@dataclass(frozen=True)
class GuidanceOutput:
    """One tick of the outer loop.

    Attributes
    ----------
    desired_heading : float
        ``n*`` as an angle, rad.
    distance : float
        Signed distance error ``E_d`` at the measured position, m.
    tangent : float
        Direction of the nearest segment, rad.
    segment : int
        Nearest segment index.
    arclength : float
        Arclength of the projection, m.
    progress : float
        ``arclength / path.length`` in [0, 1].
    finished : bool
        The projection has reached the end of the path (within the follower's tolerance).
    """

    desired_heading: float
    distance: float
    tangent: float
    segment: int
    arclength: float
    progress: float
    finished: bool


class PathFollower:
    """The outer loop: measured position → desired heading, with progress and finish detection.

    Parameters
    ----------
    path : ReferencePath
        The path to follow.
    k : float, optional
        Guidance gain (see :func:`guiding_direction`); 1/s for the default arctan form.
    speed : float, optional
        Propulsion speed ``v_f`` in m/s (required by ``form="arctan"``).
    form : {"arctan", "unit"}, optional
        Form of ``n*``.
    boundary : float, optional
        Boundary layer of the ``"unit"`` form, m.
    finish_tolerance : float, optional
        The path counts as finished once the projection is within this arclength (m) of the end.
    window : float, optional
        Half-width (m of arclength) of the nearest-segment search around the last projection
        (the first search is around the start); ``None`` searches the whole path each tick.
        Ties between equally near segments go to the one nearest in arclength to the last
        projection, so a closed path is started at its start, not finished at once.
    """

    def __init__(
        self,
        path: ReferencePath,
        k: float = 1.0,
        *,
        speed: float | None = None,
        form: str = "arctan",
        boundary: float | None = None,
        finish_tolerance: float = 1e-6,
        window: float | None = None,
    ) -> None:
        if not isinstance(path, ReferencePath):
            raise ConfigError(f"path must be a ReferencePath, got {type(path).__name__}")
        self._boundary = _check_guidance(k, form, speed, boundary)
        if not (math.isfinite(finish_tolerance) and finish_tolerance >= 0):
            raise ConfigError(f"finish_tolerance must be >= 0 (m), got {finish_tolerance!r}")
        if window is not None and not (math.isfinite(window) and window > 0):
            raise ConfigError(f"window must be > 0 (m) or None, got {window!r}")
        self.path = path
        self.k = float(k)
        self.speed = speed
        self.form = form
        self.finish_tolerance = float(finish_tolerance)
        self.window = window
        self._hint: float | None = 0.0

    def reset(self) -> None:
        """Forget the last projection (the next search starts from the path's start)."""
        self._hint = 0.0

    def __call__(self, position: ArrayLike) -> GuidanceOutput:
        """Guidance for one measured position (m)."""
        p = np.asarray(position, dtype=float)
        pp = self.path.nearest(p, hint=self._hint, window=self.window)
        self._hint = pp.arclength
        heading = _direction_from(pp, p, self.k, self.form, self.speed, self._boundary)
        length = self.path.length
        finished = pp.arclength >= length - self.finish_tolerance
        return GuidanceOutput(
            heading,
            pp.distance,
            pp.tangent,
            pp.segment,
            pp.arclength,
            pp.arclength / length,
            finished,
        )
