"""The D²-OIC design from plant data (paper §IV-C, §V-B): acquire → SVR inverse model → VRFT.

1. **Acquire** (§V-B): field rotation-axis angles equally spaced in (−π, π], 0.01 s sampling,
   62 sets, a least-squares direction fit per set (:func:`helixopt.studies.config.acquire_sets`).
2. **Inverse model** (eqs. 18–22, Fig. 8): an ε-SVR from measured motion direction to command,
   fitted on 80 % of the sets by grid search with k-fold cross-validation, scored on the other
   20 %; RBF and sigmoid kernels compared by test RMSE (:func:`fit_inverse_map`).
3. **Closed-loop data under C_nl** and **VRFT** (eqs. 23–25): the robot is steered by the SVR
   feedforward alone along a random heading schedule (:func:`collect_vrft_data`); the logged
   desired heading r and measured heading ỹ feed :func:`helixopt.datadriven.vrft.vrft` as the
   input and output of the feedback loop's plant (the feedforward-linearised robot), with the
   data-driven small-gain stability constraint (:func:`tune_feedback`). The paper's eq. 25
   (command ũ, ``u_nl`` = the SVR on the virtual reference) is ``vrft_mode = "d2oic"``, and
   the fallback when a bench's data certify no feedback-loop PID.

Nothing here reads a plant's hidden (underscore) attributes: controllers are built from the
logged data, exactly as on the bench.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import control
import numpy as np
from sklearn.model_selection import KFold

from helixopt.control.controllers import D2OIC, PID, HeadingController, OpenLoop, SVRFeedforward
from helixopt.core.checks import wrap_angle
from helixopt.core.exceptions import ConfigError, InfeasibleError
from helixopt.datadriven.inverse_model import DirectionInverseMap
from helixopt.datadriven.vrft import ExtendedPID, VRFTBounds, vrft
from helixopt.runtime.heading import identify_position_noise
from helixopt.sim.loop import simulate
from helixopt.sim.record import TrajectoryRecord
from helixopt.solvers.kernels import IndefiniteKernelWarning
from helixopt.studies.config import TRIALS, StudyConfig, acquire_sets, bench_plant
from helixopt.studies.results import jsonable

__all__ = [
    "Design",
    "DesignFallbackWarning",
    "PAPER_TIME_CONSTANT",
    "angle_rmse",
    "collect_vrft_data",
    "design",
    "fit_inverse_map",
    "tune_feedback",
    "valid_pairs",
]


PAPER_TIME_CONSTANT = 0.1
"""T of the reference model of the paper's eq. 25 design (``vrft_mode = "d2oic"``), s."""


class DesignFallbackWarning(UserWarning):
    """The study's feedback-loop VRFT was infeasible and the design used eq. 25 instead."""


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
        out = {
            "robot": self.robot,
            "sets": int(len(self.dataset.command_angle)),
            "kernels": self.kernel_scores,
            "vrft_mode": self.config.vrft_mode,
            "reference_time_constant_s": self.config.reference_time_constant,
            "vrft_theta": [float(v) for v in np.ravel(self.vrft.theta)],
            "vrft_certificate": jsonable(certificate_dict(cert)),
        }
        loop = self.config.loop
        if loop.heading_estimator == "kalman":  # the filter's identified noise levels
            out["heading_position_noise_m"] = loop.heading_position_noise
            out["heading_accel_psd_m2_per_s3"] = loop.heading_accel_psd
        return out


def certificate_dict(cert: Any) -> dict[str, Any]:
    """A VRFT certificate as a dict (its ``to_dict``, or its small fields)."""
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


def valid_pairs(data: Any) -> tuple[np.ndarray, np.ndarray]:
    """(motion, command) of the valid sets of an acquisition (stepped-out sets dropped)."""
    ok = np.asarray(data.valid_sets, dtype=bool)
    if ok.sum() < 4:
        raise ConfigError(
            f"only {int(ok.sum())} of {ok.size} acquisition sets are valid (the robot stepped "
            "out, stuck or left the dish); lower the field frequency or check the bench"
        )
    return np.asarray(data.motion_angle)[ok], np.asarray(data.command_angle)[ok]


def angle_rmse(a: np.ndarray | float, b: np.ndarray | float) -> float:
    """Root-mean-square of the wrapped differences ``a − b``, rad."""
    return float(np.sqrt(np.mean(np.asarray(wrap_angle(a - b)) ** 2)))


def fit_inverse_map(
    motion: np.ndarray,
    command: np.ndarray,
    cfg: StudyConfig,
    *,
    kernel: str = "rbf",
    sample_weight: np.ndarray | None = None,
    test_mask: np.ndarray | None = None,
    warn_indefinite: bool = True,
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
    warn_indefinite : bool, optional
        Warn once (:class:`~helixopt.solvers.kernels.IndefiniteKernelWarning`) if a fit's kernel
        matrix was indefinite and clipped; ``False`` for a caller that reports
        ``scores["indefinite_fits"]`` itself (the design's kernel comparison does, in its report).

    Returns
    -------
    inverse_map : DirectionInverseMap
        Refitted on all training samples with the best grid point.
    scores : dict
        ``params``, ``cv_rmse_deg``, ``test_rmse_deg``, ``n_train``, ``n_test``,
        ``indefinite_fits`` (the grid search's fits whose kernel matrix was clipped).
    """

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
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", IndefiniteKernelWarning)
        best, model = _grid_search(motion, command, w, train, folds, cfg, kernel)
    clipped = [c for c in caught if issubclass(c.category, IndefiniteKernelWarning)]
    for c in caught:  # every other warning is passed on as it came
        if not issubclass(c.category, IndefiniteKernelWarning):
            warnings.warn_explicit(c.message, c.category, c.filename, c.lineno)
    if clipped and warn_indefinite:
        # one warning for the whole grid instead of one per fit (each says the same thing)
        warnings.warn(
            f"{kernel} inverse map: the kernel matrix was indefinite in {len(clipped)} of the "
            "grid search's fits and was clipped to the nearest PSD matrix (see "
            "IndefiniteKernelWarning); the scores are those of the clipped, convex problem",
            IndefiniteKernelWarning,
            stacklevel=2,
        )
    test_rmse = angle_rmse(model.predict(motion[test]), command[test]) if test.size else math.nan
    return model, {
        "kernel": kernel,
        "params": best[1],
        "cv_rmse_deg": math.degrees(best[0]),
        "test_rmse_deg": math.degrees(test_rmse),
        "n_train": int(train.size),
        "n_test": int(test.size),
        "indefinite_fits": len(clipped),
    }


def _grid_search(
    motion: np.ndarray,
    command: np.ndarray,
    w: np.ndarray,
    train: np.ndarray,
    folds: KFold,
    cfg: StudyConfig,
    kernel: str,
) -> tuple[tuple[float, dict[str, float]], DirectionInverseMap]:
    """The best grid point by mean k-fold RMSE, and the map refitted on all of ``train``."""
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
                    errs.append(angle_rmse(m.predict(motion[va_i]), command[va_i]))
                score = float(np.mean(errs))
                if best is None or score < best[0]:
                    best = (score, params)
    assert best is not None
    model = DirectionInverseMap(kernel=kernel, **best[1])
    model.fit(motion[train], command[train], sample_weight=w[train])
    return best, model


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
        plant = bench_plant(cfg, robot or cfg.robot, trial=trial)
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


def identify_heading_filter(
    cfg: StudyConfig, inverse_map: Any, *, robot: str | None = None
) -> StudyConfig:
    """The study with its Kalman heading filter's noise levels identified from plant data.

    Runs the VRFT experiment's first trial under the SVR feedforward alone (a static map: the
    positions do not depend on the heading estimator) and fits the position noise and the
    acceleration PSD to the camera's frames
    (:func:`helixopt.runtime.heading.identify_position_noise`). Nothing is read from the plant
    or the camera model.

    Returns
    -------
    StudyConfig
        ``cfg`` with ``loop.heading_position_noise`` (m) and ``loop.heading_accel_psd``
        (m²/s³) set.
    """
    controller = SVRFeedforward(inverse_map, dt=1.0 / cfg.loop.control_rate)
    plant = bench_plant(cfg, robot or cfg.robot, trial=TRIALS["vrft"])
    loop = dataclasses.replace(
        cfg.loop, seed=cfg.loop.seed + TRIALS["vrft"], heading_estimator="ls"
    )
    schedule = _random_schedule(cfg, cfg.seed + 1)
    rec = simulate(plant, controller, cfg.vrft_duration, heading=schedule, config=loop)
    frames = rec.meas_status > 0
    sigma, q = identify_position_noise(rec.t[frames], rec.meas_x[frames], rec.meas_y[frames])
    new_loop = dataclasses.replace(cfg.loop, heading_position_noise=sigma, heading_accel_psd=q)
    return dataclasses.replace(cfg, loop=new_loop)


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


def _on_branch_of(angle: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``angle`` (unwrapped) shifted by the whole turns that put it on ``reference``'s branch.

    The logged desired heading and the measured heading are unwrapped separately, so they can
    start a turn apart (a heading schedule near ±π); VRFT's input and output must not.
    """
    turns = np.round(np.median(np.asarray(reference) - np.asarray(angle)) / (2 * math.pi))
    return np.asarray(angle, dtype=float) + 2 * math.pi * turns


def tune_feedback(
    data: Mapping[str, np.ndarray],
    inverse_map: Any,
    cfg: StudyConfig,
    *,
    reference_model: control.TransferFunction | None = None,
    prefilter: Any = "standard",
) -> Any:
    """VRFT of the extended PID with the stability constraint, in the study's ``vrft_mode``.

    * ``"feedback"`` (default): VRFT of the feedback loop alone. Under the feedforward, the
      command is u = C_nl(r) and C_nl inverts the robot's static map, so the plant that the
      feedback acts on is, to first order, the linear response from the desired heading r to
      the measured heading y. VRFT matches that loop's complementary sensitivity to M:
      the controller is fitted so that C(M⁻¹y − y) ≈ r. The feedback is designed for what
      it must do beside the feedforward, namely reject the disturbance with S ≈ 1 − M.
    * ``"d2oic"``: the paper's eq. 25, C(M⁻¹y − y) ≈ u − C_nl(M⁻¹y). This matches the
      response of feedforward and feedback together to M. The feedforward already gives about
      that response, so the fit is nearly flat, and the small-gain certificate alone sets the
      gains (see ``notebooks/heading_jitter.py``).

    Parameters
    ----------
    data : Mapping
        ``u``, ``y``, ``r`` (and ``y_iv``) from :func:`collect_vrft_data`.
    inverse_map : object
        The feedforward's inverse model (fed the virtual reference; eq. 25 only).
    cfg : StudyConfig
        Order, reference model and δ_N.
    reference_model : control.TransferFunction, optional
        M in place of the study's ``1 / (T s + 1)`` (e.g. one carrying a delay).
    prefilter : str or control.TransferFunction, optional
        VRFT's prefilter L (see :func:`helixopt.datadriven.vrft.vrft`; default ``"standard"``).

    Returns
    -------
    helixopt.datadriven.vrft.VRFTResult
    """
    M = reference_model
    if M is None:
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
    if cfg.vrft_mode == "feedback":  # the plant behind the feedforward: r -> y
        if data.get("r") is None:
            raise ConfigError(
                "vrft_mode 'feedback' needs the experiment's desired heading: give data['r'] "
                "(rad, one per sample of y), or use vrft_mode='d2oic' (eq. 25, from u)"
            )
        u, u_nl = _on_branch_of(data["r"], data["y"]), None
    else:  # eq. 25: the feedback explains what the feedforward leaves of u
        u, u_nl = data["u"], _unwrapped_map(inverse_map)
    return vrft(
        u,
        data["y"],
        M,
        ExtendedPID(order=cfg.vrft_order),
        dt=1.0 / cfg.loop.control_rate,
        prefilter=prefilter,
        u_nl=u_nl,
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
    data = acquire_sets(cfg, robot, cfg.n_sets, trial=TRIALS["acquire"])
    say("fitting the SVR inverse model (grid search + CV)")
    scores: dict[str, Any] = {}
    models: dict[str, Any] = {}
    for kernel in cfg.kernels:
        motion, command = valid_pairs(data)
        models[kernel], scores[kernel] = fit_inverse_map(
            motion, command, cfg, kernel=kernel, warn_indefinite=False
        )
    chosen = min(scores, key=lambda k: scores[k]["cv_rmse_deg"])
    scores["selected"] = chosen
    if cfg.loop.heading_estimator == "kalman" and (
        cfg.loop.heading_position_noise is None or cfg.loop.heading_accel_psd is None
    ):
        say("identifying the camera's noise for the Kalman heading filter")
        cfg = identify_heading_filter(cfg, models[chosen], robot=robot)
    say("closed-loop experiment under the SVR feedforward")
    vdata = collect_vrft_data(cfg, models[chosen], robot=robot)
    say("VRFT of the extended PID with the stability constraint")
    try:
        result = tune_feedback(vdata, models[chosen], cfg)
    except InfeasibleError as exc:
        if cfg.vrft_mode != "feedback":
            raise
        # some benches' data certify no feedback-loop PID at δ_N; eq. 25 is the paper's design
        fallback = cfg.replace(vrft_mode="d2oic", reference_time_constant=PAPER_TIME_CONSTANT)
        warnings.warn(
            f"{exc}\nFalling back to the paper's eq. 25 design (vrft_mode='d2oic', "
            f"T = {PAPER_TIME_CONSTANT} s); the design's config records it.",
            DesignFallbackWarning,
            stacklevel=2,
        )
        say("no feedback-loop design certified: eq. 25 instead")
        cfg = fallback
        result = tune_feedback(vdata, models[chosen], cfg)
    return Design(cfg, robot, data, models[chosen], scores, result, vdata)
