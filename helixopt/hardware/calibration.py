"""Reading calibrations: MPEM YAML files, measured actuation-matrix tables, limits, bundled names.

:func:`load_system` (``CoilSystem.from_file``) recognises

- an **MPEM YAML** calibration (``.yaml``/``.yml``): ``Coil_List`` names the coils (an entry
  whose name contains ``Offset`` is the background field); each coil lists its ``Source_List``;
  each source has ``Source_Position`` (3 numbers, m), ``Source_Direction`` (3 numbers) and
  exactly one of ``B_Coeff``/``A_Coeff`` (a list with one coefficient per multipole order, from
  order 1); ``Workspace_Dimensions`` ([[x_min, x_max], [y_min, y_max], [z_min, z_max]], m) is
  optional. Keys may come in any order. Files are read with a strict ``yaml.SafeLoader``: a
  file that is not UTF-8 text, a duplicate key, YAML anchors/aliases (``&a``/``*a``) and a coil
  or source named twice in ``Coil_List``/``Source_List`` are errors.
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
A calibration file carries no limits: ``max_current`` and ``max_field`` must be given (a bundled
name brings its limits file); the others default to the paper's preset. Where each limit came
from ("limits file octomag_limits.toml", "keyword", "paper preset") is kept on the system
(``limit_sources``) and shown by ``describe()``.
Every malformed file raises :class:`~helixopt.core.exceptions.ConfigError` naming the file, the
key and what was expected.
"""

from __future__ import annotations

import functools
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

__all__ = [
    "load_system",
    "read_mpem",
    "read_matrix_table",
    "read_limits",
    "gather_limits",
    "BUNDLED",
    "DATA_DIR",
    "REQUIRED_LIMITS",
]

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

#: Limits that a calibration file must be given (a bundled name's limits file gives them).
REQUIRED_LIMITS = ("max_current", "max_field")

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


def _read_text(path: Path, what: str) -> str:
    """The file as UTF-8 text; a binary (non-UTF-8) or unreadable file is a ConfigError."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the {what}: {exc.strerror or exc}") from exc
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{path}: not a text file (byte {exc.start} is not UTF-8): a {what} is a UTF-8 "
            "text file; is this the right file?"
        ) from exc
    if "\x00" in text:
        raise ConfigError(
            f"{path}: not a text file (it holds NUL bytes): a {what} is a UTF-8 text file"
        )
    return text


@functools.cache
def _strict_loader() -> type[Any]:
    """A ``yaml.SafeLoader`` that refuses anchors, aliases and duplicate mapping keys.

    Anchors and aliases are refused while the document is composed, at the first ``&name`` or
    ``*name``, before anything is expanded: a "billion laughs" file costs microseconds, not the
    minutes and gigabytes of its expansion. A calibration never needs them, and a duplicate key
    (which ``yaml.safe_load`` resolves silently, the last value winning) is an error.
    """
    import yaml

    class _Refused(yaml.YAMLError):
        pass

    class StrictLoader(yaml.SafeLoader):
        refused = _Refused

        def compose_node(self, parent: Any, index: Any) -> Any:
            event = self.peek_event()
            if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None):
                kind = "an alias *" if isinstance(event, yaml.AliasEvent) else "an anchor &"
                raise _Refused(
                    f"line {event.start_mark.line + 1}: {kind}{event.anchor} — YAML anchors and "
                    "aliases are not accepted (write each value out)"
                )
            return super().compose_node(parent, index)

        def construct_mapping(self, node: Any, deep: bool = False) -> Any:
            seen: dict[Any, int] = {}
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                line = key_node.start_mark.line + 1
                try:
                    first = seen.get(key)
                except TypeError:
                    continue  # an unhashable key: the base class reports it
                if first is not None:
                    raise _Refused(
                        f"line {line}: duplicate key {key!r} (first on line {first}); each key "
                        "may appear once in a mapping"
                    )
                seen[key] = line
            return super().construct_mapping(node, deep=deep)

    return StrictLoader


def _read_yaml(path: Path, what: str = "calibration") -> Any:
    """Parse a YAML file with the strict loader (:func:`_strict_loader`).

    Raises
    ------
    ConfigError
        The file is not UTF-8 text, is not valid YAML, uses anchors/aliases or repeats a key.
    """
    # PyYAML is imported here only: the rest of hardware/ (and the rig runtime that rebuilds a
    # system with from_dict) needs numpy and scipy alone.
    import yaml

    text = _read_text(path, what)
    loader = _strict_loader()
    try:
        return yaml.load(text, Loader=loader)  # noqa: S506 (a SafeLoader subclass)
    except loader.refused as exc:
        raise ConfigError(f"{path}: {exc}") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from exc


def _unique(names: list[Any], path: Path, key: str, what: str) -> None:
    """Refuse a list that names an entry twice (it would be read twice, from one entry)."""
    seen: dict[Any, int] = {}
    for i, name in enumerate(names):
        try:
            first = seen.get(name)
        except TypeError:
            raise _err(path, f"{key}[{i}]", f"a {what} name", name) from None
        if first is not None:
            raise ConfigError(
                f"{path}: {key}: {what} {name!r} is listed twice (entries {first} and {i}, "
                f"0-based); each {what} must be listed once, with its own entry"
            )
        seen[name] = i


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
    _unique(coils, path, "Coil_List", "coil")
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
        _unique(srcs, path, f"{tag}.Source_List", "source")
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
        if where.suffix not in (".toml", ".json", ".yaml", ".yml"):
            raise _err(where, "suffix", "a .toml, .json or .yaml limits file", where.suffix)
        if not where.is_file():
            raise ConfigError(
                f"limits file {where} not found; give the path of a TOML/JSON/YAML file with "
                f'keys such as max_current = "6 A" and max_field = "30 mT"'
            )
        try:
            if where.suffix == ".toml":
                data = tomllib.loads(_read_text(where, "limits file"))
            elif where.suffix == ".json":
                data = json.loads(_read_text(where, "limits file"))
            else:
                data = _read_yaml(where, "limits file")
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


def gather_limits(
    limits: Any, keywords: Mapping[str, Any], preset: Path | None = None
) -> tuple[dict[str, Any], dict[str, str]]:
    """Merge the limits of a preset's file, ``limits`` and ``keywords``, and record provenance.

    Parameters
    ----------
    limits : str, pathlib.Path, Mapping or None
        A limits file or mapping (:func:`read_limits`).
    keywords : Mapping
        Limit keywords; they override ``limits``, which overrides ``preset``.
    preset : pathlib.Path, optional
        A bundled calibration's limits file.

    Returns
    -------
    merged : dict
        Limit name -> SI value (later sources override earlier ones).
    sources : dict
        Limit name -> where it came from: ``"limits file NAME"``, ``"limits mapping"`` or
        ``"keyword"`` (:attr:`CoilSystem.limit_sources`).
    """
    merged: dict[str, Any] = {}
    sources: dict[str, str] = {}
    layers: list[tuple[Any, str]] = []
    if preset is not None:
        layers.append((preset, f"limits file {preset.name}"))
    if limits is not None:
        label = (
            "limits mapping" if isinstance(limits, Mapping) else f"limits file {Path(limits).name}"
        )
        layers.append((limits, label))
    layers.append((keywords, "keyword"))
    for source, label in layers:
        values = read_limits(source)
        merged.update(values)
        sources.update({k: label for k in values if k in LIMIT_KEYS})
    return merged, sources


def _require_limits(path: Path, merged: Mapping[str, Any]) -> None:
    """Refuse a calibration whose current and field limits nobody gave (no silent 8 A/30 mT)."""
    missing = [k for k in REQUIRED_LIMITS if merged.get(k) is None]
    if not missing:
        return
    raise ConfigError(
        f"{path}: no {' and no '.join(missing)} given: a calibration file carries no limits and "
        "helixopt does not assume the paper's 8 A / 30 mT. Give them as keywords, e.g. "
        f'CoilSystem.from_file({str(path)!r}, max_current="6 A", max_field="30 mT"), or in '
        'a limits file, CoilSystem.from_file(..., limits="limits.toml") with max_current = '
        '"6 A" and max_field = "30 mT" (in a card: the same keys, or limits = '
        '"limits.toml", in its [system] table)'
    )


def load_system(path: str | Path, *, limits: Any = None, **keywords: Any) -> CoilSystem:
    """Load a coil system from a calibration file or a bundled name.

    A calibration file carries no limits, so ``max_current`` and ``max_field``
    (:data:`REQUIRED_LIMITS`) must be given, as keywords or in a limits file; a bundled name
    brings its own limits file. The other limits default to the paper's preset values
    (:class:`~helixopt.hardware.system.CoilSystem`). Where each limit came from is kept in
    :attr:`~helixopt.hardware.system.CoilSystem.limit_sources` and shown by ``describe()``.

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
        Unknown name or suffix, a missing file, a malformed file or limit, a calibration file
        without ``max_current``/``max_field``, or a calibration whose field is not finite at
        the workspace centre.
    """
    preset: Path | None = None
    name = str(path).lower()
    if name in BUNDLED:
        cal, lim = BUNDLED[name]
        path, preset = DATA_DIR / cal, DATA_DIR / lim
    path = Path(path)
    if not path.is_file() and path.name.lower() in BUNDLED and not path.suffix:
        # a bundled name joined to a folder (e.g. a card's): the package's calibration
        cal, lim = BUNDLED[path.name.lower()]
        path, preset = DATA_DIR / cal, DATA_DIR / lim
    if not path.is_file():
        raise ConfigError(
            f"calibration file {path} not found; give an MPEM .yaml, a .csv/.npz actuation-matrix "
            f"table or a bundled name ({', '.join(BUNDLED)})"
        )
    merged, sources = gather_limits(limits, keywords, preset)
    if path.suffix.lower() in (".yaml", ".yml"):
        model = read_mpem(path)
        cls: type[CoilSystem] = MPEMSystem
        for key in ("workspace_radius", "workspace_box"):
            sources.setdefault(key, f"calibration file {path.name}")
    elif path.suffix.lower() in (".csv", ".npz"):
        model = read_matrix_table(path)
        cls = MeasuredMatrixSystem
    else:
        raise _err(path, "suffix", "an MPEM .yaml/.yml or a .csv/.npz table", path.suffix)
    _require_limits(path, merged)
    try:
        system = cls(**{**model, **merged, "limit_sources": sources})
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc
    _check_finite(system, path)
    return system


def _check_finite(system: CoilSystem, path: Path) -> None:
    """Refuse a calibration whose field matrix at the workspace centre is not finite.

    A source at the centre (or NaN coefficients that slipped past) would otherwise surface
    later as ``numpy.linalg.LinAlgError: SVD did not converge`` in the allocation.
    """
    centre = np.zeros(3)
    if system.workspace_box is not None and not system.contains(centre):
        centre = np.asarray(system.workspace_box, dtype=float).mean(axis=1)
    try:
        with np.errstate(divide="ignore", invalid="ignore"):
            G = system.field_matrix(centre)
    except ConfigError:
        return  # the workspace check speaks for itself when the system is used
    if not np.all(np.isfinite(G)):
        raise ConfigError(
            f"{path}: the calibration's field matrix at the workspace centre "
            f"{(centre * 1e3).round(3).tolist()} mm is not finite (a source sits at that "
            "point?); check the Source_Position entries"
        )


_HOOKS["from_file"] = load_system
