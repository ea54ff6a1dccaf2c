"""The 3-D metrics of a run, from its log: ``helixopt evaluate LOG3D --path PATH3D.csv``.

The metrics are the 3-D study's (:func:`helixopt.studies.three_d.position_metrics`, one
definition): mean and max 3-D distance to the path, mean and max altitude error, the end gap,
in µm and in body lengths, from the log's measured positions (its frames).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from helixopt.core.exceptions import ConfigError
from helixopt.runtime.log3d import read_path3d, read_run_log3d
from helixopt.studies.three_d import position_metrics

__all__ = ["evaluate_log3d"]


def evaluate_log3d(
    log_path: str | Path, *, path: str | Path, body_length: float | None = None
) -> dict[str, Any]:
    """The 3-D metrics of a run log against a 3-D path file (``x_um, y_um, z_um``).

    Parameters
    ----------
    log_path : path
        A 3-D run log (:meth:`Runtime3D.write_log`).
    path : path
        The path file the run tracked.
    body_length : float, optional
        m; default the bundle's robot length the log's manifest records.

    Returns
    -------
    dict
        ``log``, ``ticks``, ``frames``, ``duration_s``, ``status_counts`` and the metrics of
        :func:`~helixopt.studies.three_d.position_metrics` (``finished`` from the log's
        manifest: the guidance reached the path's end).

    Raises
    ------
    ConfigError
        A 2-D log or path (named, with the key), a log without frames, no body length.
    """
    log = read_run_log3d(log_path, where="LOG")
    ref = read_path3d(path, where="--path")
    if body_length is None:
        body_length = (log.meta.get("bundle") or {}).get("robot_length_m")
    if not body_length or body_length <= 0:
        raise ConfigError(
            f"{log_path}: its manifest records no bundle.robot_length_m; give --body-length (m)"
        )
    fr = log.frames
    if not fr.any():
        raise ConfigError(f"{log_path}: column 'frame': no tick with a camera position")
    t = log.columns["t_s"]
    m = position_metrics(
        log.positions[fr],
        ref,
        float(body_length),
        finished=bool(log.meta.get("finished", False)),
        duration=float(t[-1] - t[0]),
    )
    return {
        "log": str(log_path),
        "path": str(path),
        "ticks": int(t.size),
        "frames": int(fr.sum()),
        "status_counts": log.meta.get("status_counts"),
        **m,
    }
