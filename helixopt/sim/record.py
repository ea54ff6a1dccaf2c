"""The record of a closed-loop run on the simulated bench: true state, measurements, commands.

A :class:`TrajectoryRecord` holds one run at the control rate in SI units — the plant's true
state (which only the simulator knows), what the camera measured (:data:`MEAS_STATUS`), what
the runtime commanded — and the true tracking errors; it is saved as NPZ without pickle.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from helixopt.core.exceptions import ConfigError

__all__ = ["MEAS_STATUS", "TrajectoryRecord"]

#: Codes of ``TrajectoryRecord.meas_status``: what the camera delivered on each control tick.
MEAS_STATUS: Mapping[str, int] = {
    "held": 0,  # no frame this tick; the last measurement is held
    "ok": 1,  # a frame with a detection (tracker status ok, occluded or edge)
    "predicted": 2,  # the tracker predicted the position (robot not found)
    "rejected": 3,  # a frame without a usable position (lost, empty, occluded, edge)
}


# ------------------------------------------------------------------------------------------------
# Record
# ------------------------------------------------------------------------------------------------
_ARRAY_FIELDS = (
    "t",
    "x",
    "y",
    "heading",
    "motion_heading",
    "true_motion_heading",
    "meas_x",
    "meas_y",
    "meas_heading",
    "desired_heading",
    "command_angle",
    "u_nl",
    "u_lin",
    "currents",
    "current_peak",
    "distance_error",
    "yaw_error",
    "distance_error_measured",
    "arclength",
    "stepped_out",
    "in_dish",
    "stuck",
    "meas_status",
    "path",
)


@dataclass(frozen=True, eq=False)
class TrajectoryRecord:
    """One closed-loop run at the control rate (n ticks), SI units.

    Attributes
    ----------
    t : numpy.ndarray (n,)
        Tick times, s (the state is the one at ``t``, before the period's field is applied).
    x, y : numpy.ndarray (n,)
        True position, m.
    heading : numpy.ndarray (n,)
        True robot axis angle, rad.
    motion_heading : numpy.ndarray (n,)
        The plant's instantaneous motion direction, rad.
    true_motion_heading : numpy.ndarray (n,)
        Motion direction from the *true* positions over the same window as the measurement
        (least squares, causal), rad — what a perfect camera would report; used by the metrics.
    meas_x, meas_y : numpy.ndarray (n,)
        Measured (held) position, m (``nan`` before the first frame).
    meas_heading : numpy.ndarray (n,)
        Measured motion direction fed to the controller, rad (``nan`` until two frames).
    desired_heading : numpy.ndarray (n,)
        ``θ_r``, rad.
    command_angle : numpy.ndarray (n,)
        Field rotation-axis angle ``u``, rad.
    u_nl, u_lin : numpy.ndarray (n,)
        Feedforward and feedback parts of ``u`` (from ``controller.last``; ``nan`` if absent).
    currents : numpy.ndarray (n, 8)
        Coil currents at the first field sample of each period, A.
    current_peak : numpy.ndarray (n,)
        Largest ``|I|`` over all coils and samples of the period, A.
    distance_error : numpy.ndarray (n,)
        Signed ``E_d`` of the true position to the globally nearest segment, m (``nan``
        without a path).
    yaw_error : numpy.ndarray (n,)
        ``E_θ = wrap(true_motion_heading − path tangent)``, rad (``nan`` without a path).
    distance_error_measured : numpy.ndarray (n,)
        ``E_d`` the guidance saw (measured position), m.
    arclength : numpy.ndarray (n,)
        Arclength of the true position's projection, m.
    stepped_out, in_dish, stuck : numpy.ndarray (n,) of bool
        Plant flags.
    meas_status : numpy.ndarray (n,) of int8
        Camera outcome per tick, see :data:`MEAS_STATUS`.
    path : numpy.ndarray (k, 2)
        The path's points, m ((0, 2) for a step test).
    body_length : float
        Robot length, m (for errors in % of body length).
    meta : str
        JSON: configuration, controller, robot, termination reason, wall time.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    motion_heading: np.ndarray
    true_motion_heading: np.ndarray
    meas_x: np.ndarray
    meas_y: np.ndarray
    meas_heading: np.ndarray
    desired_heading: np.ndarray
    command_angle: np.ndarray
    u_nl: np.ndarray
    u_lin: np.ndarray
    currents: np.ndarray
    current_peak: np.ndarray
    distance_error: np.ndarray
    yaw_error: np.ndarray
    distance_error_measured: np.ndarray
    arclength: np.ndarray
    stepped_out: np.ndarray
    in_dish: np.ndarray
    stuck: np.ndarray
    meas_status: np.ndarray
    path: np.ndarray
    body_length: float
    meta: str = "{}"

    def __post_init__(self) -> None:
        n = np.shape(self.t)[0] if np.ndim(self.t) == 1 else -1
        if n < 0:
            raise ConfigError("t must be a 1-D array")
        for name in _ARRAY_FIELDS:
            arr = np.asarray(getattr(self, name))
            if name == "currents":
                ok = arr.ndim == 2 and arr.shape[0] == n
            elif name == "path":
                ok = arr.ndim == 2 and arr.shape[1] == 2
            else:
                ok = arr.shape == (n,)
            if not ok:
                raise ConfigError(f"TrajectoryRecord.{name} has shape {arr.shape}; n = {n}")
            arr = np.array(arr, copy=True)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if not (math.isfinite(self.body_length) and self.body_length > 0):
            raise ConfigError(f"body_length must be > 0 m, got {self.body_length!r}")
        try:
            json.loads(self.meta)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"meta must be a JSON string: {exc}") from exc

    @property
    def n(self) -> int:
        """int: Number of control ticks."""
        return int(self.t.shape[0])

    @property
    def info(self) -> dict[str, Any]:
        """dict: The decoded ``meta``."""
        return json.loads(self.meta)

    @property
    def duration(self) -> float:
        """float: Simulated time, s."""
        return float(self.t[-1] - self.t[0]) if self.n > 1 else 0.0

    def to_npz(self, path: str | Path) -> None:
        """Save as a compressed NPZ (plain arrays, no pickle)."""
        data = {name: getattr(self, name) for name in _ARRAY_FIELDS}
        data["body_length"] = np.array(self.body_length)
        data["meta"] = np.array(self.meta)
        data["format"] = np.array("helixopt.TrajectoryRecord/1")
        np.savez_compressed(path, **data)

    @classmethod
    def from_npz(cls, path: str | Path) -> TrajectoryRecord:
        """Load a record written by :meth:`to_npz` (validated; ``allow_pickle=False``)."""
        with np.load(path, allow_pickle=False) as f:
            keys = set(f.files)
            need = set(_ARRAY_FIELDS) | {"body_length", "meta", "format"}
            missing = sorted(need - keys)
            if missing:
                raise ConfigError(f"{path}: not a TrajectoryRecord NPZ; missing {missing}")
            if str(f["format"]) != "helixopt.TrajectoryRecord/1":
                raise ConfigError(f"{path}: unknown format {str(f['format'])!r}")
            kw = {name: f[name] for name in _ARRAY_FIELDS}
            return cls(**kw, body_length=float(f["body_length"]), meta=str(f["meta"]))

    def metrics(self, *, skip: float = 0.0) -> dict[str, float]:
        """Tracking metrics (true errors), after discarding the first ``skip`` seconds.

        Returns
        -------
        dict
            ``mean_abs_distance_um``, ``max_abs_distance_um``, ``rms_distance_um``,
            ``mean_abs_distance_pct`` and ``max_abs_distance_pct`` (of body length),
            ``mean_abs_yaw_deg``, ``max_abs_yaw_deg``, ``duration_s``, ``final_progress``
            (arclength / path length), ``frames``, ``frames_rejected``, ``stepped_out_fraction``,
            ``stuck_fraction``.
        """
        sel = self.t >= self.t[0] + skip
        d = np.abs(self.distance_error[sel])
        yaw = np.abs(self.yaw_error[sel])
        d_f = d[np.isfinite(d)]
        y_f = yaw[np.isfinite(yaw)]
        nan = math.nan
        path_len = (
            float(np.sum(np.linalg.norm(np.diff(self.path, axis=0), axis=1)))
            if len(self.path) > 1
            else nan
        )
        out = {
            "mean_abs_distance_um": float(d_f.mean() * 1e6) if d_f.size else nan,
            "max_abs_distance_um": float(d_f.max() * 1e6) if d_f.size else nan,
            "rms_distance_um": float(np.sqrt(np.mean(d_f**2)) * 1e6) if d_f.size else nan,
            "mean_abs_distance_pct": float(d_f.mean() / self.body_length * 100)
            if d_f.size
            else nan,
            "max_abs_distance_pct": float(d_f.max() / self.body_length * 100) if d_f.size else nan,
            "mean_abs_yaw_deg": float(np.rad2deg(y_f.mean())) if y_f.size else nan,
            "max_abs_yaw_deg": float(np.rad2deg(y_f.max())) if y_f.size else nan,
            "duration_s": self.duration,
            "final_progress": float(self.arclength[-1] / path_len) if path_len == path_len else nan,
            "frames": int(np.sum(self.meas_status > 0)),
            "frames_rejected": int(np.sum(self.meas_status == MEAS_STATUS["rejected"])),
            "stepped_out_fraction": float(np.mean(self.stepped_out)),
            "stuck_fraction": float(np.mean(self.stuck)),
        }
        return out
