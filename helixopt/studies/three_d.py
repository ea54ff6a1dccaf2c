"""The 3-D study: gravity-compensated D²-OIC against open loop, PID and Mahoney's oracle.

The design uses only what a lab measures on its bench (:class:`~helixopt.sim.plant3d.Plant3D`'s
camera frames): an acquisition over rotation axes on a Fibonacci lattice × frequencies (with the
robot steered back to its home between sets by a plain position feedback, whose frames are not
used), the inverse map over the sphere fitted by the weighted SVR with CV
(:func:`~helixopt.datadriven.inverse_map3d.fit_inverse_map3d`), then VRFT of the azimuth and
elevation loops of the feedforward-linearised robot (two runs with the same direction schedule
and fresh noise: the second is the instrument), each with its certificate. The oracle alone
reads the bench's true parameters (:meth:`Plant3D.oracle_parameters`).

:func:`run_experiments` follows the paths of :func:`paths` (a level line at constant height,
lines climbing and descending at 30°, a helix of radius 50 µm and pitch 100 µm over two turns,
a figure-eight) on each bench and coil system with each controller and returns one row of
metrics per run (:func:`path_metrics`: mean and max 3-D distance to the path, altitude error,
end gap, in µm and in body lengths). :func:`metrics_table` prints them.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import control
import numpy as np
from numpy.typing import NDArray

from helixopt.control.baselines3d import (
    D2OIC3D,
    PID3D,
    Feedforward3D,
    OpenLoop3D,
    Oracle3D,
)
from helixopt.control.guidance3d import (
    Path3D,
    direction_angles,
    direction_from_angles,
    figure_eight,
    helix_path,
    inclined_line,
    level_line,
)
from helixopt.core.checks import wrap_angle
from helixopt.core.exceptions import ConfigError, InfeasibleError
from helixopt.datadriven.inverse_map3d import (
    Grid3D,
    InverseMap3D,
    acquisition_schedule,
    fibonacci_axes,
    fit_inverse_map3d,
    motion_from_frames,
)
from helixopt.datadriven.vrft import ExtendedPID, Stability, VRFTBounds, VRFTResult, vrft
from helixopt.runtime.field3d import FieldAllocator3D, RotatingField3D
from helixopt.sim.loop3d import (
    Camera3D,
    LoopConfig3D,
    Record3D,
    run_directions,
    run_schedule,
    track_path3d,
)
from helixopt.sim.plant3d import Plant3D

__all__ = [
    "Study3D",
    "Design3D",
    "acquire3d",
    "collect_vrft3d",
    "direction_schedule_rows",
    "vrft_signals3d",
    "tune_loops3d",
    "design3d",
    "controllers3d",
    "paths",
    "path_metrics",
    "position_metrics",
    "run_experiments",
    "metrics_table",
    "summary",
    "learned_tilt",
    "oracle_tilt",
]


@dataclass(frozen=True)
class Study3D:
    """Settings of the 3-D design and experiments.

    Attributes
    ----------
    n_axes, frequencies, hold, settle : int, tuple of float, float, float
        Acquisition: lattice size, frequencies (Hz), hold and settling time per set (s).
    home_frequency : float
        Hz of the homing between sets.
    grid : Grid3D
        The SVR CV grid.
    vrft_duration, vrft_hold : float, tuple of float
        The VRFT experiment's length and the range of each direction step's hold, s.
    vrft_step : float
        Largest azimuth step, rad; the elevation alternates in sign within ± this.
    reference_time_constant : float
        VRFT's reference model ``1 / (T s + 1)``, s.
    vrft_order, stability, vrft_max_gain, vrft_zero_radius :
        As in the 2-D study (extended PID order, δ_N, gain bound, controller-zero radius),
        except that the small-gain condition is imposed on the calibrated bound
        (``Stability(0.8, robust=True)``), so that a design is certified or infeasible.
    feedback_limit : float
        Each loop's authority, rad (as in 2-D).
    reference_delay : int or None
        Ticks by which the feedback's reference is delayed to meet the windowed motion estimate
        (default half the loop's ``direction_window``).
    pid : dict
        Gains of the PID-alone baseline.
    loop : LoopConfig3D
        The closed loop.
    """

    n_axes: int = 64
    frequencies: tuple[float, ...] = (8.0, 11.0, 14.0, 17.0)
    hold: float = 0.6
    settle: float = 0.2
    home_frequency: float = 14.0
    grid: Grid3D = field(default_factory=Grid3D)
    vrft_duration: float = 40.0
    vrft_hold: tuple[float, float] = (0.4, 1.0)
    vrft_step: float = 0.35
    reference_time_constant: float = 0.3
    vrft_order: int = 2
    stability: float | Stability | None = field(default_factory=lambda: Stability(0.8, robust=True))
    vrft_max_gain: float | None = 1.0
    vrft_zero_radius: float | None = 0.98
    feedback_limit: float = 1.2
    reference_delay: int | None = None
    pid: dict[str, float] = field(default_factory=lambda: {"kp": 0.3, "ki": 3.0})
    loop: LoopConfig3D = field(default_factory=LoopConfig3D)
    seed: int = 0

    @classmethod
    def fast(cls, **changes: Any) -> Study3D:
        """A small workload (tests, the demo): 40 axes × 3 frequencies, a 1-point grid."""
        base: dict[str, Any] = dict(
            n_axes=40,
            frequencies=(9.0, 13.0, 17.0),
            grid=Grid3D(C=(30.0,), gamma=(0.5,), epsilon=(0.02,)),
        )
        base.update(changes)
        return cls(**base)


@dataclass
class Design3D:
    """What the 3-D design produced from bench data."""

    inverse_map: InverseMap3D
    scores: dict[str, Any]
    azimuth_loop: VRFTResult
    elevation_loop: VRFTResult
    acquisition: dict[str, NDArray[np.float64]]


def _delay(study: Study3D) -> int:
    if study.reference_delay is not None:
        return int(study.reference_delay)
    return int(round(0.5 * study.loop.direction_window * study.loop.control_rate))


def _homing(
    home: NDArray[np.float64], cfg: LoopConfig3D, frequency: float
) -> Callable[[Any, Camera3D, RotatingField3D, FieldAllocator3D], None]:
    """Steer the robot back to ``home`` by swimming towards it (no model: pure pursuit)."""
    spp = int(round(cfg.field_rate / cfg.control_rate))
    dtf = 1.0 / cfg.field_rate

    def between(plant: Any, cam: Camera3D, gen: RotatingField3D, alloc: FieldAllocator3D) -> None:
        for _ in range(int(3.0 * cfg.control_rate)):
            cam.capture(plant.t, plant.state.position)
            p = cam.position
            assert p is not None
            d = home - p
            n = float(np.linalg.norm(d))
            if n < 15e-6:
                return
            B = gen.samples(plant.robot.chirality * d / n, frequency, cfg.field_magnitude, spp, dtf)
            plant.apply_currents(alloc(p, B), dtf)

    return between


def acquire3d(plant: Plant3D, study: Study3D, *, trial: int = 0) -> dict[str, NDArray[np.float64]]:
    """Play the acquisition over the sphere × frequencies; return the valid sets.

    Returns
    -------
    dict
        ``motion`` (n, 3), ``speed`` (n,) m/s, ``command`` (n, 3), ``frequency`` (n,) Hz.

    Raises
    ------
    ConfigError
        Fewer than half the sets are valid.
    """
    home = plant.state.position.copy()
    schedule = acquisition_schedule(
        fibonacci_axes(study.n_axes), study.frequencies, study.hold, seed=study.seed
    )
    frames = run_schedule(
        plant, schedule, study.loop, between=_homing(home, study.loop, study.home_frequency),
        trial=trial,
    )  # fmt: skip
    rows = []
    for (axis, f, _), (t, p) in zip(schedule, frames, strict=True):
        m = motion_from_frames(t, p, settle=study.settle)
        if m is not None:
            rows.append((m[0], m[1], axis, f))
    if len(rows) < len(schedule) / 2:
        raise ConfigError(
            f"only {len(rows)} of {len(schedule)} acquisition sets gave a motion; lengthen hold"
        )
    return {
        "motion": np.array([r[0] for r in rows]),
        "speed": np.array([r[1] for r in rows]),
        "command": np.array([r[2] for r in rows]),
        "frequency": np.array([r[3] for r in rows]),
    }


def direction_schedule_rows(study: Study3D) -> NDArray[np.float64]:
    """The VRFT experiment's desired directions: rows ``(t_s, azimuth_rad, elevation_rad)``.

    Azimuth in random steps within ± ``vrft_step``, elevation alternating in sign, each row held
    until the next (the last starts at or after ``vrft_duration``); what the rig plays as a file.
    """
    rng = np.random.default_rng([study.seed, 77])
    times, az, el = [0.0], [0.0], [0.0]
    sign = 1.0
    while times[-1] < study.vrft_duration:
        times.append(times[-1] + float(rng.uniform(*study.vrft_hold)))
        az.append(az[-1] + float(rng.uniform(-study.vrft_step, study.vrft_step)))
        sign = -sign
        el.append(sign * float(rng.uniform(0.1, 1.0)) * study.vrft_step)
    return np.column_stack([times, az, el])


def _direction_schedule(study: Study3D) -> Callable[[float], NDArray[np.float64]]:
    """Piecewise-constant desired directions (:func:`direction_schedule_rows`, held)."""
    rows = direction_schedule_rows(study)
    t_arr = rows[:, 0]
    table = [direction_from_angles(a, e) for a, e in rows[:, 1:]]

    def schedule(t: float) -> NDArray[np.float64]:
        return table[int(np.searchsorted(t_arr, t, side="right")) - 1]

    return schedule


def collect_vrft3d(
    plant: Plant3D, inverse_map: InverseMap3D, study: Study3D
) -> dict[str, NDArray[np.float64]]:
    """Run the feedforward alone twice on the same direction schedule; log r, y per loop.

    Returns
    -------
    dict
        ``r_az``, ``y_az``, ``iv_az``, ``r_el``, ``y_el``, ``iv_el`` (rad, unwrapped), from the
        first tick with a motion estimate in both runs.
    """
    schedule = _direction_schedule(study)
    ff = Feedforward3D(inverse_map, study.loop.speed)
    home = plant.state.position.copy()
    recs: list[Record3D] = []
    for trial in (1, 2):
        plant.reset(home, trial=trial)
        recs.append(
            run_directions(plant, ff, schedule, study.vrft_duration, study.loop, trial=trial)
        )
    return vrft_signals3d(recs[0].desired, [r.motion for r in recs])


def vrft_signals3d(
    desired: NDArray[np.float64], motions: Sequence[NDArray[np.float64]]
) -> dict[str, NDArray[np.float64]]:
    """The two loops' VRFT signals of two runs on one direction schedule.

    Parameters
    ----------
    desired : numpy.ndarray (n, 3)
        The desired directions, tick by tick.
    motions : two numpy.ndarray (n, 3)
        The measured motion directions of the run and of its repeat (NaN before an estimate).

    Returns
    -------
    dict
        ``r_az``, ``y_az``, ``iv_az``, ``r_el``, ``y_el``, ``iv_el`` (rad, unwrapped), from the
        first tick with a motion estimate in both runs.
    """
    first = max(int(np.flatnonzero(np.isfinite(m[:, 0]))[0]) for m in motions)
    out: dict[str, NDArray[np.float64]] = {}
    des = desired[first:]
    r_az = np.unwrap(np.arctan2(des[:, 1], des[:, 0]))
    r_el = np.arcsin(np.clip(des[:, 2], -1, 1))
    for k, motion in enumerate(motions):
        mot = motion[first:]
        y_az = r_az + np.asarray(wrap_angle(np.arctan2(mot[:, 1], mot[:, 0]) - r_az))
        y_el = np.arcsin(np.clip(mot[:, 2], -1, 1))
        out["y_az" if k == 0 else "iv_az"] = y_az
        out["y_el" if k == 0 else "iv_el"] = y_el
    out["r_az"], out["r_el"] = r_az, r_el
    return out


def _vrft_loop(
    r: NDArray[np.float64],
    y: NDArray[np.float64],
    iv: NDArray[np.float64],
    M: control.TransferFunction,
    bounds: VRFTBounds,
    study: Study3D,
    stability: Any,
) -> VRFTResult:
    """One loop's VRFT: the extended PID from (r, y), the repeat as instrument."""
    y0 = float(y[0])
    return vrft(
        r,
        y,
        M,
        ExtendedPID(order=study.vrft_order),
        dt=1.0 / study.loop.control_rate,
        equilibrium=(y0, y0),
        iv=iv,
        stability=stability,
        bounds=bounds,
    )


def tune_loops3d(
    data: dict[str, NDArray[np.float64]], study: Study3D
) -> tuple[VRFTResult, VRFTResult, dict[str, str]]:
    """VRFT (feedback mode, as in 2-D) of the azimuth and elevation loops with certificates.

    Each loop is designed with ``study.stability``; where the calibrated bound cannot be met
    (:class:`~helixopt.core.exceptions.InfeasibleError`) or computed (the FIR of δ̂ does not
    decay within the data: a ConfigError) the loop is designed with the point estimate
    ``|δ̂| ≤ δ_N`` instead, and its certificate then says whether it is certified.

    Returns
    -------
    azimuth, elevation : VRFTResult
    notes : dict
        Per loop, ``"robust"`` or ``"point estimate (robust design infeasible: …)"``.
    """
    M = control.tf([1.0], [study.reference_time_constant, 1.0])
    magnitude = (
        [(2 * math.pi * f, study.vrft_max_gain) for f in (2.0, 5.0, 10.0, 20.0, 45.0)]
        if study.vrft_max_gain is not None
        else []
    )
    bounds = VRFTBounds(zero_radius=study.vrft_zero_radius, magnitude=magnitude)
    out = []
    notes: dict[str, str] = {}
    k = _delay(study)
    n = len(data["y_az"])
    for loop in ("az", "el"):
        # the feedback sees the reference delayed by k ticks against the motion estimate
        r = data[f"r_{loop}"][: n - k]
        y = data[f"y_{loop}"][k:]
        iv = data[f"iv_{loop}"][k:]
        args = (r, y, iv, M, bounds, study)
        name = "azimuth" if loop == "az" else "elevation"
        stab = study.stability
        try:
            out.append(_vrft_loop(*args, stab))
            notes[name] = "robust" if getattr(stab, "robust", False) else "point estimate"
        except (InfeasibleError, ConfigError) as exc:
            # robust bound unmet, or not computable (FIR taps not decaying within the data);
            # a genuine data error (e.g. no excitation) is raised again by the second design
            if not isinstance(stab, Stability) or not stab.robust:
                raise
            out.append(_vrft_loop(*args, dataclasses.replace(stab, robust=False)))
            notes[name] = f"point estimate (robust design infeasible: {str(exc)[:120]})"
    return out[0], out[1], notes


def design3d(plant: Plant3D, study: Study3D | None = None) -> Design3D:
    """Acquire, fit the inverse map over the sphere (CV), collect and tune the two loops."""
    st = Study3D() if study is None else study
    home = plant.state.position.copy()
    data = acquire3d(plant, st)
    model, scores = fit_inverse_map3d(
        data["motion"], data["speed"], data["command"], data["frequency"], st.grid
    )
    plant.reset(home)
    vr = collect_vrft3d(plant, model, st)
    az, el, notes = tune_loops3d(vr, st)
    scores["vrft"] = notes
    plant.reset(home)
    return Design3D(model, scores, az, el, data)


def controllers3d(plant: Plant3D, design: Design3D | None, study: Study3D) -> dict[str, Any]:
    """The four controllers (the oracle reads the bench's true parameters)."""
    cfg = study.loop
    f0 = cfg.speed / plant.robot.distance_per_revolution
    dt = 1.0 / cfg.control_rate
    out: dict[str, Any] = {
        "open loop": OpenLoop3D(f0),
        "oracle": Oracle3D(plant.oracle_parameters(), cfg.speed, cfg.field_magnitude),
        "PID": PID3D(f0, dt=dt, reference_delay=_delay(study), **study.pid),
    }
    if design is not None:
        out["D2-OIC-3D"] = D2OIC3D(
            design.inverse_map,
            design.azimuth_loop,
            design.elevation_loop,
            speed=cfg.speed,
            dt=dt,
            feedback_limit=study.feedback_limit,
            reference_delay=_delay(study),
        )
    return out


def paths() -> dict[str, Path3D]:
    """The five experiment paths (coil centre at the origin, heights within ± 200 µm)."""
    return {
        "level": level_line(),
        "climb 30°": inclined_line(math.radians(30.0)),
        "descend 30°": inclined_line(math.radians(-30.0), start=(-200e-6, 0.0, 100e-6)),
        "helix": helix_path(),
        "figure-eight": figure_eight(),
    }


def path_metrics(record: Record3D, path: Path3D, body_length: float) -> dict[str, float]:
    """Mean and max 3-D distance, altitude error and end gap, in µm and body lengths."""
    return position_metrics(
        record.position, path, body_length, finished=record.finished, duration=record.t[-1]
    )


def position_metrics(
    positions: NDArray[np.float64],
    path: Path3D,
    body_length: float,
    *,
    finished: bool,
    duration: float,
) -> dict[str, float]:
    """:func:`path_metrics` of positions (n, 3), m: the one definition (``evaluate`` too)."""
    d, alt = [], []
    for p in positions:
        foot, _, dist, _ = path.nearest(p)
        d.append(dist)
        alt.append(abs(p[2] - foot[2]))
    da, za = np.asarray(d), np.asarray(alt)
    end = float(np.linalg.norm(positions[-1] - path.end))
    um = 1e6
    return {
        "mean_um": float(da.mean()) * um,
        "max_um": float(da.max()) * um,
        "altitude_mean_um": float(za.mean()) * um,
        "altitude_max_um": float(za.max()) * um,
        "end_gap_um": end * um,
        "mean_bl": float(da.mean()) / body_length,
        "max_bl": float(da.max()) / body_length,
        "end_gap_bl": end / body_length,
        "finished": float(finished),
        "duration_s": float(duration),
    }


def run_experiments(
    systems: dict[str, Any],
    seeds: Sequence[int],
    study: Study3D | None = None,
    *,
    plant_options: dict[str, Any] | None = None,
    progress: Callable[[str], None] | None = None,
    path_names: Sequence[str] | None = None,
    controller_names: Sequence[str] | None = None,
) -> tuple[list[dict[str, Any]], dict[tuple[str, int], Design3D]]:
    """Every (coil system, bench seed): design from data, then every path × controller.

    ``path_names`` and ``controller_names`` keep those of :func:`paths` and
    :func:`controllers3d` (default all, in their order); without ``"D2-OIC-3D"`` no design is
    run.

    Returns
    -------
    rows : list of dict
        ``system``, ``seed``, ``path``, ``controller`` and :func:`path_metrics`.
    designs : dict
        The design of each (system, seed).
    """
    st = Study3D() if study is None else study
    say = progress or (lambda _m: None)
    rows: list[dict[str, Any]] = []
    designs: dict[tuple[str, int], Design3D] = {}
    chosen = {p: paths()[p] for p in (path_names or paths())}
    for sname, system in systems.items():
        for seed in seeds:
            plant = Plant3D(coils=system, seed=seed, **(plant_options or {}))
            design = None
            if controller_names is None or "D2-OIC-3D" in controller_names:
                say(f"{sname} bench {seed}: design")
                design = design3d(plant, dataclasses.replace(st, seed=seed))
                designs[(sname, seed)] = design
            ctrls = controllers3d(plant, design, st)
            for pname, path in chosen.items():
                for cname in controller_names or ctrls:
                    ctl = ctrls[cname]
                    rec = track_path3d(plant, ctl, path, st.loop, trial=3)
                    m = path_metrics(rec, path, plant.robot.length)
                    rows.append(
                        {"system": sname, "seed": seed, "path": pname, "controller": cname, **m}
                    )
            say(f"{sname} bench {seed}: done")
    return rows, designs


def summary(rows: list[dict[str, Any]]) -> dict[tuple[str, str], dict[str, float]]:
    """Means over benches and systems per (path, controller) of each metric."""
    keys = sorted({(r["path"], r["controller"]) for r in rows})
    out = {}
    for k in keys:
        sel = [r for r in rows if (r["path"], r["controller"]) == k]
        out[k] = {
            m: float(np.mean([r[m] for r in sel]))
            for m in ("mean_um", "max_um", "altitude_mean_um", "end_gap_um", "mean_bl")
        }
        out[k]["worst_bench_mean_um"] = float(np.max([r["mean_um"] for r in sel]))
        out[k]["worst_end_gap_um"] = float(np.max([r["end_gap_um"] for r in sel]))
    return out


def metrics_table(rows: list[dict[str, Any]]) -> str:
    """A text table of :func:`summary` (µm; the mean 3-D error also in body lengths)."""
    s = summary(rows)
    head = (
        f"{'path':<14}{'controller':<12}{'mean':>7}{'worst':>7}{'max':>7}{'alt':>7}"
        f"{'end':>7}{'w.end':>7}{'mean/L':>8}"
    )
    lines = [head, "-" * len(head)]
    for (p, c), m in s.items():
        lines.append(
            f"{p:<14}{c:<12}{m['mean_um']:7.2f}{m['worst_bench_mean_um']:7.2f}{m['max_um']:7.2f}"
            f"{m['altitude_mean_um']:7.2f}{m['end_gap_um']:7.2f}{m['worst_end_gap_um']:7.2f}"
            f"{m['mean_bl'] * 100:7.2f}%"
        )
    return "\n".join(lines)


def learned_tilt(
    design: Design3D, speed: float, azimuths: Sequence[float] = (0.0,)
) -> NDArray[np.float64]:
    """The learned feedforward's axis elevation for level motion at ``azimuths``, rad."""
    d = np.array([direction_from_angles(a, 0.0) for a in azimuths])
    return design.inverse_map.predict(d, speed)[1]


def oracle_tilt(plant: Plant3D, speed: float, azimuth: float = 0.0) -> float:
    """The oracle's axis elevation for level motion at ``azimuth``, rad."""
    o = Oracle3D(plant.oracle_parameters(), speed, 10e-3)
    h, _ = o.solve(speed * direction_from_angles(azimuth, 0.0))
    return direction_angles(h)[1]


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m helixopt.studies.three_d [--fast] [--benches N] [--json FILE]``: the table."""
    import argparse
    import json

    from helixopt.hardware.calibration import load_system
    from helixopt.hardware.coils import EightCoilSystem

    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("--fast", action="store_true", help="the small workload (Study3D.fast)")
    ap.add_argument("--benches", type=int, default=6, help="number of benches (seeds 0 … N-1)")
    ap.add_argument("--json", default=None, help="write the rows to this JSON file")
    args = ap.parse_args(argv)
    study = Study3D.fast() if args.fast else Study3D()
    systems = {"OctoMag": load_system("octomag"), "eight coils": EightCoilSystem()}
    rows, designs = run_experiments(
        systems, range(args.benches), study, progress=lambda m: print(m, flush=True)
    )
    print(metrics_table(rows))
    for (sname, seed), d in designs.items():
        az, el = d.azimuth_loop.certificate, d.elevation_loop.certificate
        print(
            f"{sname} bench {seed}: CV az {d.scores['cv_rmse_deg']['azimuth']:.2f}° el "
            f"{d.scores['cv_rmse_deg']['elevation']:.2f}° f {d.scores['cv_rmse']['frequency']:.3f}"
            f" Hz; VRFT certified az {az.certified} el {el.certified} ({d.scores['vrft']})"
        )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
