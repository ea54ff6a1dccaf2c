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

The rig plays :attr:`StepOutput.currents` (``field_rate/control_rate`` rows, one per field
sample) and films; the simulated bench (:mod:`helixopt.sim.loop`) is one such rig.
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
from helixopt.runtime.bundle import load_bundle
from helixopt.runtime.config import SEARCH_BODY_LENGTHS, SEARCH_HORIZON_S, RuntimeConfig
from helixopt.runtime.heading import MotionEstimator
from helixopt.runtime.log import log_columns, write_log
from helixopt.solvers.allocator import Allocator

__all__ = ["RuntimeConfig", "StepOutput", "Runtime", "in_plane_field"]

_TWO_PI = 2.0 * math.pi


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
        if not isinstance(cfg, RuntimeConfig):
            raise ConfigError(f"config must be a RuntimeConfig, got {type(cfg).__name__}")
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
        self._follower: PathFollower | None = None
        self._path: ReferencePath | None = None
        self._schedule: Callable[[float], float] | None = None
        self._reset_run()

    # -- loading -------------------------------------------------------------------------------
    @classmethod
    def load(cls, bundle: str | Path, *, n_coils: int | None = None, **kwargs: Any) -> Runtime:
        """The runtime of a controller bundle folder (see :mod:`helixopt.runtime.bundle`).

        Parameters
        ----------
        bundle : str or pathlib.Path
            The bundle folder.
        n_coils : int, optional
            The rig's coil count; a bundle for another count raises :class:`ConfigError`.
        **kwargs
            Passed to :class:`Runtime` (e.g. ``exact_field``).
        """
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
    def follow_path(self, points_m: ArrayLike | ReferencePath, *, robot_length: float) -> None:
        """Track a path (outer loop on) from the next :meth:`step` on.

        Parameters
        ----------
        points_m : array_like (k, 2) or Path
            The path's points, m.
        robot_length : float
            Body length, m (sets the guidance's search window with :data:`SEARCH_HORIZON_S`).
        """
        path = points_m if isinstance(points_m, ReferencePath) else ReferencePath(points_m)
        cfg = self.config
        window = cfg.search_window
        if window is None:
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
        if self._follower is not None:
            self._follower.reset()
        self._t0: float | None = None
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

    def step(self, t_s: float, position_m: ArrayLike | None = None) -> StepOutput:
        """One control period starting at ``t_s`` (s, not decreasing).

        Parameters
        ----------
        t_s : float
            Time of this tick, s (the rig's clock; the schedule's clock starts at the first).
        position_m : (x, y) or None
            The robot's position in the camera frame that came since the last tick, m; ``None``
            when no new frame (or no usable detection) came.

        Returns
        -------
        StepOutput
        """
        follower = self._follower
        if follower is None and self._schedule is None:
            raise ConfigError("call follow_path() or follow_heading() before step()")
        t = float(t_s)
        if self._t0 is None:
            self._t0 = t
        frame = position_m is not None
        if frame:
            x, y = position_m  # type: ignore[misc]
            x, y = float(x), float(y)
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ConfigError(
                    f"position_m must be finite (m) or None for no frame, got {position_m!r}"
                )
            self._x, self._y = x, y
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
        if follower is None:
            self._theta_r = float(self._schedule(t - self._t0))  # type: ignore[misc]
        theta_r = self._theta_r
        controller = self.controller
        u = controller(t, theta_r, heading)
        currents = np.asarray(self.allocator(self._field(u, t)))
        last = controller.last
        u_nl = last.get("u_nl", math.nan)
        u_lin = last.get("u_lin", math.nan)
        peak = float(np.abs(currents).max())  # = max(max I, -min I)
        e_meas, finished = self._e_meas, self._finished
        self._rows.append(
            (t, float(frame), self._x, self._y, heading, theta_r, u, u_nl, u_lin, e_meas, peak)
        )
        self._currents.append(currents[0].copy())
        return StepOutput(currents, theta_r, u, u_nl, u_lin, heading, e_meas, finished, peak)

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
        return log_columns(self._rows, self._currents, self.n_coils)

    def write_log(self, path: str | Path) -> Path:
        """Write the run log (CSV, see :mod:`helixopt.runtime.log`) and return its path."""
        meta = {
            "control_rate_Hz": self.config.control_rate,
            "field_rate_Hz": self.config.field_rate,
            "n_coils": self.n_coils,
            "controller": type(self.controller).__name__,
            "mode": "path" if self._path is not None else "heading",
            "bundle": self.info,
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
