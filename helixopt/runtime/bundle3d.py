"""The 3-D controller bundle: a D²-OIC-3D design as a folder a rig's :class:`Runtime3D` loads.

A 3-D bundle is the 2-D bundle's folder (:mod:`helixopt.runtime.bundle`) with other contents:

``manifest.json``
    ``format`` (``"helixopt controller bundle"``), ``format_version`` (2), ``dimension`` (3: what
    tells a 3-D bundle from a 2-D one, which has no such key), ``created_utc``, ``stage``
    (``"feedforward"`` or ``"d2oic"``), ``robot`` (``name``, ``length_m``, ``chirality``,
    ``density_kg_per_m3`` and the other geometry it has), ``n_coils``, ``coil_system`` (the
    calibration, serialised as in 2-D), ``runtime`` (every :class:`RuntimeConfig3D` setting),
    ``feedforward`` (``kind`` ``"inverse_table3d"``, ``speed_m_per_s``, ``n_azimuth``,
    ``n_elevation``), ``feedback`` (``null`` or ``azimuth`` and ``elevation``, each a 2-D
    bundle's feedback table: ``b``, ``a``, ``dt_s``, ``limit_rad``, ``theta``, ``basis``; and
    ``reference_delay_ticks``), ``certificate`` (``null`` or ``azimuth`` and ``elevation``, each
    with the ``theta`` it certifies), ``provenance`` and ``arrays_sha256``.
``arrays.npz``
    ``ff_azimuth`` (n_az,), ``ff_elevation`` (n_el,) and ``ff_values`` (n_az, n_el, 3): the
    learned inverse map tabulated at the design speed
    (:class:`~helixopt.datadriven.inverse_map3d.InverseTable3D`), float64, no pickles.

The rules are the 2-D bundle's: every key required, unknown keys refused at every level, the
coil system rebuilt to exactly what is written, each loop's ``b``/``a`` recomputed from its
``theta`` and ``basis``, each certificate's ``theta`` that of its loop, the folder swapped in
whole on write and read through one open folder with the checksum verified. :func:`load_bundle3d`
is the one validation (:meth:`Runtime3D.load` calls it). A 2-D bundle given here, and a 3-D
bundle given to the 2-D :func:`~helixopt.runtime.bundle.load_bundle`, are refused naming the
file and the loader to use.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import io
import json
import math
import os
import time
import zipfile
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from helixopt.control.baselines3d import D2OIC3D, Feedforward3D
from helixopt.control.controllers import LinearController
from helixopt.core.atomic import replace_folder
from helixopt.core.checks import positive
from helixopt.core.exceptions import ConfigError
from helixopt.core.jsonio import dumps, jsonable
from helixopt.datadriven.feedback_tuning import certificate_dict
from helixopt.datadriven.inverse_map3d import InverseTable3D
from helixopt.hardware.system import CoilSystem
from helixopt.runtime.bundle import (
    _DIR_FD,
    _REREAD_PAUSES_S,
    ARRAYS,
    BUNDLE_FILES,
    MANIFEST,
    MAX_ARRAYS_BYTES,
    MAX_MANIFEST_BYTES,
    _no_constant,
    _npz_bytes,
    _read_bounded,
    _Reread,
    basis_dict,
    coils_to_dict,
)
from helixopt.runtime.bundle_checks import (
    BUNDLE_FORMAT,
    BUNDLE_FORMAT_VERSION,
    STAGES,
    _check_coils,
    _check_feedback,
    _check_provenance,
    _Coefficients,
    _keys,
    close,
)
from helixopt.runtime.config import check_fault_and_rate_settings

__all__ = [
    "DIMENSION",
    "FF_KIND",
    "ARRAY_SHAPES_3D",
    "RuntimeConfig3D",
    "Bundle3D",
    "TableMap3D",
    "bundle3d_from_design",
    "write_bundle3d",
    "load_bundle3d",
]

DIMENSION = 3
FF_KIND = "inverse_table3d"
ARRAY_SHAPES_3D = {"ff_azimuth": (-1,), "ff_elevation": (-2,), "ff_values": (-1, -2, 3)}
_LOOPS = ("azimuth", "elevation")


@dataclass(frozen=True)
class RuntimeConfig3D:
    """Rates, field, guidance, sensing and fault settings of the 3-D runtime (SI units).

    The loop settings are those of :class:`~helixopt.sim.loop3d.LoopConfig3D` (the design's
    loop, :meth:`from_loop`); the fault settings those of the 2-D
    :class:`~helixopt.runtime.config.RuntimeConfig` (same names, same meaning).

    Attributes
    ----------
    control_rate, field_rate : float
        Hz; ``field_rate`` an integer multiple of ``control_rate``.
    field_magnitude : float
        T.
    speed : float
        The guidance's ``v_f``, m/s (the feedforward's design speed).
    guidance_gain : float
        ``k``, 1/s.
    direction_window : float
        Window of accepted frames for the least-squares motion direction, s.
    zero_gradient : bool
        Allocate with the field gradient at the robot constrained to zero.
    finish_tolerance, search_window : float
        Guidance finish rule and search half-width, m.
    lookahead : float
        The guidance's tangent look-ahead, s.
    allocation_policy : str
        :func:`helixopt.allocate`'s policy of the plain allocation.
    stale_after_s, frozen_frames, gate_speed_factor, gate_position_noise, gate_sigma, \
reacquire_frames :
        The fault policy (see :class:`~helixopt.runtime.config.RuntimeConfig`).
    """

    control_rate: float = 100.0
    field_rate: float = 1000.0
    field_magnitude: float = 10e-3
    speed: float = 120e-6
    guidance_gain: float = 2.0
    direction_window: float = 0.1
    zero_gradient: bool = True
    finish_tolerance: float = 1e-6
    search_window: float = 40e-6
    lookahead: float = 0.0
    allocation_policy: str = "raise"
    stale_after_s: float = 0.5
    frozen_frames: int = 8
    gate_speed_factor: float = 2.0
    gate_position_noise: float = 1.5e-6
    gate_sigma: float = 6.0
    reacquire_frames: int = 5

    def __post_init__(self) -> None:
        for name in ("control_rate", "field_rate", "field_magnitude", "speed", "direction_window"):
            positive(getattr(self, name), name)
        for name in ("guidance_gain", "finish_tolerance", "lookahead"):
            positive(getattr(self, name), name, allow_zero=True)
        positive(self.search_window, "search_window")
        if not isinstance(self.zero_gradient, bool):
            raise ConfigError(f"zero_gradient must be true or false, got {self.zero_gradient!r}")
        check_fault_and_rate_settings(self)

    @property
    def samples_per_period(self) -> int:
        """int: Field samples per control period."""
        return int(round(self.field_rate / self.control_rate))

    @classmethod
    def from_loop(cls, loop: Any, **changes: Any) -> RuntimeConfig3D:
        """The settings of a :class:`~helixopt.sim.loop3d.LoopConfig3D` (and ``changes``)."""
        names = {f.name for f in fields(cls)}
        base = {k: v for k, v in asdict(loop).items() if k in names}
        return cls(**{**base, **changes})

    def to_dict(self) -> dict[str, Any]:
        """The settings as a JSON-safe dict (the bundle's ``runtime`` table)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], *, where: str = "runtime") -> RuntimeConfig3D:
        """Build from a complete mapping: a missing or unknown key raises, naming it."""
        if not isinstance(values, Mapping):
            raise ConfigError(f"{where} must be a table, got {type(values).__name__}")
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise ConfigError(f"{where}: unknown keys {unknown}; known: {sorted(known)}")
        missing = sorted(set(known) - set(values))
        if missing:
            raise ConfigError(
                f"{where} lacks the keys {missing}: every runtime setting is part of the design "
                "(none takes a default at load); write the bundle again"
            )
        for k, v in values.items():
            want = known[k].default
            ok = (
                isinstance(v, bool)
                if isinstance(want, bool)
                else isinstance(v, str)
                if isinstance(want, str)
                else isinstance(v, int | float) and not isinstance(v, bool)
            )
            if not ok:
                raise ConfigError(f"{where}.{k} must be {type(want).__name__}, got {v!r}")
        try:
            return cls(**dict(values))
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from None


class TableMap3D:
    """The tabulated inverse map as :class:`~helixopt.control.baselines3d.Feedforward3D` takes it.

    Parameters
    ----------
    table : InverseTable3D
        The map at the design speed.
    """

    def __init__(self, table: InverseTable3D) -> None:
        self._table = table
        self.speed = float(table.speed)

    def predict(self, directions: Any, speed: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Command azimuth, elevation (rad) and frequency (Hz) at the table's speed."""
        return self._table.predict(directions, speed)

    def table(self, speed: float) -> InverseTable3D:
        """The table itself (the runtime's fast look-up); another speed raises ConfigError."""
        if not math.isclose(float(speed), self.speed, rel_tol=1e-9):
            raise ConfigError(
                f"the bundle's feedforward is tabulated at {self.speed!r} m/s, not {speed!r}"
            )
        return self._table


@dataclass(frozen=True)
class _Parts3D:
    coils: CoilSystem
    config: RuntimeConfig3D
    table: InverseTable3D


@dataclass(frozen=True, eq=False)
class Bundle3D:
    """A 3-D design: its manifest and arrays, validated whole on creation."""

    manifest: dict[str, Any]
    arrays: dict[str, np.ndarray] = field(repr=False)
    _parts: _Parts3D = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_parts", validate3d(self.manifest, self.arrays, "manifest"))

    @property
    def n_coils(self) -> int:
        """int: The coil count the bundle allocates for."""
        return int(self._parts.coils.n_coils)

    @property
    def stage(self) -> str:
        """str: ``"feedforward"`` or ``"d2oic"``."""
        return str(self.manifest["stage"])

    @property
    def robot_length(self) -> float:
        """float: Body length, m."""
        return float(self.manifest["robot"]["length_m"])

    @property
    def chirality(self) -> int:
        """int: The robot's handedness, +1 or −1."""
        return int(self.manifest["robot"]["chirality"])

    def config(self) -> RuntimeConfig3D:
        """The runtime settings."""
        return self._parts.config

    def coils(self) -> CoilSystem:
        """The coil system with its calibration and limits."""
        return self._parts.coils

    def table(self) -> InverseTable3D:
        """The tabulated inverse map."""
        return self._parts.table

    def controller(self) -> Feedforward3D:
        """A new controller: ``Feedforward3D`` (stage 1) or ``D2OIC3D`` (stage 2)."""
        return build_controller3d(self.manifest, self._parts)

    def describe(self) -> str:
        """A short text of what the bundle runs, its certificates and fault settings (the 3-D
        ``helixopt inspect``)."""
        m, coils = self.manifest, self._parts.coils
        r, ff, fb = m["runtime"], m["feedforward"], m["feedback"]
        rob = m["robot"]
        lines = [
            f"helixopt 3-D controller bundle v{m['format_version']} ({m['stage']}), "
            f"created {m['created_utc']}",
            f"robot        {rob['name']}, body length {rob['length_m'] * 1e6:g} um, density "
            f"{rob['density_kg_per_m3']:g} kg/m3, chirality {rob['chirality']:+d}",
            f"coils        {coils.n_coils} ({coils.kind}), max field {coils.max_field * 1e3:g} mT",
            f"rates        control {r['control_rate']:g} Hz, field {r['field_rate']:g} Hz; "
            f"field {r['field_magnitude'] * 1e3:g} mT, zero gradient {r['zero_gradient']}",
            f"guidance     k = {r['guidance_gain']:g} 1/s, v_f = {r['speed'] * 1e6:.3g} um/s",
            f"feedforward  inverse map table {ff['n_azimuth']} x {ff['n_elevation']} "
            "(azimuth x elevation)",
        ]
        if fb is None:
            lines.append("feedback     none (stage 1)")
        else:
            lim = fb["azimuth"]["limit_rad"]
            for k in _LOOPS:
                theta = [round(v, 4) for v in fb[k]["theta"]]
                lines.append(f"feedback     {k:<9} VRFT theta = {theta}, authority ±{lim} rad")
        for k, c in (m["certificate"] or {}).items():
            lines.append(f"certificate  {k:<9} {c.get('headline', '')}")
        lines.append(
            f"faults       stale after {r['stale_after_s']:g} s, frozen after "
            f"{r['frozen_frames']} frames, outlier gate {r['gate_sigma']:g} sigma of "
            f"{r['gate_position_noise'] * 1e6:g} um, allocation policy {r['allocation_policy']}"
        )
        return "\n".join(lines)

    def write(self, folder: str | Path) -> Path:
        """Write the bundle folder, replacing an existing one whole; return its path."""
        with replace_folder(folder, owned=BUNDLE_FILES) as tmp:
            tmp = Path(tmp)
            tmp.mkdir(parents=True, exist_ok=True)
            (tmp / ARRAYS).write_bytes(_npz_bytes(self.arrays))
            text = dumps(self.manifest, indent=2, sort_keys=True) + "\n"
            (tmp / MANIFEST).write_text(text, encoding="utf-8")
        return Path(folder)


def build_controller3d(m: Mapping[str, Any], parts: _Parts3D) -> Feedforward3D:
    """The controller of a validated 3-D manifest."""
    cfg = parts.config
    ff = TableMap3D(parts.table)
    fb = m["feedback"]
    if fb is None:
        return Feedforward3D(ff, cfg.speed)
    dt = 1.0 / cfg.control_rate
    az, el = (_Coefficients(fb[k]["b"], fb[k]["a"], fb[k]["dt_s"]) for k in _LOOPS)
    return D2OIC3D(
        ff,
        az,
        el,
        speed=cfg.speed,
        dt=dt,
        feedback_limit=fb["azimuth"]["limit_rad"],
        reference_delay=fb["reference_delay_ticks"],
    )


# ------------------------------------------------------------------------------------------------
# Building
# ------------------------------------------------------------------------------------------------
def _table_arrays(table: InverseTable3D) -> dict[str, np.ndarray]:
    """The table's grids and values (the grids as :meth:`InverseMap3D.table` lays them)."""
    az = np.linspace(-math.pi, math.pi, table._na)
    el = np.linspace(-math.pi / 2, math.pi / 2, table._ne)
    if (az[0], az[1] - az[0], el[0], el[1] - el[0]) != (table._a0, table._da, table._e0, table._de):
        raise ConfigError("the inverse table's grid is not InverseMap3D.table's uniform grid")
    return {"ff_azimuth": az, "ff_elevation": el, "ff_values": np.asarray(table._v, dtype=float)}


def _robot_dict(robot: Any, density: float) -> dict[str, Any]:
    out: dict[str, Any] = {"name": str(getattr(robot, "name", type(robot).__name__))}
    for name in ("length", "radius", "pitch", "turns", "filament_radius"):
        v = getattr(robot, name, None)
        if v is not None:
            out[name if name == "turns" else f"{name}_m"] = float(v)
    out["chirality"] = int(getattr(robot, "chirality", 1))
    out["density_kg_per_m3"] = float(positive(density, "robot_density"))
    return out


def _loop_entry(result: Any, dt: float, limit: float | None, order: int) -> dict[str, Any]:
    coeffs = _Coefficients(*_num_den(result), dt)
    lc = LinearController(coeffs, dt=dt)
    return {
        "b": [float(v) for v in lc.b],
        "a": [float(v) for v in lc.a],
        "dt_s": float(dt),
        "limit_rad": None if limit is None else float(limit),
        "theta": [float(v) for v in np.ravel(result.theta)],
        "basis": basis_dict({"class": "extended_pid", "order": int(order)}),
    }


def _num_den(result: Any) -> tuple[list[float], list[float]]:
    tf = result.controller
    num = np.atleast_1d(np.squeeze(np.asarray(tf.num[0][0], dtype=float)))
    den = np.atleast_1d(np.squeeze(np.asarray(tf.den[0][0], dtype=float)))
    return num.tolist(), den.tolist()


def _reference_delay(study: Any) -> int:
    """The study's feedback reference delay, ticks (``Study3D``'s rule: default half the
    loop's ``direction_window``)."""
    if study.reference_delay is not None:
        return int(study.reference_delay)
    return int(round(0.5 * study.loop.direction_window * study.loop.control_rate))


def bundle3d_from_design(
    design: Any,
    study: Any,
    *,
    robot: Any,
    coils: CoilSystem,
    robot_density: float,
    config: RuntimeConfig3D | None = None,
    feedback: bool = True,
    n_azimuth: int = 145,
    n_elevation: int = 73,
    provenance: Mapping[str, Any] | None = None,
) -> Bundle3D:
    """The bundle of a :class:`~helixopt.studies.three_d.Design3D`.

    Parameters
    ----------
    design : Design3D
        The inverse map and the two VRFT loops (with their certificates).
    study : Study3D
        Its settings (loop, feedback authority, reference delay, VRFT order).
    robot : Robot
        The robot designed for (name, geometry, ``chirality``).
    coils : CoilSystem
        The coil system the currents are allocated on.
    robot_density : float
        kg/m³.
    config : RuntimeConfig3D, optional
        Default: :meth:`RuntimeConfig3D.from_loop` of ``study.loop``.
    feedback : bool, optional
        ``False``: stage 1 (the feedforward alone).
    n_azimuth, n_elevation : int, optional
        The table's grid (that of the in-memory controller by default).
    provenance : mapping, optional
        ``card`` and ``data_files``.
    """
    from helixopt import __version__  # the package root is no layer: its version only

    cfg = RuntimeConfig3D.from_loop(study.loop) if config is None else config
    table = design.inverse_map.table(cfg.speed, n_azimuth=n_azimuth, n_elevation=n_elevation)
    arrays = _table_arrays(table)
    dt = 1.0 / cfg.control_rate
    fb: dict[str, Any] | None = None
    cert: dict[str, Any] | None = None
    if feedback:
        loops = {"azimuth": design.azimuth_loop, "elevation": design.elevation_loop}
        entries: dict[str, Any] = {
            k: _loop_entry(r, dt, study.feedback_limit, study.vrft_order) for k, r in loops.items()
        }
        cert = {
            k: {**jsonable(certificate_dict(r.certificate)), "theta": entries[k]["theta"]}
            for k, r in loops.items()
        }
        fb = {**entries, "reference_delay_ticks": _reference_delay(study)}
    prov = provenance or {}
    manifest = {
        "format": BUNDLE_FORMAT,
        "format_version": BUNDLE_FORMAT_VERSION,
        "dimension": DIMENSION,
        "created_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "stage": "d2oic" if feedback else "feedforward",
        "robot": _robot_dict(robot, robot_density),
        "n_coils": int(coils.n_coils),
        "coil_system": coils_to_dict(coils),
        "runtime": jsonable(cfg.to_dict()),
        "feedforward": {
            "kind": FF_KIND,
            "speed_m_per_s": float(cfg.speed),
            "n_azimuth": int(n_azimuth),
            "n_elevation": int(n_elevation),
        },
        "feedback": fb,
        "certificate": cert,
        "provenance": {
            "helixopt_version": __version__,
            "card": prov.get("card"),
            "data_files": jsonable(prov.get("data_files", {})),
        },
    }
    manifest["arrays_sha256"] = hashlib.sha256(_npz_bytes(arrays)).hexdigest()
    return Bundle3D(manifest, arrays)


def write_bundle3d(design: Any, folder: str | Path, study: Any, **kwargs: Any) -> Path:
    """Write the bundle of ``design`` (see :func:`bundle3d_from_design`) to ``folder``."""
    return bundle3d_from_design(design, study, **kwargs).write(folder)


# ------------------------------------------------------------------------------------------------
# Validation
# ------------------------------------------------------------------------------------------------
_NUM = (int, float)
_NULL = type(None)
_SCHEMA: dict[str, tuple[type, ...]] = {
    "format": (str,),
    "format_version": (int,),
    "dimension": (int,),
    "created_utc": (str,),
    "stage": (str,),
    "robot": (dict,),
    "n_coils": (int,),
    "coil_system": (dict,),
    "runtime": (dict,),
    "feedforward": (dict,),
    "feedback": (dict, _NULL),
    "certificate": (dict, _NULL),
    "provenance": (dict,),
    "arrays_sha256": (str,),
}
_ROBOT = {"name": (str,), "length_m": _NUM, "chirality": (int,), "density_kg_per_m3": _NUM}
_ROBOT_OPTIONAL = {"radius_m": _NUM, "pitch_m": _NUM, "turns": _NUM, "filament_radius_m": _NUM}
_FF = {"kind": (str,), "speed_m_per_s": _NUM, "n_azimuth": (int,), "n_elevation": (int,)}
_FB = {"azimuth": (dict,), "elevation": (dict,), "reference_delay_ticks": (int,)}


def check_dimension(m: Mapping[str, Any], where: str) -> None:
    """Refuse a 2-D bundle (no ``dimension`` key) and another format, naming the loader."""
    if not isinstance(m, Mapping) or "dimension" not in m:
        raise ConfigError(
            f"{where}: a 2-D controller bundle (no 'dimension' key): load it with "
            "helixopt.runtime.Runtime.load, or write a 3-D bundle with write_bundle3d"
        )
    if m.get("format") != BUNDLE_FORMAT or m.get("format_version") != BUNDLE_FORMAT_VERSION:
        raise ConfigError(
            f"{where}: format {m.get('format')!r} version {m.get('format_version')!r}, expected "
            f"{BUNDLE_FORMAT!r} version {BUNDLE_FORMAT_VERSION}; write the bundle again"
        )
    if m["dimension"] != DIMENSION or isinstance(m["dimension"], bool):
        raise ConfigError(f"{where}.dimension must be 3, got {m['dimension']!r}")


def validate3d(m: Mapping[str, Any], arrays: Mapping[str, np.ndarray], where: str) -> _Parts3D:
    """Every key, type, shape and agreement of a 3-D bundle; build what it runs.

    Raises
    ------
    ConfigError
        The first thing wrong, named by its key path.
    """
    check_dimension(m, where)
    _keys(m, _SCHEMA, where)
    if m["stage"] not in STAGES:
        raise ConfigError(f"{where}.stage must be one of {STAGES}, got {m['stage']!r}")
    _keys(m["robot"], _ROBOT, f"{where}.robot", _ROBOT_OPTIONAL)
    for key in ("length_m", "density_kg_per_m3"):
        v = m["robot"][key]
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(f"{where}.robot.{key} must be finite and > 0, got {v!r}")
    if m["robot"]["chirality"] not in (-1, 1):
        raise ConfigError(f"{where}.robot.chirality must be 1 or -1, got {m['robot']['chirality']}")
    coils = _check_coils(m, where)
    config = RuntimeConfig3D.from_dict(m["runtime"], where=f"{where}.runtime")
    table = _check_table(m["feedforward"], arrays, config, where)
    if (m["feedback"] is None) != (m["stage"] == "feedforward"):
        raise ConfigError(f"{where}: stage {m['stage']!r} does not match its feedback")
    _check_loops(m, config, where)
    _check_provenance(m["provenance"], f"{where}.provenance")
    parts = _Parts3D(coils, config, table)
    try:
        build_controller3d(m, parts)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from exc
    return parts


def _check_table(
    ff: Mapping[str, Any], arrays: Mapping[str, np.ndarray], cfg: RuntimeConfig3D, where: str
) -> InverseTable3D:
    _keys(ff, _FF, f"{where}.feedforward")
    if ff["kind"] != FF_KIND:
        raise ConfigError(f"{where}.feedforward.kind must be {FF_KIND!r}, got {ff['kind']!r}")
    if not math.isclose(float(ff["speed_m_per_s"]), cfg.speed, rel_tol=1e-9):
        raise ConfigError(
            f"{where}.feedforward.speed_m_per_s {ff['speed_m_per_s']!r} is not runtime.speed "
            f"{cfg.speed!r}: the table is the map at the guidance's speed"
        )
    n = {-1: ff["n_azimuth"], -2: ff["n_elevation"]}
    if min(n.values()) < 2:
        raise ConfigError(f"{where}.feedforward: n_azimuth and n_elevation must be >= 2")
    if sorted(arrays) != sorted(ARRAY_SHAPES_3D):
        raise ConfigError(
            f"{where}: arrays.npz holds {sorted(arrays)}, expected {sorted(ARRAY_SHAPES_3D)}"
        )
    for name, shape in ARRAY_SHAPES_3D.items():
        a = np.asarray(arrays[name])
        want = tuple(n.get(s, s) for s in shape)
        if a.dtype != np.float64 or a.shape != want:
            raise ConfigError(
                f"{where}: arrays.npz:{name} is {a.dtype} {a.shape}, expected float64 {want}"
            )
        if not np.all(np.isfinite(a)):
            raise ConfigError(f"{where}: arrays.npz:{name} contains NaN or Inf")
    for name, half in (("ff_azimuth", math.pi), ("ff_elevation", math.pi / 2)):
        grid = np.linspace(-half, half, arrays[name].size)
        if not np.allclose(arrays[name], grid, rtol=0.0, atol=1e-12):
            raise ConfigError(
                f"{where}: arrays.npz:{name} must be the uniform grid over [-{half:.6g}, "
                f"{half:.6g}] rad (InverseMap3D.table's)"
            )
    return InverseTable3D(
        float(ff["speed_m_per_s"]),
        arrays["ff_azimuth"],
        arrays["ff_elevation"],
        arrays["ff_values"],
    )


def _check_loops(m: Mapping[str, Any], config: RuntimeConfig3D, where: str) -> None:
    fb, cert = m["feedback"], m["certificate"]
    if fb is None:
        if cert is not None:
            raise ConfigError(f"{where}.certificate must be null without feedback (stage 1)")
        return
    _keys(fb, _FB, f"{where}.feedback")
    if fb["reference_delay_ticks"] < 0:
        raise ConfigError(f"{where}.feedback.reference_delay_ticks must be >= 0")
    for k in _LOOPS:
        _check_feedback(fb[k], config, f"{where}.feedback.{k}")  # type: ignore[arg-type]
    if fb["azimuth"]["limit_rad"] != fb["elevation"]["limit_rad"]:
        raise ConfigError(f"{where}.feedback: both loops must have the same limit_rad")
    if cert is None:
        return
    _keys(cert, {"azimuth": (dict,), "elevation": (dict,)}, f"{where}.certificate")
    for k in _LOOPS:
        c = cert[k]
        if "theta" not in c or not close(c["theta"], fb[k]["theta"]):
            raise ConfigError(
                f"{where}.certificate.{k}.theta {c.get('theta')} is not feedback.{k}.theta "
                f"{fb[k]['theta']}: the certificate is of another controller"
            )


# ------------------------------------------------------------------------------------------------
# Reading
# ------------------------------------------------------------------------------------------------
def load_bundle3d(folder: str | Path) -> Bundle3D:
    """Read and validate a 3-D bundle folder (the one validation of :class:`Runtime3D`).

    Raises
    ------
    ConfigError
        A missing or unreadable file, a 2-D bundle, invalid JSON, a missing, unknown or
        mistyped key, values that disagree, arrays that are pickled, too large, of the wrong
        shape or not the ones the checksum names; the message names the file and the key.
    """
    path = Path(folder)
    for pause in (*_REREAD_PAUSES_S, None):
        try:
            manifest, raw = _read_pair(path)
            break
        except _Reread as exc:
            if pause is None:
                raise ConfigError(str(exc)) from None
            time.sleep(pause)
    arrays = _read_arrays(raw, path / ARRAYS)
    try:
        return Bundle3D(manifest, arrays)
    except ConfigError as exc:
        raise ConfigError(f"{path / MANIFEST}: {exc}") from None


def _read_pair(folder: Path) -> tuple[dict[str, Any], bytes]:
    if not folder.is_dir():
        raise _Reread(f"{folder}: no such bundle folder (expected {MANIFEST} and {ARRAYS})")
    dfd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY) if _DIR_FD else None
    try:
        mpath = folder / MANIFEST
        text = _read_bounded(folder, MANIFEST, MAX_MANIFEST_BYTES, dfd)
        try:
            manifest = json.loads(text.decode("utf-8"), parse_constant=_no_constant)
        except (UnicodeDecodeError, ValueError) as exc:
            raise ConfigError(f"{mpath}: not valid JSON ({exc})") from exc
        check_dimension(manifest, str(mpath))
        raw = _read_bounded(folder, ARRAYS, MAX_ARRAYS_BYTES, dfd)
    finally:
        if dfd is not None:
            os.close(dfd)
    digest = hashlib.sha256(raw).hexdigest()
    if manifest.get("arrays_sha256") != digest:
        raise _Reread(
            f"{folder / ARRAYS}: its SHA-256 {digest[:16]}… is not the manifest's arrays_sha256: "
            "the file is truncated, altered or from another bundle"
        )
    return manifest, raw


def _read_arrays(raw: bytes, apath: Path) -> dict[str, np.ndarray]:
    want = sorted(f"{n}.npy" for n in ARRAY_SHAPES_3D)
    try:
        with zipfile.ZipFile(io.BytesIO(raw)) as z:
            infos = z.infolist()
            names = sorted(i.filename for i in infos)
            if names != want:
                raise ConfigError(f"{apath}: holds {names}, expected exactly {want}")
            if sum(i.file_size for i in infos) > MAX_ARRAYS_BYTES:
                raise ConfigError(f"{apath}: unpacks to more than {MAX_ARRAYS_BYTES} bytes")
            arrays = {}
            for info in infos:
                with z.open(info) as fh:
                    data = fh.read(info.file_size + 1)
                if len(data) != info.file_size:
                    raise ConfigError(f"{apath}: {info.filename} is not the size its header says")
                arr = np.lib.format.read_array(io.BytesIO(data), allow_pickle=False)
                arrays[info.filename[: -len(".npy")]] = arr
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{apath}: not a readable NPZ without pickles ({exc})") from exc
    return arrays
