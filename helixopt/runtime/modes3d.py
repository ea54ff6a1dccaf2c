"""What a 3-D rig plays besides a path: the acquisition schedule and a direction schedule.

In 3-D the coil currents depend on where the robot is, so an acquisition is not a table of
currents (as in 2-D) but a table of field commands that :class:`~helixopt.runtime.runtime3d.
Runtime3D` allocates at the measured position, tick by tick.

**The acquisition schedule** (``schedule.csv`` of ``helixopt protocol acquisition`` on a 3-D
card, :data:`ACQUISITION3D_COLUMNS`), one row per set, on the rig's clock (0 at the first
tick): from ``t_s`` the rig steers the robot to ``home`` for ``home_s`` (a plain position
feedback: the propulsion axis towards the home at ``home_frequency_Hz``, held while within
:data:`HOME_TOLERANCE`), then holds the propulsion axis ``axis_*`` at ``frequency_Hz`` and
``field_T`` for ``hold_s``; the next set starts at ``t_s + home_s + hold_s``. The frames of the
homing phases are logged (the run log's ``homing`` column is 1) and not used by the design, nor
are the first ``settle_s`` of each hold. :func:`read_acquisition3d` reads the schedule with its
``manifest.json`` (refused when their SHA-256 disagree) and what the rig needs to play it
(coil system, robot handedness, runtime settings).

**A direction schedule** (``helixopt protocol vrft`` on a 3-D bundle): rows ``t_s,
azimuth_rad, elevation_rad`` of desired motion directions, each held until the next; the last
row marks the end.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from helixopt.control.guidance3d import direction_from_angles
from helixopt.core.datafiles import manifest_path, read_table, sha256_file
from helixopt.core.exceptions import ConfigError
from helixopt.core.jsonio import read_manifest

__all__ = [
    "ACQUISITION3D_COLUMNS",
    "ACQUISITION3D_FORMAT",
    "ACQUISITION3D_VERSION",
    "DIRECTIONS_FORMAT",
    "DIRECTION_COLUMNS",
    "HOME_TOLERANCE",
    "AcquisitionSchedule3D",
    "DirectionSchedule3D",
    "NoController3D",
    "read_acquisition3d",
]

#: The 3-D acquisition schedule's columns, in file order.
ACQUISITION3D_COLUMNS = (
    "set", "t_s", "home_s", "hold_s", "settle_s", "axis_x", "axis_y", "axis_z", "frequency_Hz",
    "field_T", "home_x_m", "home_y_m", "home_z_m", "home_frequency_Hz",
)  # fmt: skip
#: The format (``format`` key) and version of the 3-D acquisition manifest.
ACQUISITION3D_FORMAT = "helixopt 3-D acquisition schedule"
ACQUISITION3D_VERSION = 1
#: The direction schedule's columns and its manifest's format.
DIRECTION_COLUMNS = ("t_s", "azimuth_rad", "elevation_rad")
DIRECTIONS_FORMAT = "helixopt VRFT direction schedule"
#: Within this distance of the home the homing holds its axis (as the 3-D study's), m.
HOME_TOLERANCE = 15e-6
_EPS = 1e-9


@dataclass(frozen=True, eq=False)
class AcquisitionSchedule3D:
    """The acquisition schedule's sets (SI columns of :data:`ACQUISITION3D_COLUMNS`).

    Attributes
    ----------
    columns : dict
        ``set`` (int), ``t_s``, ``home_s``, ``hold_s``, ``settle_s`` (s), ``axis`` (n, 3) unit
        propulsion axes, ``frequency_Hz``, ``field_T``, ``home`` (n, 3) m,
        ``home_frequency_Hz``.
    where : str
        The file it came from, for messages.
    """

    columns: dict[str, NDArray[Any]]
    where: str = "schedule"

    def __post_init__(self) -> None:
        c, w = self.columns, self.where
        n = len(c["t_s"])
        if n < 1:
            raise ConfigError(f"{w}: the schedule has no sets")
        for key in ("home_s", "hold_s", "frequency_Hz", "field_T", "home_frequency_Hz"):
            v = np.asarray(c[key], dtype=float)
            bad = np.flatnonzero(~(np.isfinite(v) & (v > 0)))
            if bad.size:
                raise ConfigError(f"{w}: column {key!r} must be > 0, row {int(bad[0]) + 1}")
        settle = np.asarray(c["settle_s"], dtype=float)
        bad = np.flatnonzero(~((settle >= 0) & (settle < c["hold_s"])))
        if bad.size:
            raise ConfigError(
                f"{w}: column 'settle_s' must be in [0, hold_s), row {int(bad[0]) + 1}"
            )
        norms = np.linalg.norm(c["axis"], axis=1)
        bad = np.flatnonzero(~(np.abs(norms - 1.0) < 1e-6))
        if bad.size:
            raise ConfigError(
                f"{w}: columns axis_x, axis_y, axis_z must be a unit vector, row "
                f"{int(bad[0]) + 1} has norm {norms[bad[0]]:.6g}"
            )
        ends = c["t_s"] + c["home_s"] + c["hold_s"]
        if abs(c["t_s"][0]) > _EPS or np.any(np.abs(c["t_s"][1:] - ends[:-1]) > 1e-6):
            raise ConfigError(
                f"{w}: column 't_s' must start at 0 and each set begin where the last ended "
                "(t_s + home_s + hold_s)"
            )

    @classmethod
    def from_sets(
        cls,
        sets: Sequence[tuple[ArrayLike, float, float]],
        *,
        settle: float,
        home: ArrayLike,
        home_time: float,
        home_frequency: float,
        field: float,
    ) -> AcquisitionSchedule3D:
        """The schedule of ``(axis, frequency, hold)`` sets, each after ``home_time`` of homing."""
        n = len(sets)
        axes = np.array([np.asarray(a, dtype=float) / np.linalg.norm(a) for a, _, _ in sets])
        hold = np.array([float(h) for _, _, h in sets])
        t = np.concatenate([[0.0], np.cumsum(home_time + hold)[:-1]])
        cols: dict[str, NDArray[Any]] = {
            "set": np.arange(n, dtype=np.int64),
            "t_s": t,
            "home_s": np.full(n, float(home_time)),
            "hold_s": hold,
            "settle_s": np.full(n, float(settle)),
            "axis": axes.reshape(n, 3),
            "frequency_Hz": np.array([float(f) for _, f, _ in sets]),
            "field_T": np.full(n, float(field)),
            "home": np.tile(np.asarray(home, dtype=float).reshape(1, 3), (n, 1)),
            "home_frequency_Hz": np.full(n, float(home_frequency)),
        }
        return cls(cols)

    @classmethod
    def read(cls, path: str | Path, *, where: str = "") -> AcquisitionSchedule3D:
        """Read ``schedule.csv`` (SI columns; the error names the file and the column)."""
        tab = read_table(path, where=where, required=ACQUISITION3D_COLUMNS)
        col = tab.column
        cols: dict[str, NDArray[Any]] = {"set": col("set").astype(np.int64)}
        for key in ("t_s", "home_s", "hold_s", "settle_s"):
            cols[key] = col(key, dimension="time")
        cols["axis"] = np.column_stack([col(f"axis_{a}") for a in "xyz"])
        cols["frequency_Hz"] = col("frequency_Hz", dimension="frequency")
        cols["field_T"] = col("field_T", dimension="magnetic_flux_density")
        cols["home"] = np.column_stack([col(f"home_{a}_m", dimension="length") for a in "xyz"])
        cols["home_frequency_Hz"] = col("home_frequency_Hz", dimension="frequency")
        return cls(cols, where=str(tab.path))

    def to_columns(self) -> dict[str, NDArray[Any]]:
        """The file's columns (:data:`ACQUISITION3D_COLUMNS`)."""
        c = self.columns
        out: dict[str, NDArray[Any]] = {k: c[k] for k in ("set", "t_s", "home_s", "hold_s",
                                                          "settle_s")}  # fmt: skip
        for j, a in enumerate("xyz"):
            out[f"axis_{a}"] = c["axis"][:, j]
        out["frequency_Hz"], out["field_T"] = c["frequency_Hz"], c["field_T"]
        for j, a in enumerate("xyz"):
            out[f"home_{a}_m"] = c["home"][:, j]
        out["home_frequency_Hz"] = c["home_frequency_Hz"]
        assert tuple(out) == ACQUISITION3D_COLUMNS
        return out

    @property
    def n_sets(self) -> int:
        """int: Sets in the schedule."""
        return int(len(self.columns["t_s"]))

    @property
    def duration(self) -> float:
        """float: The schedule's length, s."""
        c = self.columns
        return float(c["t_s"][-1] + c["home_s"][-1] + c["hold_s"][-1])

    def hold_start(self) -> NDArray[np.float64]:
        """Each set's hold start (after its homing), s."""
        return np.asarray(self.columns["t_s"] + self.columns["home_s"], dtype=float)

    def phase(self, t: float) -> tuple[int, bool] | None:
        """``(set, homing)`` at ``t`` s on the schedule's clock; None after its end."""
        if t >= self.duration - _EPS:
            return None
        k = max(int(np.searchsorted(self.columns["t_s"], t + _EPS, side="right")) - 1, 0)
        return k, bool(t + _EPS < self.hold_start()[k])


class DirectionSchedule3D:
    """Rows ``(t_s, azimuth_rad, elevation_rad)`` of desired directions, each held to the next.

    The last row marks the end (``duration``).

    Raises
    ------
    ConfigError
        Not finite (k ≥ 2, 3) rows, or times that do not increase from 0.
    """

    def __init__(self, rows: ArrayLike, *, where: str = "direction schedule") -> None:
        arr = np.asarray(rows, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] < 2 or not np.all(np.isfinite(arr)):
            raise ConfigError(
                f"{where}: a direction schedule is finite rows (t_s, azimuth_rad, "
                f"elevation_rad), at least two (the last marks the end); got shape {arr.shape}"
            )
        if abs(arr[0, 0]) > _EPS or np.any(np.diff(arr[:, 0]) <= 0):
            raise ConfigError(f"{where}: column 't_s' must start at 0 and increase")
        if np.any(np.abs(arr[:, 2]) > math.pi / 2 + 1e-12):
            raise ConfigError(f"{where}: column 'elevation_rad' must be within ±pi/2")
        self.rows = arr
        self._t = arr[:, 0].copy()
        self._d = [direction_from_angles(a, e) for a, e in arr[:, 1:].tolist()]

    @classmethod
    def read(cls, path: str | Path, *, where: str = "") -> DirectionSchedule3D:
        """Read a direction schedule CSV (:data:`DIRECTION_COLUMNS`)."""
        tab = read_table(path, where=where, required=DIRECTION_COLUMNS)
        rows = np.column_stack(
            [tab.column("t_s", dimension="time")]
            + [tab.column(k, dimension="angle") for k in DIRECTION_COLUMNS[1:]]
        )
        return cls(rows, where=str(tab.path))

    @property
    def duration(self) -> float:
        """float: The last row's time, s (the end)."""
        return float(self._t[-1])

    def __call__(self, t: float) -> NDArray[np.float64]:
        """The desired direction at ``t`` s (held row to row)."""
        k = int(np.searchsorted(self._t, t + _EPS, side="right")) - 1
        return self._d[min(max(k, 0), len(self._d) - 1)]


class NoController3D:
    """The controller of a runtime built to play an acquisition (no bundle yet)."""

    name = "acquisition"

    def reset(self) -> None:
        """Nothing to forget."""

    def command(self, t: float, desired: Any, motion: Any) -> Any:
        """Refused: there is no controller to follow a path or directions with."""
        raise ConfigError(
            "this runtime plays an acquisition schedule only (no controller); load a bundle "
            "with Runtime3D.load to follow a path or directions"
        )


def read_acquisition3d(
    folder: str | Path,
) -> tuple[AcquisitionSchedule3D, dict[str, Any]]:
    """The schedule of an acquisition folder and its manifest, checked against each other.

    Raises
    ------
    ConfigError
        A missing file, another format or version, or a schedule whose SHA-256 or set count
        is not the manifest's (the message names the file and the key).
    """
    folder = Path(folder)
    sched_p, man_p = folder / "schedule.csv", folder / "manifest.json"
    for p in (sched_p, man_p):
        if not p.is_file():
            raise ConfigError(f"{folder}: no {p.name} (helixopt protocol acquisition writes both)")
    doc = read_manifest(man_p, ACQUISITION3D_FORMAT, ACQUISITION3D_VERSION, key="format")
    check_acquisition_manifest(doc, sched_p, man_p)
    return AcquisitionSchedule3D.read(sched_p), doc


def check_acquisition_manifest(doc: Mapping[str, Any], schedule: Path, manifest: Path) -> str:
    """Refuse a schedule whose SHA-256 is not its manifest's ``schedule_sha256``; the hash."""
    digest = sha256_file(schedule)
    if doc.get("schedule_sha256") != digest:
        raise ConfigError(
            f"{manifest}: schedule_sha256 {str(doc.get('schedule_sha256'))[:12]}… is not the "
            f"SHA-256 of {schedule} ({digest[:12]}…): the schedule was edited or is another "
            "acquisition's; write it again with helixopt protocol acquisition"
        )
    return digest


def directions_manifest(path: str | Path) -> Path:
    """The manifest beside a direction schedule (``vrft.csv`` → ``vrft.json``)."""
    return manifest_path(path)
