"""The paper's design workflow and its experiments, run on the simulated bench from plant data only.

Design (paper §IV-C, §V-B), in :func:`design`:

1. **Acquire** (§V-B): field rotation-axis angles equally spaced in (−π, π], 0.01 s sampling,
   62 sets, a least-squares direction fit per set (:func:`helixopt.sim.acquisition.acquire`).
2. **Inverse model** (eqs. 18–22, Fig. 8): an ε-SVR from measured motion direction to command,
   fitted on 80 % of the sets by grid search with k-fold cross-validation, scored on the other
   20 %; RBF and sigmoid kernels compared by test RMSE.
3. **Closed-loop data under C_nl** and **VRFT** (eqs. 23–25): the robot is steered by the SVR
   feedforward alone along a random heading schedule; the logged command ũ and measured heading ỹ
   feed :func:`helixopt.datadriven.vrft.vrft` in D²-OIC mode (``u_nl`` = the SVR on the virtual
   reference) with the data-driven small-gain stability constraint.

Validation, each a function returning JSON-safe metrics (and the trajectory records):
step tests of open loop / PID / SVR-only / D²-OIC (Fig. 9), line and curve tracking
(Figs. 11–12), obstacle avoidance (Fig. 13), impurities (Fig. 10) and the TS→HS transfer with the
weights 1:1, 4:6, 3:7, 1:9 (Figs. 14–15).

Nothing here reads a plant's hidden (underscore) attributes: controllers are built from the
logged data, exactly as on the bench.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path as FsPath
from typing import Any

import numpy as np

from helixopt.control.controllers import D2OIC, PID, HeadingController, OpenLoop, SVRFeedforward
from helixopt.control.guidance import Path, wrap_angle
from helixopt.core.cards import Card, CardReader, describe_settings
from helixopt.core.exceptions import ConfigError
from helixopt.sim.loop import LoopConfig, TrajectoryRecord, simulate, step_test, track_path

__all__ = [
    "StudyConfig",
    "Design",
    "design",
    "fit_inverse_map",
    "collect_vrft_data",
    "tune_feedback",
    "run_step_tests",
    "run_tracking",
    "run_obstacle_avoidance",
    "run_impurities",
    "run_vision_tracking",
    "run_transfer",
    "run_study",
    "demo",
    "sweep",
    "scale_disturbances",
    "ExperimentCard",
]

_DEG = math.pi / 180.0

#: Disturbance fields scaled by a sweep's disturbance level (1.0 = the preset).
SCALED_DISTURBANCES = (
    "coil_gain_sigma",
    "coil_axis_sigma",
    "coil_position_sigma",
    "field_noise",
    "magnetisation_tilt",
    "spintop_diffusion",
    "flow_speed",
    "drift_sigma",
    "heading_drift_sigma",
)


# ------------------------------------------------------------------------------------------------
# Configuration
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StudyConfig:
    """Everything a design study needs, in SI units (angles in rad).

    Attributes
    ----------
    robot : str
        The robot designed for (``"TS"``).
    new_robot : str
        The derived robot of the transfer study (``"HS"``).
    disturbances : str
        Plant preset (``"bench"``, ``"ideal"``, ``"harsh"``).
    disturbance_level : float
        Scale of the preset's random disturbances (see :data:`SCALED_DISTURBANCES`).
    seed : int
        The bench: coil errors, dish, noise streams (TS and HS share the dish).
    n_sets, points : int
        Acquisition: sets and total trajectory points (paper: 62 and 20000).
    new_sets : int
        Sets acquired with the new robot for transfer (paper: 20).
    kernels : tuple of str
        Kernels compared for the inverse model (Fig. 8).
    svr_C, svr_gamma, svr_epsilon : tuple of float
        Grid of the cross-validated search (ε in rad on the (cos, sin) targets).
    cv_folds : int
        Folds of the cross-validation.
    test_fraction : float
        Share of the sets held out for the test RMSE (paper: 20 %).
    vrft_duration : float
        Length of the closed-loop experiment under C_nl that VRFT learns from, s.
    vrft_hold : tuple of float
        Range of the hold time of each random heading of that experiment, s.
    vrft_step : float
        Largest heading change of that experiment, rad.
    vrft_order : int
        Order n of the extended PID (eq. 23).
    vrft_iv : bool
        Use the repeated experiment as instrumental variable (removes the noise bias).
    vrft_max_gain : float or None
        Bound |C(e^{jω})| ≤ this (rad/rad) at 2, 5, 10, 20 and 50 Hz, so the feedback does not
        amplify the camera's heading noise into jitter (``None``: no bound).
    vrft_zero_radius : float or None
        Keep the controller's zeros in |z| ≤ this (minimum phase, positive integral gain).
    feedback_limit : float
        Authority of the linear feedback, rad: its output (and the integrator's memory) stays
        within ± this. The feedforward makes the large moves; the feedback removes residual
        errors. Without a limit, a 90° heading step drives the linear loop far outside the
        small-signal region VRFT certified and can end with the robot turned around.
    reference_time_constant : float
        T of M_r(s) = 1 / (T s + 1), s.
    stability : float or None
        δ_N of the small-gain constraint (``None``: unconstrained VRFT).
    pid_gains : tuple of float
        (kp, ki, kd) of the hand-tuned PID baseline.
    step_pairs : tuple of tuple of float
        (initial, final) desired headings of the step tests, rad.
    step_duration, t_step : float
        Length of each step test and the step time, s.
    line_length : float
        Length of the straight path, m.
    curve_amplitude : float
        Amplitude of the sine path, m (one period over ``line_length``).
    obstacle_margin : float
        Clearance the planner must keep, m.
    transfer_ratios : tuple of tuple of int
        Old:new weight ratios tried (paper: 1:1, 4:6, 3:7, 1:9).
    chosen_ratio : tuple of int
        The ratio used for the new robot's tracking runs (paper: 4:6).
    loop : LoopConfig
        Rates and sensing of the closed loop.
    """

    robot: str = "TS"
    new_robot: str = "HS"
    disturbances: str = "bench"
    disturbance_level: float = 1.0
    seed: int = 0
    n_sets: int = 62
    points: int = 20000
    new_sets: int = 20
    kernels: tuple[str, ...] = ("rbf", "sigmoid")
    svr_C: tuple[float, ...] = (1.0, 10.0, 100.0)
    svr_gamma: tuple[float, ...] = (0.3, 1.0, 3.0)
    svr_epsilon: tuple[float, ...] = (0.005, 0.02)
    cv_folds: int = 5
    test_fraction: float = 0.2
    vrft_duration: float = 60.0
    vrft_hold: tuple[float, float] = (1.0, 3.0)
    vrft_step: float = 60.0 * _DEG
    vrft_order: int = 2
    reference_time_constant: float = 0.1
    stability: float | None = 0.8
    vrft_iv: bool = True
    vrft_max_gain: float | None = 1.0
    vrft_zero_radius: float | None = 0.98
    feedback_limit: float = 15.0 * _DEG
    pid_gains: tuple[float, float, float] = (0.2, 1.5, 0.0)
    step_pairs: tuple[tuple[float, float], ...] = (
        (0.0, 90.0 * _DEG),
        (90.0 * _DEG, -45.0 * _DEG),
        (-90.0 * _DEG, 150.0 * _DEG),
        (180.0 * _DEG, 45.0 * _DEG),
    )
    step_duration: float = 8.0
    t_step: float = 2.0
    line_length: float = 300e-6
    curve_amplitude: float = 40e-6
    obstacle_margin: float = 12e-6
    transfer_ratios: tuple[tuple[int, int], ...] = ((1, 1), (4, 6), (3, 7), (1, 9))
    chosen_ratio: tuple[int, int] = (4, 6)
    loop: LoopConfig = field(default_factory=LoopConfig)

    def __post_init__(self) -> None:
        if self.chosen_ratio not in self.transfer_ratios:
            raise ConfigError(
                f"chosen_ratio {self.chosen_ratio} must be one of transfer_ratios "
                f"{self.transfer_ratios}"
            )
        if not 0.0 < self.test_fraction < 0.5:
            raise ConfigError(f"test_fraction must lie in (0, 0.5), got {self.test_fraction}")
        if self.cv_folds < 2:
            raise ConfigError(f"cv_folds must be >= 2, got {self.cv_folds}")
        if not (math.isfinite(self.disturbance_level) and self.disturbance_level >= 0):
            raise ConfigError(
                f"disturbance_level must be finite and >= 0, got {self.disturbance_level}"
            )

    @classmethod
    def fast(cls, **changes: Any) -> StudyConfig:
        """A smaller workload for smoke tests and notebooks under ``HELIXOPT_FAST``."""
        base = dict(
            n_sets=24,
            points=4800,
            new_sets=12,
            svr_C=(10.0,),
            svr_gamma=(1.0,),
            svr_epsilon=(0.01,),
            cv_folds=3,
            vrft_duration=25.0,
            step_pairs=((0.0, 90.0 * _DEG), (90.0 * _DEG, -45.0 * _DEG)),
            step_duration=6.0,
            line_length=200e-6,
        )
        base.update(changes)
        return cls(**base)

    def replace(self, **changes: Any) -> StudyConfig:
        """A copy with fields changed; unknown names raise :class:`ConfigError`."""
        known = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise ConfigError(f"StudyConfig has no field(s) {unknown}; known: {sorted(known)}")
        return dataclasses.replace(self, **changes)


def scale_disturbances(preset: str, level: float) -> Any:
    """The preset's :class:`~helixopt.sim.plant.Disturbances` with its random parts scaled.

    Parameters
    ----------
    preset : str
        ``"bench"``, ``"ideal"`` or ``"harsh"``.
    level : float
        Factor on every field of :data:`SCALED_DISTURBANCES` (1.0 returns the preset).

    Returns
    -------
    helixopt.sim.plant.Disturbances
    """
    from helixopt.sim.plant import Disturbances

    d = Disturbances.preset(preset)
    if level == 1.0:
        return d
    changes = {name: getattr(d, name) * level for name in SCALED_DISTURBANCES}
    return d.replace(name=f"{d.name}×{level:g}", **changes)


#: Trial numbers of the runs on one bench (``Plant(trial=...)``): every experiment gets its own
#: run-level noise, so validation never replays the noise the design learned from.
TRIALS = {"acquire": 0, "vrft": 1, "vrft_iv": 2, "transfer_test": 3, "validate": 100}


def _plant(
    cfg: StudyConfig,
    robot: str,
    *,
    start: Sequence[float] = (0.0, 0.0, 0.0),
    impurities: int | None = None,
    trial: int = TRIALS["validate"],
) -> Any:
    from helixopt.sim.plant import Plant

    dist = scale_disturbances(cfg.disturbances, cfg.disturbance_level)
    if impurities is not None:
        dist = dist.replace(impurity_count=impurities)
    return Plant(robot, dist, seed=cfg.seed, start=tuple(float(v) for v in start), trial=trial)


def _acquire(cfg: StudyConfig, robot: str, n_sets: int, *, trial: int) -> Any:
    """The §V-B acquisition on this study's bench (``trial`` picks the run's noise)."""
    from helixopt.datadriven.acquisition import protocol_angles
    from helixopt.sim.acquisition import acquire

    points = max(cfg.points * n_sets // cfg.n_sets, 20 * n_sets)
    start = (0.0, 0.0, float(protocol_angles(n_sets)[0]))
    plant = _plant(cfg, robot, start=start, trial=trial)
    return acquire(robot, n_sets=n_sets, points=points, seed=cfg.seed, plant=plant)


# ------------------------------------------------------------------------------------------------
# Design
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Design:
    """A designed D²-OIC controller and the evidence it was built from.

    Attributes
    ----------
    config : StudyConfig
        The study settings.
    robot : str
        The robot designed for.
    dataset : helixopt.datadriven.acquisition.Dataset
        The acquisition data.
    inverse_map : object
        The selected inverse model (``predict(motion_angle) -> command_angle``).
    kernel_scores : dict
        Per kernel: best grid point, CV RMSE and test RMSE in degrees (Fig. 8).
    vrft : helixopt.datadriven.vrft.VRFTResult
        The tuned linear feedback, with its certificate.
    vrft_data : dict
        The closed-loop experiment VRFT learned from (``u``, ``y`` in rad, unwrapped).
    """

    config: StudyConfig
    robot: str
    dataset: Any
    inverse_map: Any
    kernel_scores: dict[str, Any]
    vrft: Any
    vrft_data: dict[str, np.ndarray]

    def controllers(self, inverse_map: Any | None = None) -> dict[str, HeadingController]:
        """The four controllers of Fig. 9, built from this design.

        Parameters
        ----------
        inverse_map : object, optional
            Replace the feedforward's inverse model (the transfer study does).

        Returns
        -------
        dict
            ``{"open loop", "PID", "SVR", "D2-OIC"}`` → controller.
        """
        dt = 1.0 / self.config.loop.control_rate
        imap = self.inverse_map if inverse_map is None else inverse_map
        kp, ki, kd = self.config.pid_gains
        return {
            "open loop": OpenLoop(dt=dt),
            "PID": PID(kp, ki, kd, dt=dt),
            "SVR": SVRFeedforward(imap, dt=dt),
            "D2-OIC": D2OIC(
                imap, self.vrft.controller, dt=dt, feedback_limit=self.config.feedback_limit
            ),
        }

    def summary(self) -> dict[str, Any]:
        """JSON-safe summary: kernel scores, θ, certificate."""
        cert = self.vrft.certificate
        return {
            "robot": self.robot,
            "sets": int(len(self.dataset.command_angle)),
            "kernels": self.kernel_scores,
            "vrft_theta": [float(v) for v in np.ravel(self.vrft.theta)],
            "vrft_certificate": _jsonable(_certificate_dict(cert)),
        }


def _certificate_dict(cert: Any) -> dict[str, Any]:
    if hasattr(cert, "to_dict"):
        return cert.to_dict()
    if dataclasses.is_dataclass(cert):
        out = {}
        for f in dataclasses.fields(cert):
            v = getattr(cert, f.name)
            if isinstance(v, np.ndarray) and v.size > 8:
                continue
            out[f.name] = v
        return out
    return {"repr": repr(cert)}


def _pairs(data: Any) -> tuple[np.ndarray, np.ndarray]:
    """(motion, command) of the valid sets of an acquisition (stepped-out sets dropped)."""
    ok = np.asarray(data.valid_sets, dtype=bool)
    if ok.sum() < 4:
        raise ConfigError(
            f"only {int(ok.sum())} of {ok.size} acquisition sets are valid (the robot stepped "
            "out, stuck or left the dish); lower the field frequency or check the bench"
        )
    return np.asarray(data.motion_angle)[ok], np.asarray(data.command_angle)[ok]


def _angle_rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.asarray(wrap_angle(a - b)) ** 2)))


def fit_inverse_map(
    motion: np.ndarray,
    command: np.ndarray,
    cfg: StudyConfig,
    *,
    kernel: str = "rbf",
    sample_weight: np.ndarray | None = None,
    test_mask: np.ndarray | None = None,
) -> tuple[Any, dict[str, Any]]:
    """Fit the SVR inverse map (motion direction → command) by grid search and k-fold CV.

    Parameters
    ----------
    motion, command : numpy.ndarray (n,)
        Measured motion directions and the commands that produced them, rad.
    cfg : StudyConfig
        Grid, folds and test fraction.
    kernel : str, optional
        SVR kernel.
    sample_weight : numpy.ndarray (n,), optional
        Per-sample weights (C_i = w_i C, eqs. 26–27).
    test_mask : numpy.ndarray (n,) of bool, optional
        Samples held out for the test score; default: a seeded random ``test_fraction``.

    Returns
    -------
    inverse_map : DirectionInverseMap
        Refitted on all training samples with the best grid point.
    scores : dict
        ``params``, ``cv_rmse_deg``, ``test_rmse_deg``, ``n_train``, ``n_test``.
    """
    from sklearn.model_selection import KFold

    from helixopt.datadriven.inverse_model import DirectionInverseMap

    motion = np.asarray(motion, dtype=float)
    command = np.asarray(command, dtype=float)
    n = motion.size
    w = np.ones(n) if sample_weight is None else np.asarray(sample_weight, dtype=float)
    rng = np.random.default_rng(cfg.seed)
    if test_mask is None:
        test_mask = np.zeros(n, dtype=bool)
        test_mask[rng.choice(n, size=max(1, round(cfg.test_fraction * n)), replace=False)] = True
    train = np.flatnonzero(~test_mask)
    test = np.flatnonzero(test_mask)
    folds = KFold(n_splits=min(cfg.cv_folds, train.size), shuffle=True, random_state=cfg.seed)
    best: tuple[float, dict[str, float]] | None = None
    for C in cfg.svr_C:
        for gamma in cfg.svr_gamma:
            for eps in cfg.svr_epsilon:
                params = {"C": C, "gamma": gamma, "epsilon": eps}
                errs = []
                for tr, va in folds.split(train):
                    tr_i, va_i = train[tr], train[va]
                    m = DirectionInverseMap(kernel=kernel, **params)
                    m.fit(motion[tr_i], command[tr_i], sample_weight=w[tr_i])
                    errs.append(_angle_rmse(m.predict(motion[va_i]), command[va_i]))
                score = float(np.mean(errs))
                if best is None or score < best[0]:
                    best = (score, params)
    assert best is not None
    model = DirectionInverseMap(kernel=kernel, **best[1])
    model.fit(motion[train], command[train], sample_weight=w[train])
    test_rmse = _angle_rmse(model.predict(motion[test]), command[test]) if test.size else math.nan
    return model, {
        "kernel": kernel,
        "params": best[1],
        "cv_rmse_deg": math.degrees(best[0]),
        "test_rmse_deg": math.degrees(test_rmse),
        "n_train": int(train.size),
        "n_test": int(test.size),
    }


def _random_schedule(cfg: StudyConfig, seed: int) -> Callable[[float], float]:
    rng = np.random.default_rng(seed)
    times, values = [0.0], [float(rng.uniform(-math.pi, math.pi))]
    while times[-1] < cfg.vrft_duration:
        times.append(times[-1] + float(rng.uniform(*cfg.vrft_hold)))
        values.append(float(wrap_angle(values[-1] + rng.uniform(-cfg.vrft_step, cfg.vrft_step))))
    t_arr, v_arr = np.asarray(times), np.asarray(values)

    def schedule(t: float) -> float:
        return float(v_arr[np.searchsorted(t_arr, t, side="right") - 1])

    return schedule


def collect_vrft_data(
    cfg: StudyConfig, inverse_map: Any, *, robot: str | None = None
) -> dict[str, np.ndarray]:
    """Run the robot under the SVR feedforward alone and log ũ and ỹ for VRFT (eq. 24).

    The experiment runs twice with the same heading schedule (hence the same input, the
    feedforward being static) and independent run-level noise on the same bench; the second
    output is the instrumental variable that removes the bias measurement noise causes.

    Parameters
    ----------
    cfg : StudyConfig
        Duration and heading schedule of the experiment.
    inverse_map : object
        The fitted inverse model.
    robot : str, optional
        Default ``cfg.robot``.

    Returns
    -------
    dict
        ``t`` (s), ``u`` (command, rad, unwrapped), ``y`` (measured motion heading, rad,
        unwrapped onto ``u``), ``y_iv`` (the same from a repeat of the experiment with the same
        input and fresh noise: the instrument of VRFT's IV estimate), ``r`` (desired heading,
        rad), from the first valid measurement of both runs.
    """
    controller = SVRFeedforward(inverse_map, dt=1.0 / cfg.loop.control_rate)
    schedule = _random_schedule(cfg, cfg.seed + 1)
    runs = []
    for trial in (TRIALS["vrft"], TRIALS["vrft_iv"]):
        plant = _plant(cfg, robot or cfg.robot, trial=trial)
        # the camera's measurement noise is part of the run too: fresh for each trial
        loop = dataclasses.replace(cfg.loop, seed=cfg.loop.seed + trial)
        runs.append(simulate(plant, controller, cfg.vrft_duration, heading=schedule, config=loop))
    rec, rec2 = runs
    u_all = np.unwrap(rec.command_angle)
    y1, first1 = _frame_heading(rec, u_all)
    y2, first2 = _frame_heading(rec2, u_all)
    first = max(first1, first2)
    return {
        "t": rec.t[first:] - rec.t[first],
        "u": u_all[first:],
        "y": y1[first:],
        "y_iv": y2[first:],
        "r": np.unwrap(rec.desired_heading[first:]),
    }


def _frame_heading(rec: TrajectoryRecord, u: np.ndarray) -> tuple[np.ndarray, int]:
    """The measured heading at the camera's frames, on the command's branch, interpolated.

    The loop holds each frame's heading for the ticks until the next frame (30 fps against a
    100 Hz controller). Offline, VRFT is better served by the frames themselves, linearly
    interpolated: a held staircase has jumps that r_v = M⁻¹ y turns into spikes, which then
    dominate the least-squares fit.

    Returns
    -------
    y : numpy.ndarray (n,)
        Interpolated heading, rad (unwrapped, on the branch of ``u``).
    first : int
        First tick at or after the first frame with a heading.
    """
    fresh = (rec.meas_status > 0) & np.isfinite(rec.meas_heading)
    if fresh.sum() < 10:
        raise ConfigError(
            "the VRFT experiment produced fewer than 10 heading measurements; run it longer"
        )
    ticks = np.flatnonzero(fresh)
    on_branch = u[ticks] + np.asarray(wrap_angle(rec.meas_heading[ticks] - u[ticks]))
    y = np.interp(np.arange(rec.n), ticks, np.unwrap(on_branch))
    return y, int(ticks[0])


def _unwrapped_map(inverse_map: Any) -> Callable[[np.ndarray], np.ndarray]:
    """C_nl on unwrapped angles: θ + wrap(C_nl(θ) − θ), continuous across ±π."""

    def f(theta: np.ndarray) -> np.ndarray:
        theta = np.asarray(theta, dtype=float)
        return theta + np.asarray(wrap_angle(inverse_map.predict(wrap_angle(theta)) - theta))

    return f


def tune_feedback(data: Mapping[str, np.ndarray], inverse_map: Any, cfg: StudyConfig) -> Any:
    """VRFT of the extended PID in D²-OIC mode (eq. 25) with the stability constraint.

    Parameters
    ----------
    data : Mapping
        ``u`` and ``y`` from :func:`collect_vrft_data`.
    inverse_map : object
        The feedforward's inverse model (fed the virtual reference).
    cfg : StudyConfig
        Order, reference model and δ_N.

    Returns
    -------
    helixopt.datadriven.vrft.VRFTResult
    """
    import control

    from helixopt.datadriven.vrft import ExtendedPID, VRFTBounds, vrft

    M = control.tf([1.0], [cfg.reference_time_constant, 1.0])
    magnitude = (
        [(2 * math.pi * f, cfg.vrft_max_gain) for f in (2.0, 5.0, 10.0, 20.0, 50.0)]
        if cfg.vrft_max_gain is not None
        else []
    )
    bounds = VRFTBounds(zero_radius=cfg.vrft_zero_radius, magnitude=magnitude)
    # VRFT filters the signals from rest: express every angle relative to the initial heading
    # (the heading dynamics are invariant to a rotation of the frame, so (y0, y0) is an
    # operating point); C_nl still sees absolute angles
    y0 = float(data["y"][0])
    return vrft(
        data["u"],
        data["y"],
        M,
        ExtendedPID(order=cfg.vrft_order),
        dt=1.0 / cfg.loop.control_rate,
        u_nl=_unwrapped_map(inverse_map),
        equilibrium=(y0, y0),
        iv=data["y_iv"] if cfg.vrft_iv else None,
        stability=cfg.stability,
        bounds=bounds,
    )


def design(
    cfg: StudyConfig | None = None,
    *,
    robot: str | None = None,
    progress: Callable[[str], None] | None = None,
) -> Design:
    """The whole D²-OIC design from plant data: acquire → SVR (grid + CV) → VRFT.

    Parameters
    ----------
    cfg : StudyConfig, optional
        Settings (default :class:`StudyConfig`).
    robot : str, optional
        Default ``cfg.robot``.
    progress : callable, optional
        Called with a short message at each stage.

    Returns
    -------
    Design
    """
    cfg = StudyConfig() if cfg is None else cfg
    robot = robot or cfg.robot
    say = progress or (lambda _m: None)
    say(f"acquiring {cfg.n_sets} sets from {robot}")
    data = _acquire(cfg, robot, cfg.n_sets, trial=TRIALS["acquire"])
    say("fitting the SVR inverse model (grid search + CV)")
    scores: dict[str, Any] = {}
    models: dict[str, Any] = {}
    for kernel in cfg.kernels:
        motion, command = _pairs(data)
        models[kernel], scores[kernel] = fit_inverse_map(motion, command, cfg, kernel=kernel)
    chosen = min(scores, key=lambda k: scores[k]["cv_rmse_deg"])
    scores["selected"] = chosen
    say("closed-loop experiment under the SVR feedforward")
    vdata = collect_vrft_data(cfg, models[chosen], robot=robot)
    say("VRFT of the extended PID with the stability constraint")
    result = tune_feedback(vdata, models[chosen], cfg)
    return Design(cfg, robot, data, models[chosen], scores, result, vdata)


# ------------------------------------------------------------------------------------------------
# Validation experiments
# ------------------------------------------------------------------------------------------------
def run_step_tests(
    dsg: Design,
    *,
    robot: str | None = None,
    controllers: Mapping[str, HeadingController] | None = None,
) -> dict[str, Any]:
    """Fig. 9: heading steps for each controller, metrics averaged over the step pairs.

    Returns
    -------
    dict
        ``{"metrics": {controller: {metric: mean}}, "per_step": ..., "records": {...}}``; angles
        in degrees, settling time in s (``inf`` when it never settles).
    """
    cfg = dsg.config
    robot = robot or dsg.robot
    ctrls = dict(controllers or dsg.controllers())
    per_step: dict[str, list[dict[str, float]]] = {name: [] for name in ctrls}
    records: dict[str, TrajectoryRecord] = {}
    for i, (a, b) in enumerate(cfg.step_pairs):
        for name, ctrl in ctrls.items():
            plant = _plant(cfg, robot)
            res = step_test(
                plant,
                ctrl,
                initial=a,
                final=b,
                t_step=cfg.t_step,
                duration=cfg.step_duration,
                config=cfg.loop,
            )
            m = res.metrics
            per_step[name].append(
                {
                    "max_error_deg": math.degrees(m.max_error),
                    "steady_state_error_deg": math.degrees(m.steady_state_error),
                    "settling_time_s": m.settling_time,
                    "jitter_deg": math.degrees(m.jitter),
                }
            )
            if i == 0:
                records[name] = res.record
    metrics = {
        name: {k: float(np.mean([row[k] for row in rows])) for k in rows[0]}
        for name, rows in per_step.items()
    }
    return {"metrics": metrics, "per_step": per_step, "records": records}


def _paths(cfg: StudyConfig) -> dict[str, Path]:
    half = cfg.line_length / 2
    return {
        "line": Path.line((-half, 0.0), (half, 0.0), n=50),
        "curve": Path.sine((-half, 0.0), (half, 0.0), cfg.curve_amplitude, periods=1.0, n=200),
    }


def run_tracking(
    dsg: Design,
    *,
    robot: str | None = None,
    controller: HeadingController | None = None,
    shapes: Sequence[str] = ("line", "curve"),
    impurities: int | None = None,
) -> dict[str, Any]:
    """Figs. 11–12 (and 15 for the new robot): track the line and the curve with D²-OIC.

    Returns
    -------
    dict
        ``{"metrics": {shape: record.metrics()}, "records": {shape: TrajectoryRecord}}``.
    """
    cfg = dsg.config
    robot = robot or dsg.robot
    ctrl = controller or dsg.controllers()["D2-OIC"]
    out: dict[str, Any] = {"metrics": {}, "records": {}}
    for shape in shapes:
        path = _paths(cfg)[shape]
        start = (*path.start, float(path.tangent_angles[0]))
        plant = _plant(cfg, robot, start=start, impurities=impurities)
        rec = track_path(plant, ctrl, path, config=cfg.loop)
        out["metrics"][shape] = rec.metrics(skip=1.0)
        out["records"][shape] = rec
    return out


def run_obstacle_avoidance(dsg: Design, *, robot: str | None = None) -> dict[str, Any]:
    """Fig. 13: plan a smooth path around obstacles (convex smoothing), then track it.

    Returns
    -------
    dict
        Planned clearance, the tracked trajectory's clearance (true positions) and its
        tracking metrics.
    """
    from helixopt.control.guidance import clearance, plan_path

    cfg = dsg.config
    robot = robot or dsg.robot
    half = cfg.line_length / 2
    obstacles = np.array(
        [[-0.3 * half, 5e-6, 22e-6], [0.35 * half, -8e-6, 20e-6], [0.0, 45e-6, 10e-6]]
    )
    plan = plan_path((-half, 0.0), (half, 0.0), obstacles, cfg.obstacle_margin)
    path = plan.path
    start = (*path.start, float(path.tangent_angles[0]))
    plant = _plant(cfg, robot, start=start)
    rec = track_path(plant, dsg.controllers()["D2-OIC"], path, config=cfg.loop)
    traj_clear = clearance(np.column_stack([rec.x, rec.y]), obstacles)
    metrics = rec.metrics(skip=1.0)
    metrics.update(
        {
            "planned_clearance_um": plan.clearance * 1e6,
            "margin_um": cfg.obstacle_margin * 1e6,
            "trajectory_clearance_um": traj_clear * 1e6,
            "collision": bool(traj_clear < 0),
            "plan_status": plan.report.status,
            "mean_speed_um_s": _mean_speed(rec) * 1e6,
        }
    )
    return {"metrics": metrics, "records": {"obstacles": rec}, "obstacles": obstacles, "plan": plan}


def _mean_speed(rec: TrajectoryRecord) -> float:
    d = np.hypot(np.diff(rec.x), np.diff(rec.y)).sum()
    return float(d / rec.duration) if rec.duration > 0 else math.nan


def run_vision_tracking(dsg: Design) -> dict[str, Any]:
    """Line tracking with the feedback measured through rendered frames and the OpenCV tracker.

    The same D²-OIC controller as :func:`run_tracking`, but the loop's position feedback comes
    from :class:`vision.tracker.RobotTracker` on :class:`vision.tracker.MicroscopeRenderer`
    frames at the camera rate (the paper's set-up) instead of a noisy direct measurement. The
    camera is 640×480 px at the finest scale (≥ 0.5 µm/px) that keeps the path in view.

    Returns
    -------
    dict
        ``{"metrics": record.metrics(), "records": {"TS_line_vision": record}}``.
    """
    cfg = dsg.config
    # a 640×480 camera whose scale keeps the whole path and the body in view (the paper's
    # scale bars of 65-75 µm imply 0.3-1 µm/px)
    width, height = 640, 480
    pts = _paths(cfg)["line"].points
    half_x = (np.ptp(pts[:, 0]) / 2 + 75e-6) * 1.15
    half_y = (np.ptp(pts[:, 1]) / 2 + 75e-6) * 1.15
    um_per_px = max(0.5, 2e6 * half_x / width, 2e6 * half_y / height)
    loop = dataclasses.replace(
        cfg.loop, vision=True, camera_width=width, camera_height=height, um_per_px=um_per_px
    )
    vision_cfg = dsg.config.replace(loop=loop)
    vis = dataclasses.replace(dsg, config=vision_cfg)
    res = run_tracking(vis, shapes=("line",))
    return {
        "metrics": res["metrics"]["line"],
        "records": {f"{dsg.robot}_line_vision": res["records"]["line"]},
    }


def run_impurities(dsg: Design, *, counts: Sequence[int] = (40, 100)) -> dict[str, Any]:
    """Fig. 10: track the line among moving, sometimes sticky impurities, at two densities.

    Impurities drift with the flow and diffuse; about a third can trap the robot on contact
    (for ~2 s on average), and a trapped robot is carried along with its impurity.

    Parameters
    ----------
    dsg : Design
        The designed controller.
    counts : sequence of int, optional
        Numbers of impurities in the 800 µm square around the start (sparse, dense).

    Returns
    -------
    dict
        ``{"metrics": {"<n> impurities": tracking metrics}, "records": ...}``; the metrics
        include ``stuck_fraction`` (share of the run spent trapped) and ``final_progress``.
    """
    metrics: dict[str, Any] = {}
    records: dict[str, TrajectoryRecord] = {}
    for n in counts:
        res = run_tracking(dsg, shapes=("line",), impurities=int(n))
        metrics[f"{int(n)} impurities"] = res["metrics"]["line"]
        records[f"impurities_{int(n)}"] = res["records"]["line"]
    return {"metrics": metrics, "records": records}


def run_transfer(dsg: Design, *, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Figs. 14–15: retrain the feedforward for the derived robot with weighted SVR.

    The new robot's sets are acquired on the same bench; for each TS:HS ratio the weighted data
    set (eqs. 26–27) refits the inverse map (same kernel and grid point as the design); each
    map is scored on held-out new-robot sets and by step tests; the chosen ratio then drives the
    line and curve tracking of the new robot with the design's VRFT feedback.

    Returns
    -------
    dict
        ``ratios`` (test RMSE and step metrics per ratio), ``baselines`` (open loop, the old
        robot's map, the new robot's own map), ``tracking`` (line/curve metrics), ``records``.
    """
    from helixopt.datadriven.inverse_model import DirectionInverseMap
    from helixopt.datadriven.transfer import transfer_weights

    cfg = dsg.config
    say = progress or (lambda _m: None)
    new = cfg.new_robot
    say(f"acquiring {cfg.new_sets} sets from {new}")
    new_data = _acquire(cfg, new, cfg.new_sets, trial=TRIALS["acquire"])
    kernel = dsg.kernel_scores["selected"]
    params = dsg.kernel_scores[kernel]["params"]
    # held-out new-robot test data: a second acquisition on the same bench, at other angles
    test_data = _acquire(cfg, new, max(cfg.new_sets + 1, 25), trial=TRIALS["transfer_test"])

    def score(model: Any) -> float:
        return math.degrees(_angle_rmse(model.predict(test_X), test_y))

    old_X, old_y = _pairs(dsg.dataset)
    new_X, new_y = _pairs(new_data)
    test_X, test_y = _pairs(test_data)
    maps: dict[str, Any] = {}
    ratio_rows: dict[str, Any] = {}
    for ratio in cfg.transfer_ratios:
        X, y, w = transfer_weights(old_X, new_X, ratio, old_y=old_y, new_y=new_y, metric="angle")
        model = DirectionInverseMap(kernel=kernel, **params).fit(X, y, sample_weight=w)
        key = f"{ratio[0]}:{ratio[1]}"
        maps[key] = model
        ratio_rows[key] = {"test_rmse_deg": score(model)}
    own = DirectionInverseMap(kernel=kernel, **params).fit(new_X, new_y)
    baselines = {
        "old robot map": {"test_rmse_deg": score(dsg.inverse_map)},
        "new robot map only": {"test_rmse_deg": score(own)},
    }
    say("step tests of the transferred feedforward (Fig. 14 e-h)")
    dt = 1.0 / cfg.loop.control_rate
    step_ctrls: dict[str, HeadingController] = {
        "open loop": OpenLoop(dt=dt),
        "old robot SVR": SVRFeedforward(dsg.inverse_map, dt=dt),
        "new robot SVR only": SVRFeedforward(own, dt=dt),
    }
    for key, model in maps.items():
        step_ctrls[f"transfer {key} SVR"] = SVRFeedforward(model, dt=dt)
    steps = run_step_tests(dsg, robot=new, controllers=step_ctrls)
    for key in maps:
        ratio_rows[key]["steps"] = steps["metrics"][f"transfer {key} SVR"]
    baselines["old robot map"]["steps"] = steps["metrics"]["old robot SVR"]
    baselines["new robot map only"]["steps"] = steps["metrics"]["new robot SVR only"]
    baselines["open loop"] = {"steps": steps["metrics"]["open loop"]}
    chosen = f"{cfg.chosen_ratio[0]}:{cfg.chosen_ratio[1]}"
    say(f"{new} line and curve tracking with the {chosen} transfer (Fig. 15)")
    ctrl = dsg.controllers(inverse_map=maps[chosen])["D2-OIC"]
    tracking = run_tracking(dsg, robot=new, controller=ctrl)
    old_ctrl = dsg.controllers()["D2-OIC"]
    tracking_old = run_tracking(dsg, robot=new, controller=old_ctrl)
    return {
        "chosen_ratio": chosen,
        "best_ratio_by_test_rmse": min(ratio_rows, key=lambda k: ratio_rows[k]["test_rmse_deg"]),
        "ratios": ratio_rows,
        "baselines": baselines,
        "tracking": tracking["metrics"],
        "tracking_without_transfer": tracking_old["metrics"],
        "records": {
            **{f"{new}_{k}": v for k, v in tracking["records"].items()},
            **{f"{new}_step_{k}": v for k, v in steps["records"].items()},
        },
        "maps": maps,
    }


# ------------------------------------------------------------------------------------------------
# The whole study, the demo and the sweep
# ------------------------------------------------------------------------------------------------
_ALL = ("design", "steps", "tracking", "vision", "obstacles", "impurities", "transfer")


def run_study(
    cfg: StudyConfig,
    *,
    parts: Sequence[str] = _ALL,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Design, then the requested validation experiments.

    Parameters
    ----------
    cfg : StudyConfig
        Settings.
    parts : sequence of str, optional
        Any of ``"design"``, ``"steps"``, ``"tracking"``, ``"vision"``, ``"obstacles"``,
        ``"impurities"``, ``"transfer"`` (the design always runs).
    progress : callable, optional
        Called with a short message at each stage.

    Returns
    -------
    dict
        ``metrics`` (JSON-safe), ``records`` (name → TrajectoryRecord), ``design``, ``targets``.
    """
    unknown = sorted(set(parts) - set(_ALL))
    if unknown:
        raise ConfigError(f"unknown study part(s) {unknown}; choose from {list(_ALL)}")
    say = progress or (lambda _m: None)
    t0 = time.perf_counter()
    dsg = design(cfg, progress=say)
    metrics: dict[str, Any] = {"design": dsg.summary()}
    records: dict[str, TrajectoryRecord] = {}
    extras: dict[str, Any] = {"design": dsg}
    if "steps" in parts:
        say("step tests (Fig. 9)")
        res = run_step_tests(dsg)
        metrics["steps"] = res["metrics"]
        records.update({f"{cfg.robot}_step_{k}": v for k, v in res["records"].items()})
    if "tracking" in parts:
        say("line and curve tracking (Figs. 11-12)")
        res = run_tracking(dsg)
        metrics["tracking"] = res["metrics"]
        records.update({f"{cfg.robot}_{k}": v for k, v in res["records"].items()})
    if "obstacles" in parts:
        say("obstacle avoidance (Fig. 13)")
        res = run_obstacle_avoidance(dsg)
        metrics["obstacles"] = res["metrics"]
        records.update(res["records"])
        extras["obstacles"] = res["obstacles"]
    if "vision" in parts:
        say("line tracking through the microscope camera and the OpenCV tracker")
        res = run_vision_tracking(dsg)
        metrics["vision"] = res["metrics"]
        records.update(res["records"])
    if "impurities" in parts:
        say("tracking among impurities (Fig. 10)")
        res = run_impurities(dsg)
        metrics["impurities"] = res["metrics"]
        records.update(res["records"])
    if "transfer" in parts:
        res = run_transfer(dsg, progress=say)
        metrics["transfer"] = {k: v for k, v in res.items() if k not in ("records", "maps")}
        records.update(res["records"])
        extras["transfer"] = res
    metrics["targets"] = _targets(metrics, dsg)
    metrics["wall_time_s"] = time.perf_counter() - t0
    return {"metrics": _jsonable(metrics), "records": records, "extras": extras}


def _targets(metrics: Mapping[str, Any], dsg: Design) -> dict[str, Any]:
    """Check the issue's targets against the measured metrics (pass/fail, with numbers)."""
    out: dict[str, Any] = {}
    limit_um = 0.04 * 75.0
    if "tracking" in metrics:
        for shape, m in metrics["tracking"].items():
            out[f"{dsg.robot}_{shape}_mean_distance_below_4pct"] = {
                "value_um": m["mean_abs_distance_um"],
                "limit_um": limit_um,
                "met": bool(m["mean_abs_distance_um"] < limit_um),
            }
    if "steps" in metrics:
        st = metrics["steps"]
        better = {}
        for key in st["D2-OIC"]:
            ours = st["D2-OIC"][key]
            better[key] = {
                "D2-OIC": ours,
                "PID": st["PID"][key],
                "SVR": st["SVR"][key],
                "met": bool(ours < st["PID"][key] and ours < st["SVR"][key]),
            }
        out["steps_D2OIC_better_than_PID_and_SVR"] = better
    if "transfer" in metrics:
        paper = {"line": 2.9, "curve": 1.5}
        for shape, m in metrics["transfer"]["tracking"].items():
            out[f"HS_{shape}_at_or_below_paper"] = {
                "value_um": m["mean_abs_distance_um"],
                "paper_um": paper[shape],
                "met": bool(m["mean_abs_distance_um"] <= paper[shape]),
            }
    return out


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    if isinstance(obj, bool | int | float | str) or obj is None:
        return obj
    return repr(obj)


def write_outputs(result: Mapping[str, Any], out_dir: FsPath, *, title: str) -> FsPath:
    """Write ``metrics.json``, one NPZ per trajectory and ``report.md`` with figures.

    Returns
    -------
    pathlib.Path
        The report's path.
    """
    from helixopt.studio.plotting import study_report

    out_dir = FsPath(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "metrics.json").write_text(json.dumps(result["metrics"], indent=2) + "\n")
    traj = out_dir / "trajectories"
    traj.mkdir(exist_ok=True)
    for name, rec in result["records"].items():
        rec.to_npz(traj / f"{_slug(name)}.npz")
    report = study_report(result, title=title)
    return report.write(out_dir)


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)


def _progress_printer(enabled: bool) -> Callable[[str], None]:
    t0 = time.perf_counter()

    def say(message: str) -> None:
        if enabled:
            print(f"[{time.perf_counter() - t0:7.1f} s] {message}", flush=True)

    return say


def demo(out_dir: FsPath, *, fast: bool = False, progress: bool = True) -> dict[str, Any]:
    """The default design study: TS design and validation, then transfer to HS.

    Parameters
    ----------
    out_dir : pathlib.Path
        Folder for ``metrics.json``, the trajectories and ``report.md``.
    fast : bool, optional
        Use :meth:`StudyConfig.fast`.
    progress : bool, optional
        Print the stages as they run.

    Returns
    -------
    dict
        The metrics (also in ``metrics.json``).
    """
    cfg = StudyConfig.fast() if fast else StudyConfig()
    result = run_study(cfg, progress=_progress_printer(progress))
    path = write_outputs(
        result, out_dir, title="helixopt demo: D²-OIC design, validation, transfer"
    )
    if progress:
        print(f"wrote {path}")
    return result["metrics"]


# ------------------------------------------------------------------------------------------------
# Cards
# ------------------------------------------------------------------------------------------------
def _config_from_reader(r: CardReader, base: StudyConfig) -> StudyConfig:
    changes: dict[str, Any] = {}
    if "robot" in r:
        changes["robot"] = r.string("robot", choices=("TS", "HS"))
    if "new_robot" in r:
        changes["new_robot"] = r.string("new_robot", choices=("TS", "HS"))
    if "disturbances" in r:
        changes["disturbances"] = r.string("disturbances", choices=("bench", "ideal", "harsh"))
    if "disturbance_level" in r:
        changes["disturbance_level"] = r.number("disturbance_level", low=0.0)
    for key in ("seed", "n_sets", "points", "new_sets", "cv_folds", "vrft_order"):
        if key in r:
            changes[key] = r.integer(key, low=0 if key == "seed" else 1)
    if "kernels" in r:
        kernels = r.raw("kernels")
        if not isinstance(kernels, list) or not all(isinstance(k, str) for k in kernels):
            raise ConfigError(f"{r.where}: kernels: expected a list of kernel names")
        changes["kernels"] = tuple(kernels)
    for key in ("svr_C", "svr_gamma", "svr_epsilon"):
        if key in r:
            vals = r.raw(key)
            if not isinstance(vals, list) or not all(
                isinstance(v, int | float) and not isinstance(v, bool) and v > 0 for v in vals
            ):
                raise ConfigError(f"{r.where}: {key}: expected a list of positive numbers")
            changes[key] = tuple(float(v) for v in vals)
    if "test_fraction" in r:
        changes["test_fraction"] = r.number("test_fraction", low=0.0, high=0.5)
    for key, dim in (
        ("vrft_duration", "time"),
        ("reference_time_constant", "time"),
        ("step_duration", "time"),
        ("t_step", "time"),
        ("line_length", "length"),
        ("curve_amplitude", "length"),
        ("obstacle_margin", "length"),
    ):
        if key in r:
            changes[key] = r.quantity(key, dim)
    if "feedback_limit" in r:
        changes["feedback_limit"] = r.quantity("feedback_limit", "angle")
    if "vrft_max_gain" in r:
        value = r.raw("vrft_max_gain")
        changes["vrft_max_gain"] = None if value == "off" else r.number("vrft_max_gain", low=0.0)
    if "vrft_iv" in r:
        changes["vrft_iv"] = r.boolean("vrft_iv")
    if "stability" in r:
        value = r.raw("stability")
        changes["stability"] = None if value == "off" else r.number("stability", low=0.0, high=1.0)
    if "transfer_ratios" in r:
        ratios = r.raw("transfer_ratios")
        if not isinstance(ratios, list) or not all(
            isinstance(p, list) and len(p) == 2 and all(isinstance(v, int) for v in p)
            for p in ratios
        ):
            raise ConfigError(f"{r.where}: transfer_ratios: expected pairs like [[4, 6], [1, 9]]")
        changes["transfer_ratios"] = tuple(tuple(p) for p in ratios)
    if "chosen_ratio" in r:
        pair = r.integers("chosen_ratio")
        if len(pair) != 2:
            raise ConfigError(f"{r.where}: chosen_ratio: expected a pair like [4, 6]")
        changes["chosen_ratio"] = tuple(pair)
    r.finish()
    return base.replace(**changes)


def _loop_from_reader(r: CardReader, base: LoopConfig) -> LoopConfig:
    changes: dict[str, Any] = {}
    for key, dim in (
        ("control_rate", "frequency"),
        ("field_rate", "frequency"),
        ("camera_fps", "frequency"),
        ("field_frequency", "frequency"),
        ("field_magnitude", "magnetic_flux_density"),
        ("position_noise", "length"),
        ("heading_window", "time"),
    ):
        if key in r:
            changes[key] = r.quantity(key, dim)
    if "vision" in r:
        changes["vision"] = r.boolean("vision")
    if "um_per_px" in r:
        changes["um_per_px"] = r.number("um_per_px", low=0.0)
    if "allocation_policy" in r:
        changes["allocation_policy"] = r.string(
            "allocation_policy", choices=("raise", "scale", "least_squares")
        )
    if "guidance_gain" in r:
        changes["guidance_gain"] = r.number("guidance_gain", low=0.0)
    r.finish()
    return dataclasses.replace(base, **changes)


#: Display units of the StudyConfig and LoopConfig quantities (what ``inspect`` shows a
#: default in); settings the card wrote are shown as written.
STUDY_UNITS: dict[str, tuple[str, str]] = {
    "vrft_duration": ("time", "s"),
    "vrft_hold": ("time", "s"),
    "vrft_step": ("angle", "deg"),
    "reference_time_constant": ("time", "ms"),
    "feedback_limit": ("angle", "deg"),
    "step_pairs": ("angle", "deg"),
    "step_duration": ("time", "s"),
    "t_step": ("time", "s"),
    "line_length": ("length", "um"),
    "curve_amplitude": ("length", "um"),
    "obstacle_margin": ("length", "um"),
}
LOOP_UNITS: dict[str, tuple[str, str]] = {
    "control_rate": ("frequency", "Hz"),
    "field_rate": ("frequency", "Hz"),
    "camera_fps": ("frequency", "Hz"),
    "field_frequency": ("frequency", "Hz"),
    "field_magnitude": ("magnetic_flux_density", "mT"),
    "position_noise": ("length", "um"),
    "heading_window": ("time", "s"),
    "speed": ("speed", "um/s"),
    "finish_tolerance": ("length", "um"),
    "camera_width": ("", "px"),
    "camera_height": ("", "px"),
    "um_per_px": ("", "um/px"),
}


@dataclass(frozen=True)
class ExperimentCard:
    """Handler of ``kind = "experiment"`` cards (see ``problems/*.toml``).

    Card layout::

        [card]        kind = "experiment", name, description
        [experiment]  parts = ["steps", "tracking", ...], fast = false
        [study]       StudyConfig fields with units ("60 s", "300 um")
        [loop]        LoopConfig fields with units ("100 Hz", "10 mT")
        [sweep]       seeds = 8, levels = [0.5, 1.0, 1.5]   (for ``helixopt sweep``)
    """

    card: Card
    config: StudyConfig
    parts: tuple[str, ...]
    sweep_levels: tuple[float, ...] = (1.0,)
    sweep_metrics: tuple[str, ...] = ()

    @classmethod
    def from_card(cls, card: Card) -> ExperimentCard:
        """Validate the card's tables and build the study configuration."""
        r = card.reader()
        exp = r.table("experiment")
        parts = exp.raw("parts", list(_ALL))
        if not isinstance(parts, list) or not all(isinstance(p, str) for p in parts):
            raise ConfigError(f"{exp.where}: parts: expected a list of part names")
        unknown = sorted(set(parts) - set(_ALL))
        if unknown:
            raise ConfigError(f"{exp.where}: parts: unknown {unknown}; choose from {list(_ALL)}")
        fast = exp.boolean("fast", False)
        exp.finish()
        base = StudyConfig.fast() if fast else StudyConfig()
        loop = _loop_from_reader(r.table("loop", None), base.loop)
        config = _config_from_reader(r.table("study", None), base.replace(loop=loop))
        sw = r.table("sweep", None)
        levels = tuple(float(v) for v in sw.raw("levels", [1.0]))
        wanted = sw.raw("metrics", [])
        sw.finish()
        r.finish()
        return cls(card, config, tuple(parts), levels, tuple(wanted))

    def inspect(self) -> str:
        """The study settings as text, each in the units the card wrote (or its default's)."""
        lines = [f"experiment card {self.card.name!r}: parts {', '.join(self.parts)}"]
        cfg, data = self.config, self.card.data
        study = [
            (f.name, getattr(cfg, f.name)) for f in dataclasses.fields(cfg) if f.name != "loop"
        ]
        lines += describe_settings(study, written=data.get("study", {}), units=STUDY_UNITS)
        lines.append("  loop")
        loop = [(f.name, getattr(cfg.loop, f.name)) for f in dataclasses.fields(cfg.loop)]
        lines += describe_settings(
            loop, written=data.get("loop", {}), units=LOOP_UNITS, indent="    ", width=22
        )
        return "\n".join(lines)

    def run(self, out_dir: FsPath, *, progress: bool = True) -> dict[str, Any]:
        """Run the study and write ``metrics.json``, trajectories and ``report.md``."""
        result = run_study(self.config, parts=self.parts, progress=_progress_printer(progress))
        write_outputs(result, out_dir, title=f"helixopt: {self.card.name}")
        return result["metrics"]


def _flatten(metrics: Mapping[str, Any], prefix: str = "") -> dict[str, float]:
    out: dict[str, float] = {}
    for key, value in metrics.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(_flatten(value, name + "."))
        elif isinstance(value, bool):
            out[name] = float(value)
        elif isinstance(value, int | float):
            out[name] = float(value)
        elif value in ("inf", "-inf") or value is None:
            # _jsonable wrote non-finite numbers as strings (inf) or null (nan): keep them, so
            # a run that never settled counts as such instead of silently dropping out
            out[name] = math.nan if value is None else float(value)
    return out


def _sweep_run(
    config: StudyConfig, parts: tuple[str, ...], wanted: tuple[str, ...], seed: int, level: float
) -> dict[str, float]:
    cfg = config.replace(seed=seed, disturbance_level=level)
    flat = _flatten(run_study(cfg, parts=parts)["metrics"])
    flat = {k: v for k, v in flat.items() if not k.startswith("design.")}
    if wanted:
        flat = {k: v for k, v in flat.items() if any(k.startswith(w) for w in wanted)}
    return flat


def sweep(
    card: str | FsPath | Card,
    *,
    runs: int,
    n_jobs: int = -1,
    scheduler: str | None = None,
    out_dir: FsPath | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Monte Carlo over seeds (benches) and disturbance levels of an experiment card.

    Parameters
    ----------
    card : path or Card
        An experiment card.
    runs : int
        Seeds per disturbance level.
    n_jobs : int, optional
        Local processes (joblib).
    scheduler : str, optional
        A Dask scheduler address; the runs go to that cluster.
    out_dir : pathlib.Path, optional
        Write ``sweep.json`` there.
    progress : bool, optional
        Show a progress bar.

    Returns
    -------
    dict
        Per level: mean, std, 95 % CI per metric, and the runs.
    """
    import functools

    from helixopt.core.cards import open_card
    from helixopt.studies.sweep import run_sweep

    handler = open_card(card)
    if not isinstance(handler, ExperimentCard):
        raise ConfigError('helixopt sweep needs an experiment card (kind = "experiment")')
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise ConfigError(f"runs must be a positive integer, got {runs!r}")
    base = handler.config
    fn = functools.partial(_sweep_run, base, handler.parts, handler.sweep_metrics)
    result = run_sweep(
        fn,
        seeds=range(base.seed, base.seed + runs),
        levels=handler.sweep_levels,
        n_jobs=n_jobs,
        scheduler=scheduler,
        progress=progress,
    )
    result = _jsonable(result)
    if out_dir is not None:
        out_dir = FsPath(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "sweep.json").write_text(json.dumps(result, indent=2) + "\n")
    return {"by_level": result["by_level"], "backend": result["backend"], "runs": runs}
