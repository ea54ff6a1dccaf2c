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
from bisect import bisect_right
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
    reference: float | None = None,
) -> float:
    """``n*`` at ``position``; ``reference`` replaces the segment's direction of eqs. 10, 13
    and 17 (the look-ahead chord of :class:`PathFollower`), ``None`` keeps it."""
    base = pp.tangent if reference is None else reference
    if form == "arctan":
        assert speed is not None
        return wrap_angle(base - math.atan(k * pp.distance / speed))
    # eq. 17 as printed: t_hat + k * PD / |PD|
    pd = pp.projection - position
    norm = math.hypot(pd[0], pd[1])
    denom = max(norm, boundary)
    vx, vy = math.cos(base), math.sin(base)
    if denom > 0.0:
        vx += k * pd[0] / denom
        vy += k * pd[1] / denom
    if vx == 0.0 and vy == 0.0:  # k = 1 exactly opposite: fall back to the tangent
        return base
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


def _length_or_none(value: float | None, name: str, *, allow_zero: bool) -> float | None:
    if value is None:
        return None
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < 0 or (value == 0 and not allow_zero):
        low = ">= 0" if allow_zero else "> 0"
        raise ConfigError(f"{name} must be a finite length {low} (m), got {value!r}")
    return float(value)


class PathFollower:
    """The outer loop: measured position → desired heading, with progress and finish detection.

    With ``anticipation = 0`` and no ``corner_tolerance`` this is the paper's outer loop,
    eqs. 10–17 exactly: the projection onto the nearest segment, and ``n*`` from that segment's
    direction and ``E_d``. Two extensions handle sharp corners:

    * **corner anticipation** (``anticipation`` > 0, m of arclength): over the last
      ``anticipation`` before a *corner* (a vertex turning by at least ``corner_angle``), the
      segment direction of eqs. 10, 13 and 17 is led by a linear ramp of the corner's turn,
      from 0 at ``anticipation`` before the vertex to the whole turn at it, where the next
      segment takes over: a feedforward of the path's turn, so a heading loop that lags turns
      at the corner instead of overshooting it. ``E_d`` (eq. 12) and the arctan correction
      of eq. 13 are unchanged, and a finely sampled smooth curve (a few degrees a vertex) has
      no corners, so its guidance is eqs. 10–17 as printed. Every turning vertex within
      ``anticipation`` ahead adds its ramp.
    * **corner rounding** (``corner_tolerance``, m): the follower tracks
      :meth:`ReferencePath.round_corners` of the path, each corner replaced by a tangent arc
      that stays within ``corner_tolerance`` of the vertex, and reports ``E_d`` to it.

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
    anticipation : float, optional
        Arclength before a corner over which the heading ramps through its turn, m (``0``,
        the default here: eqs. 10–17 as printed; the runtime sets ``speed ×
        guidance_anticipation``).
    corner_angle : float, optional
        Smallest turn of a vertex that counts as a corner, rad (default 20°).
    corner_tolerance : float, optional
        Round the corners within this distance of each vertex, m (``None``: the polyline as
        given).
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
        anticipation: float = 0.0,
        corner_angle: float = math.radians(20.0),
        corner_tolerance: float | None = None,
    ) -> None:
        if not isinstance(path, ReferencePath):
            raise ConfigError(f"path must be a ReferencePath, got {type(path).__name__}")
        self._boundary = _check_guidance(k, form, speed, boundary)
        if not (math.isfinite(finish_tolerance) and finish_tolerance >= 0):
            raise ConfigError(f"finish_tolerance must be >= 0 (m), got {finish_tolerance!r}")
        if window is not None and not (math.isfinite(window) and window > 0):
            raise ConfigError(f"window must be > 0 (m) or None, got {window!r}")
        ant = _length_or_none(anticipation, "anticipation", allow_zero=True)
        if ant is None:
            raise ConfigError("anticipation must be a finite length >= 0 (m), got None")
        tol = _length_or_none(corner_tolerance, "corner_tolerance", allow_zero=False)
        if isinstance(corner_angle, bool) or not (
            isinstance(corner_angle, int | float) and 0.0 < corner_angle <= math.pi
        ):
            raise ConfigError(f"corner_angle must be an angle in (0, pi] rad, got {corner_angle!r}")
        self.path = path
        #: The path the follower tracks: ``path``, or its rounded copy (``corner_tolerance``).
        self.followed = path if tol is None else path.round_corners(tol)
        self.k = float(k)
        self.speed = speed
        self.form = form
        self.finish_tolerance = float(finish_tolerance)
        self.window = window
        self.anticipation = ant
        self.corner_angle = float(corner_angle)
        self.corner_tolerance = tol
        corner_s, corner_turn = self.followed.corners(self.corner_angle)
        self._corner_s: list[float] = corner_s.tolist()
        self._corner_turn: list[float] = corner_turn.tolist()
        self._hint: float | None = 0.0

    def reset(self) -> None:
        """Forget the last projection (the next search starts from the path's start)."""
        self._hint = 0.0

    def lead(self, arclength: float) -> float:
        """The heading lead at ``arclength`` (m): each corner's turn times its ramp, rad.

        A corner at arclength ``s_c`` adds ``turn · (1 − (s_c − s) / anticipation)`` while
        ``0 < s_c − s < anticipation``; nothing past it (the next segment's direction already
        carries its turn) or farther ahead.
        """
        ell = self.anticipation
        if ell <= 0.0:
            return 0.0
        cs, turns = self._corner_s, self._corner_turn
        lead = 0.0
        i = bisect_right(cs, arclength)
        while i < len(cs) and cs[i] - arclength < ell:
            lead += turns[i] * (1.0 - (cs[i] - arclength) / ell)
            i += 1
        return lead

    def __call__(self, position: ArrayLike) -> GuidanceOutput:
        """Guidance for one measured position (m)."""
        p = np.asarray(position, dtype=float)
        path = self.followed
        pp = path.nearest(p, hint=self._hint, window=self.window)
        self._hint = pp.arclength
        lead = self.lead(pp.arclength)
        reference = None if lead == 0.0 else pp.tangent + lead
        heading = _direction_from(pp, p, self.k, self.form, self.speed, self._boundary, reference)
        length = path.length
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
