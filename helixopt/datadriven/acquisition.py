"""The paper's data-acquisition protocol (§V-B): the schedule a rig plays, and its data set.

Protocol
--------
The field's rotation axis is set, one set after the other, to angles equally spaced in
(−π, π] and taken clockwise (π, π − Δ, ..., −π + Δ, Δ = 2π/n_sets). For each set the lab side
generates the rotating field with :func:`hardware.coils.rotating_field` and turns it into coil
currents with :func:`solvers.allocator.allocate` and the lab's MODEL coils (never the plant's
hidden true coils); the plant integrates; after a settling time the robot's barycentre is
sampled every ``dt`` = 0.01 s (the paper's 20000 points in 62 sets by default) with an optional
tracking noise. Each set's motion direction is the least-squares fit of ``x(t)`` and ``y(t)``
by straight lines (the velocity's direction; its magnitude is the set's speed).

Files
-----
:class:`Dataset` round-trips through NPZ (``allow_pickle=False``; SI arrays named with their
unit, plus a JSON metadata string) and CSV (one row per point, units in the column names:
``set, t_s, command_angle_rad, x_um, y_um, stepped_out, in_dish, stuck, tracker_frozen``;
a plain CSV, its metadata in the manifest ``NAME.json`` beside it; files of version 1, with
``# ...`` header lines, are still read). Loading validates names, shapes, finiteness and the set
structure and recomputes the per-set fits.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from helixopt.core.checks import positive, wrap_angle
from helixopt.core.datafiles import manifest_path, sha256_file, write_table_atomic
from helixopt.core.exceptions import ConfigError
from helixopt.core.jsonio import dumps, read_manifest, write_json_atomic
from helixopt.hardware.coils import in_plane_axis, rotating_field
from helixopt.solvers.allocator import allocate

__all__ = [
    "AcquisitionProtocol",
    "SCHEDULE_COLUMNS",
    "acquisition_schedule",
    "dataset_from_schedule",
    "Dataset",
    "fit_direction",
    "protocol_angles",
    "CSV_COLUMNS",
    "STATUS_TRACKER_FROZEN",
]

#: Column names of the CSV format, units in the names.
CSV_COLUMNS = (
    "set",
    "t_s",
    "command_angle_rad",
    "x_um",
    "y_um",
    "stepped_out",
    "in_dish",
    "stuck",
    "tracker_frozen",
)
#: The columns of files written before ``tracker_frozen`` (read as ``tracker_frozen = 0``).
_CSV_COLUMNS_V1 = CSV_COLUMNS[:-1]

#: Status bit of a set whose points a frozen tracker left too few of (the set is not valid).
STATUS_TRACKER_FROZEN = 8
_CSV_MAGIC = "# helixopt acquisition dataset v1"
#: The format of a dataset CSV's manifest (``NAME.json``) and its version.
DATASET_FORMAT = "helixopt acquisition dataset"
DATASET_FORMAT_VERSION = 2
_NPZ_KEYS = (
    "set_command_angle_rad",
    "set_index",
    "t_s",
    "x_m",
    "y_m",
    "status",
    "meta_json",
)
_META_KEYS = {"robot", "dt_s", "frequency_hz", "magnitude_t", "disturbances", "seed", "settle_s"}


def protocol_angles(n_sets: int) -> NDArray[np.float64]:
    """Field-axis angles of the protocol: equally spaced in (−π, π], clockwise from π.

    Parameters
    ----------
    n_sets : int
        Number of sets (≥ 2).

    Returns
    -------
    ndarray (n_sets,)
        ``π − 2πk/n_sets`` for k = 0..n_sets−1, rad.
    """
    if isinstance(n_sets, bool) or not isinstance(n_sets, int | np.integer) or n_sets < 2:
        raise ConfigError(f"n_sets must be an integer ≥ 2, got {n_sets!r}")
    return math.pi - 2.0 * math.pi * np.arange(int(n_sets)) / int(n_sets)


def fit_direction(t: ArrayLike, x: ArrayLike, y: ArrayLike) -> tuple[float, float, float]:
    """Least-squares straight-line fit of one set of trajectory points.

    Parameters
    ----------
    t, x, y : array_like (n,)
        Times (s) and positions (m), n ≥ 2.

    Returns
    -------
    angle : float
        Direction of the fitted velocity, rad in (−π, π].
    speed : float
        Its magnitude, m/s.
    residual : float
        RMS distance of the points from the fitted line, m.
    """
    tt, xx, yy = (np.asarray(v, dtype=float) for v in (t, x, y))
    if not (tt.ndim == xx.ndim == yy.ndim == 1 and tt.shape == xx.shape == yy.shape):
        raise ConfigError("t, x and y must be 1-D arrays of the same length")
    if tt.shape[0] < 2 or np.ptp(tt) <= 0:
        raise ConfigError("a direction fit needs at least two points at distinct times")
    if not (np.all(np.isfinite(tt)) and np.all(np.isfinite(xx)) and np.all(np.isfinite(yy))):
        raise ConfigError("t, x and y must be finite")
    tc = tt - tt.mean()
    den = float(tc @ tc)
    vx = float(tc @ (xx - xx.mean())) / den
    vy = float(tc @ (yy - yy.mean())) / den
    angle = math.atan2(vy, vx)
    # residual: distance from the fitted line through the centroid along the velocity
    nx, ny = -math.sin(angle), math.cos(angle)
    d = (xx - xx.mean()) * nx + (yy - yy.mean()) * ny
    return angle, math.hypot(vx, vy), float(np.sqrt(np.mean(d * d)))


@dataclass(frozen=True, eq=False)
class Dataset:
    """Acquired trajectories and their per-set direction fits (SI units).

    Attributes
    ----------
    command_angle : ndarray (n_sets,)
        Field rotation-axis angle of each set, rad.
    motion_angle : ndarray (n_sets,)
        Least-squares motion direction of each set, rad.
    speed : ndarray (n_sets,)
        Fitted speed of each set, m/s.
    residual : ndarray (n_sets,)
        RMS distance of the set's points from its fitted line, m.
    set_index : ndarray of int (n_points,)
        Set of each point (0..n_sets−1, non-decreasing).
    t, x, y : ndarray (n_points,)
        Sample time (s) and measured barycentre (m).
    status : ndarray of int8 (n_points,)
        Bits: 1 stepped out, 2 in dish, 4 stuck, 8 the tracker was frozen over the set
        (:data:`STATUS_TRACKER_FROZEN`).
    meta : dict
        ``robot, dt_s, frequency_hz, magnitude_t, disturbances, seed, settle_s``.
    """

    command_angle: NDArray[np.float64]
    motion_angle: NDArray[np.float64]
    speed: NDArray[np.float64]
    residual: NDArray[np.float64]
    set_index: NDArray[np.int64]
    t: NDArray[np.float64]
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    status: NDArray[np.int8]
    meta: dict[str, Any] = field(default_factory=dict)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_points(
        cls,
        set_command_angle: ArrayLike,
        set_index: ArrayLike,
        t: ArrayLike,
        x: ArrayLike,
        y: ArrayLike,
        status: ArrayLike | None = None,
        meta: dict[str, Any] | None = None,
    ) -> Dataset:
        """Validate the raw points and fit every set.

        Raises
        ------
        ConfigError
            Inconsistent shapes, non-finite values, sets out of order or with < 2 points.
        """
        cmd = np.asarray(set_command_angle, dtype=float)
        idx = np.asarray(set_index)
        tt, xx, yy = (np.asarray(v, dtype=float) for v in (t, x, y))
        if cmd.ndim != 1 or cmd.size < 1:
            raise ConfigError("set command angles must be a non-empty 1-D array (rad)")
        n = tt.shape[0] if tt.ndim == 1 else -1
        for name, arr in (("set_index", idx), ("t", tt), ("x", xx), ("y", yy)):
            if arr.ndim != 1 or arr.shape[0] != n:
                raise ConfigError(
                    f"{name} must be 1-D with one entry per point ({n}), got {arr.shape}"
                )
        if not np.issubdtype(idx.dtype, np.integer):
            if not np.all(np.isfinite(idx)) or np.any(idx != np.round(idx)):
                raise ConfigError("set_index must hold integers")
        idx = idx.astype(np.int64)
        st = np.full(n, 2, np.int8) if status is None else np.asarray(status)
        if st.shape != (n,) or np.any((st < 0) | (st > 15)):
            raise ConfigError("status must be one integer 0..15 per point (bits 1, 2, 4, 8)")
        st = st.astype(np.int8)
        for name, arr in (("command angles", cmd), ("t", tt), ("x", xx), ("y", yy)):
            if not np.all(np.isfinite(arr)):
                raise ConfigError(f"{name} contain NaN or Inf")
        if np.any(np.diff(idx) < 0) or (n and (idx[0] != 0)):
            raise ConfigError("set_index must start at 0 and be non-decreasing")
        counts = np.bincount(idx, minlength=cmd.size)
        if counts.size != cmd.size or np.any(counts < 2):
            raise ConfigError(
                f"every one of the {cmd.size} sets needs ≥ 2 points; counts {counts.tolist()}"
            )
        bounds = np.concatenate([[0], np.cumsum(counts)])
        fits = [
            fit_direction(tt[a:b], xx[a:b], yy[a:b])
            for a, b in zip(bounds[:-1], bounds[1:], strict=True)
        ]
        arr = np.array(fits)
        meta = dict(meta or {})
        return cls(
            command_angle=cmd,
            motion_angle=arr[:, 0],
            speed=arr[:, 1],
            residual=arr[:, 2],
            set_index=idx,
            t=tt,
            x=xx,
            y=yy,
            status=st,
            meta=meta,
        )

    # ------------------------------------------------------------------ views
    @property
    def n_sets(self) -> int:
        """Number of sets."""
        return int(self.command_angle.shape[0])

    @property
    def n_points(self) -> int:
        """Number of trajectory points."""
        return int(self.t.shape[0])

    @property
    def miss(self) -> NDArray[np.float64]:
        """Open-loop miss per set: wrap(motion_angle − command_angle), rad."""
        return np.asarray(wrap_angle(self.motion_angle - self.command_angle), dtype=float)

    @property
    def point_command_angle(self) -> NDArray[np.float64]:
        """Command angle of each point, rad."""
        return self.command_angle[self.set_index]

    @property
    def valid_sets(self) -> NDArray[np.bool_]:
        """Sets in which the robot stayed in the dish, synchronous and free (status == 2)."""
        ok = np.ones(self.n_sets, bool)
        bad = self.status != 2
        ok[np.unique(self.set_index[bad])] = False
        return ok

    def trajectory(self, i: int) -> tuple[NDArray[np.float64], ...]:
        """``(t, x, y)`` of set ``i``."""
        if not 0 <= int(i) < self.n_sets:
            raise ConfigError(f"set {i} does not exist (0..{self.n_sets - 1})")
        sel = self.set_index == int(i)
        return self.t[sel], self.x[sel], self.y[sel]

    # ------------------------------------------------------------------ files
    def to_npz(self, path: str | Path) -> Path:
        """Write an NPZ file (no pickled objects). Returns the path."""
        path = Path(path)
        np.savez(
            path,
            set_command_angle_rad=self.command_angle,
            set_index=self.set_index,
            t_s=self.t,
            x_m=self.x,
            y_m=self.y,
            status=self.status,
            meta_json=np.array(dumps(self.meta, sort_keys=True)),
        )
        return path if path.suffix == ".npz" else path.with_suffix(path.suffix + ".npz")

    @classmethod
    def from_npz(cls, path: str | Path) -> Dataset:
        """Load and validate an NPZ written by :meth:`to_npz`.

        Raises
        ------
        ConfigError
            Missing or unexpected arrays, or invalid contents.
        """
        try:
            with np.load(Path(path), allow_pickle=False) as z:
                keys = set(z.files)
                missing = set(_NPZ_KEYS) - keys
                extra = keys - set(_NPZ_KEYS)
                if missing or extra:
                    raise ConfigError(
                        f"{path}: not a helixopt dataset (missing {sorted(missing)}, "
                        f"unexpected {sorted(extra)})"
                    )
                data = {k: z[k] for k in _NPZ_KEYS}
        except (OSError, ValueError) as exc:
            raise ConfigError(f"cannot read dataset {path}: {exc}") from exc
        meta = _parse_meta(str(data["meta_json"]), str(path))
        return cls.from_points(
            data["set_command_angle_rad"],
            data["set_index"],
            data["t_s"],
            data["x_m"],
            data["y_m"],
            data["status"],
            meta,
        )

    def to_csv(self, path: str | Path) -> Path:
        """Write a plain CSV, one row per point (µm for positions), and its manifest
        ``NAME.json`` (the metadata) beside it, each atomically. Returns the CSV's path."""
        st = self.status.astype(np.int64)
        cols = {
            "set": self.set_index.astype(np.int64),
            "t_s": self.t,
            "command_angle_rad": self.command_angle[self.set_index],
            "x_um": self.x * 1e6,
            "y_um": self.y * 1e6,
            "stepped_out": st & 1,
            "in_dish": (st >> 1) & 1,
            "stuck": (st >> 2) & 1,
            "tracker_frozen": (st >> 3) & 1,
        }
        written = write_table_atomic(path, cols)
        write_json_atomic(
            manifest_path(written),
            {
                "format": DATASET_FORMAT,
                "format_version": DATASET_FORMAT_VERSION,
                "csv": written.name,
                "csv_sha256": sha256_file(written),
                "meta": self.meta,
            },
        )
        return written

    @classmethod
    def from_csv(cls, path: str | Path) -> Dataset:
        """Load and validate a CSV written by :meth:`to_csv` (or by hand in that format).

        Raises
        ------
        ConfigError
            Wrong header or columns, non-numeric cells, inconsistent command angles in a set.
        """
        try:
            text = Path(path).read_text()
        except OSError as exc:
            raise ConfigError(f"cannot read dataset {path}: {exc}") from exc
        lines = text.splitlines()
        if lines and lines[0].strip() == _CSV_MAGIC:  # version 1: the metadata in the header
            if len(lines) < 3 or not lines[1].startswith("# meta: "):
                raise ConfigError(f"{path}: second line must be '# meta: {{json}}'")
            meta = _parse_meta(lines[1][len("# meta: ") :], str(path))
            lines = lines[2:]
        else:
            beside = manifest_path(path)
            if not beside.is_file():
                raise ConfigError(
                    f"{path}: no dataset manifest {beside.name} beside it; a dataset CSV is "
                    "written with its manifest by Dataset.to_csv (keep the two together)"
                )
            doc = read_manifest(beside, DATASET_FORMAT, DATASET_FORMAT_VERSION, key="format")
            recorded = doc.get("csv_sha256")
            if recorded is not None and recorded != sha256_file(path):
                raise ConfigError(
                    f"{beside}: records another CSV than {path} (csv_sha256 differs: the CSV "
                    "was edited or rewritten after its manifest, or a writer stopped between "
                    "the two); write both again with Dataset.to_csv, or restore the CSV"
                )
            meta = _parse_meta(dumps(doc.get("meta")), str(beside))
        reader = csv.reader(io.StringIO("\n".join(lines)))
        header = next(reader)
        names = tuple(h.strip() for h in header)
        if names not in (CSV_COLUMNS, _CSV_COLUMNS_V1):
            raise ConfigError(f"{path}: columns must be {','.join(CSV_COLUMNS)}, got {header}")
        rows = [r for r in reader if r]
        if not rows:
            raise ConfigError(f"{path}: no data rows")
        try:
            arr = np.array([[float(c) for c in r] for r in rows])
        except ValueError as exc:
            raise ConfigError(f"{path}: non-numeric cell: {exc}") from exc
        if arr.shape[1] != len(names):
            raise ConfigError(f"{path}: every row needs {len(names)} cells")
        if len(names) == len(_CSV_COLUMNS_V1):
            arr = np.column_stack([arr, np.zeros(arr.shape[0])])
        idx = arr[:, 0]
        if np.any(idx != np.round(idx)) or np.any(idx < 0):
            raise ConfigError(f"{path}: 'set' must hold non-negative integers")
        idx = idx.astype(np.int64)
        n_sets = int(idx.max()) + 1 if idx.size else 0
        cmd = np.full(n_sets, np.nan)
        for s in range(n_sets):
            vals = arr[idx == s, 2]
            if vals.size == 0:
                raise ConfigError(f"{path}: set {s} has no rows")
            if np.any(vals != vals[0]):
                raise ConfigError(f"{path}: set {s} has more than one command_angle_rad")
            cmd[s] = vals[0]
        flags = arr[:, 5:9]
        if np.any((flags != 0) & (flags != 1)):
            raise ConfigError(f"{path}: status columns must be 0 or 1")
        status = (flags @ np.array([1.0, 2.0, 4.0, 8.0])).astype(np.int8)
        return cls.from_points(
            cmd, idx, arr[:, 1], arr[:, 3] * 1e-6, arr[:, 4] * 1e-6, status, meta
        )

    def summary(self) -> str:
        """Human-readable summary: sizes and open-loop miss statistics (degrees)."""
        miss = np.degrees(np.abs(self.miss))
        return (
            f"{self.meta.get('robot', '?')}: {self.n_sets} sets, {self.n_points} points, "
            f"open-loop miss max {miss.max():.1f}°, mean {miss.mean():.1f}°, "
            f"mean speed {np.mean(self.speed) * 1e6:.1f} µm/s"
        )


def _parse_meta(text: str, where: str) -> dict[str, Any]:
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{where}: metadata is not valid JSON: {exc}") from exc
    if not isinstance(meta, dict):
        raise ConfigError(f"{where}: metadata must be a JSON object")
    missing = _META_KEYS - set(meta)
    if missing:
        raise ConfigError(f"{where}: metadata lacks {sorted(missing)}")
    return meta


# ------------------------------------------------------------------------------------------------
# The protocol as a schedule a rig plays, and the data set from its film
# ------------------------------------------------------------------------------------------------
#: Columns of ``schedule.csv`` besides the currents ``i0_A … i{N−1}_A``.
SCHEDULE_COLUMNS = ("t_s", "set", "record", "axis_angle_rad", "frequency_Hz", "field_T")


@dataclass(frozen=True)
class AcquisitionProtocol:
    """The §V-B protocol's settings (SI units).

    Attributes
    ----------
    n_sets : int
        Field-axis angles (sets), equally spaced clockwise (:func:`protocol_angles`).
    points : int
        Trajectory points recorded over all sets (spread as evenly as possible).
    sample_period : float
        Camera sampling period the points count in, s (the paper's 0.01 s).
    frequency : float
        Field rotation frequency, Hz.
    magnitude : float
        Field magnitude, T.
    settle : float
        Time after each change of axis before the points count, s.
    field_rate : float
        Field and current sample rate, Hz.
    """

    n_sets: int = 62
    points: int = 20000
    sample_period: float = 0.01
    frequency: float = 5.0
    magnitude: float = 10e-3
    settle: float = 0.5
    field_rate: float = 1000.0

    def __post_init__(self) -> None:
        protocol_angles(self.n_sets)
        if isinstance(self.points, bool) or not isinstance(self.points, int | np.integer):
            raise ConfigError(f"points must be an integer, got {self.points!r}")
        if self.points < 2 * self.n_sets:
            raise ConfigError(f"points ({self.points}) must give every set at least 2 points")
        for name in ("sample_period", "frequency", "magnitude", "field_rate"):
            positive(getattr(self, name), name)
        positive(self.settle, "settle", allow_zero=True)

    def set_samples(self) -> tuple[np.ndarray, np.ndarray]:
        """Field samples of each set: settling ones and recorded ones, as (n_sets,) ints."""
        per = np.full(self.n_sets, self.points // self.n_sets)
        per[: self.points % self.n_sets] += 1
        k = self.field_rate * self.sample_period
        settle_n = int(round(self.settle / self.sample_period))
        return (
            np.full(self.n_sets, int(round(settle_n * k))),
            np.round(per * k).astype(int),
        )


def acquisition_schedule(coils: Any, protocol: AcquisitionProtocol) -> dict[str, np.ndarray]:
    """The currents that play the protocol on ``coils``, one row per field sample.

    Returns
    -------
    dict
        ``t_s`` (from 0 at the field rate), ``i0_A … i{N−1}_A`` (allocated with
        :func:`~helixopt.solvers.allocator.allocate`, limits respected; a field beyond reach
        raises), ``set``, ``record`` (1 where the set's points count, after its settling),
        ``axis_angle_rad``, ``frequency_Hz``, ``field_T``.
    """
    settle, rec = protocol.set_samples()
    angles = protocol_angles(protocol.n_sets)
    n = int(np.sum(settle + rec))
    t = np.arange(n) / protocol.field_rate
    B = np.empty((n, 3))
    cols = {k: np.empty(n) for k in ("axis_angle_rad", "frequency_Hz", "field_T")}
    sets = np.empty(n, dtype=np.int64)
    record = np.zeros(n, dtype=np.int64)
    a = 0
    for k, ang in enumerate(angles):
        m = int(settle[k] + rec[k])
        _, B[a : a + m] = rotating_field(
            in_plane_axis(float(ang)),
            protocol.frequency,
            protocol.magnitude,
            rate=protocol.field_rate,
            n=m,
            t0=float(t[a]),
        )
        sets[a : a + m] = k
        record[a + int(settle[k]) : a + m] = 1
        cols["axis_angle_rad"][a : a + m] = ang
        a += m
    cols["frequency_Hz"][:] = protocol.frequency
    cols["field_T"][:] = protocol.magnitude
    currents = np.asarray(allocate(coils, B, policy="raise"))
    out: dict[str, np.ndarray] = {"t_s": t}
    for j in range(currents.shape[1]):
        out[f"i{j}_A"] = currents[:, j]
    out.update({"set": sets, "record": record})
    out.update(cols)
    return out


def dataset_from_schedule(
    schedule: dict[str, np.ndarray],
    t: ArrayLike,
    x: ArrayLike,
    y: ArrayLike,
    *,
    where: str = "trajectory",
    meta: dict[str, Any] | None = None,
    exclude: ArrayLike | None = None,
) -> Dataset:
    """The acquisition :class:`Dataset` from a played schedule and the film's trajectory.

    Each trajectory point (``t`` in s on the schedule's clock, ``x``, ``y`` in m) belongs to the
    set whose ``record`` interval contains it; points in settling intervals are dropped.

    ``exclude`` (bool per trajectory point, e.g. a frozen tracker's copies from
    :func:`helixopt.datadriven.data_checks.find_frozen`) takes points out of their set's
    direction fit. A set left with fewer than two points keeps them all but is marked
    :data:`STATUS_TRACKER_FROZEN`, so it is not a valid set (:attr:`Dataset.valid_sets`).

    Raises
    ------
    ConfigError
        The trajectory's clock does not overlap the schedule's, or a set gets fewer than two
        points (the message names the set and its interval).
    """
    tt, xx, yy = (np.asarray(v, dtype=float) for v in (t, x, y))
    ts = np.asarray(schedule["t_s"], dtype=float)
    dt_field = float(ts[1] - ts[0]) if ts.size > 1 else 0.0
    t_end = float(ts[-1] + dt_field)
    if tt.size == 0 or tt[-1] < ts[0] or tt[0] > t_end:
        raise ConfigError(
            f"{where}: its clock t_s [{tt[0] if tt.size else 'empty'} .. "
            f"{tt[-1] if tt.size else ''}] s does not overlap the schedule's "
            f"[{ts[0]} .. {t_end}] s; put the trajectory on the schedule's clock"
        )
    sets = np.asarray(schedule["set"], dtype=np.int64)
    rec = np.asarray(schedule["record"], dtype=np.int64) == 1
    angles = np.asarray(schedule["axis_angle_rad"], dtype=float)
    n_sets = int(sets.max()) + 1
    if exclude is None:
        drop = np.zeros(tt.size, dtype=bool)
    else:
        drop = np.asarray(exclude, dtype=bool)
        if drop.shape != tt.shape:
            raise ConfigError(
                f"{where}: exclude must hold one bool per trajectory point ({tt.size}), "
                f"got shape {drop.shape}"
            )
    idx, keep, status = [], [], []
    cmd = np.empty(n_sets)
    for k in range(n_sets):
        rows = np.flatnonzero((sets == k) & rec)
        if rows.size == 0:
            raise ConfigError(f"schedule: set {k} has no rows with record = 1")
        lo, hi = ts[rows[0]], ts[rows[-1]] + dt_field
        sel = np.flatnonzero((tt >= lo) & (tt < hi))
        if sel.size < 2:
            raise ConfigError(
                f"{where}: set {k} (recorded from {lo:g} to {hi:g} s) has {sel.size} trajectory "
                "points; a direction fit needs two; check the trajectory's clock (t_s)"
            )
        cmd[k] = angles[rows[0]]
        good = sel[~drop[sel]]
        lost = good.size < 2
        if not lost:
            sel = good
        idx.append(np.full(sel.size, k, dtype=np.int64))
        keep.append(sel)
        status.append(np.full(sel.size, 2 | (STATUS_TRACKER_FROZEN if lost else 0), np.int8))
    sel = np.concatenate(keep)
    return Dataset.from_points(
        cmd, np.concatenate(idx), tt[sel], xx[sel], yy[sel], np.concatenate(status), meta
    )
