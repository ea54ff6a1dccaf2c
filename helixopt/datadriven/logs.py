"""Reading the lab workflow's files: schedules, trajectories, run logs, paths, heading schedules.

Every reader goes through :func:`helixopt.core.datafiles.read_table` (CSV or NPZ, units in the
column names, SI values returned) and raises :class:`~helixopt.core.exceptions.ConfigError`
naming the file and the column for a missing column, a NaN cell, a coil count that is not the
expected one, or times that do not increase.

=====================  =====================================================================
file                   columns
=====================  =====================================================================
acquisition schedule   ``t_s, i0_A … i{N−1}_A, set, record, axis_angle_rad, frequency_Hz,
                       field_T`` (``helixopt protocol acquisition``)
trajectory             ``t_s`` and ``x_*``, ``y_*`` in any length unit (``x_um`` from
                       ``helixopt track``); rows whose ``status`` is not a detection are
                       dropped and counted
run log                :mod:`helixopt.runtime.log` (written by ``Runtime.write_log``)
path                   ``x_*, y_*`` in a length unit, one row per path point
heading schedule       ``t_s, heading_rad`` (``helixopt protocol vrft``), held row to row
=====================  =====================================================================
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from helixopt.core.datafiles import DataTable, manifest_path, read_table
from helixopt.core.exceptions import ConfigError
from helixopt.core.jsonio import read_manifest

__all__ = [
    "RUN_LOG_FORMAT",
    "RUN_LOG_FORMAT_VERSION",
    "RUN_LOG_REQUIRED",
    "RUN_LOG_STATUS",
    "TICK_STATUSES",
    "TRACK_FOUND",
    "RunLog",
    "check_coil_columns",
    "check_frame_positions",
    "check_tick_statuses",
    "coil_columns",
    "read_schedule",
    "read_trajectory",
    "read_run_log",
    "read_path",
    "read_heading_schedule",
]

#: Columns every run log has before its currents (see :mod:`helixopt.runtime.log`).
RUN_LOG_REQUIRED = (
    "t_s",
    "frame",
    "x_m",
    "y_m",
    "heading_rad",
    "desired_heading_rad",
    "command_angle_rad",
    "u_nl_rad",
    "u_lin_rad",
    "distance_m",
)
#: Optional text columns of a run log (format version 2): the fault policy's per-tick verdict.
RUN_LOG_STATUS = ("status", "reason")
#: The values of a run log's ``status`` column: what a control tick did with its camera
#: position (the 2-D and the 3-D runtime's :data:`helixopt.runtime.heading.STATUSES`).
TICK_STATUSES = ("ok", "no_frame", "rejected", "stale")

#: The run log's format name and the newest ``format_version`` read (and written by
#: :mod:`helixopt.runtime.log`).
RUN_LOG_FORMAT = "helixopt run log"
RUN_LOG_FORMAT_VERSION = 3
#: Columns that are NaN on a stale tick (no field: no command).
_STALE_NAN = ("command_angle_rad", "u_nl_rad", "u_lin_rad")
#: Tracker statuses whose position is a detection (``helixopt track``'s ``status`` column).
TRACK_FOUND = ("ok", "occluded", "edge")
#: Length units a trajectory or path column may carry, in the order they are looked for.
_LENGTH_SUFFIXES = ("m", "mm", "um", "µm", "nm")


def coil_columns(table: DataTable) -> list[str]:
    """The ``i{k}_A`` columns of a table, in coil order (they must run 0, 1, …)."""
    cols = [n for n in table.names if n.startswith("i") and n.endswith("_A") and n[1:-2].isdigit()]
    ks = sorted(int(n[1:-2]) for n in cols)
    if ks != list(range(len(ks))):
        raise ConfigError(f"{table.path}: current columns must be i0_A … i{{N-1}}_A, got {cols}")
    return [f"i{k}_A" for k in ks]


def check_coil_columns(table: DataTable, n_coils: int | None, where: str = "") -> list[str]:
    """The current columns ``i0_A …`` of a schedule or run log, checked against ``n_coils``
    (``where``, if given, starts each message).

    Raises
    ------
    ConfigError
        No current column, or another number of coils than the coil system's.
    """
    head = f"{where}: " if where else ""
    cols = coil_columns(table)
    if not cols:
        raise ConfigError(f"{head}{table.path} has no current columns i0_A … i{{N-1}}_A")
    if n_coils is not None and len(cols) != int(n_coils):
        raise ConfigError(
            f"{head}{table.path} has currents for {len(cols)} coils (i0_A … "
            f"i{len(cols) - 1}_A) but the coil system has {n_coils}; it was made for another rig"
        )
    return cols


def _increasing(t: np.ndarray, table: DataTable, name: str = "t_s") -> None:
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        raise ConfigError(
            f"{table.path}: column {name!r} must increase, but row {int(bad[0]) + 1} "
            f"({t[bad[0] + 1]!r}) follows {t[bad[0]]!r}"
        )


def check_tick_statuses(table: DataTable, where: str = "") -> np.ndarray | None:
    """A run log's ``status`` column, each value one of :data:`TICK_STATUSES` (None: no column;
    ``where``, if given, starts the message).

    Raises
    ------
    ConfigError
        Another value, naming it and its row.
    """
    if "status" not in table:
        return None
    status = table.strings("status")
    bad = np.flatnonzero(~np.isin(status, TICK_STATUSES))
    if bad.size:
        raise ConfigError(
            f"{where + ': ' if where else ''}{table.path}: column 'status' holds "
            f"{status[bad[0]]!r} at data row "
            f"{int(bad[0]) + 1}; expected one of {', '.join(TICK_STATUSES)}"
        )
    return status


def check_frame_positions(
    table: DataTable, columns: dict[str, np.ndarray], names: tuple[str, ...], where: str = ""
) -> None:
    """A run log's ``frame`` column holds 0 or 1, and its position ``names`` are finite on
    every frame (a tick with an accepted camera position; ``where``, if given, starts the
    message).

    Raises
    ------
    ConfigError
        Naming the column and, for a NaN position, its row.
    """
    head = f"{where}: {table.path}" if where else str(table.path)
    frames = columns["frame"]
    if not np.all(np.isin(frames, (0.0, 1.0))):
        raise ConfigError(f"{head}: column 'frame' must hold 0 or 1")
    for name in names:
        bad = np.flatnonzero((frames == 1) & ~np.isfinite(columns[name]))
        if bad.size:
            raise ConfigError(
                f"{head}: column {name!r} is NaN at data row {int(bad[0]) + 1}, a frame"
            )


def read_schedule(
    path: str | Path, *, n_coils: int | None = None, where: str = ""
) -> tuple[dict[str, np.ndarray], DataTable]:
    """An acquisition schedule: its SI columns and the table (path, SHA-256)."""
    tab = read_table(
        path,
        where=where,
        required=("t_s", "set", "record", "axis_angle_rad", "frequency_Hz", "field_T"),
    )
    cur = check_coil_columns(tab, n_coils)
    out = {"t_s": tab.column("t_s", dimension="time")}
    _increasing(out["t_s"], tab)
    for name in ("set", "record"):
        out[name] = tab.column(name).astype(np.int64)
    out["axis_angle_rad"] = tab.column("axis_angle_rad", dimension="angle")
    out["frequency_Hz"] = tab.column("frequency_Hz", dimension="frequency")
    out["field_T"] = tab.column("field_T", dimension="magnetic_flux_density")
    out["currents_A"] = np.column_stack([tab.column(c, dimension="current") for c in cur])
    return out, tab


def _xy_names(tab: DataTable) -> tuple[str, str]:
    for suffix in _LENGTH_SUFFIXES:
        if f"x_{suffix}" in tab and f"y_{suffix}" in tab:
            return f"x_{suffix}", f"y_{suffix}"
    raise ConfigError(
        f"{tab.path} lacks position columns x_<unit>, y_<unit> (a length unit: "
        f"{', '.join(_LENGTH_SUFFIXES)}); its columns: {', '.join(tab.names)}"
    )


def read_trajectory(
    path: str | Path, *, where: str = ""
) -> tuple[np.ndarray, np.ndarray, np.ndarray, DataTable, int]:
    """A trajectory: ``t`` (s), ``x``, ``y`` (m), the table, and the rows dropped.

    Rows whose ``status`` column (if any) is not a detection are dropped and counted; a NaN in
    any other row is an error naming the file, the column and the line.
    """
    tab = read_table(path, where=where, required=("t_s",))
    xn, yn = _xy_names(tab)
    keep = np.ones(tab.n_rows, dtype=bool)
    if "status" in tab:
        keep = np.isin(tab.strings("status"), TRACK_FOUND)
    t = tab.column("t_s", dimension="time")
    x = tab.column(xn, dimension="length", nan="keep")
    y = tab.column(yn, dimension="length", nan="keep")
    for name, v in ((xn, x), (yn, y)):
        bad = np.flatnonzero(keep & ~np.isfinite(v))
        if bad.size:
            raise ConfigError(
                f"{tab.path}: column {name!r} is NaN or empty at data row {int(bad[0]) + 1} "
                "(a row with a detection); drop the row or give its status"
            )
    t, x, y = t[keep], x[keep], y[keep]
    if t.size < 2:
        raise ConfigError(f"{tab.path}: fewer than two rows with a detection")
    _increasing(t, tab)
    return t, x, y, tab, int(np.count_nonzero(~keep))


@dataclass(frozen=True, eq=False)
class RunLog:
    """A run log read back: SI columns, the currents, the header's metadata, the table."""

    columns: dict[str, np.ndarray]
    currents: np.ndarray
    meta: dict[str, Any]
    table: DataTable

    @property
    def n_coils(self) -> int:
        """int: Coils in the log."""
        return int(self.currents.shape[1])

    @property
    def frames(self) -> np.ndarray:
        """numpy.ndarray of bool: ticks with an accepted camera position."""
        return self.columns["frame"] == 1

    @property
    def status(self) -> np.ndarray:
        """numpy.ndarray of str: each tick's status (``"ok"`` throughout a version-1 log)."""
        if "status" in self.table:
            return self.table.strings("status")
        return np.full(self.table.n_rows, "ok")

    @property
    def stale(self) -> np.ndarray:
        """numpy.ndarray of bool: ticks the runtime played zero currents on (status stale)."""
        return self.status == "stale"


def _header(path: Path, sha256: str) -> dict[str, Any]:
    """The run log's manifest: ``run.json`` beside ``run.csv`` (format 3), or the legacy
    ``# helixopt run log {json}`` first line (formats 1–2); ``{}`` for a rig's own log.

    A manifest that records another CSV (its ``log_sha256`` is not the file's ``sha256``: the
    log was rewritten, or a writer was killed between the log and its manifest) is refused."""
    beside = manifest_path(path)
    if beside.is_file():
        doc = read_manifest(beside, RUN_LOG_FORMAT, RUN_LOG_FORMAT_VERSION, key="format")
        recorded = doc.get("log_sha256")
        if recorded is not None and recorded != sha256:
            raise ConfigError(
                f"{beside}: this manifest describes another log (log_sha256 {str(recorded)[:12]}"
                f"…, {path.name} is {sha256[:12]}…); the log was rewritten or its writer "
                "stopped before the manifest: write the log again, or delete the stale manifest"
            )
        return doc
    with open(path, encoding="utf-8") as f:
        first = f.readline()
    prefix = "# helixopt run log "
    if not first.startswith(prefix):
        return {}
    try:
        meta = json.loads(first[len(prefix) :])
    except ValueError as exc:
        raise ConfigError(f"{path}: its header line is not valid JSON ({exc})") from exc
    return meta if isinstance(meta, dict) else {}


def read_run_log(path: str | Path, *, n_coils: int | None = None, where: str = "") -> RunLog:
    """A run log written by :meth:`helixopt.runtime.Runtime.write_log` (or by a lab's rig).

    NaN is allowed where the format says so (positions before the first frame, headings until
    two frames, ``distance_m`` off a path, the command on a ``stale`` tick); anywhere else it
    is an error naming the column. The ``status`` and ``reason`` columns (format version 2)
    are optional (:attr:`RunLog.status`).
    """
    tab = read_table(path, where=where, required=RUN_LOG_REQUIRED)
    cur = check_coil_columns(tab, n_coils)
    may_be_nan = {"x_m", "y_m", "heading_rad", "distance_m"}
    status = check_tick_statuses(tab)
    stale = np.zeros(tab.n_rows, dtype=bool) if status is None else status == "stale"
    cols = {}
    for name in RUN_LOG_REQUIRED:
        if name in _STALE_NAN and stale.any():
            cols[name] = _nan_on(tab, name, stale)
        else:
            cols[name] = tab.column(name, nan="keep" if name in may_be_nan else "raise")
    check_frame_positions(tab, cols, ("x_m", "y_m"))
    _increasing(cols["t_s"], tab)
    currents = np.column_stack([tab.column(c) for c in cur])
    return RunLog(cols, currents, _header(Path(path), tab.sha256), tab)


def _nan_on(tab: DataTable, name: str, allowed: np.ndarray) -> np.ndarray:
    """A column that may be NaN only on the ``allowed`` rows."""
    v = tab.column(name, nan="keep")
    bad = np.flatnonzero(~allowed & ~np.isfinite(v))
    if bad.size:
        raise ConfigError(
            f"{tab.path}: column {name!r} is NaN at data row {int(bad[0]) + 1}, not a stale tick"
        )
    return v


def read_path(path: str | Path, *, where: str = "") -> np.ndarray:
    """A reference path's points, (k, 2) in m."""
    tab = read_table(path, where=where)
    xn, yn = _xy_names(tab)
    pts = np.column_stack([tab.column(xn, dimension="length"), tab.column(yn, dimension="length")])
    if pts.shape[0] < 2:
        raise ConfigError(f"{tab.path}: a path needs at least two points")
    return pts


def read_heading_schedule(path: str | Path, *, where: str = "") -> tuple[np.ndarray, DataTable]:
    """A heading schedule: rows ``(t_s, heading_rad)``, held from row to row."""
    tab = read_table(path, where=where, required=("t_s", "heading_rad"))
    t = tab.column("t_s", dimension="time")
    _increasing(t, tab)
    return np.column_stack([t, tab.column("heading_rad", dimension="angle")]), tab
