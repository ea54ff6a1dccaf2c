"""The controller bundle: a designed controller as a folder of files a rig can load.

A bundle is a folder with two files:

``manifest.json``
    ``format`` (``"helixopt controller bundle"``), ``format_version`` (2), ``created_utc``,
    ``stage`` (``"feedforward"``: SVR only, or ``"d2oic"``: SVR + VRFT feedback), ``robot``
    (``name``, ``length_m`` and the other geometry it has, m), ``n_coils``, ``coil_system`` (the
    calibration itself: the field model's parameters and *the* limits, resistances), ``runtime``
    (every :class:`~helixopt.runtime.config.RuntimeConfig` setting, units in the key names),
    ``feedforward`` (kernel and its parameters, table size), ``feedback`` (``null`` or: the
    difference equation's ``b``, ``a``, ``dt_s``, the feedback authority ``limit_rad``, the VRFT
    coefficients ``theta`` and ``basis``: ``{"class": "extended_pid", "order": n}`` or
    ``{"class": "basis", "elements": [{"name", "num", "den"}, ...]}``), ``experiment`` (``null``
    or the VRFT experiment's ``duration_s``, ``hold_s``, ``step_rad``, ``seed``,
    ``instruments``), ``certificate`` (``null`` or the VRFT stability certificate, with the
    ``theta`` it certifies), ``provenance`` (``helixopt_version``, the ``card``'s text, the
    ``data_files`` read with their SHA-256), and ``arrays_sha256``.
``arrays.npz``
    ``ff_support_vectors`` (n_sv, 2), ``ff_dual_coef`` (2, n_sv), ``ff_intercept`` (2,):
    finite float64 arrays, read with ``allow_pickle=False``.

**One truth.** Every value exists once: the current and field limits are those of
``coil_system`` (format 1 also had a ``limits`` table, which could disagree with the one the
runtime enforced; format 1 bundles are refused with a message to re-run ``helixopt design``).
Every key is required and unknown keys are refused, at every level (no setting silently takes
a default at load). ``n_coils`` must equal the coil system's coil count (the currents' column
count); the feedback's ``b``/``a`` must be the controller that ``theta`` and ``basis`` give
(recomputed at load); the certificate's ``theta`` must be the feedback's; the coil system
must rebuild to exactly what the manifest says (a key its constructor would default or change
is refused). ``arrays.npz`` may unpack to at most :data:`MAX_ARRAYS_BYTES` (checked from the
zip headers before anything is decompressed), and must hold exactly the three arrays.

**One validation.** :func:`load_bundle` builds, at load, everything the runtime will run (coil
system, settings, feedforward, controller, allocator, heading estimator), so
:meth:`helixopt.runtime.Runtime.load` and ``helixopt inspect BUNDLE`` (which both call it) accept
and refuse the same bundles, and :meth:`Bundle.describe` prints the limits of the coil system
the runtime uses. Nothing in a bundle is executed. Errors are
:class:`~helixopt.core.exceptions.ConfigError` naming the file and key.

**Writing.** :meth:`Bundle.write` fills a new uniquely named folder beside the target and
swaps it in whole (:func:`helixopt.core.atomic.replace_folder`: an atomic exchange on Linux),
removing the old bundle only afterwards: a killed writer leaves the whole old bundle or the
whole new one, concurrent writers never collide (the last to swap wins). A reader verifies
``arrays_sha256`` and reads once more if the two files came from two generations of a bundle
being rewritten. The manifest is strict JSON (:mod:`helixopt.core.jsonio`: no ``NaN``). A bundle
written, loaded and written again is byte-identical apart from ``created_utc``.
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
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from helixopt.control.controllers import D2OIC, HeadingController, SVRFeedforward
from helixopt.core.atomic import replace_folder
from helixopt.core.exceptions import ConfigError
from helixopt.core.jsonio import dumps, jsonable
from helixopt.hardware.system import CoilSystem
from helixopt.runtime.config import RuntimeConfig
from helixopt.runtime.feedforward import KernelDirectionMap
from helixopt.runtime.heading import MotionEstimator
from helixopt.solvers.allocator import Allocator

__all__ = [
    "BUNDLE_FORMAT",
    "BUNDLE_FORMAT_VERSION",
    "MAX_ARRAYS_BYTES",
    "Bundle",
    "load_bundle",
    "basis_dict",
    "coils_to_dict",
    "coils_from_dict",
]

BUNDLE_FORMAT = "helixopt controller bundle"
BUNDLE_FORMAT_VERSION = 2
MANIFEST = "manifest.json"
ARRAYS = "arrays.npz"
BUNDLE_FILES = (MANIFEST, ARRAYS)
STAGES = ("feedforward", "d2oic")

#: Largest decompressed size of ``arrays.npz``, bytes: 64 MiB is ~1.3 million support vectors,
#: far beyond any design; a larger (or zip-bomb) file is refused before it is decompressed.
MAX_ARRAYS_BYTES = 64 * 2**20
#: Largest ``manifest.json``, bytes (it holds the card's text and the calibration).
MAX_MANIFEST_BYTES = 16 * 2**20
#: Pause before the one re-read of a bundle that was being rewritten while read, s.
_REREAD_PAUSE_S = 0.05

#: A fixed time stamp for the members of ``arrays.npz``, so equal arrays give equal bytes.
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)

#: Manifest ``runtime`` keys (units in the names) of :class:`RuntimeConfig` fields whose own
#: name carries no unit; every other field is written under its own name.
_RUNTIME_RENAMED = {
    "control_rate": "control_rate_Hz",
    "field_rate": "field_rate_Hz",
    "field_frequency": "field_frequency_Hz",
    "field_magnitude": "field_magnitude_T",
    "heading_window": "heading_window_s",
    "heading_position_noise": "heading_position_noise_m",
    "heading_accel_psd": "heading_accel_psd_m2_per_s3",
    "guidance_gain": "guidance_gain_per_s",
    "speed": "speed_m_per_s",
    "finish_tolerance": "finish_tolerance_m",
    "search_window": "search_window_m",
    "gate_position_noise": "gate_position_noise_m",
}
_RUNTIME_KEYS = {f.name: _RUNTIME_RENAMED.get(f.name, f.name) for f in fields(RuntimeConfig)}

_ARRAY_SHAPES = {"ff_support_vectors": (-1, 2), "ff_dual_coef": (2, -1), "ff_intercept": (2,)}

#: Frequencies (rad/sample) at which the feedback is compared with the one θ and the basis give.
_CHECK_W = np.linspace(0.05, 3.0, 16)
#: Relative agreement required of the recomputed feedback and of the rebuilt coil system.
_RTOL = 1e-9


# ------------------------------------------------------------------------------------------------
# Coil systems and VRFT bases as JSON
# ------------------------------------------------------------------------------------------------
def coils_to_dict(coils: Any) -> dict[str, Any]:
    """The coil system as a JSON-able dict, its calibration included (``CoilSystem.to_dict``)."""
    if not isinstance(coils, CoilSystem):
        raise ConfigError(f"coils must be a helixopt CoilSystem, got {type(coils).__name__}")
    return jsonable(coils.to_dict())


def coils_from_dict(d: Mapping[str, Any], *, where: str = "coil_system") -> CoilSystem:
    """The coil system of :func:`coils_to_dict`'s output (validated by its constructor)."""
    try:
        return CoilSystem.from_dict(d)
    except (TypeError, ValueError, KeyError) as exc:
        raise ConfigError(f"{where}: {exc}") from exc


def basis_dict(basis: Any) -> dict[str, Any]:
    """A VRFT controller class as the manifest's ``feedback.basis``.

    Parameters
    ----------
    basis : ExtendedPID, LinearBasis or mapping
        The class θ was fitted in (``helixopt.datadriven.vrft``), or its dict already.
    """
    if isinstance(basis, Mapping):
        return jsonable(basis)
    order = getattr(basis, "order", None)
    if type(basis).__name__ == "ExtendedPID" and isinstance(order, int):
        return {"class": "extended_pid", "order": order}
    if hasattr(basis, "polys") and hasattr(basis, "names"):
        return {
            "class": "basis",
            "elements": [
                {"name": str(n), "num": np.asarray(p, float).tolist(),
                 "den": np.asarray(q, float).tolist()}
                for n, (p, q) in zip(basis.names, basis.polys(), strict=True)
            ],
        }  # fmt: skip
    raise ConfigError(
        f"vrft basis must be ExtendedPID, LinearBasis or its dict, got {type(basis).__name__}"
    )


# ------------------------------------------------------------------------------------------------
# The bundle
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Parts:
    """What a validated bundle runs: built once, at load."""

    coils: CoilSystem
    config: RuntimeConfig
    feedforward: KernelDirectionMap


@dataclass(frozen=True, eq=False)
class Bundle:
    """A designed controller: its manifest (JSON) and arrays, validated.

    Build one with :meth:`from_design`, write it with :meth:`write`, read it with
    :func:`load_bundle`, run it with :meth:`helixopt.runtime.runtime.Runtime.load`. Creating a
    ``Bundle`` validates it whole (see the module docstring).
    """

    manifest: dict[str, Any]
    arrays: dict[str, np.ndarray] = field(repr=False)
    _parts: _Parts = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_parts", _validate(self.manifest, self.arrays, "manifest"))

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
            The coil system and calibration the currents are allocated with (and its limits).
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
            ``theta`` and ``basis`` (``ExtendedPID``, ``LinearBasis`` or :func:`basis_dict`'s
            dict) of the VRFT design; required with ``feedback``, which must equal it.
        certificate : mapping, optional
            The VRFT certificate (stage 2); its ``theta`` is set to (or must equal) ``vrft``'s.
        provenance : mapping, optional
            ``card`` (text) and ``data_files`` (role → ``{"path", "sha256"}``).
        experiment : mapping, optional
            The VRFT experiment's settings (``duration_s``, ``hold_s``, ``step_rad``, ``seed``,
            ``instruments``), read by ``helixopt protocol vrft``.
        """
        from helixopt import __version__  # the package root is no layer: its version only

        fb, cert = _feedback_entry(feedback, feedback_limit, vrft, certificate)
        manifest = {
            "format": BUNDLE_FORMAT,
            "format_version": BUNDLE_FORMAT_VERSION,
            "created_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "stage": "feedforward" if fb is None else "d2oic",
            "robot": _robot_dict(robot),
            "n_coils": int(coils.n_coils),
            "coil_system": coils_to_dict(coils),
            "runtime": {_RUNTIME_KEYS[k]: v for k, v in jsonable(config.to_dict()).items()},
            "feedforward": {**feedforward.to_manifest(), "table_size": table_size},
            "feedback": fb,
            "experiment": None if experiment is None else jsonable(experiment),
            "certificate": cert,
            "provenance": {
                "helixopt_version": __version__,
                "card": (provenance or {}).get("card"),
                "data_files": jsonable((provenance or {}).get("data_files", {})),
            },
        }
        arrays = feedforward.arrays()
        manifest["arrays_sha256"] = hashlib.sha256(_npz_bytes(arrays)).hexdigest()
        return cls(manifest, arrays)

    # -- what runs -----------------------------------------------------------------------------
    @property
    def n_coils(self) -> int:
        """int: The coil count the bundle allocates for (its coil system's)."""
        return int(self._parts.coils.n_coils)

    @property
    def stage(self) -> str:
        """str: ``"feedforward"`` (SVR only) or ``"d2oic"`` (SVR + VRFT feedback)."""
        return str(self.manifest["stage"])

    @property
    def robot_length(self) -> float:
        """float: The robot's body length, m."""
        return float(self.manifest["robot"]["length_m"])

    def config(self) -> RuntimeConfig:
        """The runtime settings (validated at load)."""
        return self._parts.config

    def coils(self) -> CoilSystem:
        """The coil system (with its calibration and limits), validated at load."""
        return self._parts.coils

    def feedforward(self) -> KernelDirectionMap:
        """The SVR inverse model."""
        return self._parts.feedforward

    def controller(self) -> HeadingController:
        """A new heading controller: ``SVRFeedforward`` (stage 1) or ``D2OIC`` (stage 2)."""
        return _controller(self.manifest, self._parts)

    # -- files ---------------------------------------------------------------------------------
    def write(self, folder: str | Path) -> Path:
        """Write the bundle folder, replacing an existing one whole; return its path.

        The files go to a new folder beside ``folder`` that is swapped in when complete (see
        :func:`helixopt.core.atomic.replace_folder`); a ``folder`` holding files other than a
        bundle's is refused.
        """
        with replace_folder(folder, owned=BUNDLE_FILES) as tmp:
            self.write_into(tmp)
        return Path(folder)

    def write_into(self, folder: str | Path) -> Path:
        """Write the two files into ``folder`` (created; not atomic: a folder that a caller
        swaps in whole, e.g. inside :func:`~helixopt.core.atomic.replace_folder`)."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / ARRAYS).write_bytes(_npz_bytes(self.arrays))
        text = dumps(self.manifest, indent=2, sort_keys=True) + "\n"
        (folder / MANIFEST).write_text(text, encoding="utf-8")
        return folder

    def describe(self) -> str:
        """A short text of what the bundle runs (``helixopt inspect BUNDLE``)."""
        m, coils = self.manifest, self._parts.coils
        r, ff, fb = m["runtime"], m["feedforward"], m["feedback"]
        imax = np.asarray(coils.max_current, dtype=float)
        cur = f"{imax[0]:g} A" if np.all(imax == imax[0]) else f"{imax.tolist()} A"
        failed = [k + 1 for k in getattr(coils, "failed", ())]
        lines = [
            f"helixopt controller bundle v{m['format_version']} ({m['stage']}), "
            f"created {m['created_utc']}",
            f"robot        {m['robot']['name']}, body length {m['robot']['length_m'] * 1e6:g} um",
            f"coils        {coils.n_coils} ({coils.kind}), max current {cur} per coil, "
            f"max field {coils.max_field * 1e3:g} mT"
            + (f", failed coils {failed} (1-based)" if failed else ""),
            f"rates        control {r['control_rate_Hz']:g} Hz, field {r['field_rate_Hz']:g} Hz; "
            f"field {r['field_frequency_Hz']:g} Hz x {r['field_magnitude_T'] * 1e3:g} mT",
            f"guidance     {r['guidance_form']}, k = {r['guidance_gain_per_s']:g} 1/s, "
            f"v_f = {r['speed_m_per_s'] * 1e6:.3g} um/s",
            f"feedforward  SVR {ff['kernel']} (gamma {ff['gamma']:g}), "
            f"{ff['n_support']} support vectors",
        ]
        if fb is None:
            lines.append("feedback     none (stage 1: run `helixopt protocol vrft` next)")
        else:
            lim = "none" if fb["limit_rad"] is None else f"±{fb['limit_rad']:g} rad"
            lines.append(
                f"feedback     VRFT theta = {[round(v, 4) for v in fb['theta']]}, authority {lim}"
            )
        cert = m["certificate"] or {}
        keys = [k for k in ("delta_hinf", "delta_n", "small_gain") if k in cert]
        if keys:
            lines.append("certificate  " + ", ".join(f"{k} = {cert[k]}" for k in keys))
        prov = m["provenance"]
        lines.append(f"provenance   helixopt {prov['helixopt_version']}")
        for role, f in sorted(prov["data_files"].items()):
            lines.append(f"  {role:<12} {f['path']}  sha256 {str(f['sha256'])[:16]}…")
        return "\n".join(lines)


@dataclass(frozen=True)
class _Coefficients:
    """A discrete transfer function as the difference equation's coefficients (``num``/``den``
    in descending powers of z, ``dt`` in s), what :class:`LinearController` reads."""

    num: list[float]
    den: list[float]
    dt: float


def _controller(m: Mapping[str, Any], parts: _Parts) -> HeadingController:
    dt = 1.0 / parts.config.control_rate
    table = m["feedforward"]["table_size"]
    fb = m["feedback"]
    if fb is None:
        return SVRFeedforward(parts.feedforward, dt=dt, table_size=table)
    tf = _Coefficients(fb["b"], fb["a"], fb["dt_s"])
    return D2OIC(parts.feedforward, tf, dt=dt, table_size=table, feedback_limit=fb["limit_rad"])


def _feedback_entry(
    feedback: Any,
    limit: float | None,
    vrft: Mapping[str, Any] | None,
    certificate: Mapping[str, Any] | None,
) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """The manifest's ``feedback`` and ``certificate`` of :meth:`Bundle.from_design`."""
    if feedback is None:
        if certificate is not None or vrft is not None:
            raise ConfigError("a VRFT certificate or vrft= needs the feedback it describes")
        return None, None
    if vrft is None or "theta" not in vrft or "basis" not in vrft:
        raise ConfigError(
            "a feedback needs vrft={'theta': ..., 'basis': ...} (the bundle recomputes the "
            "feedback from them at load)"
        )
    theta = [float(v) for v in np.ravel(vrft["theta"])]
    fb = {
        "b": [float(v) for v in feedback.b],
        "a": [float(v) for v in feedback.a],
        "dt_s": float(feedback.dt),
        "limit_rad": None if limit is None else float(limit),
        "theta": theta,
        "basis": basis_dict(vrft["basis"]),
    }
    if certificate is None:
        return fb, None
    cert = jsonable(certificate)
    if "theta" in cert and not _close(cert["theta"], theta):
        raise ConfigError(f"the certificate's theta {cert['theta']} is not vrft's {theta}")
    return fb, {**cert, "theta": theta}


def _robot_dict(robot: Any) -> dict[str, Any]:
    out: dict[str, Any] = {"name": str(getattr(robot, "name", type(robot).__name__))}
    for name in ("length", "radius", "pitch", "turns", "filament_radius"):
        v = getattr(robot, name, None)
        if v is not None:
            out[name if name == "turns" else f"{name}_m"] = float(v)
    return out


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
# Reading
# ------------------------------------------------------------------------------------------------
def load_bundle(folder: str | Path) -> Bundle:
    """Read and validate a bundle folder: the one validation of the runtime and ``inspect``.

    Raises
    ------
    ConfigError
        A missing or unreadable file, invalid or non-strict JSON, another format, another
        ``format_version``, a missing, unknown or mistyped key, values that disagree (see the
        module docstring), arrays that are too large, truncated, pickled, of the wrong shape
        or not the ones the manifest's checksum names.
    """
    folder = Path(folder)
    try:
        manifest, raw = _read_files(folder)
    except _Reread:  # the bundle was being replaced while read: read the new one once more
        time.sleep(_REREAD_PAUSE_S)
        try:
            manifest, raw = _read_files(folder)
        except _Reread as exc:
            raise ConfigError(str(exc)) from None
    arrays = _read_arrays(raw, folder / ARRAYS)
    try:
        return Bundle(manifest, arrays)
    except ConfigError as exc:
        raise ConfigError(f"{folder}: {exc}") from None


class _Reread(Exception):
    """A bundle read found a missing file or a checksum mismatch (maybe mid-rewrite)."""


def _read_files(folder: Path) -> tuple[dict[str, Any], bytes]:
    """The manifest (parsed, format checked) and the arrays' bytes (checksum verified)."""
    if not folder.is_dir():
        raise _Reread(f"{folder}: no such bundle folder (expected {MANIFEST} and {ARRAYS})")
    mpath, apath = folder / MANIFEST, folder / ARRAYS
    text = _read_bounded(mpath, MAX_MANIFEST_BYTES, folder)
    try:
        manifest = json.loads(text.decode("utf-8"), parse_constant=_no_constant)
    except (UnicodeDecodeError, ValueError) as exc:
        raise ConfigError(f"{mpath}: not valid JSON ({exc}; strict JSON: null, never NaN)") from exc
    if not isinstance(manifest, dict):
        raise ConfigError(f"{mpath}: the manifest must be a JSON object")
    _check_format(manifest, str(mpath))
    raw = _read_bounded(apath, MAX_ARRAYS_BYTES, folder)
    digest = hashlib.sha256(raw).hexdigest()
    if manifest.get("arrays_sha256") != digest:
        raise _Reread(
            f"{apath}: its SHA-256 {digest[:16]}… is not the manifest's arrays_sha256 "
            f"{str(manifest.get('arrays_sha256'))[:16]}…: the file is truncated, altered or "
            "from another bundle"
        )
    return manifest, raw


def _read_bounded(path: Path, limit: int, folder: Path) -> bytes:
    try:
        with open(path, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            if size > limit:
                raise ConfigError(f"{path}: {size} bytes, more than a bundle holds ({limit})")
            return fh.read(limit + 1)
    except (FileNotFoundError, NotADirectoryError) as exc:
        raise _Reread(f"{folder}: the bundle lacks {path.name}") from exc
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc})") from exc


def _no_constant(token: str) -> Any:
    raise ValueError(f"{token} is not JSON (write null)")


def _read_arrays(raw: bytes, apath: Path) -> dict[str, np.ndarray]:
    """The NPZ's arrays, its sizes checked from the zip headers before decompressing."""
    try:
        with zipfile.ZipFile(io.BytesIO(raw)) as z:
            infos = z.infolist()
            names = sorted(i.filename for i in infos)
            want = sorted(f"{n}.npy" for n in _ARRAY_SHAPES)
            if names != want:
                raise ConfigError(f"{apath}: holds {names}, expected exactly {want}")
            total = sum(i.file_size for i in infos)
            if total > MAX_ARRAYS_BYTES:
                raise ConfigError(
                    f"{apath}: unpacks to {total} bytes, more than {MAX_ARRAYS_BYTES} "
                    "(a corrupt or hostile file; a bundle's arrays are a few MB at most)"
                )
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
    if v < BUNDLE_FORMAT_VERSION:
        raise ConfigError(
            f"{where}: format_version {v} is an older bundle format (its limits were stored "
            f"twice and could disagree); this helixopt reads {BUNDLE_FORMAT_VERSION}: re-run "
            "`helixopt design CARD --out DIR` on the card and data files that made it"
        )


# ------------------------------------------------------------------------------------------------
# Validation
# ------------------------------------------------------------------------------------------------
_NUM = (int, float)
_NULL = type(None)
#: Manifest keys and their JSON types (``NoneType`` in a tuple: the value may be null).
_SCHEMA: dict[str, tuple[type, ...]] = {
    "format": (str,),
    "format_version": (int,),
    "created_utc": (str,),
    "stage": (str,),
    "robot": (dict,),
    "n_coils": (int,),
    "coil_system": (dict,),
    "runtime": (dict,),
    "feedforward": (dict,),
    "feedback": (dict, _NULL),
    "certificate": (dict, _NULL),
    "experiment": (dict, _NULL),
    "provenance": (dict,),
    "arrays_sha256": (str,),
}
_ROBOT_KEYS = {"name": (str,), "length_m": _NUM}
_ROBOT_OPTIONAL = {"radius_m": _NUM, "pitch_m": _NUM, "turns": _NUM, "filament_radius_m": _NUM}
_FEEDFORWARD_KEYS = {
    "kind": (str,),
    "kernel": (str,),
    "gamma": _NUM,
    "degree": (int,),
    "coef0": _NUM,
    "n_support": (int,),
    "table_size": (int, _NULL),
}
_FEEDBACK_KEYS = {
    "b": (list,),
    "a": (list,),
    "dt_s": _NUM,
    "limit_rad": (*_NUM, _NULL),
    "theta": (list,),
    "basis": (dict,),
}
_EXPERIMENT_KEYS = {
    "duration_s": _NUM,
    "hold_s": (list,),
    "step_rad": _NUM,
    "seed": (int,),
    "instruments": (bool,),
}
_PROVENANCE_KEYS = {"helixopt_version": (str,), "card": (str, _NULL), "data_files": (dict,)}


def _keys(
    d: Mapping[str, Any],
    schema: Mapping[str, tuple[type, ...]],
    where: str,
    optional: Mapping[str, tuple[type, ...]] | None = None,
) -> None:
    """Every key of ``schema`` present with its type; no key beyond ``schema`` and ``optional``."""
    optional = optional or {}
    unknown = sorted(set(d) - set(schema) - set(optional))
    if unknown:
        raise ConfigError(f"{where}: unknown keys {unknown}; known: {sorted({**schema, **optional})}")
    for key, types in {**schema, **{k: t for k, t in optional.items() if k in d}}.items():
        if key not in d:
            raise ConfigError(f"{where} lacks the key {key!r} (every key is required)")
        v = d[key]
        if (isinstance(v, bool) and bool not in types) or not isinstance(v, types):
            names = " or ".join("null" if t is _NULL else t.__name__ for t in types)
            raise ConfigError(f"{where}.{key} must be {names}, got {v!r}")


def _numbers(v: Any, where: str) -> np.ndarray:
    if not isinstance(v, list) or not v or any(
        isinstance(x, bool) or not isinstance(x, _NUM) for x in v
    ):
        raise ConfigError(f"{where} must be a non-empty list of numbers, got {v!r}")
    arr = np.array(v, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{where} must be finite, got {v!r}")
    return arr


def _close(a: Any, b: Any) -> bool:
    try:
        x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    except (TypeError, ValueError):
        return False
    return x.shape == y.shape and bool(np.allclose(x, y, rtol=_RTOL, atol=0.0))


def _validate(m: Mapping[str, Any], arrays: Mapping[str, np.ndarray], where: str) -> _Parts:
    """Every key, type, shape and agreement of a bundle; build what it runs (once)."""
    _check_format(m, where)
    _keys(m, _SCHEMA, where)
    if m["stage"] not in STAGES:
        raise ConfigError(f"{where}.stage must be one of {STAGES}, got {m['stage']!r}")
    _keys(m["robot"], _ROBOT_KEYS, f"{where}.robot", _ROBOT_OPTIONAL)
    if not m["robot"]["length_m"] > 0:
        raise ConfigError(f"{where}.robot.length_m must be > 0, got {m['robot']['length_m']!r}")
    coils = _check_coils(m, where)
    config = _check_runtime(m["runtime"], f"{where}.runtime")
    ff = _check_feedforward(m["feedforward"], arrays, where)
    if (m["feedback"] is None) != (m["stage"] == "feedforward"):
        raise ConfigError(f"{where}: stage {m['stage']!r} does not match feedback {m['feedback']!r}")
    if m["feedback"] is not None:
        _check_feedback(m["feedback"], config, f"{where}.feedback")
    _check_certificate(m, where)
    if m["experiment"] is not None:
        _keys(m["experiment"], _EXPERIMENT_KEYS, f"{where}.experiment")
    _check_provenance(m["provenance"], f"{where}.provenance")
    parts = _Parts(coils, config, ff)
    try:  # build what Runtime.load builds, so that a bundle loaded here runs there
        _controller(m, parts)
        Allocator(coils, policy=config.allocation_policy)
        MotionEstimator(
            config.heading_window,
            config.heading_estimator,
            position_noise=config.heading_position_noise,
            accel_psd=config.heading_accel_psd,
        )
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from exc
    return parts


def _check_coils(m: Mapping[str, Any], where: str) -> CoilSystem:
    """The coil system, rebuilt exactly as written, with the manifest's coil count."""
    coils = coils_from_dict(m["coil_system"], where=f"{where}.coil_system")
    _same(m["coil_system"], jsonable(coils.to_dict()), f"{where}.coil_system")
    n = coils.n_coils
    if m["n_coils"] != n:
        raise ConfigError(
            f"{where}.n_coils is {m['n_coils']} but its coil_system has {n} coils (the "
            f"currents have {n} columns); re-run `helixopt design` for the rig's coil system"
        )
    shape = np.shape(coils.field_matrix())
    if shape != (3, n):
        raise ConfigError(f"{where}.coil_system: field matrix of shape {shape}, expected (3, {n})")
    return coils


def _same(written: Any, rebuilt: Any, where: str) -> None:
    """``written`` is what the rebuilt object says: same keys, equal values (rtol 1e-9)."""
    if isinstance(rebuilt, Mapping):
        if not isinstance(written, Mapping):
            raise ConfigError(f"{where} must be a table, got {written!r}")
        missing = sorted(set(rebuilt) - set(written))
        if missing:
            raise ConfigError(f"{where} lacks the keys {missing} (every key is required)")
        unknown = sorted(set(written) - set(rebuilt))
        if unknown:
            raise ConfigError(f"{where}: unknown keys {unknown}")
        for k in rebuilt:
            _same(written[k], rebuilt[k], f"{where}.{k}")
        return
    if isinstance(rebuilt, list) and isinstance(written, list) and len(written) == len(rebuilt):
        for k, (a, b) in enumerate(zip(written, rebuilt, strict=True)):
            _same(a, b, f"{where}[{k}]")
        return
    num = isinstance(rebuilt, _NUM) and not isinstance(rebuilt, bool)
    if num and isinstance(written, _NUM) and not isinstance(written, bool):
        if math.isclose(float(written), float(rebuilt), rel_tol=_RTOL, abs_tol=0.0):
            return
    elif written == rebuilt and type(written) is type(rebuilt):
        return
    raise ConfigError(
        f"{where} is {written!r} but the coil system built from it has {rebuilt!r}; write the "
        "value it runs with (re-run `helixopt design`)"
    )


def _check_runtime(r: Mapping[str, Any], where: str) -> RuntimeConfig:
    inv = {v: k for k, v in _RUNTIME_KEYS.items()}
    unknown = sorted(set(r) - set(inv))
    if unknown:
        raise ConfigError(f"{where}: unknown keys {unknown}; known: {sorted(inv)}")
    missing = sorted(set(inv) - set(r))
    if missing:
        raise ConfigError(
            f"{where} lacks the keys {missing}: every runtime setting is part of the design "
            "(none takes a default at load); re-run `helixopt design`"
        )
    return RuntimeConfig.from_dict({inv[k]: v for k, v in r.items()}, where=where)


def _check_feedforward(
    ff: Mapping[str, Any], arrays: Mapping[str, np.ndarray], where: str
) -> KernelDirectionMap:
    _keys(ff, _FEEDFORWARD_KEYS, f"{where}.feedforward")
    if ff["kind"] != "svr_direction_map":
        raise ConfigError(f"{where}.feedforward.kind must be 'svr_direction_map', got {ff['kind']!r}")
    names = sorted(arrays)
    if names != sorted(_ARRAY_SHAPES):
        raise ConfigError(f"{where}: {ARRAYS} holds {names}, expected {sorted(_ARRAY_SHAPES)}")
    n_sv = ff["n_support"]
    for name, shape in _ARRAY_SHAPES.items():
        a = np.asarray(arrays[name])
        want = tuple(n_sv if s == -1 else s for s in shape)
        if a.dtype != np.float64 or a.shape != want:
            raise ConfigError(
                f"{where}: {ARRAYS}:{name} is {a.dtype} {a.shape}, expected float64 {want}"
            )
        if not np.all(np.isfinite(a)):
            raise ConfigError(f"{where}: {ARRAYS}:{name} contains NaN or Inf")
    try:
        return KernelDirectionMap(
            ff["kernel"],
            ff["gamma"],
            ff["degree"],
            ff["coef0"],
            arrays["ff_support_vectors"],
            arrays["ff_dual_coef"],
            arrays["ff_intercept"],
        )
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}.feedforward: {exc}") from exc


def _check_feedback(fb: Mapping[str, Any], config: RuntimeConfig, where: str) -> None:
    """Types, the control period, and ``b``/``a`` equal to what ``theta`` and ``basis`` give."""
    _keys(fb, _FEEDBACK_KEYS, where)
    b, a = _numbers(fb["b"], f"{where}.b"), _numbers(fb["a"], f"{where}.a")
    theta = _numbers(fb["theta"], f"{where}.theta")
    dt = float(fb["dt_s"])
    if not math.isclose(dt, 1.0 / config.control_rate, rel_tol=1e-9):
        raise ConfigError(
            f"{where}.dt_s = {dt} s but the control period is {1.0 / config.control_rate} s"
        )
    if fb["limit_rad"] is not None and not fb["limit_rad"] > 0:
        raise ConfigError(f"{where}.limit_rad must be > 0 or null, got {fb['limit_rad']!r}")
    polys = _basis_polys(fb["basis"], f"{where}.basis")
    if theta.size != len(polys):
        raise ConfigError(
            f"{where}.theta has {theta.size} entries but the basis has {len(polys)} elements"
        )
    num, den = _basis_controller(polys, theta)
    z = np.exp(1j * _CHECK_W)
    if a[0] == 0 or np.any(np.polyval(a, z) == 0):
        raise ConfigError(f"{where}.a is not a usable denominator: {fb['a']}")
    have = np.polyval(b, z) / np.polyval(a, z)
    want = np.polyval(num, z) / np.polyval(den, z)
    gap = float(np.max(np.abs(have - want) / np.maximum(np.abs(want), 1e-12)))
    if not gap <= _RTOL:
        raise ConfigError(
            f"{where}: b/a are not the controller that theta and basis give (relative gap "
            f"{gap:.3g} in the frequency response); the coefficients were edited or come from "
            "another design: re-run `helixopt design`"
        )


def _basis_polys(doc: Mapping[str, Any], where: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """The basis elements (num, den) in powers of z (``ExtendedPID.polys``' formula)."""
    cls = doc.get("class")
    if cls == "extended_pid":
        _keys(doc, {"class": (str,), "order": (int,)}, where)
        n = doc["order"]
        if n < 1:
            raise ConfigError(f"{where}.order must be >= 1, got {n}")
        den = np.polymul([1.0, -1.0], np.r_[1.0, np.zeros(n - 1)])
        return [(np.r_[1.0, np.zeros(n - i)], den) for i in range(n + 1)]
    if cls == "basis":
        _keys(doc, {"class": (str,), "elements": (list,)}, where)
        out = []
        for k, e in enumerate(doc["elements"]):
            w = f"{where}.elements[{k}]"
            if not isinstance(e, Mapping):
                raise ConfigError(f"{w} must be a table")
            _keys(e, {"name": (str,), "num": (list,), "den": (list,)}, w)
            num, den = _numbers(e["num"], f"{w}.num"), _numbers(e["den"], f"{w}.den")
            if den[0] == 0 or num.size > den.size:
                raise ConfigError(f"{w}: den must lead with a non-zero and deg num <= deg den")
            out.append((num, den))
        if not out:
            raise ConfigError(f"{where}.elements must not be empty")
        return out
    raise ConfigError(f"{where}.class must be 'extended_pid' or 'basis', got {cls!r}")


def _basis_controller(
    polys: Sequence[tuple[np.ndarray, np.ndarray]], theta: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """C(z, θ) = Σ θ_i β_i(z) over the distinct denominators (as ``Basis.controller``)."""

    def same(p: np.ndarray, q: np.ndarray) -> bool:
        return p.shape == q.shape and bool(np.allclose(p, q, rtol=1e-12, atol=1e-15))

    dens: list[np.ndarray] = []
    for _, d in polys:
        if not any(same(d, e) for e in dens):
            dens.append(d)
    den = np.array([1.0])
    for d in dens:
        den = np.polymul(den, d)
    num = np.zeros(1)
    for th, (n, d) in zip(theta, polys, strict=True):
        rest = np.array([1.0])
        for e in dens:
            if not same(d, e):
                rest = np.polymul(rest, e)
        num = np.polyadd(num, th * np.polymul(n, rest))
    return num, den


def _check_certificate(m: Mapping[str, Any], where: str) -> None:
    cert = m["certificate"]
    if cert is None:
        return
    if m["feedback"] is None:
        raise ConfigError(f"{where}.certificate must be null without feedback (stage 1)")
    if "theta" not in cert:
        raise ConfigError(f"{where}.certificate lacks the key 'theta' (the θ it certifies)")
    if not _close(cert["theta"], m["feedback"]["theta"]):
        raise ConfigError(
            f"{where}.certificate.theta {cert['theta']} is not feedback.theta "
            f"{m['feedback']['theta']}: the certificate is of another controller"
        )


def _check_provenance(p: Mapping[str, Any], where: str) -> None:
    _keys(p, _PROVENANCE_KEYS, where)
    for role, f in p["data_files"].items():
        w = f"{where}.data_files.{role}"
        if not isinstance(f, Mapping):
            raise ConfigError(f"{w} must be a table with 'path' and 'sha256'")
        _keys(f, {"path": (str,), "sha256": (str,)}, w)
