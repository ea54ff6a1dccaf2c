"""The runtime: camera positions in, coil currents out, at the control rate (paper Fig. 5).

One call of :meth:`Runtime.step` is one control period (``1/control_rate``, 10 ms by default):

1. **Heading measurement**: a new camera position (``position_m``; ``None`` when no frame came)
   updates the motion direction over the last ``heading_window`` seconds
   (:class:`~helixopt.runtime.heading.MotionEstimator`); between frames it is held.
2. **Outer loop**: :class:`~helixopt.control.guidance.PathFollower` turns a new position into
   the desired heading ``θ_r = n*`` (:meth:`Runtime.follow_path`), or ``θ_r`` comes from a
   heading schedule (:meth:`Runtime.follow_heading`).
3. **Inner loop**: the heading controller gives the field rotation-axis angle ``u``.
4. **Field and currents** (``field_rate``): the samples of ``B(t) = R(e(u), 2π f t) B_ini``
   over the period at absolute times (phase-continuous across axis changes), allocated in one
   call (:class:`~helixopt.solvers.allocator.Allocator`, limits respected).

Every tick also says what it made of its camera position (:attr:`StepOutput.status`, see the
fault policy in :class:`Runtime`). The rig plays :attr:`StepOutput.currents`
(``field_rate/control_rate`` rows, one per field sample) and films; the simulated bench
(:mod:`helixopt.sim.loop`) is one such rig.
:meth:`Runtime.write_log` writes the run log that ``helixopt design`` (VRFT) and ``helixopt
evaluate`` read (:mod:`helixopt.runtime.log`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from helixopt.control.controllers import HeadingController
from helixopt.control.guidance import PathFollower
from helixopt.control.paths import ReferencePath
from helixopt.core.checks import positive
from helixopt.core.exceptions import ConfigError
from helixopt.hardware.coils import in_plane_axis, rotating_field
from helixopt.runtime.bundle import load_bundle, load_compiled_in_background
from helixopt.runtime.config import SEARCH_BODY_LENGTHS, SEARCH_HORIZON_S, RuntimeConfig
from helixopt.runtime.heading import STATUSES, MotionEstimator, PositionGate
from helixopt.runtime.log import log_columns, write_log
from helixopt.solvers.allocator import Allocator

__all__ = ["DEAD_RECKONING_AFTER_S", "RuntimeConfig", "StepOutput", "Runtime", "in_plane_field"]

_TWO_PI = 2.0 * math.pi

#: Relative slack on the workspace's sphere and box (that of the coil systems' ``contains``).
_WORKSPACE_RTOL = 1e-9

#: Dead reckoning, s: once no position was accepted for longer than this (three frame periods
#: at 30 fps; a healthy camera's frames are at most 40 ms apart), the guidance runs every tick
#: on the position predicted from the last accepted one (``speed`` along the commanded heading
#: ``θ_r`` of each tick since), so a path's curve is followed through a dropout. A predicted
#: position never finishes the path. The controller is then fed the predicted motion direction
#: (``θ_r`` itself: zero error), so its feedback relaxes to its integral part instead of holding
#: the last, noise-driven correction for the whole dropout.
DEAD_RECKONING_AFTER_S = 0.1


@dataclass(frozen=True, slots=True)
class StepOutput:
    """What one :meth:`Runtime.step` commands.

    Attributes
    ----------
    currents : numpy.ndarray (field_rate/control_rate, n_coils)
        Coil currents to play at the field rate over the coming period, A.
    desired_heading : float
        ``θ_r``, rad.
    command_angle : float
        Field rotation-axis angle ``u``, rad.
    u_nl, u_lin : float
        Feedforward and feedback parts of ``u`` (``nan`` if the controller has none), rad.
    measured_heading : float
        Motion direction fed back, rad (``nan`` until two frames).
    distance : float
        Signed distance error the guidance saw, m (``nan`` for a heading schedule).
    finished : bool
        The path's end is reached.
    current_peak : float
        Largest ``|I|`` over the coils and samples of the period, A.
    status : str
        What the tick made of its position: ``"ok"`` (accepted), ``"no_frame"``,
        ``"rejected"`` or ``"stale"`` (currents zero); see the fault policy of :class:`Runtime`.
    reason : str
        Why, in words (empty for a plain ``"ok"``/``"no_frame"``); a coil trip adds to it.
    """

    currents: np.ndarray
    desired_heading: float
    command_angle: float
    u_nl: float
    u_lin: float
    measured_heading: float
    distance: float
    finished: bool
    current_peak: float
    status: str = "ok"
    reason: str = ""


def in_plane_field(angle: float, freq: float, mag: float, t: np.ndarray) -> np.ndarray:
    """``rotating_field(in_plane_axis(angle), freq, mag, ...)`` at the sample times ``t`` (s).

    For a horizontal axis e = (cos a, sin a, 0) the default ``B_ini`` is +z and
    ``e × z = (sin a, −cos a, 0)``, so ``B = mag (sin θ sin a, −sin θ cos a, cos θ)`` (T).
    """
    th = _TWO_PI * freq * t
    s = np.sin(th)
    out = np.empty((t.shape[0], 3))
    cols = out.T  # the products written in place (no temporaries)
    np.multiply(mag * math.sin(angle), s, out=cols[0])
    np.multiply(-mag * math.cos(angle), s, out=cols[1])
    np.multiply(mag, np.cos(th), out=cols[2])
    return out


def tick_time(t_s: Any, t_last: float | None) -> float:
    """A tick's time ``t_s`` as a float, checked: a number, finite, not before ``t_last``.

    Raises
    ------
    ConfigError
        Otherwise (the tick is not run; nothing has changed yet).
    """
    try:
        t = float(t_s)
    except (TypeError, ValueError):
        raise ConfigError(f"t_s must be a number (s), got {t_s!r}") from None
    if not math.isfinite(t):
        raise ConfigError(f"t_s must be finite (s), got {t_s!r}; this tick is not run")
    if t_last is not None and t < t_last:
        raise ConfigError(
            f"t_s = {t!r} s is before the last tick's {t_last!r} s; the clock must "
            "not decrease (this tick is not run)"
        )
    return t


def coil_indices(indices: ArrayLike, n_coils: int) -> tuple[int, ...]:
    """The sorted, distinct coil indices of a ``set_failed_coils`` call (2-D and 3-D runtimes).

    Raises
    ------
    ConfigError
        Not a 1-D sequence of integers, or an index outside 0 … ``n_coils`` − 1.
    """
    try:
        arr = np.asarray(indices)
        ok = arr.ndim == 1 and (arr.size == 0 or arr.dtype.kind in "iu")
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ConfigError(
            f"set_failed_coils takes a sequence of coil indices (int), got {indices!r}"
        )
    idx = tuple(sorted({int(k) for k in arr.tolist()}))
    bad = [k for k in idx if not 0 <= k < n_coils]
    if bad:
        raise ConfigError(f"coil indices must be in 0..{n_coils - 1}, got {bad}")
    return idx


class Runtime:
    """The controller running on a rig: heading estimate, guidance, controller, allocation.

    Parameters
    ----------
    coils : EightCoilSystem or CoilSystem
        The coil system whose calibration the currents are allocated with.
    controller : HeadingController
        The inner-loop controller; ``controller.dt`` must equal ``1 / config.control_rate``.
    config : RuntimeConfig, optional
        Rates, field and guidance settings.
    exact_field : bool, optional
        Call :func:`helixopt.hardware.coils.rotating_field` every period instead of the
        equivalent inlined :func:`in_plane_field` (tested equal to 1e-15 T).
    info : mapping, optional
        What the runtime was built from (a bundle's manifest), written into the run log.

    Notes
    -----
    **Fault policy.** Whatever comes in, the currents are finite and within every limit on
    every tick; each tick's :attr:`StepOutput.status` and ``reason`` go to the run log, and
    the log's header counts them (``status_counts``).

    ``ok``
        A position was accepted. Currents: guidance, controller, allocation.
    ``no_frame``
        No position came (``None``). Currents: the last guidance held; after
        :data:`DEAD_RECKONING_AFTER_S`, on a predicted position.
    ``rejected``
        NaN or infinite; outside the coils' workspace (µm given as m); the previous frame's
        exact repeat; farther than ``gate_speed_factor·speed·Δt +
        gate_sigma·gate_position_noise`` from the last accepted position (``Δt`` since it).
        Currents: as ``no_frame``; the position is never used (a path finishes only on
        accepted positions).
    ``stale``
        No accepted position for more than ``stale_after_s``; a clock gap longer than that;
        one position on ``frozen_frames`` frames in a row (a frozen tracker). Currents:
        **zero**; the first accepted position after it restarts the heading estimate (no
        heading from before the gap; the controller, not run while stale, keeps its state: no
        windup).

    After ``reacquire_frames`` gate-rejected frames in a row that agree with each other the
    last is accepted and the estimate restarts there, so a wrong first fix is not held forever
    (:class:`~helixopt.runtime.heading.PositionGate`). A wrong shape or type of
    ``position_m``, and a non-finite or decreasing ``t_s``, raise :class:`ConfigError` before
    any state changes; the next good tick goes on as if the bad call never happened. A coil
    trip (:meth:`set_failed_coils`) re-plans the allocation on the healthy coils: the tripped
    coils carry exactly 0 A, a request beyond the remaining reach is scaled down (policy
    ``"scale"``), and ``reason`` says so (e.g. ``"coils [0, 1, 2] tripped; field scaled to 96 %
    (coil trip)"``). A tracker that quantises positions to whole pixels, filming a robot that
    does not move, would look frozen too: its repeats are rejected and the run goes stale.

    Examples
    --------
    >>> rt = Runtime.load("bundle")                      # doctest: +SKIP
    >>> rt.follow_path([[0.0, 0.0], [200e-6, 0.0]])      # doctest: +SKIP
    >>> out = rt.step(0.0, position_m=(1e-6, 2e-6))      # doctest: +SKIP
    >>> out.currents.shape                               # doctest: +SKIP
    (10, 8)
    """

    def __init__(
        self,
        coils: Any,
        controller: HeadingController,
        config: RuntimeConfig | None = None,
        *,
        exact_field: bool = False,
        info: Mapping[str, Any] | None = None,
    ) -> None:
        cfg = RuntimeConfig() if config is None else config
        # a subclass (the simulator's LoopConfig) is not resolved: its speed may be None
        if type(cfg) is not RuntimeConfig:
            raise ConfigError(
                f"config must be a RuntimeConfig, got {type(cfg).__name__} (a simulator's "
                "LoopConfig gives the runtime's: loop.runtime_config(robot))"
            )
        if not isinstance(controller, HeadingController):
            raise ConfigError(
                "controller must be a helixopt.control.controllers.HeadingController, got "
                f"{type(controller).__name__}"
            )
        if not math.isclose(controller.dt, 1.0 / cfg.control_rate, rel_tol=1e-9):
            raise ConfigError(
                f"controller.dt = {controller.dt} s but the control period is "
                f"{1.0 / cfg.control_rate} s; build the controller with dt=1/control_rate"
            )
        self.config = cfg
        self.coils = coils
        self.controller = controller
        self.allocator = Allocator(coils, policy=cfg.allocation_policy)
        self.n_coils = int(coils.n_coils)
        self.exact_field = bool(exact_field)
        self.info = dict(info or {})
        self._offsets = np.arange(cfg.samples_per_period) / cfg.field_rate
        self._frequency = cfg.field_frequency
        self._magnitude = cfg.field_magnitude
        self._estimator = MotionEstimator(
            cfg.heading_window,
            cfg.heading_estimator,
            position_noise=cfg.heading_position_noise,
            accel_psd=cfg.heading_accel_psd,
        )
        self._gate = PositionGate(
            speed_bound=cfg.gate_speed_factor * cfg.speed,
            k_sigma=cfg.gate_sigma * cfg.gate_position_noise,
            stale_after=cfg.stale_after_s,
            frozen_frames=cfg.frozen_frames,
            reacquire_frames=cfg.reacquire_frames,
            contains=self._in_workspace,
            workspace=self._workspace_text(),
        )
        self._tripped: tuple[int, ...] = ()
        self._trip_allocator: Allocator | None = None
        self._trips: list[dict[str, Any]] = []
        self._follower: PathFollower | None = None
        self._path: ReferencePath | None = None
        self._schedule: Callable[[float], float] | None = None
        self._reset_run()

    # -- loading -------------------------------------------------------------------------------
    @classmethod
    def load(cls, bundle: str | Path, *, n_coils: int | None = None, **kwargs: Any) -> Runtime:
        """The runtime of a controller bundle folder (see :mod:`helixopt.runtime.bundle`).

        In a fresh process numba and the compiled kernels load in a background thread
        (:func:`~helixopt.runtime.bundle.load_compiled_in_background`): the first periods run
        the exact NumPy / DAQP allocation until they are ready.

        Parameters
        ----------
        bundle : str or pathlib.Path
            The bundle folder.
        n_coils : int, optional
            The rig's coil count; a bundle for another count raises :class:`ConfigError`.
        **kwargs
            Passed to :class:`Runtime` (e.g. ``exact_field``).
        """
        load_compiled_in_background(defer=True)  # numba in a thread, started once read
        b = load_bundle(bundle)
        if n_coils is not None and int(n_coils) != b.n_coils:
            raise ConfigError(
                f"{bundle}: the bundle allocates for {b.n_coils} coils but the rig has "
                f"{n_coils}; design a bundle with this rig's coil system"
            )
        info = {
            "stage": b.stage,
            "created_utc": b.manifest["created_utc"],
            "arrays_sha256": b.manifest["arrays_sha256"],
            "robot": b.manifest["robot"]["name"],
            "robot_length_m": b.robot_length,
        }
        return cls(b.coils(), b.controller(), b.config(), info=info, **kwargs)

    # -- what to follow ------------------------------------------------------------------------
    def follow_path(
        self, points_m: ArrayLike | ReferencePath, *, robot_length: float | None = None
    ) -> None:
        """Track a path (outer loop on) from the next :meth:`step` on.

        The guidance is eqs. 10–17 with the config's corner handling: the desired heading
        ramps through each corner's turn over the last ``speed × guidance_anticipation`` before
        it (vertices turning by ``corner_angle`` or more), and with ``corner_tolerance`` the
        corners are rounded within it (see :class:`~helixopt.control.guidance.PathFollower`).

        Parameters
        ----------
        points_m : array_like (k, 2) or Path
            The path's points, m.
        robot_length : float, optional
            Body length, m (sets the guidance's search window with :data:`SEARCH_HORIZON_S`).
            Default: the bundle's robot (:meth:`load`); a runtime built in code needs it unless
            ``config.search_window`` is set.
        """
        path = points_m if isinstance(points_m, ReferencePath) else ReferencePath(points_m)
        cfg = self.config
        window = cfg.search_window
        if window is None:
            if robot_length is None:
                robot_length = self.info.get("robot_length_m")
            if robot_length is None:
                raise ConfigError(
                    "follow_path needs robot_length (m) for the guidance's search window: this "
                    "runtime was not loaded from a bundle, which records its robot"
                )
            length = positive(robot_length, "robot_length")
            window = SEARCH_BODY_LENGTHS * length + cfg.speed * SEARCH_HORIZON_S
        self._path = path
        self._schedule = None
        self._follower = PathFollower(
            path,
            cfg.guidance_gain,
            speed=cfg.speed,
            form=cfg.guidance_form,
            finish_tolerance=cfg.finish_tolerance,
            window=window,
            anticipation=cfg.speed * cfg.guidance_anticipation,
            corner_angle=cfg.corner_angle,
            corner_tolerance=cfg.corner_tolerance,
        )
        self._reset_run()

    def follow_heading(self, schedule: float | Callable[[float], float] | ArrayLike) -> None:
        """Follow a desired-heading schedule (outer loop off) from the next :meth:`step` on.

        Parameters
        ----------
        schedule : float, callable or array_like (k, 2)
            A constant heading (rad); ``θ_r(t)`` with ``t`` in s since the first step; or rows
            ``(t_s, heading_rad)`` held from each row's time to the next (zero-order hold).
        """
        self._schedule = _as_schedule(schedule)
        self._follower = None
        self._path = None
        self._reset_run()

    def _reset_run(self) -> None:
        self.controller.reset()
        self._estimator.reset()
        self._gate.reset()
        if self._follower is not None:
            self._follower.reset()
        self._t0: float | None = None
        self._t_last: float | None = None
        self._t_fix: float | None = None
        self._predicted: tuple[float, float, float] | None = None
        self._status: list[tuple[str, str]] = []
        self._x = math.nan
        self._y = math.nan
        self._e_meas = math.nan
        self._finished = False
        self._theta_r = float(self._path.tangent_angles[0]) if self._path is not None else 0.0
        self._rows: list[tuple[float, ...]] = []
        self._currents: list[np.ndarray] = []

    # -- the control period --------------------------------------------------------------------
    @property
    def path(self) -> ReferencePath | None:
        """Path or None: the path being tracked."""
        return self._path

    @property
    def measured_position(self) -> tuple[float, float]:
        """(float, float): the last measured position, m (``nan`` before the first frame)."""
        return self._x, self._y

    @property
    def finished(self) -> bool:
        """bool: the tracked path's end is reached."""
        return self._finished

    @property
    def failed_coils(self) -> tuple[int, ...]:
        """tuple of int: the coils tripped at run time (:meth:`set_failed_coils`)."""
        return self._tripped

    def set_failed_coils(self, indices: ArrayLike) -> None:
        """Tell the runtime that coils tripped (open circuit); ``[]`` clears the trip.

        From the next :meth:`step` on, the currents are allocated on the healthy coils (the
        coil system's ``with_failed``): the tripped coils carry exactly 0 A, and a request
        beyond the remaining reach is scaled down (policy ``"scale"``), which ``reason`` says.

        Parameters
        ----------
        indices : sequence of int
            Coil indices, 0 … N−1 (in addition to the coil system's own failed coils).

        Raises
        ------
        ConfigError
            An index that is not a coil, or healthy coils that span fewer than three field
            directions (no rotating field is possible: stop the rig); nothing changes then.
        """
        idx = coil_indices(indices, self.n_coils)
        if not idx:
            self._tripped, self._trip_allocator = (), None
        else:
            alloc = Allocator(self.coils.with_failed(idx), policy="scale")
            self._tripped, self._trip_allocator = idx, alloc
        self._trips.append({"t_s": self._t_last, "coils": list(idx)})

    def _check_inputs(self, t_s: Any, position_m: Any) -> tuple[float, tuple[float, float] | None]:
        """The tick's time and position, checked before any state changes."""
        t = tick_time(t_s, self._t_last)
        if position_m is None:
            return t, None
        fix = "; a 3-D position (x, y, z) needs a 3-D bundle and runtime3d.Runtime3D"
        if isinstance(position_m, np.ndarray) and position_m.shape != (2,):
            raise ConfigError(f"position_m must be (x, y) in m, got shape {position_m.shape}{fix}")
        try:
            x, y = position_m
            return t, (float(x), float(y))
        except (TypeError, ValueError):
            raise ConfigError(
                f"position_m must be (x, y) in m or None for no frame, got {position_m!r}{fix}"
            ) from None

    def _workspace_bounds(self) -> None:
        """The coil system's workspace sphere and box in the dish plane, in plain floats.

        Positions are in the dish frame (its centre at the origin, where the currents are
        allocated), so the sphere is taken at z = 0 and the box by its x and y ranges, each with
        the coil systems' relative slack of 1e-9; a box whose x-y range does not hold the
        origin is in another frame and is not used.
        """
        coils = self.coils
        rad = getattr(coils, "workspace_radius", None)
        box = getattr(coils, "workspace_box", None)
        self._ws_r2 = None if rad is None else (float(rad) * (1 + _WORKSPACE_RTOL)) ** 2
        self._ws_box: tuple[float, float, float, float] | None = None
        if box is not None:
            b = np.asarray(box, dtype=float)
            slack = _WORKSPACE_RTOL * float(np.max(np.abs(b)))
            x0, x1 = float(b[0, 0]) - slack, float(b[0, 1]) + slack
            y0, y1 = float(b[1, 0]) - slack, float(b[1, 1]) + slack
            if x0 <= 0.0 <= x1 and y0 <= 0.0 <= y1:
                self._ws_box = (x0, x1, y0, y1)

    def _workspace_text(self) -> str:
        self._workspace_bounds()
        parts = []
        if self._ws_r2 is not None:
            parts.append(f"radius {float(self.coils.workspace_radius) * 1e3:g} mm")
        if self._ws_box is not None:
            x0, x1, y0, y1 = (v * 1e3 for v in self._ws_box)
            parts.append(f"x in [{x0:.4g}; {x1:.4g}] mm and y in [{y0:.4g}; {y1:.4g}] mm")
        return " and ".join(parts)

    def _in_workspace(self, x: float, y: float) -> bool:
        """Whether ``(x, y, 0)`` (m) lies in the coil system's workspace sphere and box."""
        r2 = self._ws_r2
        if r2 is not None and x * x + y * y > r2:
            return False
        box = self._ws_box
        return box is None or (box[0] <= x <= box[1] and box[2] <= y <= box[3])

    def step(self, t_s: float, position_m: ArrayLike | None = None) -> StepOutput:
        """One control period starting at ``t_s`` (s, not decreasing).

        Parameters
        ----------
        t_s : float
            Time of this tick, s (the rig's clock; the schedule's clock starts at the first).
        position_m : (x, y) or None
            The robot's position in the camera frame that came since the last tick, m; ``None``
            when no new frame (or no usable detection) came. NaN, infinite, out-of-workspace
            and outlying positions are rejected (see the fault policy of :class:`Runtime`).

        Returns
        -------
        StepOutput

        Raises
        ------
        ConfigError
            No path or schedule to follow; ``t_s`` not finite or before the last tick;
            ``position_m`` not an (x, y) pair of numbers. Nothing changes then.
        """
        follower = self._follower
        if follower is None and self._schedule is None:
            raise ConfigError("call follow_path() or follow_heading() before step()")
        t, pos = self._check_inputs(t_s, position_m)
        self._t_last = t
        if self._t0 is None:
            self._t0 = t
        verdict = self._gate.judge(t, pos)
        accepted = verdict.position
        if verdict.restart:  # resume from where the robot is: no heading from before the gap
            self._estimator.reset()
        if accepted is not None:
            x, y = accepted
            self._x, self._y, self._t_fix = x, y, t
            self._predicted = None
            heading = self._estimator.update(t, x, y)
            if follower is not None:  # new guidance; between frames the last one is held
                g = follower((x, y))
                self._theta_r, self._e_meas, self._finished = (
                    g.desired_heading,
                    g.distance,
                    g.finished,
                )
        else:
            heading = self._estimator.heading
            if follower is not None and verdict.status != "stale":
                if self._dead_reckoning(follower, t):
                    heading = self._theta_r  # the predicted motion: no error, no innovation
        if follower is None:
            self._theta_r = float(self._schedule(t - self._t0))  # type: ignore[misc]
        theta_r = self._theta_r
        status, reason = verdict.status, verdict.reason
        if status == "stale":
            currents = np.zeros((self.config.samples_per_period, self.n_coils))
            u = u_nl = u_lin = math.nan
        else:
            controller = self.controller
            u = controller(t, theta_r, heading)
            if self._trip_allocator is None:
                currents = np.asarray(self.allocator(self._field(u, t)))
            else:
                currents, reason = self._allocate_tripped(u, t, reason)
            last = controller.last
            u_nl = last.get("u_nl", math.nan)
            u_lin = last.get("u_lin", math.nan)
        peak = float(np.abs(currents).max())  # = max(max I, -min I)
        e_meas, finished = self._e_meas, self._finished
        frame = 1.0 if accepted is not None else 0.0
        self._rows.append(
            (t, frame, self._x, self._y, heading, theta_r, u, u_nl, u_lin, e_meas, peak)
        )
        self._status.append((status, reason))
        self._currents.append(currents[0].copy())
        return StepOutput(
            currents, theta_r, u, u_nl, u_lin, heading, e_meas, finished, peak, status, reason
        )

    def _dead_reckoning(self, follower: PathFollower, t: float) -> bool:
        """After :data:`DEAD_RECKONING_AFTER_S` without a frame, advance the predicted position
        to ``t`` (``speed`` along each tick's ``θ_r``; until then ``θ_r`` was held, so the
        prediction starts on a straight line from the last fix) and run the guidance on it
        (a predicted position never finishes the path). Whether it did."""
        t_fix = self._t_fix
        if t_fix is None or t - t_fix <= DEAD_RECKONING_AFTER_S:
            return False
        v, th = self.config.speed, self._theta_r
        if self._predicted is None:
            d = v * (t - t_fix)
            px, py = self._x + d * math.cos(th), self._y + d * math.sin(th)
        else:
            px, py, tp = self._predicted
            d = v * (t - tp)
            px, py = px + d * math.cos(th), py + d * math.sin(th)
        self._predicted = (px, py, t)
        g = follower((px, py))
        self._theta_r, self._e_meas = g.desired_heading, g.distance
        return True

    def _allocate_tripped(self, u: float, t: float, reason: str) -> tuple[np.ndarray, str]:
        """The period's currents on the healthy coils, and the reason saying so.

        The allocator's own fast path (policy ``"scale"``) gives the currents; the scale is
        the field they make over the one requested (the coil system's background field, if
        any, included), so a scaled-down request is reported.
        """
        alloc = self._trip_allocator
        assert alloc is not None
        B = self._field(u, t)
        currents = np.array(alloc(B))
        currents[:, list(self._tripped)] = 0.0  # exactly (the allocator leaves them at 0)
        made = currents @ alloc.G.T
        if alloc.system.has_offset:
            made = made + alloc.system.offset_field(alloc.p)
        asked = np.einsum("ij,ij->i", B, B)
        scale = float(np.sqrt(np.min(np.einsum("ij,ij->i", made, made) / asked)))
        note = f"coils {list(self._tripped)} tripped"
        if scale < 1.0 - 1e-6:
            note += f"; field scaled to {100.0 * scale:.0f} % (coil trip)"
        return currents, f"{reason}; {note}" if reason else note

    def _field(self, u: float, t: float) -> np.ndarray:
        if self.exact_field:
            cfg = self.config
            _, B = rotating_field(
                in_plane_axis(u),
                cfg.field_frequency,
                cfg.field_magnitude,
                rate=cfg.field_rate,
                n=cfg.samples_per_period,
                t0=t,
            )
            return B
        return in_plane_field(u, self._frequency, self._magnitude, t + self._offsets)

    # -- the run log ---------------------------------------------------------------------------
    def log_columns(self) -> dict[str, np.ndarray]:
        """The run so far as named columns (see :data:`helixopt.runtime.log.LOG_COLUMNS`)."""
        return log_columns(self._rows, self._currents, self.n_coils, self._status)

    def status_counts(self) -> dict[str, int]:
        """Ticks of the run so far per status (:data:`~helixopt.runtime.heading.STATUSES`)."""
        counts = dict.fromkeys(STATUSES, 0)
        for status, _ in self._status:
            counts[status] += 1
        return counts

    def write_log(self, path: str | Path) -> Path:
        """Write the run log (CSV, see :mod:`helixopt.runtime.log`) and return its path."""
        meta = {
            "control_rate_Hz": self.config.control_rate,
            "field_rate_Hz": self.config.field_rate,
            "n_coils": self.n_coils,
            "controller": type(self.controller).__name__,
            "mode": "path" if self._path is not None else "heading",
            "bundle": self.info,
            "status_counts": self.status_counts(),
            "coil_trips": list(self._trips),
        }
        return write_log(path, self.log_columns(), meta)


def _as_schedule(schedule: Any) -> Callable[[float], float]:
    if callable(schedule):
        return schedule
    arr = np.asarray(schedule, dtype=float)
    if arr.ndim == 0:
        value = float(arr)
        if not math.isfinite(value):
            raise ConfigError(f"heading must be finite (rad), got {schedule!r}")

        def constant(_t: float, _v: float = value) -> float:
            return _v

        return constant
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 1 or not np.all(np.isfinite(arr)):
        raise ConfigError(
            "a heading schedule must be a number, a callable or finite rows (t_s, heading_rad)"
        )
    ts, hs = arr[:, 0].copy(), arr[:, 1].copy()
    if np.any(np.diff(ts) <= 0):
        raise ConfigError("the heading schedule's t_s must increase")

    def held(t: float) -> float:
        k = int(np.searchsorted(ts, t + 1e-9, side="right")) - 1
        return float(hs[max(k, 0)])

    return held
