"""Scores of a heading step response (Fig. 9): the errors of the motion direction after a step.

:func:`step_metrics` reads only the record's time, true motion heading and measured heading
(any object with the attributes of :class:`StepRecord`), so the same scores apply to a simulated
run and to a run logged on a real rig.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from helixopt.core.checks import wrap_angle
from helixopt.core.exceptions import ConfigError

__all__ = ["StepMetrics", "StepRecord", "step_metrics"]


class StepRecord(Protocol):
    """What :func:`step_metrics` reads from a run (e.g. a ``TrajectoryRecord``).

    Read-only attributes, so a frozen record (a frozen dataclass) is one.
    """

    @property
    def t(self) -> np.ndarray:
        """Time, s."""

    @property
    def true_motion_heading(self) -> np.ndarray:
        """True direction of motion, rad."""

    @property
    def meas_heading(self) -> np.ndarray:
        """Measured heading, rad."""


@dataclass(frozen=True)
class StepMetrics:
    """Scores of a heading step response (errors of the motion direction).

    Attributes
    ----------
    max_error : float
        Largest ``|e|`` after ``t_step + transient``, rad: the error once the transient is
        over. The transient itself is excluded (an overshoot within it shows in ``overshoot``).
    steady_state_error : float
        ``|circular mean of e|`` over the steady window (the last ``steady`` seconds), rad.
    settling_time : float
        Time after the step from which ``|e|`` stays within ``band``, s (``inf`` if never).
    jitter : float
        Standard deviation of ``e`` over the steady window, rad.
    band : float
        Settling band, rad.
    overshoot : float
        Largest ``|e|`` from the first time the motion direction reaches the target (``e``
        crosses zero, followed continuously: a turn the long way round passes ±π, not the
        target) to the end of the run, transient included, rad; 0 if it never reaches the
        target. The heading swinging past a 90° target to 175° is an 85° overshoot.
    iae : float
        Integral of ``|e|`` over the run after the step, rad·s (the approach included; samples
        without a heading are skipped).
    """

    max_error: float
    steady_state_error: float
    settling_time: float
    jitter: float
    band: float
    overshoot: float
    iae: float

    def to_dict(self, *, degrees: bool = True) -> dict[str, float | None]:
        """As a JSON-safe dict (angles in degrees by default; ``inf`` settling → ``None``)."""
        f = math.degrees if degrees else float
        unit = "_deg" if degrees else "_rad"
        return {
            "max_error" + unit: f(self.max_error),
            "steady_state_error" + unit: f(self.steady_state_error),
            "settling_time_s": None if math.isinf(self.settling_time) else self.settling_time,
            "jitter" + unit: f(self.jitter),
            "band" + unit: f(self.band),
            "overshoot" + unit: f(self.overshoot),
            "iae" + unit + "_s": f(self.iae),
        }


def _settling_time(e: np.ndarray, t: np.ndarray, t_step: float, band: float) -> float:
    outside = ~(np.abs(e) <= band)  # nan counts as outside
    if not outside.any():
        return 0.0
    if outside[-1]:
        return math.inf
    last_out = int(np.flatnonzero(outside)[-1])
    return float(t[last_out + 1] - t_step)


def _overshoot(e: np.ndarray) -> float:
    """Peak ``|e|`` once the error has first crossed zero (unwrapped: not through ±π)."""
    e = e[np.isfinite(e)]
    if e.size == 0:
        return math.nan
    side = np.sign(e[0])
    continuous = np.unwrap(e)  # a turn the long way round passes ±π, which is not the target
    reached = np.flatnonzero(np.sign(continuous) != side) if side != 0 else np.array([0])
    if reached.size == 0:
        return 0.0
    return float(np.max(np.abs(e[reached[0] :])))


def _iae(e: np.ndarray, t: np.ndarray) -> float:
    """∫|e| dt over the samples, each held until the next (the last for the mean step)."""
    if e.size < 2:
        return math.nan
    dt = np.diff(t)
    dt = np.r_[dt, np.median(dt)]
    ok = np.isfinite(e)
    return float(np.sum(np.abs(e[ok]) * dt[ok]))


def step_metrics(
    record: StepRecord,
    t_step: float,
    target: float,
    *,
    band: float = math.radians(10.0),
    transient: float = 1.0,
    steady: float | None = None,
    heading: str = "true",
) -> StepMetrics:
    """Score a heading step from ``record`` (see :class:`StepMetrics`).

    Parameters
    ----------
    record : StepRecord
        The run (e.g. a ``TrajectoryRecord``).
    t_step : float
        Step time, s (relative to the record's start).
    target : float
        Heading after the step, rad.
    band : float, optional
        Settling band, rad (default 10°).
    transient : float, optional
        Time after the step excluded from ``max_error`` (not from ``overshoot`` or ``iae``), s.
    steady : float, optional
        Length of the steady window at the end of the run, s; default: the last 40 % of the
        post-step interval.
    heading : {"true", "measured"}
        Score the true motion direction (positions over the loop's window) or the measured one.
    """
    if heading not in ("true", "measured"):
        raise ConfigError(f"heading must be 'true' or 'measured', got {heading!r}")
    t = record.t - record.t[0]
    h = record.true_motion_heading if heading == "true" else record.meas_heading
    post = t >= t_step
    if not np.any(post):
        raise ConfigError(f"t_step {t_step} s lies beyond the record ({t[-1]} s)")
    e = np.asarray(wrap_angle(target - h), dtype=float)
    tail = t[-1] - t_step
    sw = 0.4 * tail if steady is None else float(steady)
    steady_sel = (t >= t[-1] - sw) & np.isfinite(e)
    after = (t >= t_step + transient) & np.isfinite(e)
    max_err = float(np.max(np.abs(e[after]))) if np.any(after) else math.nan
    es = e[steady_sel]
    if es.size:
        c, s = np.mean(np.cos(es)), np.mean(np.sin(es))
        sse = abs(math.atan2(s, c))
        mean = math.atan2(s, c)
        jitter = float(np.sqrt(np.mean(np.asarray(wrap_angle(es - mean)) ** 2)))
    else:
        sse = jitter = math.nan
    settle = _settling_time(e[post], t[post], t_step, band)
    overshoot = _overshoot(e[post])
    iae = _iae(e[post], t[post])
    return StepMetrics(max_err, float(sse), settle, jitter, float(band), overshoot, iae)
