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
whole new one, concurrent writers never collide (the last to swap wins). A reader opens the
folder once and reads both files through it (so both come from one generation of a bundle being
replaced), verifies ``arrays_sha256``, and re-reads up to three times (0.02, 0.05, 0.1 s apart)
if a file was missing or the checksum did not match. The manifest is strict JSON
(:mod:`helixopt.core.jsonio`: no ``NaN``). A bundle written, loaded and written again is
byte-identical apart from ``created_utc``.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import io
import json
import os
import time
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from helixopt.control.controllers import HeadingController
from helixopt.control.paths import ReferencePath
from helixopt.core import jit
from helixopt.core.atomic import replace_folder
from helixopt.core.exceptions import ConfigError
from helixopt.core.jsonio import dumps, jsonable
from helixopt.hardware.system import CoilSystem
from helixopt.runtime.bundle_checks import (
    ARRAY_SHAPES,
    BUNDLE_FORMAT,
    BUNDLE_FORMAT_VERSION,
    RUNTIME_KEYS,
    Parts,
    build_controller,
    check_format,
    close,
    coils_from_dict,
    validate,
)
from helixopt.runtime.config import RuntimeConfig
from helixopt.runtime.feedforward import KernelDirectionMap
from helixopt.solvers.allocator import _kernels

__all__ = [
    "bundle_dimension",
    "BUNDLE_FORMAT",
    "BUNDLE_FORMAT_VERSION",
    "MAX_ARRAYS_BYTES",
    "Bundle",
    "load_bundle",
    "load_compiled_in_background",
    "basis_dict",
    "coils_to_dict",
    "coils_from_dict",
]

MANIFEST = "manifest.json"
ARRAYS = "arrays.npz"
BUNDLE_FILES = (MANIFEST, ARRAYS)

#: Largest decompressed size of ``arrays.npz``, bytes: 64 MiB is ~1.3 million support vectors,
#: far beyond any design; a larger (or zip-bomb) file is refused before it is decompressed.
MAX_ARRAYS_BYTES = 64 * 2**20
#: Largest ``manifest.json``, bytes (it holds the card's text and the calibration).
MAX_MANIFEST_BYTES = 16 * 2**20
#: Pauses before re-reading a bundle that was being replaced while read (a missing file or an
#: ``arrays_sha256`` mismatch), s: a swap takes microseconds, a whole rewrite milliseconds.
_REREAD_PAUSES_S = (0.02, 0.05, 0.1)

#: A fixed time stamp for the members of ``arrays.npz``, so equal arrays give equal bytes.
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


# ------------------------------------------------------------------------------------------------
# Coil systems and VRFT bases as JSON
# ------------------------------------------------------------------------------------------------
def coils_to_dict(coils: Any) -> dict[str, Any]:
    """The coil system as a JSON-able dict, its calibration included (``CoilSystem.to_dict``)."""
    if not isinstance(coils, CoilSystem):
        raise ConfigError(f"coils must be a helixopt CoilSystem, got {type(coils).__name__}")
    return jsonable(coils.to_dict())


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
@dataclass(frozen=True, eq=False)
class Bundle:
    """A designed controller: its manifest (JSON) and arrays, validated.

    Build one with :meth:`from_design`, write it with :meth:`write`, read it with
    :func:`load_bundle`, run it with :meth:`helixopt.runtime.runtime.Runtime.load`. Creating a
    ``Bundle`` validates it whole (see the module docstring).
    """

    manifest: dict[str, Any]
    arrays: dict[str, np.ndarray] = field(repr=False)
    _parts: Parts = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_parts", validate(self.manifest, self.arrays, "manifest"))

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
            "runtime": {RUNTIME_KEYS[k]: v for k, v in jsonable(config.to_dict()).items()},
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
        return build_controller(self.manifest, self._parts)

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
        src = coils.limit_sources  # where each limit came from, as the calibration recorded
        lines = [
            f"helixopt controller bundle v{m['format_version']} ({m['stage']}), "
            f"created {m['created_utc']}",
            f"robot        {m['robot']['name']}, body length {m['robot']['length_m'] * 1e6:g} um",
            f"coils        {coils.n_coils} ({coils.kind}), max current {cur} per coil "
            f"({src['max_current']}), max field {coils.max_field * 1e3:g} mT "
            f"({src['max_field']})" + (f", failed coils {failed} (1-based)" if failed else ""),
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
        if cert.get("headline"):  # the 95 % statement first, the point estimate as one
            lines.append(f"certificate  {cert['headline']}")
        keys = [k for k in ("delta_hinf", "delta_n", "small_gain") if k in cert]
        if keys:
            est = ", ".join(f"{k} = {cert[k]}" for k in keys).replace(
                "small_gain", "small_gain (est)"
            )
            lines.append(("             " if cert.get("headline") else "certificate  ") + est)
        prov = m["provenance"]
        lines.append(f"provenance   helixopt {prov['helixopt_version']}")
        for role, f in sorted(prov["data_files"].items()):
            lines.append(f"  {role:<12} {f['path']}  sha256 {str(f['sha256'])[:16]}…")
        return "\n".join(lines)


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
    if "theta" in cert and not close(cert["theta"], theta):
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
    try:
        return _load(Path(folder))
    finally:
        jit.start_deferred()  # the background load of load_compiled_in_background(defer=True)


def _load(folder: Path) -> Bundle:
    for pause in (*_REREAD_PAUSES_S, None):
        try:
            manifest, raw = _read_files(folder)
            break
        except _Reread as exc:  # maybe replaced while read: read the new bundle again
            if pause is None:
                raise ConfigError(str(exc)) from None
            time.sleep(pause)
    arrays = _read_arrays(raw, folder / ARRAYS)
    try:
        return Bundle(manifest, arrays)
    except ConfigError as exc:
        raise ConfigError(f"{folder}: {exc}") from None


def _warm_guidance() -> None:
    """Load the path follower's compiled nearest-segment search (the runtime's types)."""
    ReferencePath(np.array([[0.0, 0.0], [1e-3, 0.0], [1e-3, 1e-3]])).nearest(
        (2e-4, 1e-5), hint=0.0, window=1e-3
    )


def load_compiled_in_background(*, defer: bool = False) -> bool:
    """Start loading the runtime's compiled code (numba) in a background thread.

    Called by :meth:`helixopt.runtime.Runtime.load` before it reads the bundle, so that it does
    not wait for numba (about a second in a fresh process, even from the disk cache): the allocation
    kernels and the path follower's nearest-segment search load while the rig starts, and the
    control periods before they are ready use the exact NumPy / DAQP allocation and the plain
    Python search (the same currents to round-off). When numba is already imported (a process
    that uses it already: a simulation, a test session) nothing is started; the search is loaded
    here then, and the allocator's kernels when the allocator is built, so that the first
    period loads nothing either way. Call :func:`helixopt.solvers.allocator.load_kernels` to
    wait for a background load.

    Parameters
    ----------
    defer : bool, optional
        Start the thread only when the next :func:`load_bundle` has read and checked the bundle
        (``Runtime.load``: the thread does not compete with that work for the interpreter).

    Returns
    -------
    bool
        Whether a background load was started.
    """
    if jit.load_in_background([_kernels, _warm_guidance], defer=defer):
        return True
    if not jit.warming():
        _warm_guidance()  # numba is loaded already: the search now, not on the first period
    return False


class _Reread(Exception):
    """A bundle read found a missing file or a checksum mismatch (maybe mid-rewrite)."""


def _read_files(folder: Path) -> tuple[dict[str, Any], bytes]:
    """The manifest (parsed, format checked) and the arrays' bytes (checksum verified)."""
    missing = _Reread(f"{folder}: no such bundle folder (expected {MANIFEST} and {ARRAYS})")
    if not folder.is_dir():
        raise missing
    dfd = None
    if _DIR_FD:  # both files through one open folder: of one generation of a rewritten bundle
        try:
            dfd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
        except FileNotFoundError:
            raise missing from None
    try:
        return _read_pair(folder, dfd)
    finally:
        if dfd is not None:
            os.close(dfd)


_DIR_FD = os.open in os.supports_dir_fd and hasattr(os, "O_DIRECTORY")


def _read_pair(folder: Path, dfd: int | None) -> tuple[dict[str, Any], bytes]:
    mpath, apath = folder / MANIFEST, folder / ARRAYS
    text = _read_bounded(folder, MANIFEST, MAX_MANIFEST_BYTES, dfd)
    try:
        manifest = json.loads(text.decode("utf-8"), parse_constant=_no_constant)
    except (UnicodeDecodeError, ValueError) as exc:
        raise ConfigError(f"{mpath}: not valid JSON ({exc}; strict JSON: null, never NaN)") from exc
    if not isinstance(manifest, dict):
        raise ConfigError(f"{mpath}: the manifest must be a JSON object")
    check_format(manifest, str(mpath))
    raw = _read_bounded(folder, ARRAYS, MAX_ARRAYS_BYTES, dfd)
    digest = hashlib.sha256(raw).hexdigest()
    if manifest.get("arrays_sha256") != digest:
        raise _Reread(
            f"{apath}: its SHA-256 {digest[:16]}… is not the manifest's arrays_sha256 "
            f"{str(manifest.get('arrays_sha256'))[:16]}…: the file is truncated, altered or "
            "from another bundle"
        )
    return manifest, raw


def _read_bounded(folder: Path, name: str, limit: int, dfd: int | None) -> bytes:
    path = folder / name
    try:
        fd = os.open(path if dfd is None else name, os.O_RDONLY, dir_fd=dfd)
        with os.fdopen(fd, "rb") as fh:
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
            want = sorted(f"{n}.npy" for n in ARRAY_SHAPES)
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


def bundle_dimension(folder: str | Path) -> int:
    """3 for a 3-D bundle folder (its manifest has ``dimension``), else 2 (the loaders check
    the rest)."""
    p = Path(folder) / "manifest.json"
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return 2
    return 3 if isinstance(doc, dict) and "dimension" in doc else 2
