"""The measured motion direction: a least-squares velocity over a window of camera positions.

The heading the inner loop feeds back is never the robot's hidden state: it is the direction of
the least-squares velocity through the measured positions of the last ``window`` seconds
(``estimator="ls"``), or the paper's two-point difference ``P_{j−2} → P_j`` of eq. 11
(``"two_point"``: oldest to newest sample in the window). :class:`MotionEstimator` does it one
frame at a time on the rig; :func:`motion_headings` does it for a whole record at once.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np

from helixopt.core.checks import positive
from helixopt.core.exceptions import ConfigError

__all__ = ["ESTIMATORS", "MotionEstimator", "ls_heading", "motion_headings"]

#: The heading estimators: least-squares velocity, or first-to-last sample of the window.
ESTIMATORS = ("ls", "two_point")

#: Slack on the window's edge, s: a frame stamped exactly ``window`` seconds ago is still used
#: (control ticks are sums of floats, so the edge is only known to ~1e-12 s).
_EDGE_S = 1e-9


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
    estimator : {"ls", "two_point"}, optional
        Least-squares velocity (default) or first-to-last sample.

    Attributes
    ----------
    heading : float
        The last estimate, rad (``nan`` until two positions moved apart); held between frames.
    """

    def __init__(self, window: float, estimator: str = "ls") -> None:
        self.window = positive(window, "window")
        self.estimator = _check_estimator(estimator)
        self.reset()

    def reset(self) -> None:
        """Forget every position."""
        self._t: deque[float] = deque()
        self._x: deque[float] = deque()
        self._y: deque[float] = deque()
        self.heading = math.nan

    def update(self, t: float, x: float, y: float) -> float:
        """Add the position ``(x, y)`` (m) measured at ``t`` (s) and return the heading (rad)."""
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
