"""Reading the 3-D lab workflow's run logs and path files.

A 3-D run log is what :meth:`~helixopt.runtime.runtime3d.Runtime3D.write_log` writes: the CSV
(:data:`~helixopt.runtime.runtime3d.LOG_COLUMNS_3D`, the currents ``i0_A …``, ``status``,
``reason``; in acquisition mode also ``set`` and ``homing``) and its manifest (``dimension =
3``). A 3-D path file has the columns ``x_*``, ``y_*``, ``z_*`` in one length unit (``x_um``,
``y_um``, ``z_um``), one row per point.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from helixopt.control.guidance3d import Path3D
from helixopt.core.datafiles import DataTable, manifest_path, read_table
from helixopt.core.exceptions import ConfigError
from helixopt.core.jsonio import read_manifest
from helixopt.datadriven.logs import (
    RUN_LOG_FORMAT,
    RUN_LOG_FORMAT_VERSION,
    check_coil_columns,
    check_frame_positions,
    check_tick_statuses,
)
from helixopt.runtime.runtime3d import LOG_COLUMNS_3D

__all__ = ["RunLog3D", "read_run_log3d", "read_path3d", "log_dimension"]

_LENGTHS = ("m", "mm", "um", "µm", "nm")
#: Columns that may be NaN: positions before the first frame, the motion until three frames,
#: the distance off a path, the command on a tick with zero currents.
_MAY_BE_NAN = {
    "x_m", "y_m", "z_m", "motion_x", "motion_y", "motion_z", "distance_m", "axis_x", "axis_y",
    "axis_z", "frequency_Hz",
}  # fmt: skip


@dataclass(frozen=True, eq=False)
class RunLog3D:
    """A 3-D run log read back: SI columns, the currents, the manifest, the table."""

    columns: dict[str, np.ndarray]
    currents: np.ndarray
    meta: dict[str, Any]
    table: DataTable

    @property
    def frames(self) -> np.ndarray:
        """numpy.ndarray of bool: ticks with an accepted camera position."""
        return self.columns["frame"] == 1

    @property
    def positions(self) -> np.ndarray:
        """numpy.ndarray (n, 3): the logged positions, m."""
        return np.column_stack([self.columns[k] for k in ("x_m", "y_m", "z_m")])

    def vector(self, name: str) -> np.ndarray:
        """Columns ``name_x``, ``name_y``, ``name_z`` as (n, 3)."""
        return np.column_stack([self.columns[f"{name}_{a}"] for a in "xyz"])


def log_dimension(path: str | Path) -> int | None:
    """3 for a log whose manifest says ``dimension = 3``, 2 for another manifest; without a
    manifest (a rig's own log) 3 if its header has ``z_m``, 2 if it has ``heading_rad``, else
    None."""
    beside = manifest_path(path)
    if not beside.is_file():
        try:
            with open(path, encoding="utf-8") as fh:
                head = fh.readline().strip().split(",")
        except (OSError, UnicodeDecodeError):
            return None
        return 3 if "z_m" in head else 2 if "heading_rad" in head else None
    doc = read_manifest(beside, RUN_LOG_FORMAT, RUN_LOG_FORMAT_VERSION, key="format")
    return 3 if doc.get("dimension") == 3 else 2


def read_run_log3d(path: str | Path, *, n_coils: int | None = None, where: str = "") -> RunLog3D:
    """A 3-D run log (see the module docstring).

    Raises
    ------
    ConfigError
        A 2-D run log (its manifest has no ``dimension = 3``, or the CSV lacks ``z_m``), a
        manifest of another CSV, a missing column, a NaN where the format allows none, a coil
        count that is not ``n_coils``, times that do not increase; the message names the file
        and the key or column.
    """
    p = Path(path)
    head = f"{where}: " if where else ""
    meta: dict[str, Any] = {}
    beside = manifest_path(p)
    tab = read_table(p, where=where) if p.is_file() else None
    if tab is None:
        raise ConfigError(f"{head}{p}: no such run log")
    if beside.is_file():
        meta = read_manifest(beside, RUN_LOG_FORMAT, RUN_LOG_FORMAT_VERSION, key="format")
        if meta.get("dimension") != 3:
            raise ConfigError(
                f"{head}{beside}: dimension: a 2-D run log (its manifest has no dimension = 3); "
                "score it with the 2-D helixopt evaluate (a 2-D path), or give a 3-D run's log"
            )
        if meta.get("log_sha256") not in (None, tab.sha256):
            raise ConfigError(
                f"{head}{beside}: log_sha256 is not the SHA-256 of {p.name}: the log was "
                "rewritten or its writer stopped before the manifest; write the log again"
            )
    missing = [c for c in LOG_COLUMNS_3D if c not in tab]
    if missing:
        two_d = "heading_rad" in tab and "z_m" not in tab
        raise ConfigError(
            f"{head}{p}: lacks the column(s) {', '.join(missing)}"
            + ("; it is a 2-D run log (x_m, y_m, heading_rad)" if two_d else "")
        )
    cur = check_coil_columns(tab, n_coils, where)
    cols = {
        name: tab.column(name, nan="keep" if name in _MAY_BE_NAN else "raise")
        for name in LOG_COLUMNS_3D
    }
    for name in ("set", "homing"):
        if name in tab:
            cols[name] = tab.column(name).astype(np.int64)
    check_tick_statuses(tab, where)
    check_frame_positions(tab, cols, ("x_m", "y_m", "z_m"), where)
    t = cols["t_s"]
    bad = np.flatnonzero(np.diff(t) < 0)
    if bad.size:
        raise ConfigError(f"{head}{p}: column 't_s' decreases at data row {int(bad[0]) + 2}")
    currents = np.column_stack([tab.column(c) for c in cur])
    return RunLog3D(cols, currents, meta, tab)


def read_path3d(path: str | Path, *, where: str = "") -> Path3D:
    """A 3-D path file: columns ``x_*``, ``y_*``, ``z_*`` in one length unit, m out.

    Raises
    ------
    ConfigError
        No ``z_*`` column (a 2-D path), fewer than two points, repeated points.
    """
    tab = read_table(path, where=where)
    for unit in _LENGTHS:
        names = [f"{a}_{unit}" for a in "xyz"]
        if all(n in tab for n in names):
            pts = np.column_stack([tab.column(n, dimension="length") for n in names])
            try:
                return Path3D(pts, name=Path(path).stem)
            except ConfigError as exc:
                raise ConfigError(f"{tab.path}: {exc}") from None
    two_d = any(f"x_{u}" in tab and f"y_{u}" in tab for u in _LENGTHS)
    raise ConfigError(
        f"{tab.path}: a 3-D path needs columns x_<unit>, y_<unit>, z_<unit> (e.g. x_um, y_um, "
        f"z_um); its columns: {', '.join(tab.names)}"
        + ("; column z_*: missing, it is a 2-D path (x, y)" if two_d else "")
    )
