"""The controller bundle: a designed controller as a folder of files a rig can load.

A bundle is a folder with two files:

``manifest.json``
    ``format`` (``"helixopt controller bundle"``), ``format_version`` (this code reads ≤ 1),
    ``created_utc``, ``stage`` (``"feedforward"``: SVR only, or ``"d2oic"``: SVR + VRFT
    feedback), ``robot`` (name and geometry, m), ``n_coils``, ``coil_system`` (the calibration
    itself: the field model's parameters, limits, resistances), ``limits`` (``max_current_A``
    per coil, ``max_field_T``), ``runtime`` (rates in Hz, field frequency in Hz and magnitude in
    T, allocation policy, heading window in s and estimator, guidance gain in 1/s, form, speed in
    m/s, finish tolerance in m), ``feedforward`` (kernel and its parameters, table size),
    ``feedback`` (``null`` or: the difference equation's ``b``, ``a``, ``dt_s``, the feedback
    authority ``limit_rad``, the VRFT coefficients ``theta`` and basis), ``certificate`` (the
    VRFT stability certificate), ``provenance`` (helixopt version, the card's text, the SHA-256
    of every data file the design read), and ``arrays_sha256``.
``arrays.npz``
    ``ff_support_vectors`` (n_sv, 2), ``ff_dual_coef`` (2, n_sv), ``ff_intercept`` (2,):
    float64 arrays, read with ``allow_pickle=False``.

Loading validates every key, type, shape and the arrays' checksum and raises
:class:`~helixopt.core.exceptions.ConfigError` naming what is wrong (a malformed, truncated or
newer-version bundle); nothing in a bundle is executed. Writing goes to a temporary folder that
is renamed when complete; a bundle written, loaded and written again is byte-identical apart
from ``created_utc``.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import io
import json
import math
import os
import shutil
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from helixopt.control.controllers import D2OIC, HeadingController, SVRFeedforward
from helixopt.core.exceptions import ConfigError
from helixopt.hardware.system import CoilSystem
from helixopt.runtime.config import RuntimeConfig
from helixopt.runtime.feedforward import KernelDirectionMap

__all__ = [
    "BUNDLE_FORMAT",
    "BUNDLE_FORMAT_VERSION",
    "Bundle",
    "load_bundle",
    "coils_to_dict",
    "coils_from_dict",
]

BUNDLE_FORMAT = "helixopt controller bundle"
BUNDLE_FORMAT_VERSION = 1
MANIFEST = "manifest.json"
ARRAYS = "arrays.npz"
STAGES = ("feedforward", "d2oic")

#: A fixed time stamp for the members of ``arrays.npz``, so equal arrays give equal bytes.
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)

#: Manifest ``runtime`` keys (units in the names) of the :class:`RuntimeConfig` fields.
_RUNTIME_KEYS = {
    "control_rate": "control_rate_Hz",
    "field_rate": "field_rate_Hz",
    "field_frequency": "field_frequency_Hz",
    "field_magnitude": "field_magnitude_T",
    "allocation_policy": "allocation_policy",
    "heading_window": "heading_window_s",
    "heading_estimator": "heading_estimator",
    "heading_position_noise": "heading_position_noise_m",
    "heading_accel_psd": "heading_accel_psd_m2_per_s3",
    "guidance_gain": "guidance_gain_per_s",
    "guidance_form": "guidance_form",
    "speed": "speed_m_per_s",
    "finish_tolerance": "finish_tolerance_m",
    "search_window": "search_window_m",
    "stale_after_s": "stale_after_s",
    "frozen_frames": "frozen_frames",
    "gate_speed_factor": "gate_speed_factor",
    "gate_position_noise": "gate_position_noise_m",
    "gate_sigma": "gate_sigma",
    "reacquire_frames": "reacquire_frames",
}

_ARRAY_SHAPES = {"ff_support_vectors": (-1, 2), "ff_dual_coef": (2, -1), "ff_intercept": (2,)}


# ------------------------------------------------------------------------------------------------
# Coil systems as JSON
# ------------------------------------------------------------------------------------------------
def coils_to_dict(coils: Any) -> dict[str, Any]:
    """The coil system as a JSON-able dict, its calibration included (``CoilSystem.to_dict``)."""
    if not isinstance(coils, CoilSystem):
        raise ConfigError(f"coils must be a helixopt CoilSystem, got {type(coils).__name__}")
    return coils.to_dict()


def coils_from_dict(d: Mapping[str, Any], *, where: str = "coil_system") -> CoilSystem:
    """The coil system of :func:`coils_to_dict`'s output (validated by its constructor)."""
    try:
        return CoilSystem.from_dict(d)
    except (TypeError, ValueError, KeyError) as exc:
        raise ConfigError(f"{where}: {exc}") from exc


# ------------------------------------------------------------------------------------------------
# The bundle
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Bundle:
    """A designed controller: its manifest (JSON) and arrays, validated.

    Build one with :meth:`from_design`, write it with :meth:`write`, read it with
    :func:`load_bundle`, run it with :meth:`helixopt.runtime.runtime.Runtime.load`.
    """

    manifest: dict[str, Any]
    arrays: dict[str, np.ndarray] = field(repr=False)

    def __post_init__(self) -> None:
        _validate(self.manifest, self.arrays, "bundle")

    # -- building ------------------------------------------------------------------------------
    @classmethod
    def from_design(
        cls,
        *,
        robot: Any,
        coils: Any,
        config: RuntimeConfig,
        feedforward: KernelDirectionMap,
        table_size: int | None = 4096,
        feedback: Any = None,
        feedback_limit: float | None = 1.2,
        vrft: Mapping[str, Any] | None = None,
        certificate: Mapping[str, Any] | None = None,
        provenance: Mapping[str, Any] | None = None,
        experiment: Mapping[str, Any] | None = None,
    ) -> Bundle:
        """A bundle of a feedforward (stage 1) or a full D²-OIC design (stage 2).

        Parameters
        ----------
        robot : Robot
            The robot designed for (its name and geometry are recorded).
        coils : EightCoilSystem or CoilSystem
            The coil system and calibration the currents are allocated with.
        config : RuntimeConfig
            Rates, field and guidance settings.
        feedforward : KernelDirectionMap
            The SVR inverse model.
        table_size : int or None, optional
            Tabulation of the feedforward at run time (see ``SVRFeedforward``).
        feedback : LinearController, optional
            The linear feedback (stage 2), e.g. ``LinearController(vrft_result, dt=...)``.
        feedback_limit : float or None, optional
            The feedback authority, rad (stage 2).
        vrft : mapping, optional
            ``theta`` and ``basis`` of the VRFT design (recorded).
        certificate : mapping, optional
            The VRFT certificate as JSON-safe values.
        provenance : mapping, optional
            ``card`` (text) and ``data_files`` (role → ``{"path", "sha256"}``).
        experiment : mapping, optional
            The VRFT experiment's settings (``duration_s``, ``hold_s``, ``step_rad``, ``seed``,
            ``instruments``), read by ``helixopt protocol vrft``.
        """
        from helixopt import __version__  # the package root is no layer: its version only

        fb = None
        if feedback is not None:
            fb = {
                "b": [float(v) for v in feedback.b],
                "a": [float(v) for v in feedback.a],
                "dt_s": float(feedback.dt),
                "limit_rad": None if feedback_limit is None else float(feedback_limit),
                "theta": [float(v) for v in (vrft or {}).get("theta", [])],
                "basis": str((vrft or {}).get("basis", "")),
            }
        rcfg = config.to_dict()
        manifest = {
            "format": BUNDLE_FORMAT,
            "format_version": BUNDLE_FORMAT_VERSION,
            "created_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "stage": "feedforward" if fb is None else "d2oic",
            "robot": _robot_dict(robot),
            "n_coils": int(coils.n_coils),
            "coil_system": coils_to_dict(coils),
            "limits": {
                "max_current_A": [float(v) for v in np.asarray(coils.max_current)],
                "max_field_T": float(coils.max_field),
            },
            "runtime": {_RUNTIME_KEYS[k]: v for k, v in rcfg.items()},
            "feedforward": {**feedforward.to_manifest(), "table_size": table_size},
            "feedback": fb,
            "experiment": None if experiment is None else _json_safe(experiment),
            "certificate": None if certificate is None else _json_safe(certificate),
            "provenance": {
                "helixopt_version": __version__,
                "card": (provenance or {}).get("card"),
                "data_files": _json_safe((provenance or {}).get("data_files", {})),
            },
        }
        arrays = feedforward.arrays()
        manifest["arrays_sha256"] = hashlib.sha256(_npz_bytes(arrays)).hexdigest()
        return cls(manifest, arrays)

    # -- properties ----------------------------------------------------------------------------
    @property
    def n_coils(self) -> int:
        """int: The coil count the bundle allocates for."""
        return int(self.manifest["n_coils"])

    @property
    def stage(self) -> str:
        """str: ``"feedforward"`` (SVR only) or ``"d2oic"`` (SVR + VRFT feedback)."""
        return str(self.manifest["stage"])

    @property
    def robot_length(self) -> float:
        """float: The robot's body length, m."""
        return float(self.manifest["robot"]["length_m"])

    def config(self) -> RuntimeConfig:
        """The runtime settings."""
        inv = {v: k for k, v in _RUNTIME_KEYS.items()}
        return RuntimeConfig.from_dict(
            {inv[k]: v for k, v in self.manifest["runtime"].items()}, where="manifest.runtime"
        )

    def coils(self) -> Any:
        """The coil system (with its calibration)."""
        return coils_from_dict(self.manifest["coil_system"], where="manifest.coil_system")

    def feedforward(self) -> KernelDirectionMap:
        """The SVR inverse model."""
        ff = self.manifest["feedforward"]
        a = self.arrays
        return KernelDirectionMap(
            ff["kernel"],
            ff["gamma"],
            ff["degree"],
            ff["coef0"],
            a["ff_support_vectors"],
            a["ff_dual_coef"],
            a["ff_intercept"],
        )

    def controller(self) -> HeadingController:
        """The heading controller: ``SVRFeedforward`` (stage 1) or ``D2OIC`` (stage 2)."""
        cfg = self.config()
        dt = 1.0 / cfg.control_rate
        table = self.manifest["feedforward"]["table_size"]
        imap = self.feedforward()
        fb = self.manifest["feedback"]
        if fb is None:
            return SVRFeedforward(imap, dt=dt, table_size=table)
        tf = _Coefficients(fb["b"], fb["a"], fb["dt_s"])
        return D2OIC(imap, tf, dt=dt, table_size=table, feedback_limit=fb["limit_rad"])

    # -- files ---------------------------------------------------------------------------------
    def write(self, folder: str | Path) -> Path:
        """Write the bundle folder (temporary name, renamed when complete); return its path."""
        folder = Path(folder)
        tmp = folder.with_name(f".{folder.name}.partial")
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
        (tmp / ARRAYS).write_bytes(_npz_bytes(self.arrays))
        text = json.dumps(self.manifest, indent=2, sort_keys=True, allow_nan=False) + "\n"
        (tmp / MANIFEST).write_text(text, encoding="utf-8")
        if folder.exists():
            shutil.rmtree(folder)
        os.replace(tmp, folder)
        return folder

    def describe(self) -> str:
        """A short text of what the bundle holds (``helixopt inspect BUNDLE``)."""
        m = self.manifest
        r = m["runtime"]
        ff = m["feedforward"]
        lines = [
            f"helixopt controller bundle v{m['format_version']} ({m['stage']}), "
            f"created {m['created_utc']}",
            f"robot        {m['robot']['name']}, body length {m['robot']['length_m'] * 1e6:g} um",
            f"coils        {m['n_coils']} ({m['coil_system'].get('kind')}), max current "
            f"{max(m['limits']['max_current_A']):g} A, "
            f"max field {m['limits']['max_field_T'] * 1e3:g} mT",
            f"rates        control {r['control_rate_Hz']:g} Hz, field {r['field_rate_Hz']:g} Hz; "
            f"field {r['field_frequency_Hz']:g} Hz x {r['field_magnitude_T'] * 1e3:g} mT",
            f"guidance     {r['guidance_form']}, k = {r['guidance_gain_per_s']:g} 1/s, "
            f"v_f = {r['speed_m_per_s'] * 1e6:.3g} um/s",
            f"feedforward  SVR {ff['kernel']} (gamma {ff['gamma']:g}), "
            f"{ff['n_support']} support vectors",
        ]
        fb = m["feedback"]
        if fb is None:
            lines.append("feedback     none (stage 1: run `helixopt protocol vrft` next)")
        else:
            lim = "none" if fb["limit_rad"] is None else f"±{fb['limit_rad']:g} rad"
            lines.append(
                f"feedback     VRFT theta = {[round(v, 4) for v in fb['theta']]}, authority {lim}"
            )
        cert = m["certificate"] or {}
        if cert:
            keys = ("delta_hinf", "delta_n", "small_gain")
            lines.append("certificate  " + ", ".join(f"{k} = {cert[k]}" for k in keys if k in cert))
        prov = m["provenance"]
        lines.append(f"provenance   helixopt {prov['helixopt_version']}")
        for role, f in sorted((prov.get("data_files") or {}).items()):
            lines.append(f"  {role:<12} {f.get('path')}  sha256 {str(f.get('sha256'))[:16]}…")
        return "\n".join(lines)


@dataclass(frozen=True)
class _Coefficients:
    """A discrete transfer function as the difference equation's coefficients (``num``/``den``
    in descending powers of z, ``dt`` in s), what :class:`LinearController` reads."""

    num: list[float]
    den: list[float]
    dt: float


def _robot_dict(robot: Any) -> dict[str, Any]:
    out: dict[str, Any] = {"name": str(getattr(robot, "name", type(robot).__name__))}
    for name in ("length", "radius", "pitch", "turns", "filament_radius"):
        v = getattr(robot, name, None)
        if v is not None:
            out[name if name == "turns" else f"{name}_m"] = float(v)
    return out


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        return _json_safe(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    return obj


def _npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    """``arrays`` as NPZ bytes with fixed member time stamps (equal arrays → equal bytes)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as z:
        for name in sorted(arrays):
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(arrays[name], dtype=np.float64))
            z.writestr(zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_DATE), member.getvalue())
    return buf.getvalue()


# ------------------------------------------------------------------------------------------------
# Loading and validation
# ------------------------------------------------------------------------------------------------
def load_bundle(folder: str | Path) -> Bundle:
    """Read and validate a bundle folder.

    Raises
    ------
    ConfigError
        A missing or unreadable file, invalid JSON, another format, a newer
        ``format_version``, a missing or mistyped key, arrays that are truncated, pickled, of
        the wrong shape or not the ones the manifest's checksum names.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ConfigError(f"{folder}: no such bundle folder (expected {MANIFEST} and {ARRAYS})")
    mpath, apath = folder / MANIFEST, folder / ARRAYS
    for p in (mpath, apath):
        if not p.is_file():
            raise ConfigError(f"{folder}: the bundle lacks {p.name}")
    try:
        manifest = json.loads(mpath.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ConfigError(f"{mpath}: not valid JSON ({exc})") from exc
    if not isinstance(manifest, dict):
        raise ConfigError(f"{mpath}: the manifest must be a JSON object")
    _check_format(manifest, str(mpath))
    raw = apath.read_bytes()
    digest = hashlib.sha256(raw).hexdigest()
    if manifest.get("arrays_sha256") != digest:
        raise ConfigError(
            f"{apath}: its SHA-256 {digest[:16]}… is not the manifest's arrays_sha256 "
            f"{str(manifest.get('arrays_sha256'))[:16]}…: the file is truncated, altered or "
            "from another bundle"
        )
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            arrays = {k: np.array(z[k]) for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise ConfigError(f"{apath}: not a readable NPZ without pickles ({exc})") from exc
    return Bundle(manifest, arrays)


def _check_format(m: Mapping[str, Any], where: str) -> None:
    if m.get("format") != BUNDLE_FORMAT:
        raise ConfigError(f"{where}: format is {m.get('format')!r}, not {BUNDLE_FORMAT!r}")
    v = m.get("format_version")
    if isinstance(v, bool) or not isinstance(v, int):
        raise ConfigError(f"{where}: format_version must be an integer, got {v!r}")
    if v > BUNDLE_FORMAT_VERSION:
        raise ConfigError(
            f"{where}: format_version {v} is newer than this helixopt reads "
            f"({BUNDLE_FORMAT_VERSION}); upgrade helixopt"
        )
    if v < 1:
        raise ConfigError(f"{where}: format_version must be >= 1, got {v}")


#: Required manifest keys and their JSON types (``None`` in a tuple: the value may be null).
_SCHEMA: dict[str, tuple[type, ...]] = {
    "created_utc": (str,),
    "stage": (str,),
    "robot": (dict,),
    "n_coils": (int,),
    "coil_system": (dict,),
    "limits": (dict,),
    "runtime": (dict,),
    "feedforward": (dict,),
    "feedback": (dict, type(None)),
    "certificate": (dict, type(None)),
    "experiment": (dict, type(None)),
    "provenance": (dict,),
    "arrays_sha256": (str,),
}
_FEEDFORWARD_KEYS = {
    "kind": (str,),
    "kernel": (str,),
    "gamma": (int, float),
    "degree": (int,),
    "coef0": (int, float),
    "n_support": (int,),
    "table_size": (int, type(None)),
}
_FEEDBACK_KEYS = {
    "b": (list,),
    "a": (list,),
    "dt_s": (int, float),
    "limit_rad": (int, float, type(None)),
    "theta": (list,),
    "basis": (str,),
}


def _keys(d: Mapping[str, Any], schema: Mapping[str, tuple[type, ...]], where: str) -> None:
    for key, types in schema.items():
        if key not in d:
            raise ConfigError(f"{where} lacks the key {key!r}")
        v = d[key]
        if isinstance(v, bool) or not isinstance(v, types):
            names = " or ".join("null" if t is type(None) else t.__name__ for t in types)
            raise ConfigError(f"{where}.{key} must be {names}, got {v!r}")


def _validate(m: Mapping[str, Any], arrays: Mapping[str, np.ndarray], where: str) -> None:
    """Every key, type and shape of a bundle; the arrays against the feedforward's size."""
    _check_format(m, where)
    _keys(m, _SCHEMA, where)
    if m["stage"] not in STAGES:
        raise ConfigError(f"{where}.stage must be one of {STAGES}, got {m['stage']!r}")
    _keys(m["robot"], {"name": (str,), "length_m": (int, float)}, f"{where}.robot")
    _keys(m["limits"], {"max_current_A": (list,), "max_field_T": (int, float)}, f"{where}.limits")
    n = m["n_coils"]
    if len(m["limits"]["max_current_A"]) != n:
        raise ConfigError(
            f"{where}.limits.max_current_A has {len(m['limits']['max_current_A'])} entries for "
            f"n_coils = {n}"
        )
    _keys(m["feedforward"], _FEEDFORWARD_KEYS, f"{where}.feedforward")
    if (m["feedback"] is None) != (m["stage"] == "feedforward"):
        raise ConfigError(
            f"{where}: stage {m['stage']!r} does not match feedback {m['feedback']!r}"
        )
    if m["feedback"] is not None:
        _keys(m["feedback"], _FEEDBACK_KEYS, f"{where}.feedback")
    missing = sorted(set(_ARRAY_SHAPES) - set(arrays))
    if missing:
        raise ConfigError(f"{where}: {ARRAYS} lacks the arrays {missing}")
    n_sv = m["feedforward"]["n_support"]
    for name, shape in _ARRAY_SHAPES.items():
        a = arrays[name]
        want = tuple(n_sv if s == -1 else s for s in shape)
        if a.dtype != np.float64 or a.shape != want:
            raise ConfigError(
                f"{where}: {ARRAYS}:{name} is {a.dtype} {a.shape}, expected float64 {want}"
            )
        if not np.all(np.isfinite(a)):
            raise ConfigError(f"{where}: {ARRAYS}:{name} contains NaN or Inf")
    unknown = {v for v in m["runtime"]} - set(_RUNTIME_KEYS.values())
    if unknown:
        raise ConfigError(f"{where}.runtime: unknown keys {sorted(unknown)}")
