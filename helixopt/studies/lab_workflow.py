"""The lab workflow through files: protocols out, logs in, a controller bundle out.

Each step is a command and a documented file (units in column names, SI values unless the
name says otherwise, ``format_version`` in every manifest):

1. :func:`protocol_acquisition` — ``helixopt protocol acquisition CARD --out DIR``:
   ``DIR/schedule.csv`` (the currents to play at the field rate, see
   :func:`helixopt.datadriven.acquisition.acquisition_schedule`) and ``DIR/manifest.json``.
2. The rig plays it and films; ``helixopt track VIDEO`` turns the film into a trajectory.
3. :func:`design_from_card` — ``helixopt design CARD --out DIR`` with ``[data] schedule`` and
   ``trajectory``: the SVR inverse model (grid search + CV, each kernel of ``[design]``), a
   bundle with the feedforward only, and ``report.md``.
4. :func:`protocol_vrft` — ``helixopt protocol vrft BUNDLE --out FILE``: the heading schedule
   ``t_s, heading_rad`` of the closed-loop VRFT experiment (and ``FILE_iv.csv``, the repeat,
   when the design uses instruments).
5. The rig runs :class:`helixopt.runtime.Runtime` with the bundle and writes its run log.
6. :func:`design_from_card` with ``[data] vrft_log`` (and ``vrft_iv_log``): VRFT in D²-OIC
   mode with the stability constraint; the bundle holds the whole controller and certificate.
   ``[data] feedforward = "d1"`` takes stage 1's inverse model from its design folder instead of
   fitting it again (:mod:`helixopt.studies.lab_feedforward`).
7. :func:`evaluate_log` — ``helixopt evaluate LOG --path FILE``: the paper's metrics.

A lab card (``kind = "lab"``) has the tables ``[robot]`` (``preset`` or ``name`` and
``length``), ``[coils]`` (``preset = "eight"``, a calibration ``file`` or a bundled name such as
``file = "octomag"``; a calibration file needs ``limits = "limits.toml"``), ``[acquisition]``,
``[design]`` (``preset = "default"`` or ``"fast"`` and overrides), ``[runtime]`` and ``[data]``.
Every file is written atomically (:mod:`helixopt.core.atomic`), JSON strictly (no ``NaN``);
``helixopt design`` replaces its ``--out`` folder whole (:func:`write_design_outputs`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from helixopt.control.controllers import LinearController
from helixopt.control.paths import ReferencePath
from helixopt.core.atomic import atomic_path, check_replaceable, replace_folder, write_text_atomic
from helixopt.core.cards import Card, CardReader, load_card
from helixopt.core.checks import wrap_angle
from helixopt.core.datafiles import sha256_file, write_table
from helixopt.core.exceptions import ConfigError, InfeasibleError
from helixopt.core.jsonio import dumps, jsonable
from helixopt.datadriven.acquisition import (
    STATUS_TRACKER_FROZEN,
    AcquisitionProtocol,
    acquisition_schedule,
    dataset_from_schedule,
)
from helixopt.datadriven.acquisition import protocol_angles as lab_angles
from helixopt.datadriven.data_checks import check_schedule_manifest, find_frozen
from helixopt.datadriven.logs import (
    RunLog,
    read_path,
    read_run_log,
    read_schedule,
    read_trajectory,
)
from helixopt.hardware.calibration import BUNDLED
from helixopt.hardware.coils import EightCoilSystem
from helixopt.hardware.robot import HS, TS, Robot
from helixopt.hardware.system import CoilSystem
from helixopt.runtime.bundle import Bundle, load_bundle
from helixopt.runtime.feedforward import KernelDirectionMap
from helixopt.runtime.heading import motion_headings
from helixopt.sim.bench import film_schedule, run_bundle
from helixopt.sim.loop import LoopConfig
from helixopt.studies.config import TRIALS, VRFT_MODES, StudyConfig, bench_plant
from helixopt.studies.design_workflow import (
    PAPER_TIME_CONSTANT,
    certificate_dict,
    fit_inverse_map,
    tune_feedback,
    valid_pairs,
)
from helixopt.studies.lab_feedforward import reuse_feedforward
from helixopt.studies.lab_report import design_report

__all__ = [
    "LAB_FORMAT_VERSION",
    "LabCard",
    "protocol_acquisition",
    "design_from_card",
    "protocol_vrft",
    "evaluate_log",
    "vrft_data_from_logs",
    "atomic_table",
    "DESIGN_OUTPUTS",
    "write_design_outputs",
    "bench_workflow",
]

LAB_FORMAT_VERSION = 1
_ROBOTS = {"TS": TS, "HS": HS}


# ------------------------------------------------------------------------------------------------
# Files written whole or not at all
# ------------------------------------------------------------------------------------------------
def atomic_table(path: str | Path, columns: Mapping[str, Any], *, comments: tuple = ()) -> Path:
    """Write a CSV/NPZ table under a unique temporary name and rename it when complete."""
    with atomic_path(path) as tmp:
        write_table(tmp, columns, comments=comments)
    return Path(path)


def atomic_json(path: str | Path, data: Mapping[str, Any]) -> Path:
    """Write strict JSON (sorted keys, ``null`` for NaN) atomically."""
    return write_text_atomic(path, dumps(data, indent=2, sort_keys=True) + "\n")


#: What ``helixopt design`` writes into its ``--out`` folder (and all it may hold).
DESIGN_OUTPUTS = ("bundle", "design.json", "report.md", "fig08_inverse_model.png")


def write_design_outputs(out: Path, bundle: Bundle, summary: dict, report: str, extra: Any) -> None:
    """Write ``bundle/``, ``design.json``, ``report.md`` (and ``extra(folder)``'s figure) into
    a new folder that replaces ``out`` whole in one atomic swap (:mod:`helixopt.core.atomic`):
    a killed run leaves the whole old design or the whole new one; of
    concurrent designs the last wins; foreign files in ``out`` are refused."""
    with replace_folder(out, owned=DESIGN_OUTPUTS) as tmp:
        bundle.write_into(tmp / "bundle")
        (tmp / "design.json").write_text(dumps(summary, indent=2, sort_keys=True) + "\n")
        (tmp / "report.md").write_text(report, encoding="utf-8")
        if extra is not None:
            extra(tmp)


# ------------------------------------------------------------------------------------------------
# The lab card
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LabCard:
    """A lab card, read and validated (see the module docstring for its tables)."""

    #: ``helixopt run`` leaves the ``--out`` folder to :func:`design_from_card`, which
    #: replaces it whole once the design is complete (nothing is created for a failed one).
    replaces_out_folder = True

    card: Card
    robot: Robot
    coils: CoilSystem
    protocol: AcquisitionProtocol
    study: StudyConfig
    speed: float | None
    data: dict[str, Path]
    text: str

    @classmethod
    def from_card(cls, card: Card) -> LabCard:
        """Read the card's tables (unknown keys and wrong units raise, naming the key)."""
        r = card.reader()
        robot = _robot(r.table("robot", None))
        coils = _coils(r.table("coils", None))
        protocol, study = _design(r.table("acquisition", None), r.table("design", None))
        rt = r.table("runtime", None)
        loop = LoopConfig(
            control_rate=rt.quantity("control_rate", "frequency", 100.0),
            field_rate=protocol.field_rate,
            field_frequency=rt.quantity("field_frequency", "frequency", 4.25),
            field_magnitude=rt.quantity("field", "magnetic_flux_density", 10e-3),
            guidance_gain=rt.number("guidance_gain", 1.0, low=0.0),
        )
        speed = rt.quantity("speed", "speed", None)
        rt.finish()
        study = replace(study, loop=loop, robot=robot.name)
        d = r.table("data", None)
        data = {}
        keys = ("schedule", "schedule_manifest", "trajectory", "feedforward", "vrft_log")
        for key in (*keys, "vrft_iv_log"):
            value = d.raw(key, None)
            if value is not None:
                if not isinstance(value, str):
                    raise ConfigError(f"{d.where}: {key} must be a file path (a string)")
                base = card.path.parent if card.path is not None else Path.cwd()
                data[key] = (base / value).resolve()
        d.finish()
        r.finish()
        text = card.path.read_text(encoding="utf-8") if card.path is not None else ""
        return cls(card, robot, coils, protocol, study, speed, data, text)

    @classmethod
    def load(cls, path: str | Path) -> LabCard:
        """Load a lab card file."""
        card = load_card(path)
        if card.kind != "lab":
            raise ConfigError(f"{path}: a lab card has kind = 'lab', this one {card.kind!r}")
        return cls.from_card(card)

    def need(self, key: str) -> Path:
        """The ``[data]`` file ``key`` (it must be named and exist)."""
        if key not in self.data:
            raise ConfigError(f"{self.card.path}: [data] lacks {key} (a file path)")
        p = self.data[key]
        if not p.is_file():
            raise ConfigError(f"{self.card.path}: [data] {key} = {str(p)!r}: no such file")
        return p

    def inspect(self) -> str:
        """What the card sets up."""
        p = self.protocol
        lines = [
            f"lab card {self.card.name}: robot {self.robot.name}, {self.coils.n_coils} coils",
            f"acquisition  {p.n_sets} sets, {p.points} points every {p.sample_period:g} s, "
            f"{p.frequency:g} Hz x {p.magnitude * 1e3:g} mT, settle {p.settle:g} s",
            f"design       kernels {', '.join(self.study.kernels)}, {self.study.cv_folds}-fold CV",
            "data         " + (", ".join(f"{k} = {v}" for k, v in self.data.items()) or "none"),
        ]
        return "\n".join(lines)

    def run(self, out_dir: Path, *, progress: bool = True) -> dict[str, Any]:
        """``helixopt run`` on a lab card: the design from its ``[data]``."""
        return design_from_card(self, out_dir)


def _robot(r: CardReader) -> Robot:
    preset = r.string("preset", None, choices=sorted(_ROBOTS))
    if preset is not None:
        r.finish()
        return _ROBOTS[preset]
    name = r.string("name", "custom")
    length = r.quantity("length", "length")
    r.finish()
    return Robot(name=name, length=length)


def _coils(r: CardReader) -> CoilSystem:
    preset = r.string("preset", None, choices=["eight"])
    file = r.raw("file", None)
    limits = r.string("limits", None)  # a limits file: a calibration file carries none
    r.finish()
    base = r.base or Path.cwd()
    lim = None if limits is None else base / limits
    if file is not None:
        if str(file).lower() in BUNDLED:  # a calibration shipped with helixopt ("octomag")
            return CoilSystem.from_file(str(file), limits=lim)
        return CoilSystem.from_file(base / str(file), limits=lim)
    if lim is not None:
        raise ConfigError(f"{r.where}: limits applies to a calibration file = ...; give one")
    del preset
    return EightCoilSystem()


def _design(a: CardReader, d: CardReader) -> tuple[AcquisitionProtocol, StudyConfig]:
    preset = d.string("preset", "default", choices=["default", "fast"])
    base = StudyConfig.fast() if preset == "fast" else StudyConfig()
    protocol = AcquisitionProtocol(
        n_sets=a.integer("sets", base.n_sets, low=2),
        points=a.integer("points", base.points, low=4),
        sample_period=a.quantity("sample_period", "time", 0.01),
        frequency=a.quantity("frequency", "frequency", 5.0),
        magnitude=a.quantity("field", "magnetic_flux_density", 10e-3),
        settle=a.quantity("settle", "time", 0.5),
        field_rate=a.quantity("field_rate", "frequency", 1000.0),
    )
    a.finish()
    changes: dict[str, Any] = {"n_sets": protocol.n_sets, "points": protocol.points}
    if "kernels" in d:
        changes["kernels"] = tuple(d.raw("kernels"))
    for key, name in (("C", "svr_C"), ("gamma", "svr_gamma"), ("epsilon", "svr_epsilon")):
        if key in d:
            changes[name] = tuple(float(v) for v in d.raw(key))
    for key in ("seed", "cv_folds", "vrft_order"):
        if key in d:
            changes[key] = d.integer(key, low=0)
    if "vrft_mode" in d:
        changes["vrft_mode"] = d.string("vrft_mode", choices=VRFT_MODES)
    if "test_fraction" in d:
        changes["test_fraction"] = d.number("test_fraction", low=0.0, high=0.5)
    if "vrft_iv" in d:
        changes["vrft_iv"] = d.boolean("vrft_iv")
    for key in ("vrft_duration", "reference_time_constant"):
        if key in d:
            changes[key] = d.quantity(key, "time")
    if "vrft_hold" in d:
        changes["vrft_hold"] = tuple(d.quantities("vrft_hold", "time", length=2))
    for key in ("vrft_step", "feedback_limit"):
        if key in d:
            changes[key] = d.quantity(key, "angle")
    if d.raw("stability", None) == "off":  # no small-gain constraint (the design says so)
        changes["stability"] = None
    elif "stability" in d:
        changes["stability"] = d.number("stability", low=0.0, high=1.0)
    for key in ("vrft_max_gain", "vrft_zero_radius"):
        if key in d:
            changes[key] = d.number(key, low=0.0)
    d.finish()
    return protocol, base.replace(**changes)


def _lab(card: LabCard | str | Path) -> LabCard:
    return card if isinstance(card, LabCard) else LabCard.load(card)


# ------------------------------------------------------------------------------------------------
# 1. Acquisition protocol out
# ------------------------------------------------------------------------------------------------
def protocol_acquisition(card: LabCard | str | Path, out_dir: str | Path) -> Path:
    """Write ``schedule.csv`` and ``manifest.json`` of the acquisition protocol.

    Returns
    -------
    pathlib.Path
        ``out_dir``.
    """
    lab = _lab(card)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sched = acquisition_schedule(lab.coils, lab.protocol)
    written = atomic_table(out / "schedule.csv", sched)
    p = lab.protocol
    atomic_json(
        out / "manifest.json",
        {
            "format": "helixopt acquisition protocol",
            "format_version": LAB_FORMAT_VERSION,
            "n_coils": lab.coils.n_coils,
            "sets": p.n_sets,
            "points": p.points,
            "sample_period_s": p.sample_period,
            "frequency_Hz": p.frequency,
            "field_T": p.magnitude,
            "settle_s": p.settle,
            "field_rate_Hz": p.field_rate,
            "duration_s": float(len(sched["t_s"]) / p.field_rate),
            "rows": len(sched["t_s"]),
            "schedule_sha256": sha256_file(written),
            "robot": lab.robot.name,
            "columns": list(sched),
            "film": "film the whole schedule; track it into t_s, x_um, y_um on this clock",
        },
    )
    return out


# ------------------------------------------------------------------------------------------------
# 3 and 6. Design from logs
# ------------------------------------------------------------------------------------------------
def _file_entry(table: Any) -> dict[str, str]:
    return {"path": str(table.path), "sha256": table.sha256}


def _frame_heading(log: RunLog, u: np.ndarray) -> tuple[np.ndarray, int]:
    """The measured heading at the frames, on the command's branch, interpolated per tick."""
    c = log.columns
    fresh = log.frames & np.isfinite(c["heading_rad"])
    if fresh.sum() < 10:
        raise ConfigError(
            f"{log.table.path}: fewer than 10 frames with a heading; run the VRFT experiment "
            "longer or check the camera"
        )
    ticks = np.flatnonzero(fresh)
    on_branch = u[ticks] + np.asarray(wrap_angle(c["heading_rad"][ticks] - u[ticks]))
    return np.interp(np.arange(u.size), ticks, np.unwrap(on_branch)), int(ticks[0])


def _no_stale_ticks(log: RunLog) -> None:
    """Refuse a VRFT log in which the runtime went stale (zero currents, no command)."""
    stale = log.stale | ~np.isfinite(log.columns["command_angle_rad"])
    if stale.any():
        t = log.columns["t_s"][stale]
        raise ConfigError(
            f"{log.table.path}: {int(stale.sum())} ticks are stale (no accepted camera position, "
            f"zero currents) between t = {t[0]:g} and {t[-1]:g} s; VRFT needs the loop running "
            "throughout: fix the tracking and run the experiment again"
        )


def vrft_data_from_logs(log: RunLog, log_iv: RunLog | None = None) -> dict[str, np.ndarray]:
    """VRFT's signals from the experiment's run log(s): ``t, u, y, y_iv, r`` (rad, unwrapped).

    ``u`` is the logged command, ``y`` the measured heading at the frames interpolated per
    tick (a held staircase would make spikes in the virtual reference); ``y_iv`` is the same
    from the repeat (same schedule, same feedforward, so the same input), the instrument.

    Raises
    ------
    ConfigError
        The repeat has another clock or another input than the first run, or a run went stale.
    """
    c = log.columns
    for run in (log, log_iv):
        if run is not None:
            _no_stale_ticks(run)
    u = np.unwrap(c["command_angle_rad"])
    y, first = _frame_heading(log, u)
    y_iv = None
    if log_iv is not None:
        c2 = log_iv.columns
        if c2["t_s"].size != c["t_s"].size or not np.allclose(
            c2["t_s"] - c2["t_s"][0], c["t_s"] - c["t_s"][0], atol=1e-9
        ):
            raise ConfigError(
                f"{log_iv.table.path}: the repeat's t_s is not the first run's "
                f"({log.table.path}); both must play the same heading schedule"
            )
        du = np.max(
            np.abs(np.asarray(wrap_angle(c2["command_angle_rad"] - c["command_angle_rad"])))
        )
        if du > 1e-6:
            raise ConfigError(
                f"{log_iv.table.path}: column 'command_angle_rad' differs from "
                f"{log.table.path} by up to {du:.3g} rad; the repeat must have the same input"
            )
        y_iv, first_iv = _frame_heading(log_iv, u)
        first = max(first, first_iv)
    t = c["t_s"]
    return {
        "t": t[first:] - t[first],
        "u": u[first:],
        "y": y[first:],
        "y_iv": None if y_iv is None else y_iv[first:],
        "r": np.unwrap(c["desired_heading_rad"][first:]),
    }


def _speed(lab: LabCard, ds: Any) -> float:
    """``v_f`` for the guidance: the card's, or the acquisition's median set speed scaled to the
    run's field frequency (speed ∝ frequency below step-out)."""
    if lab.speed is not None:
        return lab.speed
    ok = np.asarray(ds.valid_sets, dtype=bool)
    return float(np.median(ds.speed[ok])) * lab.study.loop.field_frequency / lab.protocol.frequency


def _schedule_manifest(lab: LabCard) -> Path:
    """The acquisition manifest of the card's schedule: ``[data] schedule_manifest``, or the
    ``manifest.json`` beside the schedule (``helixopt protocol acquisition`` writes both)."""
    if "schedule_manifest" in lab.data:
        return lab.need("schedule_manifest")
    beside = lab.need("schedule").parent / "manifest.json"
    if not beside.is_file():
        raise ConfigError(
            f"{lab.card.path}: no acquisition manifest beside [data] schedule ({beside}); keep "
            "the manifest.json that helixopt protocol acquisition wrote with the schedule, or "
            'name it: [data] schedule_manifest = "path/manifest.json"'
        )
    return beside


def _fit_feedforward(lab: LabCard, ds: Any) -> tuple[KernelDirectionMap, dict[str, Any]]:
    """The SVR inverse model by grid search and CV over the card's kernels, and the scores."""
    motion, command = valid_pairs(ds)
    scores: dict[str, Any] = {}
    models: dict[str, Any] = {}
    for kernel in lab.study.kernels:
        models[kernel], scores[kernel] = fit_inverse_map(
            motion, command, lab.study, kernel=kernel, warn_indefinite=False
        )
    scores["selected"] = min(lab.study.kernels, key=lambda k: scores[k]["cv_rmse_deg"])
    return KernelDirectionMap.from_model(models[scores["selected"]]), scores


def design_from_card(
    card: LabCard | str | Path, out_dir: str | Path, *, extra: Callable[[Path], Any] | None = None
) -> dict[str, Any]:
    """Design from the card's ``[data]`` files; write ``bundle/``, ``report.md``, ``design.json``.

    The outputs replace ``out_dir`` whole (:func:`write_design_outputs`, ``extra`` too).

    Stage 1 (``schedule`` and ``trajectory``): the SVR feedforward. Stage 2 (also ``vrft_log``,
    optionally ``vrft_iv_log``): plus VRFT of the feedback (the study's ``vrft_mode``) with
    the stability constraint.

    Returns
    -------
    dict
        The design's figures (also in ``design.json``).
    """
    lab = _lab(card)
    out = check_replaceable(out_dir, owned=DESIGN_OUTPUTS)  # refused now, not after the design
    n = lab.coils.n_coils
    sched, stab = read_schedule(lab.need("schedule"), n_coils=n, where="[data] schedule")
    checked = check_schedule_manifest(
        sched, stab.sha256, _schedule_manifest(lab), where=f"[data] schedule {stab.path}"
    )
    t, x, y, ttab, dropped = read_trajectory(lab.need("trajectory"), where="[data] trajectory")
    copies, frozen = find_frozen(t, x, y, where=f"[data] trajectory {ttab.path}")
    ds = dataset_from_schedule(sched, t, x, y, where=str(ttab.path), exclude=copies)
    files = {"schedule": _file_entry(stab), "trajectory": _file_entry(ttab)}
    if "feedforward" in lab.data:  # stage 1's inverse model, not fitted again
        ff, scores, files["feedforward"] = reuse_feedforward(lab.data["feedforward"], files)
    else:
        ff, scores = _fit_feedforward(lab, ds)
    loop = replace(lab.study.loop, speed=_speed(lab, ds))
    rcfg = loop.runtime_config(lab.robot)
    study = lab.study
    summary: dict[str, Any] = {
        "stage": "feedforward",
        "sets": ds.n_sets,
        "valid_sets": int(np.sum(ds.valid_sets)),
        "trajectory_rows_dropped": dropped,
        "trajectory_frozen_rows_excluded": int(np.count_nonzero(copies)),
        "sets_lost_to_frozen_tracker": np.unique(
            ds.set_index[(ds.status & STATUS_TRACKER_FROZEN) != 0]
        ).tolist(),
        "trajectory_frozen_spans_s": [[f.start_s, f.end_s] for f in frozen],
        "schedule_checked": checked,
        "kernels": scores,
        "speed_m_per_s": rcfg.speed,
    }
    fb = vrft = cert = None
    if "vrft_log" in lab.data:
        log = read_run_log(lab.need("vrft_log"), n_coils=n, where="[data] vrft_log")
        files["vrft_log"] = _file_entry(log.table)
        log_iv = None
        if "vrft_iv_log" in lab.data:
            log_iv = read_run_log(lab.need("vrft_iv_log"), n_coils=n, where="[data] vrft_iv_log")
            files["vrft_iv_log"] = _file_entry(log_iv.table)
        elif study.vrft_iv:
            study = study.replace(vrft_iv=False)
            summary["note"] = "no vrft_iv_log: plain least squares (no instrument)"
        _check_feedforward(log, ff)
        try:
            result = tune_feedback(vrft_data_from_logs(log, log_iv), ff, study)
        except InfeasibleError as exc:
            if study.vrft_mode != "feedback":
                raise
            raise InfeasibleError(
                f'{exc}\nOr design with the paper\'s eq. 25: vrft_mode = "d2oic" and '
                f'reference_time_constant = "{PAPER_TIME_CONSTANT} s" in the card\'s [design] '
                "table."
            ) from exc
        fb = LinearController(result, dt=1.0 / rcfg.control_rate, limit=study.feedback_limit)
        vrft = {
            "theta": [float(v) for v in np.ravel(result.theta)],
            "basis": {"class": "extended_pid", "order": study.vrft_order},  # tune_feedback's
        }
        cert = jsonable(certificate_dict(result.certificate))
        summary.update(
            stage="d2oic",
            vrft_mode=study.vrft_mode,
            vrft_theta=vrft["theta"],
            vrft_certificate=cert,
        )
    bundle = Bundle.from_design(
        robot=lab.robot,
        coils=lab.coils,
        config=rcfg,
        feedforward=ff,
        feedback=fb,
        feedback_limit=study.feedback_limit,
        vrft=vrft,
        certificate=cert,
        provenance={"card": lab.text, "data_files": files},
        experiment=_experiment(study),
    )
    write_design_outputs(out, bundle, summary, design_report(lab, ds, summary, bundle), extra)
    return summary


def _check_feedforward(log: RunLog, ff: KernelDirectionMap) -> None:
    """The VRFT log must come from this design's feedforward (its u_nl is C_nl(θ_r))."""
    c = log.columns
    want = np.asarray(ff.predict(c["desired_heading_rad"]), dtype=float)
    gap = float(np.max(np.abs(np.asarray(wrap_angle(c["u_nl_rad"] - want)))))
    if gap > 1e-6:
        raise ConfigError(
            f"{log.table.path}: column 'u_nl_rad' differs from this design's feedforward by up "
            f"to {gap:.3g} rad; run the VRFT experiment with the stage-1 bundle of these data"
        )


def _experiment(study: StudyConfig) -> dict[str, Any]:
    return {
        "duration_s": study.vrft_duration,
        "hold_s": [float(v) for v in study.vrft_hold],
        "step_rad": study.vrft_step,
        "seed": study.seed + 1,
        "instruments": bool(study.vrft_iv),
    }


# ------------------------------------------------------------------------------------------------
# 4. VRFT experiment out
# ------------------------------------------------------------------------------------------------
def vrft_schedule_rows(
    duration: float, hold: tuple[float, float], step: float, seed: int
) -> np.ndarray:
    """The VRFT experiment's random heading schedule: rows ``(t_s, heading_rad)``.

    Held headings for ``hold`` (min, max) seconds each, steps uniform in ±``step``; the last
    row, at ``duration``, marks the end of the experiment.
    """
    rng = np.random.default_rng(seed)
    times, values = [0.0], [float(rng.uniform(-math.pi, math.pi))]
    while times[-1] < duration:
        times.append(times[-1] + float(rng.uniform(*hold)))
        values.append(float(wrap_angle(values[-1] + rng.uniform(-step, step))))
    keep = [i for i, tt in enumerate(times) if tt < duration]
    rows = [(times[i], values[i]) for i in keep]
    rows.append((float(duration), rows[-1][1]))
    return np.array(rows)


def protocol_vrft(bundle: str | Path, out_file: str | Path) -> list[Path]:
    """Write the VRFT experiment's heading schedule (and its repeat when instruments are used).

    Returns
    -------
    list of pathlib.Path
        ``[out_file]`` or ``[out_file, out_file_iv]`` (the repeat plays the same schedule with
        fresh noise: the instrument of VRFT's IV estimate).
    """
    b = load_bundle(bundle)
    if b.stage != "feedforward":
        raise ConfigError(f"{bundle}: the VRFT experiment runs on a stage-1 (feedforward) bundle")
    e = b.manifest.get("experiment")
    if not isinstance(e, Mapping):
        raise ConfigError(f"{bundle}: the manifest has no 'experiment' (VRFT settings)")
    rows = vrft_schedule_rows(e["duration_s"], tuple(e["hold_s"]), e["step_rad"], int(e["seed"]))
    out = Path(out_file)
    cols = {"t_s": rows[:, 0], "heading_rad": rows[:, 1]}
    comments = ("helixopt VRFT heading schedule format_version=1; hold each row to the next",)
    paths = [atomic_table(out, cols, comments=comments)]
    if e.get("instruments"):
        paths.append(
            atomic_table(out.with_name(f"{out.stem}_iv{out.suffix}"), cols, comments=comments)
        )
    return paths


# ------------------------------------------------------------------------------------------------
# 7. Validate a run
# ------------------------------------------------------------------------------------------------
def evaluate_log(
    log_path: str | Path,
    *,
    path: str | Path | None = None,
    body_length: float | None = None,
    heading_window: float = 0.2,
    finish_tolerance: float = 1e-6,
) -> dict[str, Any]:
    """The paper's metrics of a run log, from its measured positions.

    With ``path`` (a path file): mean and max ``|E_d|`` (µm and % of the body length), mean and
    max ``|E_θ|`` (deg) and the time to finish. Without: step metrics of each step of the
    logged heading schedule (errors of the measured heading).
    """
    log = read_run_log(log_path)
    c = log.columns
    fr = log.frames
    t, x, y = c["t_s"][fr], c["x_m"][fr], c["y_m"][fr]
    if body_length is None:
        body_length = (log.meta.get("bundle") or {}).get("robot_length_m")
    out: dict[str, Any] = {
        "log": str(log_path),
        "ticks": int(c["t_s"].size),
        "frames": int(fr.sum()),
        "duration_s": float(c["t_s"][-1] - c["t_s"][0]),
    }
    if path is None:
        out["steps"] = _step_table(c)
        return out
    ref = ReferencePath(read_path(path))
    e_d, seg, arc = ref.nearest_many(np.column_stack([x, y]))
    h = motion_headings(t, x, y, heading_window)
    ok = np.isfinite(h) & (seg >= 0)
    e_th = np.asarray(wrap_angle(h[ok] - ref.tangent_angles[seg[ok]]), dtype=float)
    d = np.abs(e_d)
    done = np.flatnonzero(arc >= ref.length - finish_tolerance)
    out.update(
        mean_abs_distance_um=float(d.mean() * 1e6),
        max_abs_distance_um=float(d.max() * 1e6),
        mean_abs_yaw_deg=float(np.degrees(np.abs(e_th).mean())) if e_th.size else math.nan,
        max_abs_yaw_deg=float(np.degrees(np.abs(e_th).max())) if e_th.size else math.nan,
        final_progress=float(arc[-1] / ref.length),
        time_to_finish_s=float(t[done[0]] - c["t_s"][0]) if done.size else None,
    )
    if body_length:
        out["mean_abs_distance_pct"] = float(d.mean() / body_length * 100)
        out["max_abs_distance_pct"] = float(d.max() / body_length * 100)
    return out


def _step_table(
    c: Mapping[str, np.ndarray], band: float = math.radians(10.0)
) -> list[dict[str, Any]]:
    """Step metrics of each change of ``desired_heading_rad`` (measured heading)."""
    t = c["t_s"] - c["t_s"][0]
    r = c["desired_heading_rad"]
    h = c["heading_rad"]
    edges = np.concatenate([[0], np.flatnonzero(np.abs(np.diff(r)) > 1e-12) + 1, [t.size]])
    rows = []
    for a, b in zip(edges[1:-1], edges[2:], strict=True):
        e = np.asarray(wrap_angle(r[a] - h[a:b]), dtype=float)
        tt = t[a:b] - t[a]
        fin = np.isfinite(e)
        after = fin & (tt >= 1.0)
        steady = fin & (tt >= 0.6 * tt[-1])
        outside = ~(np.abs(e) <= band)
        settle = (
            0.0
            if not outside.any()
            else (math.inf if outside[-1] else float(tt[np.flatnonzero(outside)[-1] + 1]))
        )
        es = e[steady]
        rows.append(
            {
                "t_step_s": float(t[a]),
                "target_rad": float(r[a]),
                "max_error_deg": float(np.degrees(np.abs(e[after]).max())) if after.any() else None,
                "steady_state_error_deg": float(
                    np.degrees(abs(math.atan2(np.sin(es).mean(), np.cos(es).mean())))
                ) if es.size else None,
                "settling_time_s": None if math.isinf(settle) else settle,
            }
        )  # fmt: skip
    return rows


# ------------------------------------------------------------------------------------------------
# Steps 1–7 on the simulated bench, through files only (the demo runs this)
# ------------------------------------------------------------------------------------------------
def bench_workflow(
    cfg: StudyConfig, out_dir: str | Path, *, progress: Any = None
) -> dict[str, Any]:
    """Run the lab workflow's seven steps through files on the study's simulated bench.

    The bench (:mod:`helixopt.sim.bench`) plays the schedule, films it, runs the bundles the
    designs wrote (loaded back with ``Runtime.load``) and writes their logs; the designs read
    only those files. The line run is evaluated from its log (measured positions) and, beside
    it, from the simulator's true positions.

    Returns
    -------
    dict
        ``stage1``/``stage2`` design summaries, ``line_from_log`` and ``line_true`` metrics,
        and the folder.
    """
    say = progress or (lambda _m: None)
    out = Path(out_dir)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    preset = "fast" if cfg.n_sets == StudyConfig.fast().n_sets else "default"
    text = (
        f'[card]\nkind = "lab"\nname = "{cfg.robot} on the simulated bench"\n\n'
        f'[robot]\npreset = "{cfg.robot}"\n\n[coils]\npreset = "eight"\n\n'
        f"[acquisition]\nsets = {cfg.n_sets}\npoints = {cfg.points}\n\n"
        f'[design]\npreset = "{preset}"\nseed = {cfg.seed}\n\n'
        '[data]\nschedule = "acq/schedule.csv"\ntrajectory = "acq/trajectory.csv"\n'
    )
    card1 = write_text_atomic(out / "lab.toml", text)
    card2 = write_text_atomic(
        out / "lab_stage2.toml",
        text + 'feedforward = "d1"\nvrft_log = "runs/vrft_log.csv"\n'
        'vrft_iv_log = "runs/vrft_iv_log.csv"\n',
    )
    say("lab workflow 1-2: acquisition schedule out, played and filmed on the bench")
    protocol_acquisition(card1, out / "acq")
    start = (0.0, 0.0, float(lab_angles(cfg.n_sets)[0]))
    plant = bench_plant(cfg, cfg.robot, start=start, trial=TRIALS["acquire"])
    film_schedule(plant, out / "acq/schedule.csv", out / "acq/trajectory.csv", seed=cfg.seed)
    say("lab workflow 3: design stage 1 (SVR feedforward) from the files")
    stage1 = design_from_card(card1, out / "d1")
    say("lab workflow 4-5: VRFT schedule out, run by the loaded bundle, logs in")
    files = protocol_vrft(out / "d1/bundle", out / "runs/vrft.csv")
    for f, (log, trial) in zip(
        files,
        (("vrft_log.csv", TRIALS["vrft"]), ("vrft_iv_log.csv", TRIALS["vrft_iv"])),
        strict=False,
    ):
        loop = replace(cfg.loop, seed=cfg.loop.seed + trial)
        run_bundle(bench_plant(cfg, cfg.robot, trial=trial), out / "d1/bundle",
                   out / "runs" / log, heading=f, config=loop)  # fmt: skip
    say("lab workflow 6: design stage 2 (VRFT, D2-OIC) from the logs")
    stage2 = design_from_card(card2, out / "d2")
    say("lab workflow 7: line tracking with the loaded bundle, evaluated from its log")
    half = 0.5 * cfg.line_length
    line = atomic_table(out / "runs/line.csv", {"x_um": np.array([-half, half]) * 1e6,
                                                 "y_um": np.zeros(2)})  # fmt: skip
    plant = bench_plant(cfg, cfg.robot, start=(-half, 0.0, 0.0), trial=TRIALS["validate"])
    rec = run_bundle(plant, out / "d2/bundle", out / "runs/line_log.csv", path=line,
                     config=cfg.loop)  # fmt: skip
    return {
        "folder": str(out),
        "stage1": stage1,
        "stage2": stage2,
        "line_from_log": evaluate_log(out / "runs/line_log.csv", path=line),
        "line_true": rec.metrics(),
    }
