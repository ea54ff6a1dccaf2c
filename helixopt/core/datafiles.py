"""Data files: the one layer that reads and writes the tables of cards and lab workflows.

Every table helixopt reads from a user — a VRFT experiment, an SVR training table, an
acquisition schedule, a trajectory, a run log — goes through :func:`read_table`, so every such
file follows the same rules and fails with the same kind of message:

- **Formats.** CSV (one header row of column names; lines starting with ``#`` are comments;
  columns separated by commas, semicolons or tabs, whichever the header line uses) or NPZ (1-D
  arrays of equal length, read with ``allow_pickle=False``). The CSVs helixopt writes are
  plain: the header row first and no comment lines, so that any CSV reader takes them as they
  are; what describes a file (format, version, provenance) is in a JSON manifest beside it
  (:func:`manifest_path`).
- **Units in column names.** A column's unit is the last token of its name: ``t_s`` (s),
  ``x_um`` (µm), ``i0_A`` (A), ``heading_rad``, ``frequency_Hz``, ``omega_rad_per_s`` (rad/s).
  :func:`split_unit` reads it; :meth:`DataTable.column` with a ``dimension`` returns SI values
  and refuses a column whose name has no unit, or a unit of another dimension. A column with no
  unit in its name is taken as written (e.g. a VRFT input ``u`` in the rig's own units).
- **Validation.** Non-numeric cells, ragged rows, empty files and NaN/empty cells are
  :class:`~helixopt.core.exceptions.ConfigError` s that name the file, the card key (when a
  card asked for the column), the column and the line. NaN rows are refused unless the caller
  asks to drop them (``nan="drop"``), which drops whole rows across all the requested columns
  and says how many.
- **Provenance.** :attr:`DataTable.sha256` is the SHA-256 of the file's bytes, for the
  manifests and ``controller.json`` files that record what a design was made from.

Examples
--------
>>> import tempfile, pathlib
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> _ = write_table(d / "log.csv", {"t_ms": [0, 10, 20], "x_um": [1.0, 2.0, 4.0]})
>>> tab = read_table(d / "log.csv")
>>> tab.column("x_um", dimension="length").tolist()
[1e-06, 2e-06, 4e-06]
>>> tab.sampling_step("t_ms")
0.01
>>> split_unit("omega_rad_per_s")
('omega', 'rad/s', 'frequency')
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from helixopt.core.atomic import atomic_path
from helixopt.core.exceptions import ConfigError
from helixopt.core.units import UNITS

__all__ = [
    "DataTable",
    "read_table",
    "write_table",
    "write_table_atomic",
    "manifest_path",
    "sha256_file",
    "split_unit",
    "column_unit",
    "resolve_data_path",
    "SAMPLING_RTOL",
    "TABLE_SUFFIXES",
]

#: File suffixes :func:`read_table` reads.
TABLE_SUFFIXES = (".csv", ".npz")

#: Relative spread of the time steps tolerated by :meth:`DataTable.sampling_step`: rejects logs
#: with dropped or repeated samples, accepts times written with ~10 significant digits.
SAMPLING_RTOL = 1e-6

#: Unit symbols never read from a column name: "min" would turn ``current_min`` into minutes.
_NOT_SUFFIXES = frozenset({"", "1", "%", "min"})

#: Strings read as a missing value (NaN) in a numeric CSV column.
_MISSING_CELLS = frozenset({"", "nan", "NaN", "NAN", "na", "NA", "null"})


def _suffix_table() -> dict[str, tuple[str, str]]:
    """Column-name unit token -> (unit symbol, dimension), from :data:`UNITS`."""
    out: dict[str, tuple[str, str]] = {}
    for dim, units in UNITS.items():
        for unit in units:
            if unit in _NOT_SUFFIXES or " " in unit or "*" in unit or "·" in unit:
                continue
            token = unit.replace("/", "_per_")
            if token.isascii():
                out.setdefault(token, (unit, dim))
    return out


_SUFFIXES = _suffix_table()


def split_unit(name: str) -> tuple[str, str | None, str | None]:
    """Split a column name into its base, unit and dimension.

    Parameters
    ----------
    name : str
        A column name such as ``"x_um"``, ``"i3_A"`` or ``"omega_rad_per_s"``.

    Returns
    -------
    base : str
        The name without its unit (the whole name if it has none).
    unit : str or None
        The unit symbol of :data:`helixopt.core.units.UNITS` (``"rad/s"`` for ``_rad_per_s``).
    dimension : str or None
        The unit's dimension, e.g. ``"length"``.
    """
    tokens = name.split("_")
    for k in (3, 1):  # "<a>_per_<b>" first, then a single token
        if len(tokens) > k:
            token = "_".join(tokens[-k:])
            if token in _SUFFIXES:
                unit, dim = _SUFFIXES[token]
                return "_".join(tokens[:-k]), unit, dim
    return name, None, None


def column_unit(name: str) -> str:
    """The unit written in a column name, or ``"as written"`` if it carries none."""
    unit = split_unit(name)[1]
    return unit if unit is not None else "as written"


def sha256_file(path: str | Path) -> str:
    """SHA-256 (hex) of a file's bytes.

    Parameters
    ----------
    path : str or pathlib.Path
        The file.

    Returns
    -------
    str
        64 hex digits.
    """
    h = hashlib.sha256()
    with Path(path).open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def resolve_data_path(value: Any, base_dir: Path | None, *, where: str, key: str) -> Path:
    """Resolve a data-file path written in a card (relative to the card's folder).

    Parameters
    ----------
    value : object
        The card's value (must be a string).
    base_dir : pathlib.Path or None
        The card's folder (``None``: the working directory).
    where : str
        Location prefix for messages, e.g. ``"problems/x.toml [data]"``.
    key : str
        The card key, for messages.

    Returns
    -------
    pathlib.Path
        The existing file.

    Raises
    ------
    ConfigError
        Not a string, no such file, or not a .csv/.npz file.
    """
    if not isinstance(value, str) or not value.strip():
        raise ConfigError(f"{where}: {key}: expected a file path (a string), got {value!r}")
    path = Path(value)
    if not path.is_absolute() and base_dir is not None:
        path = base_dir / path
    if path.suffix.lower() not in TABLE_SUFFIXES:
        raise ConfigError(
            f"{where}: {key} = {value!r}: data files are {' or '.join(TABLE_SUFFIXES)}"
        )
    if not path.is_file():
        raise ConfigError(
            f"{where}: {key} = {value!r}: no such file {path} (paths are relative to the card)"
        )
    return path


@dataclass(frozen=True)
class DataTable:
    """A table read by :func:`read_table`: named columns of equal length.

    Cells are kept as read (strings for CSV, arrays for NPZ) and converted when a column is
    asked for, so that a bad cell is reported with its column and line, and a text column
    (a tracker's ``status``) can sit beside numeric ones.

    Attributes
    ----------
    path : pathlib.Path
        The file.
    names : tuple of str
        Column names in file order.
    n_rows : int
        Data rows.
    sha256 : str
        SHA-256 of the file's bytes.
    where : str
        Location prefix of messages (the card table that named the file, if any).
    """

    path: Path
    names: tuple[str, ...]
    n_rows: int
    sha256: str
    where: str = ""
    _cells: Mapping[str, Any] = field(default_factory=dict, repr=False)
    _lines: np.ndarray | None = field(default=None, repr=False)  # CSV line of each row
    _parsed_as_numbers: bool = field(default=False, repr=False)  # a CSV by _numeric_csv

    def __contains__(self, name: object) -> bool:
        return name in self._cells

    def __len__(self) -> int:
        return self.n_rows

    def _prefix(self, key: str | None) -> str:
        head = f"{self.where}: " if self.where else ""
        return head + (f"{key}: " if key else "")

    def _row_label(self, i: int) -> str:
        if self._lines is not None:
            return f"line {int(self._lines[i])}"
        return f"row {i}"

    def _require(self, name: str, key: str | None) -> None:
        if not isinstance(name, str) or name not in self._cells:
            raise ConfigError(
                f"{self._prefix(key)}column {name!r} is not in {self.path} "
                f"(its columns: {', '.join(self.names)})"
            )

    def strings(self, name: str, *, key: str | None = None) -> np.ndarray:
        """A column as text (e.g. a status column).

        Parameters
        ----------
        name : str
            Column name.
        key : str, optional
            The card key that named the column, for messages.

        Returns
        -------
        numpy.ndarray of str
        """
        self._require(name, key)
        if self._parsed_as_numbers:  # the cells' text as written ("007", not 7.0)
            data = self.path.read_bytes()
            if hashlib.sha256(data).hexdigest() != self.sha256:
                raise ConfigError(
                    f"{self._prefix(key)}{self.path} changed since it was read; read it again"
                )
            text = data.decode("utf-8-sig")
            return np.asarray(_csv_cells(text, self.path, self._prefix(None))[1][name]).astype(str)
        return np.asarray(self._cells[name]).astype(str)

    def column(
        self,
        name: str,
        *,
        key: str | None = None,
        dimension: str | None = None,
        nan: str = "raise",
    ) -> np.ndarray:
        """A numeric column, as written or in SI.

        Parameters
        ----------
        name : str
            Column name.
        key : str, optional
            The card key that named the column, for messages.
        dimension : str, optional
            A dimension of :data:`~helixopt.core.units.UNITS` (``"time"``, ``"length"``, ...):
            the column's name must carry a unit of it, and the values are converted to SI.
        nan : {"raise", "keep"}, optional
            ``"raise"`` (default): a NaN or empty cell is a :class:`ConfigError` naming its
            line; ``"keep"``: NaN is returned (see :meth:`columns` to drop whole rows).

        Returns
        -------
        numpy.ndarray of float, shape (n_rows,)

        Raises
        ------
        ConfigError
            Missing column, non-numeric cell, NaN cell, infinite cell, or a name without a
            unit of ``dimension``.
        """
        if nan not in ("raise", "keep"):
            raise ConfigError(f"nan must be 'raise' or 'keep', got {nan!r}")
        self._require(name, key)
        values = self._numeric(name, key)
        bad = np.flatnonzero(np.isinf(values))
        if bad.size:
            raise ConfigError(
                f"{self._prefix(key)}column {name!r} of {self.path} has an infinite value at "
                f"{self._row_label(bad[0])}"
            )
        if nan == "raise":
            bad = np.flatnonzero(np.isnan(values))
            if bad.size:
                raise ConfigError(
                    f"{self._prefix(key)}column {name!r} of {self.path} has {bad.size} NaN or "
                    f"empty cell(s), the first at {self._row_label(bad[0])}; remove or fill "
                    "those rows"
                )
        if dimension is not None:
            values = values * self._si_factor(name, key, dimension)
        return values

    def _numeric(self, name: str, key: str | None) -> np.ndarray:
        cells = self._cells[name]
        if isinstance(cells, np.ndarray) and cells.dtype.kind in "fiub":
            return cells.astype(float)
        try:  # every cell a number (the files helixopt writes): one pass, as float() reads it
            return np.fromiter(map(float, cells), dtype=float, count=len(cells))
        except (TypeError, ValueError):
            pass  # a missing or bad cell: the loop below maps or names it
        out = np.empty(len(cells))
        for i, cell in enumerate(cells):
            text = str(cell).strip()
            if text in _MISSING_CELLS:
                out[i] = math.nan
                continue
            try:
                out[i] = float(text)
            except ValueError:
                raise ConfigError(
                    f"{self._prefix(key)}column {name!r} of {self.path} has a non-numeric cell "
                    f"{text!r} at {self._row_label(i)}"
                ) from None
        return out

    def _si_factor(self, name: str, key: str | None, dimension: str) -> float:
        base, unit, dim = split_unit(name)
        if unit is None:
            examples = ", ".join(u for u in list(UNITS[dimension])[:4] if u)
            raise ConfigError(
                f"{self._prefix(key)}column {name!r} of {self.path} must say its unit in its "
                f"name (a {dimension.replace('_', ' ')}: {base}_<unit>, unit one of {examples})"
            )
        if dim != dimension:
            raise ConfigError(
                f"{self._prefix(key)}column {name!r} of {self.path} is in {unit} "
                f"({str(dim).replace('_', ' ')}), expected a {dimension.replace('_', ' ')}"
            )
        return UNITS[dimension][unit]

    def columns(
        self,
        names: Mapping[str, str | None] | Sequence[str],
        *,
        dimensions: Mapping[str, str] | None = None,
        nan: str = "raise",
    ) -> tuple[dict[str, np.ndarray], int]:
        """Several numeric columns at once, with whole NaN rows dropped on request.

        Parameters
        ----------
        names : mapping of column -> card key, or sequence of columns
            The columns (and the keys that named them, for messages).
        dimensions : mapping of column -> dimension, optional
            Columns to return in SI (see :meth:`column`).
        nan : {"raise", "drop"}, optional
            ``"drop"``: rows with a NaN in any of the columns are removed from all of them.

        Returns
        -------
        columns : dict of str -> numpy.ndarray
        n_dropped : int
            Rows removed (0 for ``nan="raise"``).
        """
        if nan not in ("raise", "drop"):
            raise ConfigError(f"nan must be 'raise' or 'drop', got {nan!r}")
        keys = dict(names) if isinstance(names, Mapping) else dict.fromkeys(names)
        dims = dict(dimensions or {})
        mode = "raise" if nan == "raise" else "keep"
        out = {c: self.column(c, key=k, dimension=dims.get(c), nan=mode) for c, k in keys.items()}
        if nan == "raise" or not out:
            return out, 0
        keep = np.all([np.isfinite(v) for v in out.values()], axis=0)
        if not keep.any():
            raise ConfigError(
                f"{self._prefix(None)}every row of {self.path} has a NaN in one of "
                f"{', '.join(keys)}"
            )
        return {c: v[keep] for c, v in out.items()}, int((~keep).sum())

    def sampling_step(self, name: str, *, key: str | None = None) -> float:
        """The sampling time of a time column, in s, checked to be uniform.

        Parameters
        ----------
        name : str
            A time column whose name carries its unit (``t_s``, ``t_ms``).
        key : str, optional
            The card key that named it.

        Returns
        -------
        float
            dt in s.

        Raises
        ------
        ConfigError
            Fewer than two rows, non-increasing times, or steps that differ by more than
            :data:`SAMPLING_RTOL` (relative): dropped or repeated samples.
        """
        t = self.column(name, key=key, dimension="time")
        if t.size < 2:
            raise ConfigError(f"{self._prefix(key)}{self.path} has fewer than two samples")
        steps = np.diff(t)
        dt = float(np.median(steps))
        if dt <= 0:
            raise ConfigError(f"{self._prefix(key)}column {name!r} of {self.path} must increase")
        dev = np.abs(steps - dt)
        worst = int(np.argmax(dev))
        mean = float((t[-1] - t[0]) / (t.size - 1))
        if dev[worst] > SAMPLING_RTOL * dt:
            raise ConfigError(
                f"{self._prefix(key)}column {name!r} of {self.path} is not uniformly sampled: "
                f"step {steps[worst]:.9g} s before {self._row_label(worst + 1)} vs the median "
                f"{dt:.9g} s (relative spread {dev[worst] / dt:.2g} > {SAMPLING_RTOL:g}: dropped "
                "or repeated samples, or jitter in the time stamps). If the samples were taken "
                "at a fixed rate and only the stamps jitter, give the card's step instead of "
                f'the time column: dt = "{_step_text(mean)}" in the card, in place of '
                f'{key or "time"} = "{name}" (the mean step of the log); otherwise resample the '
                "log onto a uniform grid"
            )
        return float(np.round(dt, 12)) if dt > 1e-9 else dt


def _step_text(dt: float) -> str:
    """A time step as a card quantity string (``"10 ms"``, ``"2.5 us"``, ``"1 s"``)."""
    for unit, scale in (("s", 1.0), ("ms", 1e-3), ("us", 1e-6)):
        if dt >= scale:
            return f"{dt / scale:.4g} {unit}"
    return f"{dt / 1e-9:.4g} ns"


def read_table(path: str | Path, *, where: str = "", required: Sequence[str] = ()) -> DataTable:
    """Read a CSV or NPZ table.

    Parameters
    ----------
    path : str or pathlib.Path
        A ``.csv`` or ``.npz`` file.
    where : str, optional
        Location prefix of every message, e.g. the card table that named the file.
    required : sequence of str, optional
        Columns that must be present (checked here, all named in one message).

    Returns
    -------
    DataTable

    Raises
    ------
    ConfigError
        Missing file, another suffix, no header or no rows, ragged rows, duplicate or empty
        column names, an NPZ with pickled objects or arrays that are not 1-D of one length,
        or a missing required column.
    """
    path = Path(path)
    head = f"{where}: " if where else ""
    if path.suffix.lower() not in TABLE_SUFFIXES:
        raise ConfigError(f"{head}{path}: data files are {' or '.join(TABLE_SUFFIXES)}")
    if not path.is_file():
        raise ConfigError(f"{head}no such data file {path}")
    digest = sha256_file(path)
    cells: Mapping[str, Any]  # strings (or floats) per column for CSV, arrays for NPZ
    lines: np.ndarray | None
    numbers = False
    if path.suffix.lower() == ".csv":
        names, cells, lines, numbers = _read_csv(path, head, digest)
        n_rows = len(cells[names[0]])
    else:
        names, npz_cells = _read_npz(path, head)
        cells, n_rows, lines = npz_cells, len(npz_cells[names[0]]), None
    table = DataTable(path, tuple(names), n_rows, digest, where, cells, lines, numbers)
    missing = [c for c in required if c not in table]
    if missing:
        raise ConfigError(
            f"{head}{path} lacks the column(s) {', '.join(missing)} "
            f"(its columns: {', '.join(names)})"
        )
    return table


def _check_names(names: Sequence[str], path: Path, head: str) -> None:
    seen: set[str] = set()
    for i, name in enumerate(names):
        if not name:
            raise ConfigError(f"{head}{path}: column {i + 1} of the header has no name")
        if name in seen:
            raise ConfigError(f"{head}{path}: column {name!r} appears twice in the header")
        seen.add(name)


#: Numeric CSVs of at least this many bytes are kept parsed, by SHA-256 (:func:`_read_csv`).
PARSED_CSV_MIN_BYTES = 4 << 20
#: The last large numeric CSV parsed: SHA-256 → (names, columns). One entry.
_PARSED: dict[str, tuple[list[str], dict[str, np.ndarray]]] = {}


def _read_csv(
    path: Path, head: str, digest: str
) -> tuple[list[str], dict[str, Any], np.ndarray, bool]:
    """Names, cells per column, the line of each row, and whether parsed as numbers.

    A file of numbers only (the files helixopt writes, which are the large ones: an
    acquisition schedule is ~45 MB) is parsed by :func:`_numeric_csv`; any other file cell by
    cell (:func:`_csv_cells`), so that a bad cell is named with its column and line. The last
    large numeric file is kept parsed by its SHA-256 ``digest`` (the lab workflow reads its
    schedule three times): the same bytes give the same columns, which no reader mutates
    (:meth:`DataTable.column` returns copies).
    """
    kept = _PARSED.get(digest)
    if kept is not None:
        names, columns = kept
        return list(names), dict(columns), np.arange(2, len(columns[names[0]]) + 2), True
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{head}cannot read {path}: {exc}") from exc
    fast = _numeric_csv(text, path, head)
    if fast is not None:
        names, columns = fast
        if len(text) >= PARSED_CSV_MIN_BYTES:
            _PARSED.clear()
            _PARSED[digest] = (names, columns)
        return names, columns, np.arange(2, len(columns[names[0]]) + 2), True
    names, cells, lines = _csv_cells(text, path, head)
    return names, cells, lines, False


def _numeric_csv(text: str, path: Path, head: str) -> tuple[list[str], dict[str, Any]] | None:
    """A header line and rows of numbers only, parsed by numpy's C reader; else ``None``.

    The cells are read as :func:`float` reads them (numpy's reader rounds correctly, so a
    float helixopt wrote comes back bit for bit). Anything else — a comment, a quote, a blank
    or ragged line, an empty or non-numeric cell — returns ``None`` and the file is read cell
    by cell, with that path's rules and messages.
    """
    if "#" in text or '"' in text or text[:1] in ("", "\n"):
        return None
    header, sep, body = text.partition("\n")
    delimiter = _sniff_delimiter(header, path, head)
    names = [c.strip() for c in header.split(delimiter)]
    _check_names(names, path, head)
    n_lines = body.count("\n") + (0 if body.endswith("\n") or not body else 1)
    if not sep or n_lines == 0 or "\n\n" in body:
        return None
    try:
        data = np.loadtxt(
            io.StringIO(body), delimiter=delimiter, comments=None, ndmin=2, dtype=float
        )
    except ValueError:
        return None
    if data.shape != (n_lines, len(names)):
        return None
    return names, {name: np.ascontiguousarray(data[:, j]) for j, name in enumerate(names)}


def _csv_cells(
    text: str, path: Path, head: str
) -> tuple[list[str], dict[str, list[str]], np.ndarray]:
    """Cell by cell: names, the stripped cells of each column, the line of each row."""
    delimiter = _sniff_delimiter(text, path, head)
    rows: list[list[str]] = []
    lines: list[int] = []
    for lineno, row in enumerate(csv.reader(io.StringIO(text), delimiter=delimiter), start=1):
        stripped = [c.strip() for c in row]  # each cell stripped once
        if not stripped or stripped[0].startswith("#") or not any(stripped):
            continue
        rows.append(stripped)
        lines.append(lineno)
    if not rows:
        raise ConfigError(f"{head}{path} is empty (expected a header row of column names)")
    names, body = rows[0], rows[1:]
    _check_names(names, path, head)
    if not body:
        raise ConfigError(f"{head}{path} has a header but no data rows")
    for row, lineno in zip(body, lines[1:], strict=True):
        if len(row) != len(names):
            raise ConfigError(
                f"{head}{path}: line {lineno} has {len(row)} cells, the header {len(names)}"
            )
    cells = {name: [row[j] for row in body] for j, name in enumerate(names)}
    return names, cells, np.asarray(lines[1:], dtype=int)


#: Column delimiters a CSV header may use (the one it holds is used for the whole file).
CSV_DELIMITERS = {",": "comma", ";": "semicolon", "\t": "tab"}


def _sniff_delimiter(text: str, path: Path, head: str) -> str:
    """The delimiter of the header line (the first line not blank and not a ``#`` comment).

    The header (column names such as ``t_s``) holds one of comma, semicolon and tab; a header
    that holds none is one column (comma). A header with several of them is refused: which one
    separates the columns would be a guess.
    """
    for line in text.splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        found = [d for d in CSV_DELIMITERS if d in line]
        if len(found) > 1:
            names = " and ".join(CSV_DELIMITERS[d] for d in found)
            raise ConfigError(
                f"{head}{path}: the header line {line.strip()[:60]!r} holds both {names}; "
                "separate the columns with one delimiter (comma, semicolon or tab) and keep "
                "it out of the column names"
            )
        return found[0] if found else ","
    return ","


def _read_npz(path: Path, head: str) -> tuple[list[str], dict[str, np.ndarray]]:
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: np.asarray(z[k]) for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise ConfigError(
            f"{head}cannot read {path} as NPZ (no pickled objects are loaded): {exc}"
        ) from exc
    if not arrays:
        raise ConfigError(f"{head}{path} holds no arrays")
    lengths = {}
    for name, arr in arrays.items():
        if arr.ndim != 1:
            raise ConfigError(
                f"{head}{path}: array {name!r} has shape {arr.shape}; columns are 1-D"
            )
        lengths[name] = arr.shape[0]
    if len(set(lengths.values())) != 1:
        raise ConfigError(f"{head}{path}: columns of different lengths {lengths}")
    if next(iter(lengths.values())) == 0:
        raise ConfigError(f"{head}{path} has no data rows")
    return list(arrays), arrays


def write_table(
    path: str | Path,
    columns: Mapping[str, ArrayLike],
) -> Path:
    """Write named columns as plain CSV (floats round-trip exactly) or NPZ.

    Parameters
    ----------
    path : str or pathlib.Path
        A ``.csv`` or ``.npz`` file; its folder must exist.
    columns : mapping of str -> array_like
        1-D columns of one length; names should carry their unit (``t_s``, ``x_um``).

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    ConfigError
        Another suffix, no columns, a column that is not 1-D, or unequal lengths.
    """
    path = Path(path)
    if path.suffix.lower() not in TABLE_SUFFIXES:
        raise ConfigError(f"{path}: data files are {' or '.join(TABLE_SUFFIXES)}")
    if not columns:
        raise ConfigError(f"{path}: no columns to write")
    # Any values: numpy's stub for savez(**kwds) also matches its keyword allow_pickle: bool
    arrays: dict[str, Any] = {str(k): np.asarray(v) for k, v in columns.items()}
    _check_names(list(arrays), path, "")
    lengths = {k: a.shape for k, a in arrays.items()}
    if any(len(s) != 1 for s in lengths.values()) or len({s[0] for s in lengths.values()}) != 1:
        raise ConfigError(f"{path}: columns must be 1-D of one length, got shapes {lengths}")
    if path.suffix.lower() == ".npz":
        np.savez(path, **arrays)
        return path
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(arrays))
    cols = [_cells(a) for a in arrays.values()]
    if all(a.dtype.kind in "fiub" for a in arrays.values()):
        # numbers need no quoting: the rows joined as csv.writer would write them, 3x faster
        buf.write("\n".join(map(",".join, zip(*cols, strict=True))))
        buf.write("\n")
    else:
        w.writerows(zip(*cols, strict=True))
    path.write_text(buf.getvalue(), encoding="utf-8")
    return path


def write_table_atomic(path: str | Path, columns: Mapping[str, ArrayLike]) -> Path:
    """:func:`write_table` under a unique temporary name, renamed into place when complete.

    A reader (or a killed writer) never sees half a file (:func:`helixopt.core.atomic.atomic_path`).
    """
    with atomic_path(path) as tmp:
        write_table(tmp, columns)
    return Path(path)


def manifest_path(path: str | Path) -> Path:
    """The JSON manifest beside a data file: ``run.csv`` → ``run.json``."""
    return Path(path).with_suffix(".json")


def _cells(a: np.ndarray) -> list[str]:
    """The CSV cells of a column: :func:`_cell` of each value (float and int columns in one
    pass)."""
    if a.dtype.kind == "f" and a.dtype.itemsize <= 8:  # .tolist() gives Python floats
        return list(map(repr, a.tolist()))
    if a.dtype.kind in "iu":
        return list(map(str, a.tolist()))
    return [_cell(v) for v in a.tolist()]


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)
    return str(value)
