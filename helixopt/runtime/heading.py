"""The measured motion direction: a least-squares velocity over a window of camera positions.

The heading the inner loop feeds back is never the robot's hidden state: it is the direction of
the least-squares velocity through the measured positions of the last ``window`` seconds
(``estimator="ls"``), or the paper's two-point difference ``P_{j−2} → P_j`` of eq. 11
(``"two_point"``: oldest to newest sample in the window). :class:`MotionEstimator` does it one
frame at a time on the rig; :func:`motion_headings` does it for a whole record at once.

``"kalman"`` is a constant-velocity Kalman filter on the tracked positions (one per axis, white
acceleration of power spectral density ``q``, white position noise of standard deviation
``sigma``), its heading ``atan2(v_y, v_x)`` of the filtered velocity (:class:`KalmanHeading`).
:func:`identify_position_noise` finds ``sigma`` and ``q`` from logged positions alone: the
velocity differences over a span of ``m`` frames of step ``h`` of a constant-velocity track
with white acceleration and white position noise have variance ``6σ²/(mh)² + (2/3)q·mh``, so
short spans give the noise and long ones the acceleration (uneven frame times are handled).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from helixopt.core.checks import positive, positive_int
from helixopt.core.exceptions import ConfigError
from helixopt.datadriven.logs import TICK_STATUSES

__all__ = [
    "ESTIMATORS",
    "STATUSES",
    "FrameVerdict",
    "KalmanHeading",
    "MotionEstimator",
    "cv_model",
    "identify_position_noise",
    "ls_heading",
    "motion_headings",
    "PositionGate",
]

#: The heading estimators: least-squares velocity, first-to-last sample of the window, or the
#: constant-velocity Kalman filter.
ESTIMATORS = ("ls", "two_point", "kalman")

#: Initial velocity variance of the Kalman filter, (m/s)²: (1 mm/s)², far above any helical
#: robot's speed, so the first frames set the velocity.
_V0_VAR = 1e-6

#: Fewest second differences :func:`identify_position_noise` accepts (fewer give no estimate).
_MIN_DIFFS = 20

#: Slack on the window's edge, s: a frame stamped exactly ``window`` seconds ago is still used
#: (control ticks are sums of floats, so the edge is only known to ~1e-12 s).
_EDGE_S = 1e-9


#: What a control tick did with its camera position (:attr:`helixopt.runtime.StepOutput.status`),
#: as the run log's ``status`` column holds it.
STATUSES = TICK_STATUSES


def _check_estimator(estimator: str) -> str:
    if estimator not in ESTIMATORS:
        raise ConfigError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
    return estimator


def ls_heading(ts: Sequence[float], xs: Sequence[float], ys: Sequence[float]) -> float:
    """Direction of the least-squares velocity through (t, x, y) samples, rad.

    Parameters
    ----------
    ts, xs, ys : sequence of float
        Times (s) and positions (m), equally long.

    Returns
    -------
    float
        ``atan2(v_y, v_x)`` in (−π, π]; ``nan`` if the times do not spread or nothing moved.
    """
    n = len(ts)
    if n < 2 or min(ts) == max(ts) or (min(xs) == max(xs) and min(ys) == max(ys)):
        return math.nan  # a degenerate window (rounding in the means would give an angle)
    tm = sum(ts) / n
    xm = sum(xs) / n
    ym = sum(ys) / n
    den = 0.0
    vx = 0.0
    vy = 0.0
    for ti, xi, yi in zip(ts, xs, ys, strict=True):
        dt = ti - tm
        den += dt * dt
        vx += dt * (xi - xm)
        vy += dt * (yi - ym)
    if den <= 0.0 or (vx == 0.0 and vy == 0.0):
        return math.nan
    return math.atan2(vy, vx)


class MotionEstimator:
    """The motion direction from the camera positions of the last ``window`` seconds.

    Parameters
    ----------
    window : float
        Window length, s.
    estimator : {"ls", "two_point", "kalman"}, optional
        Least-squares velocity (default), first-to-last sample, or :class:`KalmanHeading`
        (``window`` is then unused).
    position_noise : float, optional
        ``sigma`` of the Kalman filter, m (required for ``"kalman"``).
    accel_psd : float, optional
        ``q`` of the Kalman filter, m²/s³ (required for ``"kalman"``).

    Attributes
    ----------
    heading : float
        The last estimate, rad (``nan`` until two positions moved apart); held between frames.
    """

    def __init__(
        self,
        window: float,
        estimator: str = "ls",
        *,
        position_noise: float | None = None,
        accel_psd: float | None = None,
    ) -> None:
        self.window = positive(window, "window")
        self.estimator = _check_estimator(estimator)
        self._kalman: KalmanHeading | None = None
        if estimator == "kalman":
            if position_noise is None or accel_psd is None:
                raise ConfigError(
                    "the 'kalman' heading estimator needs position_noise (m) and accel_psd "
                    "(m²/s³); identify them from logged positions with identify_position_noise"
                )
            self._kalman = KalmanHeading(position_noise, accel_psd)
        self.reset()

    def reset(self) -> None:
        """Forget every position."""
        if self._kalman is not None:
            self._kalman.reset()
        self._t: deque[float] = deque()
        self._x: deque[float] = deque()
        self._y: deque[float] = deque()
        self.heading = math.nan

    def update(self, t: float, x: float, y: float) -> float:
        """Add the position ``(x, y)`` (m) measured at ``t`` (s) and return the heading (rad)."""
        if self._kalman is not None:
            self.heading = self._kalman.update(t, x, y)
            return self.heading
        self._t.append(t)
        self._x.append(x)
        self._y.append(y)
        horizon = t - self.window - _EDGE_S
        while self._t and self._t[0] < horizon:
            self._t.popleft()
            self._x.popleft()
            self._y.popleft()
        if len(self._t) >= 2:
            if self.estimator == "ls":
                h = ls_heading(self._t, self._x, self._y)
            else:
                h = math.atan2(self._y[-1] - self._y[0], self._x[-1] - self._x[0])
            if math.isfinite(h):
                self.heading = h
        return self.heading


def cv_model(dt: float, accel_psd: float) -> tuple[np.ndarray, np.ndarray]:
    """Transition and process-noise matrices of one axis of the constant-velocity model.

    Parameters
    ----------
    dt : float
        Time step, s.
    accel_psd : float
        Power spectral density ``q`` of the white acceleration, m²/s³.

    Returns
    -------
    F : numpy.ndarray (2, 2)
        ``[[1, dt], [0, 1]]`` on the state (position m, velocity m/s).
    Q : numpy.ndarray (2, 2)
        ``q·[[dt³/3, dt²/2], [dt²/2, dt]]``, (m², m²/s, m²/s²).
    """
    F = np.array([[1.0, dt], [0.0, 1.0]])
    Q = accel_psd * np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
    return F, Q


class KalmanHeading:
    """The motion direction from a constant-velocity Kalman filter on the camera positions.

    Each axis is an independent filter on (position, velocity) with white acceleration of PSD
    ``accel_psd`` and white position noise of standard deviation ``position_noise``; frames may
    come at any times (the step is the time since the last frame). The first frame sets the
    position (variance ``position_noise²``) at rest with a velocity variance of (1 mm/s)².

    Parameters
    ----------
    position_noise : float
        Standard deviation of a measured position per axis, m.
    accel_psd : float
        Power spectral density of the white acceleration per axis, m²/s³.

    Attributes
    ----------
    heading : float
        ``atan2(v_y, v_x)`` of the filtered velocity, rad (``nan`` before the second frame).
    gain : numpy.ndarray (2,)
        The last update's Kalman gain on (position, velocity): (1, 1/s).
    """

    def __init__(self, position_noise: float, accel_psd: float) -> None:
        self.position_noise = positive(position_noise, "position_noise")
        self.accel_psd = positive(accel_psd, "accel_psd")
        self.reset()

    def reset(self) -> None:
        """Forget every position."""
        self._t: float | None = None
        self._s = np.zeros((2, 2))  # column per axis: (position m, velocity m/s)
        self._P = np.zeros((2, 2))  # shared covariance: both axes have the same model
        self.heading = math.nan
        self.gain = np.zeros(2)

    @property
    def velocity(self) -> tuple[float, float]:
        """(v_x, v_y), m/s: the filtered velocity."""
        return float(self._s[1, 0]), float(self._s[1, 1])

    def update(self, t: float, x: float, y: float) -> float:
        """Add the position ``(x, y)`` (m) measured at ``t`` (s) and return the heading (rad)."""
        r = self.position_noise**2
        z = np.array([x, y])
        if self._t is None:
            self._t = t
            self._s = np.array([[x, y], [0.0, 0.0]])
            self._P = np.diag([r, _V0_VAR])
            return self.heading
        dt = t - self._t
        if not dt > 0.0:
            raise ConfigError(f"frame times must increase: got t = {t} s after {self._t} s")
        self._t = t
        F, Q = cv_model(dt, self.accel_psd)
        s = F @ self._s
        P = F @ self._P @ F.T + Q
        k = P[:, 0] / (P[0, 0] + r)  # gain, the same for both axes
        self.gain = k
        self._s = s + np.outer(k, z - s[0])
        self._P = P - np.outer(k, P[0, :])
        vx, vy = self.velocity
        if vx != 0.0 or vy != 0.0:
            self.heading = math.atan2(vy, vx)
        return self.heading


def identify_position_noise(
    t: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    *,
    segment: np.ndarray | None = None,
    max_span: int = 8,
) -> tuple[float, float]:
    """Position noise and acceleration PSD of a constant-velocity track, from positions alone.

    For frames ``a = k − m``, ``b = k``, ``c = k + m`` (span ``m`` frames, times ``H₁ = t_b − t_a``,
    ``H₂ = t_c − t_b``) the velocity difference ``d = (p_c − p_b)/H₂ − (p_b − p_a)/H₁`` of a
    track with white acceleration (PSD ``q``) and white position noise (``σ``) has
    ``E[d²] = σ²(1/H₁² + (1/H₁ + 1/H₂)² + 1/H₂²) + q(H₁ + H₂)/3``: the noise dominates short
    spans, the acceleration long ones. ``σ²`` and ``q`` are the weighted least-squares fit of
    this moment, averaged per span ``m = 1 … max_span``, to the measured ``d²`` (both axes
    pooled; each span's equation weighted by its inverse mean). Frames may come at uneven times
    (30 fps on a 100 Hz clock).

    Parameters
    ----------
    t, x, y : numpy.ndarray (n,)
        Frame times (s, increasing within a segment) and measured positions (m); frames with a
        non-finite position are dropped.
    segment : numpy.ndarray (n,) of int, optional
        Segment label of each sample (e.g. the acquisition set): differences never cross one.
    max_span : int, optional
        Longest span, frames (default 8).

    Returns
    -------
    position_noise : float
        ``σ``, m.
    accel_psd : float
        ``q``, m²/s³.

    Raises
    ------
    ConfigError
        Fewer than 20 velocity differences of span 1, times that do not increase, or moments
        that give no positive ``σ²`` or ``q`` (the track is not constant velocity plus white
        noise).
    """
    t, x, y = (np.asarray(a, dtype=float) for a in (t, x, y))
    if not (t.shape == x.shape == y.shape) or t.ndim != 1:
        raise ConfigError(f"t, x, y must be equally long 1-D arrays, got {t.shape}, {x.shape}")
    seg = np.zeros(t.shape, dtype=int) if segment is None else np.asarray(segment)
    if seg.shape != t.shape:
        raise ConfigError(f"segment must have the shape of t {t.shape}, got {seg.shape}")
    spans = range(1, positive_int(max_span, "max_span") + 1)
    sums = np.zeros((len(spans), 4))  # per span: Σ noise design, Σ process design, Σ d², count
    for label in np.unique(seg):
        m = (seg == label) & np.isfinite(x) & np.isfinite(y)
        ts, ps = t[m], np.stack([x[m], y[m]])
        if ts.size >= 3 and not np.all(np.diff(ts) > 0.0):
            raise ConfigError(f"identify_position_noise: times of segment {label} must increase")
        for j, span in enumerate(spans):
            if ts.size < 2 * span + 1:
                continue
            h1 = ts[span:-span] - ts[: -2 * span]
            h2 = ts[2 * span :] - ts[span:-span]
            pb = ps[:, span:-span]
            d = (ps[:, 2 * span :] - pb) / h2 - (pb - ps[:, : -2 * span]) / h1
            d = d - d.mean(axis=1, keepdims=True)
            a0 = 1.0 / h1**2 + (1.0 / h1 + 1.0 / h2) ** 2 + 1.0 / h2**2
            sums[j] += (2.0 * a0.sum(), 2.0 * ((h1 + h2) / 3.0).sum(), (d * d).sum(), d.size)
    if sums[0, 3] < _MIN_DIFFS:
        raise ConfigError(
            f"identify_position_noise needs at least {_MIN_DIFFS} velocity differences of "
            f"finite positions, got {int(sums[0, 3])}; log a longer track"
        )
    used = sums[:, 3] > 0
    means = sums[used, :3] / sums[used, 3:4]
    w = 1.0 / means[:, 2]
    scale = 1.0 / np.mean(means[:, :2] * w[:, None], axis=0)
    sol = np.linalg.lstsq(means[:, :2] * w[:, None] * scale, np.ones(w.size), rcond=None)[0]
    var, q = (float(v) for v in sol * scale)
    if not (var > 0.0 and q > 0.0):
        raise ConfigError(
            f"the positions' velocity differences give σ² = {var:.3g} m², q = {q:.3g} m²/s³: "
            "they do not fit constant velocity plus white noise (no positive noise level or PSD)"
        )
    return math.sqrt(var), q


def motion_headings(
    t: np.ndarray, x: np.ndarray, y: np.ndarray, window: float, *, estimator: str = "ls"
) -> np.ndarray:
    """Causal motion direction at each sample from the positions in the last ``window`` s.

    Parameters
    ----------
    t, x, y : numpy.ndarray (n,)
        Times (s, increasing) and positions (m); ``nan`` positions are ignored.
    window : float
        Window length, s (samples with ``t_i ≥ t − window − 1e-9`` are used).
    estimator : {"ls", "two_point"}
        Least-squares velocity direction, or the direction from the oldest to the newest sample.

    Returns
    -------
    numpy.ndarray (n,)
        Angles in rad; ``nan`` where fewer than two samples are available.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    _check_estimator(estimator)
    out = np.full(t.shape, np.nan)
    ok = np.isfinite(x) & np.isfinite(y)
    n = t.shape[0]
    if n < 2:
        return out
    dts = np.diff(t)
    lo = np.searchsorted(t, t - window - _EDGE_S, side="left")
    if estimator == "ls" and np.allclose(dts, dts[0], rtol=1e-9, atol=1e-12):
        return _uniform_ls(t, x, y, ok, lo, out)
    for i in range(n):
        sel = slice(lo[i], i + 1)
        mm = ok[sel]
        if np.count_nonzero(mm) < 2:
            continue
        ts, xs, ys = t[sel][mm], x[sel][mm], y[sel][mm]
        if estimator == "ls":
            out[i] = ls_heading(list(ts), list(xs), list(ys))
        else:
            out[i] = math.atan2(ys[-1] - ys[0], xs[-1] - xs[0])
    return out


def _uniform_ls(
    t: np.ndarray, x: np.ndarray, y: np.ndarray, ok: np.ndarray, lo: np.ndarray, out: np.ndarray
) -> np.ndarray:
    """Fixed-length windows: vectorised weighted least squares (weight 0 for NaN samples)."""
    n = t.shape[0]
    w = int(np.max(np.arange(n) - lo)) + 1
    pad = w - 1
    tp = np.concatenate([np.full(pad, t[0]), t])
    xp = np.concatenate([np.zeros(pad), np.where(ok, x, 0.0)])
    yp = np.concatenate([np.zeros(pad), np.where(ok, y, 0.0)])
    mp = np.concatenate([np.zeros(pad), ok.astype(float)])
    # exclude padding and samples older than the window
    idx = np.arange(n)[:, None] + np.arange(w)[None, :]  # rows of padded indices
    valid = (idx - pad) >= lo[:, None]
    m = mp[idx] * valid
    tw = tp[idx] - t[:, None]
    s0 = m.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        tm = (m * tw).sum(axis=1) / s0
        xm = (m * xp[idx]).sum(axis=1) / s0
        ym = (m * yp[idx]).sum(axis=1) / s0
        dt = (tw - tm[:, None]) * m
        vx = (dt * (xp[idx] - xm[:, None])).sum(axis=1)
        vy = (dt * (yp[idx] - ym[:, None])).sum(axis=1)
    good = (s0 >= 2) & ((vx != 0) | (vy != 0))
    out[good] = np.arctan2(vy[good], vx[good])
    return out


@dataclass(frozen=True, slots=True)
class FrameVerdict:
    """What :meth:`PositionGate.judge` made of one tick's camera position.

    Attributes
    ----------
    status : str
        One of :data:`STATUSES`.
    reason : str
        Why, in words (empty for a plain ``"ok"`` or ``"no_frame"``); never holds a comma.
    position : tuple of float or None
        The accepted position, (x, y) or (x, y, z), m (``None`` when the tick accepted none).
    restart : bool
        The heading estimate must restart at ``position`` (nothing from before it): the
        first accepted frame after a stale stretch, or a re-acquisition.
    """

    status: str
    reason: str
    position: tuple[float, ...] | None
    restart: bool


_NO_FRAME = FrameVerdict("no_frame", "", None, False)


def _um(v: float) -> str:
    return f"{v * 1e6:.1f} um"


class PositionGate:
    """The runtime's fault policy for camera positions: accept, reject, or call the run stale.

    A position is **rejected** when it is NaN or infinite, outside the coil system's workspace
    (``contains``), the exact repeat of the previous frame, not later than the last accepted
    frame, or farther from the last accepted position than the robot can move:
    ``speed_bound · Δt + k_sigma`` (``Δt`` since that frame; the gate widens during a gap).
    After ``reacquire_frames`` gate-rejected frames in a row that agree with each other (each
    within the gate of the one before) the last of them is accepted with ``restart``: a wrong
    fix is never held forever.

    The run is **stale** while no position was accepted for longer than ``stale_after`` s
    (counted from the first tick before the first frame), on a tick that comes more than
    ``stale_after`` after the one before (a clock gap; a position on it is accepted to restart
    from), and while the tracker repeats one position on ``frozen_frames`` frames or more. The
    first accepted position after a stale stretch restarts the estimate.

    Parameters
    ----------
    speed_bound : float
        Fastest the robot can move, m/s.
    k_sigma : float
        Position-noise allowance of the gate, m (``k σ``).
    stale_after : float
        s.
    frozen_frames, reacquire_frames : int
        Frames.
    contains : callable, optional
        ``contains(*position) -> bool``: the workspace (default: everywhere).

    Positions are tuples of one length, (x, y) on a 2-D rig or (x, y, z) on a 3-D one
    (:class:`~helixopt.runtime.runtime3d.Runtime3D`); distances are Euclidean in that space.
    workspace : str, optional
        The workspace in words, for the rejection reason.
    """

    def __init__(
        self,
        *,
        speed_bound: float,
        k_sigma: float,
        stale_after: float,
        frozen_frames: int,
        reacquire_frames: int,
        contains: Callable[..., bool] | None = None,
        workspace: str = "",
    ) -> None:
        self.speed_bound = positive(speed_bound, "speed_bound")
        self.k_sigma = positive(k_sigma, "k_sigma")
        self.stale_after = positive(stale_after, "stale_after")
        self.frozen_frames = positive_int(frozen_frames, "frozen_frames")
        self.reacquire_frames = positive_int(reacquire_frames, "reacquire_frames")
        self.contains = contains
        self.workspace = workspace
        self.reset()

    def reset(self) -> None:
        """Forget every position and time (a new run)."""
        self._t_tick: float | None = None  # the last tick
        self._t_ref: float | None = None  # the last accepted frame, or the first tick
        self._fix: tuple[float, ...] | None = None  # (t, *position) last accepted
        self._raw: tuple[float, ...] | None = None  # the last finite frame
        self._repeats = 0
        self._rejects: list[tuple[float, ...]] = []  # (t, *position) of gate-rejected frames
        self.stale = False

    def radius(self, dt: float) -> float:
        """The gate's radius ``dt`` s after the last accepted frame, m."""
        return self.speed_bound * dt + self.k_sigma

    def judge(self, t: float, position: tuple[float, ...] | None) -> FrameVerdict:
        """The verdict on the position (m, or ``None``) of the tick at ``t`` (s, checked)."""
        gap = None if self._t_tick is None else t - self._t_tick
        self._t_tick = t
        if self._t_ref is None:
            self._t_ref = t
        verdict = _NO_FRAME if position is None else self._frame(t, position)
        if verdict.position is not None:
            restart = verdict.restart or self.stale
            self._accept(t, verdict.position)
            if gap is not None and gap > self.stale_after + _EDGE_S:
                return FrameVerdict(
                    "stale",
                    f"clock gap of {gap:.3g} s; restarting at this frame",
                    verdict.position,
                    True,
                )
            if restart and not verdict.restart:
                verdict = FrameVerdict(
                    "ok", "resumed after a stale stretch", verdict.position, True
                )
            return verdict
        since = t - self._t_ref
        if verdict.status == "stale":
            pass
        elif self._repeats >= self.frozen_frames:  # still frozen: no new position since
            why = f"tracker frozen: the same position on {self._repeats} frames"
            verdict = FrameVerdict("stale", why, None, False)
        elif gap is not None and gap > self.stale_after + _EDGE_S:
            verdict = FrameVerdict("stale", f"clock gap of {gap:.3g} s", None, False)
        elif since > self.stale_after + _EDGE_S:
            reason = f"no accepted position for {since:.3g} s"
            if verdict.reason:
                reason += f"; {verdict.reason}"
            verdict = FrameVerdict("stale", reason, None, False)
        self.stale = self.stale or verdict.status == "stale"
        return verdict

    def _accept(self, t: float, p: tuple[float, ...]) -> None:
        self._fix = (t, *p)
        self._t_ref = t
        self._rejects.clear()
        self.stale = False

    def _frame(self, t: float, position: tuple[float, ...]) -> FrameVerdict:
        p = tuple(position)
        if not all(math.isfinite(c) for c in p):
            return FrameVerdict("rejected", "position is NaN or infinite", None, False)
        if self.contains is not None and not self.contains(*p):
            where = f" ({self.workspace})" if self.workspace else ""
            text = "; ".join(f"{c:.4g}" for c in p)
            return FrameVerdict(
                "rejected",
                f"position ({text}) m is outside the coil system's workspace{where}",
                None,
                False,
            )
        if self._raw == p:
            self._repeats += 1
            n = self.frozen_frames
            if self._repeats >= n:
                why = f"tracker frozen: the same position on {self._repeats} frames (>= {n})"
                return FrameVerdict("stale", why, None, False)
            why = f"the tracker repeated its last position ({self._repeats} frames)"
            return FrameVerdict("rejected", why, None, False)
        self._raw = p
        self._repeats = 1
        fix = self._fix
        if fix is None:
            return FrameVerdict("ok", "", p, False)
        dt = t - fix[0]
        if not dt > 0.0:
            return FrameVerdict(
                "rejected", f"frame at t = {t!r} s is not after the last accepted one", None, False
            )
        d = math.dist(p, fix[1:])
        r = self.radius(dt)
        if d <= r:
            return FrameVerdict("ok", "", p, False)
        return self._outlier(t, p, d, r)

    def _outlier(self, t: float, p: tuple[float, ...], d: float, r: float) -> FrameVerdict:
        rej = self._rejects
        if rej and not math.dist(p, rej[-1][1:]) <= self.radius(t - rej[-1][0]):
            rej.clear()
        rej.append((t, *p))
        m = self.reacquire_frames
        if len(rej) >= m:
            why = f"re-acquired: {m} frames agree {_um(d)} from the last accepted position"
            return FrameVerdict("ok", why, p, True)
        why = f"{_um(d)} from the last accepted position (gate {_um(r)})"
        return FrameVerdict("rejected", why, None, False)
