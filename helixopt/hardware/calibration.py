"""Reading calibrations: MPEM YAML files, measured actuation-matrix tables, limits, bundled names.

:func:`load_system` (``CoilSystem.from_file``) recognises

- an **MPEM YAML** calibration (``.yaml``/``.yml``): ``Coil_List`` names the coils (an entry
  whose name contains ``Offset`` is the background field); each coil lists its ``Source_List``;
  each source has ``Source_Position`` (3 numbers, m), ``Source_Direction`` (3 numbers) and
  exactly one of ``B_Coeff``/``A_Coeff`` (a list with one coefficient per multipole order, from
  order 1); ``Workspace_Dimensions`` ([[x_min, x_max], [y_min, y_max], [z_min, z_max]], m) is
  optional. Keys may come in any order. Files are read with ``yaml.safe_load``.
- a **measured actuation-matrix table** (``.csv`` or ``.npz``): columns ``x_m, y_m, z_m``, then
  ``gx{k}_T_per_A, gy{k}_T_per_A, gz{k}_T_per_A`` for each coil ``k = 0..N-1``, optionally the
  gradient entries ``dbxdx{k}_T_per_m_per_A, dbxdy{k}…, dbxdz{k}…, dbydy{k}…, dbydz{k}…`` and
  the background field ``bx_off_T, by_off_T, bz_off_T``.
- a **bundled name**: ``"octomag"`` (8 coils) or ``"navion"`` (3 coils), the two public MPEM
  calibrations of ETH Zurich's Multi-Scale Robotics Lab shipped with helixopt (see
  ``helixopt/hardware/data/NOTICE.md``), with the illustrative limits of their limits files.

Limits come from keywords (SI numbers or quantity strings such as ``"8 A"``) and/or a limits file
(``limits="path.toml"``, TOML/JSON/YAML, the same keys): ``max_current``, ``resistance``,
``inductance``, ``supply_voltage``, ``max_field``, ``max_gradient``, ``max_power`` (the total
power cap ``Σ R_k I_k² <= max_power``), ``failed`` (0-based coil indices), ``workspace_radius``.
Every malformed file raises :class:`~helixopt.core.exceptions.ConfigError` naming the file, the
key and what was expected.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from helixopt.core.datafiles import read_table
from helixopt.core.exceptions import ConfigError
from helixopt.core.units import parse_quantity
from helixopt.hardware.matrix import MeasuredMatrixSystem
from helixopt.hardware.mpem import OFFSET_COIL, MPEMSystem
from helixopt.hardware.system import _HOOKS, CoilSystem

__all__ = ["load_system", "read_mpem", "read_matrix_table", "read_limits", "BUNDLED", "DATA_DIR"]

DATA_DIR = Path(__file__).resolve().parent / "data"

#: Bundled calibration name -> (calibration file, limits file) in :data:`DATA_DIR`.
BUNDLED: Mapping[str, tuple[str, str]] = {
    "octomag": ("OctoMag_Calibration.yaml", "octomag_limits.toml"),
    "navion": ("Navion_2-1_Calibration_25-05-2022.yaml", "navion_limits.toml"),
}

#: Limit keyword -> (dimension for quantity strings, per-coil?).
LIMIT_KEYS: Mapping[str, tuple[str, bool]] = {
    "max_current": ("current", True),
    "resistance": ("resistance", True),
    "inductance": ("inductance", True),
    "supply_voltage": ("voltage", False),
    "max_field": ("magnetic_flux_density", False),
    "max_gradient": ("field_gradient", False),
    "max_power": ("power", False),
    "workspace_radius": ("length", False),
}

_GRAD_NAMES = ("dbxdx", "dbxdy", "dbxdz", "dbydy", "dbydz")


def _err(path: Path | str, key: str, expected: str, got: Any = None) -> ConfigError:
    shown = "" if got is None else f", got {got!r}"
    return ConfigError(f"{path}: {key}: expected {expected}{shown}")


def _number(value: Any, path: Path, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _err(path, key, "a number", value)
    v = float(value)
    if not math.isfinite(v):
        raise _err(path, key, "a finite number (not NaN or Inf)", value)
    return v


def _vector(value: Any, path: Path, key: str, n: int = 3) -> list[float]:
    if not isinstance(value, list) or len(value) != n:
        raise _err(path, key, f"a list of {n} numbers", value)
    return [_number(v, path, f"{key}[{i}]") for i, v in enumerate(value)]


def _coefficients(src: Mapping[str, Any], path: Path, key: str) -> tuple[str, list[float]]:
    b, a = src.get("B_Coeff"), src.get("A_Coeff")
    if b is not None and a is not None:
        raise _err(path, key, "exactly one of B_Coeff and A_Coeff (both are given)")
    if b is None and a is None:
        raise _err(path, key, "one of B_Coeff or A_Coeff (a list of coefficients per order)")
    which, coeff = ("B_Coeff", b) if b is not None else ("A_Coeff", a)
    if not isinstance(coeff, list) or not coeff:
        raise _err(path, f"{key}.{which}", "a non-empty list of numbers, one per order", coeff)
    return which, [_number(v, path, f"{key}.{which}[{i}]") for i, v in enumerate(coeff)]


def _read_yaml(path: Path) -> Any:
    # PyYAML is imported here only: the rest of hardware/ (and the rig runtime that rebuilds a
    # system with from_dict) needs numpy and scipy alone.
    import yaml

    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from exc


def read_mpem(path: str | Path) -> dict[str, Any]:
    """Parse an MPEM YAML calibration into :class:`MPEMSystem` keywords (no limits).

    Raises
    ------
    ConfigError
        The file is not a mapping, a listed coil or source is absent, a source lacks its
        position or direction, a coefficient list has the wrong type, or a value is NaN.
    """
    path = Path(path)
    doc = _read_yaml(path)
    if not isinstance(doc, Mapping):
        raise _err(path, "top level", "a mapping with Coil_List and one entry per coil")
    coils = doc.get("Coil_List")
    if not isinstance(coils, list) or not coils or not all(isinstance(c, str) for c in coils):
        raise _err(path, "Coil_List", "a list of coil names", coils)
    names: list[str] = []
    rows: dict[str, list[Any]] = {"coil": [], "pos": [], "dir": [], "B": [], "A": []}
    for tag in coils:
        entry = doc.get(tag)
        if not isinstance(entry, Mapping):
            raise _err(path, tag, f"an entry for coil {tag!r} listed in Coil_List (absent)")
        is_offset = "Offset" in tag
        if not is_offset:
            names.append(tag)
        srcs = entry.get("Source_List")
        if not isinstance(srcs, list) or not srcs:
            raise _err(path, f"{tag}.Source_List", "a non-empty list of source names", srcs)
        for sname in srcs:
            key = f"{tag}.{sname}"
            src = entry.get(sname)
            if not isinstance(src, Mapping):
                raise _err(path, key, f"an entry for source {sname!r} listed in Source_List")
            for field_name in ("Source_Position", "Source_Direction"):
                if field_name not in src:
                    raise _err(path, f"{key}.{field_name}", "3 numbers (the source has none)")
            pos = _vector(src["Source_Position"], path, f"{key}.Source_Position")
            direc = _vector(src["Source_Direction"], path, f"{key}.Source_Direction")
            if not any(direc):
                raise _err(path, f"{key}.Source_Direction", "a non-zero vector", direc)
            which, coeff = _coefficients(src, path, key)
            rows["coil"].append(OFFSET_COIL if is_offset else len(names) - 1)
            rows["pos"].append(pos)
            rows["dir"].append(direc)
            rows["B" if which == "B_Coeff" else "A"].append(coeff)
            rows["A" if which == "B_Coeff" else "B"].append([])
    if len(names) < 3:
        raise _err(path, "Coil_List", "at least 3 coils (besides any Offset)", coils)
    order = max(len(c) for c in rows["B"] + rows["A"])
    pad = lambda cs: np.array([c + [0.0] * (order - len(c)) for c in cs])  # noqa: E731
    out: dict[str, Any] = {
        "coil_names": tuple(names),
        "source_coil": np.array(rows["coil"], dtype=int),
        "source_position": np.array(rows["pos"]),
        "source_direction": np.array(rows["dir"]),
        "b_coeff": pad(rows["B"]),
        "a_coeff": pad(rows["A"]),
        "name": str(doc.get("System_Name", path.stem)),
        "source": path.name,
        "workspace_radius": None,
    }
    if "Workspace_Dimensions" in doc:
        ws = doc["Workspace_Dimensions"]
        key = "Workspace_Dimensions"
        if not isinstance(ws, list) or len(ws) != 3:
            raise _err(path, key, "[[x_min, x_max], [y_min, y_max], [z_min, z_max]] in m", ws)
        out["workspace_box"] = [_vector(r, path, f"{key}[{i}]", 2) for i, r in enumerate(ws)]
    return out


def read_matrix_table(path: str | Path) -> dict[str, Any]:
    """Parse a measured actuation-matrix table (CSV/NPZ) into ``MeasuredMatrixSystem`` keywords."""
    path = Path(path)
    tab = read_table(path)
    names = list(tab.names)
    for c in ("x_m", "y_m", "z_m"):
        if c not in names:
            raise _err(path, c, "columns x_m, y_m, z_m (measurement points in m)")
    pts = np.column_stack([tab.column(c, dimension="length") for c in ("x_m", "y_m", "z_m")])
    N = 0
    while f"gx{N}_T_per_A" in names:
        N += 1
    if N < 3:
        raise _err(path, "gx0_T_per_A…", "columns gx{k}/gy{k}/gz{k}_T_per_A for >= 3 coils")
    G = np.zeros((len(pts), 3, N))
    for k in range(N):
        for i, ax in enumerate("xyz"):
            col = f"g{ax}{k}_T_per_A"
            if col not in names:
                raise _err(path, col, f"a column {col} (coil {k} has gx{k}_T_per_A)")
            G[:, i, k] = tab.column(col)
    out: dict[str, Any] = {"points": pts, "field_matrices": G, "name": path.stem}
    grads = [f"{g}{k}_T_per_m_per_A" for k in range(N) for g in _GRAD_NAMES]
    present = [g for g in grads if g in names]
    if present:
        if len(present) != len(grads):
            missing = sorted(set(grads) - set(present))[:3]
            raise _err(path, missing[0], f"all 5×{N} gradient columns or none (e.g. {missing})")
        Gg = np.zeros((len(pts), 5, N))
        for k in range(N):
            for r, g in enumerate(_GRAD_NAMES):
                Gg[:, r, k] = tab.column(f"{g}{k}_T_per_m_per_A")
        out["gradient_matrices"] = Gg
    off = ["bx_off_T", "by_off_T", "bz_off_T"]
    if any(c in names for c in off):
        out["offset_fields"] = np.column_stack(
            [tab.column(c, dimension="magnetic_flux_density") for c in off]
        )
    return out


def read_limits(source: str | Path | Mapping[str, Any]) -> dict[str, Any]:
    """Limits from a TOML/JSON/YAML file or a mapping, converted to SI.

    Values are SI numbers, quantity strings (``"8 A"``) or lists of either (per coil).
    """
    where: Any
    if isinstance(source, Mapping):
        data, where = dict(source), "limits"
    else:
        where = Path(source)
        text = where.read_text(encoding="utf-8")
        try:
            if where.suffix == ".toml":
                data = tomllib.loads(text)
            elif where.suffix == ".json":
                data = json.loads(text)
            elif where.suffix in (".yaml", ".yml"):
                data = _read_yaml(where)
            else:
                raise _err(where, "suffix", "a .toml, .json or .yaml limits file", where.suffix)
        except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
            raise ConfigError(f"{where}: not a valid limits file: {exc}") from exc
        if not isinstance(data, Mapping):
            raise _err(where, "top level", "a mapping of limit names to values")
        data = dict(data.get("limits", data))
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key == "failed":
            if not isinstance(value, list) or not all(
                isinstance(k, int) and not isinstance(k, bool) for k in value
            ):
                raise _err(where, key, "a list of 0-based coil indices", value)
            out[key] = list(value)
            continue
        if key not in LIMIT_KEYS:
            known = ", ".join(sorted([*LIMIT_KEYS, "failed"]))
            raise _err(where, key, f"one of the limit keys {known}")
        dim, per = LIMIT_KEYS[key]
        if value is None:
            out[key] = None
        elif isinstance(value, list):
            if not per:
                raise _err(where, key, "a single value (not per coil)", value)
            out[key] = [_quantity(v, dim, where, f"{key}[{i}]") for i, v in enumerate(value)]
        else:
            out[key] = _quantity(value, dim, where, key)
    return out


def _quantity(value: Any, dim: str, where: Any, key: str) -> float:
    if isinstance(value, str):
        return parse_quantity(value, dim, key=f"{where}: {key}")
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise _err(where, key, f"a number in SI units or a quantity string ({dim})", value)
    v = float(value)
    if not math.isfinite(v):
        raise _err(where, key, "a finite value", value)
    return v


def load_system(path: str | Path, *, limits: Any = None, **keywords: Any) -> CoilSystem:
    """Load a coil system from a calibration file or a bundled name.

    Parameters
    ----------
    path : str or pathlib.Path
        An MPEM YAML file, a measured-matrix CSV/NPZ, or a bundled name (``"octomag"``,
        ``"navion"``).
    limits : str, pathlib.Path or Mapping, optional
        A limits file (TOML/JSON/YAML) or mapping; keywords override it.
    **keywords
        Limits (see the module docstring), SI numbers or quantity strings.

    Returns
    -------
    CoilSystem
        An :class:`MPEMSystem` or a :class:`MeasuredMatrixSystem`.

    Raises
    ------
    ConfigError
        Unknown name or suffix, a missing file, a malformed file or limit.
    """
    merged: dict[str, Any] = {}
    name = str(path).lower()
    if name in BUNDLED:
        cal, lim = BUNDLED[name]
        path = DATA_DIR / cal
        merged.update(read_limits(DATA_DIR / lim))
    path = Path(path)
    if not path.is_file() and path.name.lower() in BUNDLED and not path.suffix:
        # a bundled name joined to a folder (e.g. a card's): the package's calibration
        cal, lim = BUNDLED[path.name.lower()]
        path = DATA_DIR / cal
        merged.update(read_limits(DATA_DIR / lim))
    if not path.is_file():
        raise ConfigError(
            f"calibration file {path} not found; give an MPEM .yaml, a .csv/.npz actuation-matrix "
            f"table or a bundled name ({', '.join(BUNDLED)})"
        )
    if limits is not None:
        merged.update(read_limits(limits))
    merged.update(read_limits(keywords))
    if path.suffix.lower() in (".yaml", ".yml"):
        model = read_mpem(path)
        cls: type[CoilSystem] = MPEMSystem
    elif path.suffix.lower() in (".csv", ".npz"):
        model = read_matrix_table(path)
        cls = MeasuredMatrixSystem
    else:
        raise _err(path, "suffix", "an MPEM .yaml/.yml or a .csv/.npz table", path.suffix)
    try:
        return cls(**{**model, **merged})
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc


_HOOKS["from_file"] = load_system
