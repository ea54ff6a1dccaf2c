"""The D²-OIC-3D design from a lab's files: ``helixopt design CARD3D --out DIR``.

Stage 1 (``[data] schedule`` and ``trajectory``): the acquisition schedule (checked against its
manifest's SHA-256) and the 3-D trajectory the two cameras gave (``helixopt track --top
--side``; checked against its manifest too) give each set's motion — the least-squares
velocity of the frames of its hold after ``settle_s``
(:func:`~helixopt.datadriven.inverse_map3d.motion_from_frames`); the homing phases' frames are
not used. The inverse map over the sphere is fitted with CV
(:func:`~helixopt.datadriven.inverse_map3d.fit_inverse_map3d`) and the bundle holds the
feedforward alone. Stage 2 (also ``vrft_log`` and ``vrft_iv_log``, the run logs of the VRFT
experiment and its repeat, run with the stage-1 bundle): VRFT of the azimuth and elevation
loops with their certificates (:func:`~helixopt.studies.three_d.tune_loops3d`); the bundle
holds the whole D²-OIC-3D controller. ``[data] feedforward = "d1"`` takes stage 1's table
from its design folder (bit for bit the one the VRFT experiment ran with) instead of fitting
it again; it is refused if ``d1`` was designed from other data files, or is a 2-D design.

Nothing is read from the bench: only the files. The ``--out`` folder is replaced whole
(``bundle/``, ``design.json``, ``report.md``; :func:`helixopt.core.atomic.replace_folder`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from helixopt.control.baselines3d import Feedforward3D
from helixopt.core.atomic import check_replaceable, replace_folder
from helixopt.core.cards import Card
from helixopt.core.datafiles import manifest_path, sha256_file
from helixopt.core.exceptions import ConfigError
from helixopt.core.jsonio import dumps, jsonable, read_manifest
from helixopt.datadriven.feedback_tuning import certificate_dict
from helixopt.datadriven.inverse_map3d import InverseTable3D, fit_inverse_map3d, motion_from_frames
from helixopt.lab.card3d import LabCard3D, as_lab_card3d
from helixopt.runtime.bundle import bundle_dimension
from helixopt.runtime.bundle3d import (
    Bundle3D,
    TableMap3D,
    bundle3d_from_design,
    load_bundle3d,
)
from helixopt.runtime.log3d import RunLog3D, read_run_log3d
from helixopt.runtime.modes3d import (
    ACQUISITION3D_FORMAT,
    ACQUISITION3D_VERSION,
    AcquisitionSchedule3D,
    check_acquisition_manifest,
)
from helixopt.studies.three_d import Design3D, tune_loops3d, vrft_signals3d
from helixopt.vision.stereo import MANIFEST_FORMAT, MANIFEST_VERSION, read_track3d

__all__ = ["DESIGN_OUTPUTS_3D", "Lab3DDesignCard", "design_from_card3d", "set_motions3d"]

#: What ``helixopt design`` writes for a 3-D card (and all its ``--out`` folder may hold).
DESIGN_OUTPUTS_3D = ("bundle", "design.json", "report.md")


class Lab3DDesignCard:
    """The handler of ``kind = "lab3d"`` cards: ``inspect`` the card, ``run`` its design."""

    replaces_out_folder = True

    def __init__(self, lab: LabCard3D) -> None:
        self.lab = lab

    @classmethod
    def from_card(cls, card: Card) -> Lab3DDesignCard:
        """Read and check the card (:meth:`LabCard3D.from_card`)."""
        return cls(LabCard3D.from_card(card))

    def inspect(self) -> str:
        """What the card sets up."""
        return self.lab.inspect()

    def run(self, out_dir: Path, *, progress: bool = True) -> dict[str, Any]:
        """``helixopt run`` on a 3-D lab card: the design from its ``[data]``."""
        return design_from_card3d(self.lab, out_dir)


def _entry(path: Path) -> dict[str, str]:
    return {"path": str(path), "sha256": sha256_file(path)}


def _read_schedule(lab: LabCard3D) -> tuple[AcquisitionSchedule3D, dict[str, Any]]:
    """The schedule, refused unless its manifest (beside it or ``schedule_manifest``) agrees."""
    sched_p = lab.need("schedule")
    man_p = (
        lab.need("schedule_manifest")
        if "schedule_manifest" in lab.data
        else sched_p.parent / "manifest.json"
    )
    if not man_p.is_file():
        raise ConfigError(
            f"{lab.card.path}: no acquisition manifest beside [data] schedule ({man_p}); keep "
            "the manifest.json helixopt protocol acquisition wrote, or name it: [data] "
            'schedule_manifest = "path/manifest.json"'
        )
    doc = read_manifest(man_p, ACQUISITION3D_FORMAT, ACQUISITION3D_VERSION, key="format",
                        where=f"[data] schedule_manifest {man_p}")  # fmt: skip
    check_acquisition_manifest(doc, sched_p, man_p)
    if doc.get("n_coils") != lab.coils.n_coils:
        raise ConfigError(
            f"{man_p}: n_coils {doc.get('n_coils')} is not the card's coil system's "
            f"{lab.coils.n_coils}; the acquisition was made for another rig"
        )
    sched = AcquisitionSchedule3D.read(sched_p, where="[data] schedule")
    if sched.n_sets != doc.get("sets"):
        raise ConfigError(f"{man_p}: sets {doc.get('sets')} but the schedule has {sched.n_sets}")
    return sched, {"schedule": _entry(sched_p), "schedule_manifest": _entry(man_p)}


def _read_trajectory(lab: LabCard3D) -> tuple[np.ndarray, np.ndarray, int, dict[str, Any]]:
    """``t`` (s), positions (n, 3) m of the ``ok`` frames, the rows dropped, the file entry."""
    path = lab.need("trajectory")
    beside = manifest_path(path)
    digest = sha256_file(path)
    if beside.is_file():
        doc = read_manifest(beside, MANIFEST_FORMAT, MANIFEST_VERSION, key="format")
        rec = (doc.get("trajectory") or {}).get("sha256")
        if rec is not None and rec != digest:
            raise ConfigError(
                f"{beside}: trajectory.sha256 {str(rec)[:12]}… is not the SHA-256 of {path} "
                f"({digest[:12]}…): the trajectory was edited or is another run's; track the "
                "films again"
            )
    cols = read_track3d(path)
    ok = cols["status"] == "ok"
    t = cols["t_s"][ok]
    P = np.column_stack([cols[k][ok] for k in ("x_um", "y_um", "z_um")]) * 1e-6
    bad = np.flatnonzero(~np.isfinite(P).all(axis=1))
    if bad.size:
        raise ConfigError(
            f"{path}: a position column is NaN at an 'ok' frame (t_s = {t[bad[0]]!r}); give "
            "that row status gap, or track the films again"
        )
    if t.size < 3 or np.any(np.diff(t) <= 0):
        raise ConfigError(f"{path}: column 't_s' of the ok frames must increase (>= 3 frames)")
    return t, P, int(np.count_nonzero(~ok)), {"path": str(path), "sha256": digest}


def set_motions3d(
    sched: AcquisitionSchedule3D, t: np.ndarray, P: np.ndarray
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Each set's motion from the frames of its hold after ``settle_s`` (homing frames unused).

    Returns
    -------
    data : dict
        ``motion`` (n, 3), ``speed`` (n,) m/s, ``command`` (n, 3), ``frequency`` (n,) Hz of
        the valid sets.
    info : dict
        ``sets``, ``valid_sets``, ``invalid_sets`` (indices), ``hold_start_offset_um`` (the
        median and max distance from the home at each hold's start).

    Raises
    ------
    ConfigError
        Fewer than half the sets gave a motion.
    """
    c = sched.columns
    starts = sched.hold_start()
    ends = starts + c["hold_s"]
    rows, invalid, offsets = [], [], []
    for k in range(sched.n_sets):
        sel = (t >= starts[k] - 1e-9) & (t < ends[k] - 1e-9)
        m = motion_from_frames(t[sel] - starts[k], P[sel], settle=float(c["settle_s"][k]))
        if sel.any():
            offsets.append(float(np.linalg.norm(P[sel][0] - c["home"][k])))
        if m is None:
            invalid.append(k)
            continue
        rows.append((m[0], m[1], c["axis"][k], float(c["frequency_Hz"][k])))
    if len(rows) < sched.n_sets / 2:
        raise ConfigError(
            f"only {len(rows)} of {sched.n_sets} acquisition sets have >= 3 frames after their "
            "settle time in the trajectory; film the whole schedule on the rig's clock"
        )
    data = {
        "motion": np.array([r[0] for r in rows]),
        "speed": np.array([r[1] for r in rows]),
        "command": np.array([r[2] for r in rows]),
        "frequency": np.array([r[3] for r in rows]),
    }
    off = np.asarray(offsets) * 1e6
    info = {
        "sets": sched.n_sets,
        "valid_sets": len(rows),
        "invalid_sets": invalid,
        "hold_start_offset_um": {
            "median": float(np.median(off)) if off.size else math.nan,
            "max": float(off.max()) if off.size else math.nan,
        },
    }
    return data, info


class _Table:
    """A stage-1 bundle's table as ``bundle3d_from_design`` takes an inverse map."""

    def __init__(self, table: InverseTable3D, where: str) -> None:
        self._table, self.where = table, where

    def table(self, speed: float, *, n_azimuth: int, n_elevation: int) -> InverseTable3D:
        t = self._table
        if not math.isclose(speed, t.speed, rel_tol=1e-9) or (t._na, t._ne) != (
            n_azimuth,
            n_elevation,
        ):
            raise ConfigError(
                f"{self.where}: its table is at {t.speed!r} m/s on {t._na} x {t._ne} nodes, the "
                f"card's runtime needs {speed!r} m/s on {n_azimuth} x {n_elevation}; design "
                "stage 1 again with this card"
            )
        return t


def _reuse(lab: LabCard3D, files: dict[str, Any]) -> tuple[Any, dict[str, Any]]:
    """Stage 1's table from ``[data] feedforward`` (a 3-D design folder of the same data)."""
    d1 = lab.need("feedforward")
    folder = d1 / "bundle" if (d1 / "bundle").is_dir() else d1
    where = f"{lab.card.path} [data] feedforward = {str(d1)!r}"
    if bundle_dimension(folder) != 3:
        raise ConfigError(
            f"{where}: a 2-D design (its bundle has no dimension = 3); give the folder of a "
            "3-D stage-1 design (helixopt design on a kind = 'lab3d' card)"
        )
    b = load_bundle3d(folder)
    used = b.manifest["provenance"].get("data_files") or {}
    for key in ("schedule", "trajectory"):
        got = (used.get(key) or {}).get("sha256")
        if got != files[key]["sha256"]:
            raise ConfigError(
                f"{where}: designed from another {key} (SHA-256 {str(got)[:12]}…, this card's "
                f"is {files[key]['sha256'][:12]}…); design stage 1 from these files"
            )
    entry = {"path": str(folder), "sha256": b.manifest["arrays_sha256"]}  # its arrays.npz
    return _Table(b.table(), where), entry


def _vrft_logs(lab: LabCard3D, ff: Any, speed: float) -> tuple[dict[str, np.ndarray], dict]:
    """The VRFT signals of the two run logs (same schedule, this design's feedforward)."""
    logs: list[RunLog3D] = []
    files: dict[str, Any] = {}
    for key in ("vrft_log", "vrft_iv_log"):
        path = lab.need(key)
        logs.append(read_run_log3d(path, n_coils=lab.coils.n_coils, where=f"[data] {key}"))
        files[key] = _entry(path)
        if logs[-1].meta.get("mode") not in (None, "directions"):
            raise ConfigError(
                f"[data] {key} {path}: mode {logs[-1].meta.get('mode')!r}: a VRFT log is the "
                "run of the direction schedule (Runtime3D.follow_directions)"
            )
    active = [_active(log, key) for log, key in zip(logs, ("vrft_log", "vrft_iv_log"), strict=True)]
    n = min(active)
    des = [log.vector("desired")[:n] for log in logs]
    if not np.allclose(des[0], des[1], rtol=0.0, atol=1e-12):
        raise ConfigError(
            "[data] vrft_log and vrft_iv_log: their desired directions differ; run the same "
            "direction schedule twice (helixopt protocol vrft writes both)"
        )
    table = ff.table(speed, n_azimuth=145, n_elevation=73)
    ffc = Feedforward3D(TableMap3D(table), speed)
    for log, key in zip(logs, ("vrft_log", "vrft_iv_log"), strict=True):
        axis = log.vector("axis")[:n]
        want = np.array([ffc.command(0.0, d, None)[0] for d in des[0]])
        gap = float(np.max(np.linalg.norm(axis - want, axis=1)))
        if gap > 1e-6:
            raise ConfigError(
                f"[data] {key} {log.table.path}: columns axis_x, axis_y, axis_z differ from this "
                f"design's feedforward by up to {gap:.3g}; run the VRFT experiment with the "
                "stage-1 bundle of these data"
            )
    return vrft_signals3d(des[0], [log.vector("motion")[:n] for log in logs]), files


def _active(log: RunLog3D, key: str) -> int:
    """Ticks before the schedule ended (a command on each: no stale tick in between)."""
    ok = np.isfinite(log.columns["frequency_Hz"])
    n = int(np.argmin(ok)) if not ok.all() else ok.size
    if ok[n:].any() or n < 100:
        bad = int(np.flatnonzero(~ok)[0]) + 1
        raise ConfigError(
            f"[data] {key} {log.table.path}: no command at data row {bad} (a stale tick) within "
            "the experiment; VRFT needs an uninterrupted run: run it again"
        )
    return n


def _loops_summary(design: Design3D) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, r in (("azimuth", design.azimuth_loop), ("elevation", design.elevation_loop)):
        out[name] = {
            "theta": [float(v) for v in np.ravel(r.theta)],
            "certificate": jsonable(certificate_dict(r.certificate)),
            "design": design.scores["vrft"][name],
        }
    return out


def design_from_card3d(card: LabCard3D | str | Path, out_dir: str | Path) -> dict[str, Any]:
    """Design from the 3-D card's ``[data]`` files; write ``bundle/``, ``design.json``,
    ``report.md`` into ``out_dir`` (replaced whole).

    Returns
    -------
    dict
        The design's figures (also in ``design.json``).
    """
    lab = as_lab_card3d(card)
    out = check_replaceable(out_dir, owned=DESIGN_OUTPUTS_3D)
    sched, files = _read_schedule(lab)
    t, P, dropped, files["trajectory"] = _read_trajectory(lab)
    data, info = set_motions3d(sched, t, P)
    study, rt = lab.study, lab.runtime
    summary: dict[str, Any] = {"stage": "feedforward", **info, "trajectory_rows_dropped": dropped}
    if "feedforward" in lab.data:
        ff, files["feedforward"] = _reuse(lab, files)
        summary["feedforward"] = "stage 1's table, reused"
    else:
        ff, scores = fit_inverse_map3d(
            data["motion"], data["speed"], data["command"], data["frequency"], study.grid
        )
        summary.update(cv_rmse_deg=scores["cv_rmse_deg"],
                       cv_rmse_frequency_Hz=scores["cv_rmse"]["frequency"],
                       svr_params=scores["params"])  # fmt: skip
    design = Design3D(ff, {}, None, None, data)  # type: ignore[arg-type]
    feedback = "vrft_log" in lab.data or "vrft_iv_log" in lab.data
    if feedback:
        vr, logs = _vrft_logs(lab, ff, rt.speed)
        files.update(logs)
        design.azimuth_loop, design.elevation_loop, notes = tune_loops3d(vr, study)
        design.scores["vrft"] = notes
        summary.update(stage="d2oic", vrft_ticks=int(len(vr["r_az"])),
                       loops=_loops_summary(design))  # fmt: skip
    bundle = bundle3d_from_design(
        design, study, robot=lab.robot, coils=lab.coils, robot_density=lab.robot_density,
        config=rt, feedback=feedback, provenance={"card": lab.text, "data_files": files},
    )  # fmt: skip
    summary["data_files"] = files
    _write(out, bundle, summary, _report(lab, summary))
    return summary


def _write(out: Path, bundle: Bundle3D, summary: dict[str, Any], report: str) -> None:
    with replace_folder(out, owned=DESIGN_OUTPUTS_3D) as tmp:
        bundle.write(Path(tmp) / "bundle")
        (Path(tmp) / "design.json").write_text(dumps(summary, indent=2, sort_keys=True) + "\n")
        (Path(tmp) / "report.md").write_text(report, encoding="utf-8")


def _report(lab: LabCard3D, s: dict[str, Any]) -> str:
    """``report.md``: what was designed from which files."""
    lines = [
        f"# 3-D design: {lab.card.name}",
        "",
        f"- stage: **{s['stage']}**; robot {lab.robot.name} ({lab.robot_density:g} kg/m³) in "
        f"a fluid of {lab.fluid.density:g} kg/m³, {lab.fluid.viscosity * 1e3:g} mPa·s; "
        f"{lab.coils.n_coils} coils",
        f"- acquisition: {s['valid_sets']} of {s['sets']} sets gave a motion; holds started "
        f"{s['hold_start_offset_um']['median']:.1f} µm (median, max "
        f"{s['hold_start_offset_um']['max']:.1f} µm) from the home",
    ]
    if "cv_rmse_deg" in s:
        cv = s["cv_rmse_deg"]
        lines.append(
            f"- inverse map over the sphere: CV RMSE azimuth {cv['azimuth']:.2f}°, elevation "
            f"{cv['elevation']:.2f}°, frequency {s['cv_rmse_frequency_Hz']:.3f} Hz"
        )
    else:
        lines.append(f"- inverse map: {s['feedforward']}")
    for name, loop in (s.get("loops") or {}).items():
        c = loop["certificate"]
        lines.append(
            f"- {name} loop: VRFT θ = {[round(v, 4) for v in loop['theta']]}, "
            f"certified {c.get('certified')} ({loop['design']})"
        )
    lines += ["", "Data files (SHA-256):", ""]
    for key, e in s["data_files"].items():
        lines.append(f"- {key}: `{e['path']}` {e['sha256'][:16]}…")
    return "\n".join(lines) + "\n"
