"""The 3-D runtime: camera positions (x, y, z) in, coil currents out, at the control rate.

One call of :meth:`Runtime3D.step` is one control period, as in 2-D
(:class:`~helixopt.runtime.runtime.Runtime`):

1. **Motion direction**: a new accepted position updates the least-squares velocity over the
   last ``direction_window`` s of accepted frames (as the simulated camera's,
   :class:`~helixopt.sim.loop3d.Camera3D`); between frames it is held.
2. **Guidance**: :class:`~helixopt.control.guidance3d.PathFollower3D` turns an accepted
   position into the desired motion direction ``n*`` (held between frames).
3. **Controller**: D²-OIC-3D (:class:`~helixopt.control.baselines3d.D2OIC3D`: the tabulated
   inverse map in parallel with the VRFT azimuth and elevation loops, each within the feedback
   authority) gives the propulsion axis and the rotation frequency.
4. **Field and currents**: the period's field samples rotate about ``chirality × axis``,
   phase-continuous across axis changes, and are allocated at the robot's measured position on
   the coil system, with the field gradient there constrained to zero (``zero_gradient``).

The fault policy is the 2-D runtime's, carried to 3-D (the same
:class:`~helixopt.runtime.heading.PositionGate` rules on (x, y, z), the same statuses and
reasons, the same dead reckoning and stale rules, the same coil-trip re-planning): see
:class:`Runtime3D`.

Besides a path (:meth:`Runtime3D.follow_path`), the runtime plays the lab workflow's two
protocols (:mod:`helixopt.runtime.modes3d`) with the same fault policy and run log: a direction
schedule with the bundle's controller (:meth:`Runtime3D.follow_directions`, the VRFT
experiment: the feedforward alone) and an acquisition schedule without a bundle
(:meth:`Runtime3D.for_acquisition`, :meth:`Runtime3D.play_acquisition`: each set's field
command, allocated at the measured position, after a homing phase whose ticks the log flags).

The field generator and the zero-gradient allocation are :mod:`helixopt.runtime.field3d`'s, the
same objects the simulator's 3-D loop uses.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from helixopt.control.guidance3d import Path3D, PathFollower3D, check_in_workspace
from helixopt.core.exceptions import ConfigError
from helixopt.hardware.system import CoilSystem
from helixopt.runtime.bundle3d import RuntimeConfig3D, load_bundle3d
from helixopt.runtime.bundle_checks import _check_coils
from helixopt.runtime.field3d import FieldAllocator3D, RotatingField3D
from helixopt.runtime.heading import STATUSES, PositionGate
from helixopt.runtime.log import current_columns, write_log
from helixopt.runtime.modes3d import (
    HOME_TOLERANCE,
    AcquisitionSchedule3D,
    DirectionSchedule3D,
    NoController3D,
    read_acquisition3d,
)
from helixopt.runtime.runtime import DEAD_RECKONING_AFTER_S, coil_indices, tick_time

__all__ = [
    "LOG_COLUMNS_3D",
    "StepOutput3D",
    "Runtime3D",
]

#: The 3-D run log's columns before the per-coil currents (first field sample of each tick).
LOG_COLUMNS_3D = (
    "t_s", "frame", "x_m", "y_m", "z_m", "desired_x", "desired_y", "desired_z", "axis_x",
    "axis_y", "axis_z", "frequency_Hz", "motion_x", "motion_y", "motion_z", "distance_m",
    "current_peak_A",
)  # fmt: skip

#: The zero-gradient allocation map is rebuilt when the robot moved this far, m (as the sim's).


@dataclass(frozen=True, slots=True)
class StepOutput3D:
    """What one :meth:`Runtime3D.step` commands (the 2-D :class:`StepOutput` in 3-D).

    Attributes
    ----------
    currents : numpy.ndarray (field_rate/control_rate, n_coils)
        Coil currents to play at the field rate over the coming period, A.
    desired_direction : numpy.ndarray (3,)
        The guidance's ``n*``.
    axis : numpy.ndarray (3,)
        Commanded propulsion axis (``nan`` while stale).
    frequency : float
        Commanded rotation frequency, Hz (``nan`` while stale).
    measured_direction : numpy.ndarray (3,)
        Motion direction fed back (``nan`` until three frames).
    distance : float
        Distance to the path the guidance saw, m.
    finished : bool
        The path's end is reached.
    current_peak : float
        Largest ``|I|`` of the period, A.
    status, reason : str
        As in 2-D: ``"ok"``, ``"no_frame"``, ``"rejected"`` or ``"stale"`` (currents zero).
    """

    currents: np.ndarray
    desired_direction: np.ndarray
    axis: np.ndarray
    frequency: float
    measured_direction: np.ndarray
    distance: float
    finished: bool
    current_peak: float
    status: str = "ok"
    reason: str = ""


class _Motion3D:
    """Least-squares velocity over the accepted frames of the last ``window`` s (≥ 3 frames)."""

    def __init__(self, window: float) -> None:
        self.window = window
        self.reset()

    def reset(self) -> None:
        self._t: list[float] = []
        self._p: list[tuple[float, float, float]] = []
        self.direction: NDArray[np.float64] | None = None

    def update(self, t: float, p: tuple[float, float, float]) -> NDArray[np.float64] | None:
        self._t.append(t)
        self._p.append(p)
        while len(self._t) > 3 and self._t[0] < t - self.window - 1e-9:
            del self._t[0], self._p[0]
        n = len(self._t)
        if n < 3:
            self.direction = None
            return None
        tm = sum(self._t) / n
        ts = [s - tm for s in self._t]
        den = sum(s * s for s in ts)
        v = [sum(s * q[i] for s, q in zip(ts, self._p, strict=True)) / den for i in range(3)]
        nv = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        self.direction = None if nv == 0.0 else np.array(v) / nv
        return self.direction


_NAN3 = np.full(3, math.nan)


class Runtime3D:
    """The D²-OIC-3D controller on a rig: motion estimate, 3-D guidance, controller, allocation.

    Parameters
    ----------
    coils : CoilSystem
        The coil system the currents are allocated on (its workspace bounds the positions).
    controller : Feedforward3D or D2OIC3D or None
        ``reset()`` and ``command(t, desired, motion) -> (axis, frequency)``; None for a
        runtime that plays an acquisition schedule only.
    config : RuntimeConfig3D
        Rates, field, guidance and fault settings.
    chirality : int
        The robot's handedness (+1 or −1): the field rotates about ``chirality × axis``.
    info : mapping, optional
        What the runtime was built from (a bundle's manifest).

    Notes
    -----
    **Fault policy** (the 2-D :class:`~helixopt.runtime.runtime.Runtime`'s): the currents are
    finite and within every limit on every tick. ``ok``: accepted. ``no_frame``: ``None`` came;
    the last guidance is held, and after :data:`DEAD_RECKONING_AFTER_S` it runs on the position
    predicted at ``speed`` along ``n*``. ``rejected``: NaN or infinite, outside the workspace,
    an exact repeat, or beyond the outlier gate (currents as ``no_frame``). ``stale``: nothing
    accepted for ``stale_after_s``, a clock gap, a frozen tracker: **zero** currents; the next
    accepted position restarts the motion estimate. A wrong shape of ``position_m`` and a
    non-finite or decreasing ``t_s`` raise :class:`ConfigError` before any state changes. A
    coil trip (:meth:`set_failed_coils`) re-plans on the healthy coils (plain allocation with
    policy ``"scale"`` when fewer than 8 remain for the zero-gradient one).
    """

    def __init__(
        self,
        coils: CoilSystem,
        controller: Any,
        config: RuntimeConfig3D,
        *,
        chirality: int,
        info: Mapping[str, Any] | None = None,
    ) -> None:
        controller = NoController3D() if controller is None else controller
        if not isinstance(config, RuntimeConfig3D):
            raise ConfigError(f"config must be a RuntimeConfig3D, got {type(config).__name__}")
        if not isinstance(coils, CoilSystem):
            raise ConfigError(f"coils must be a CoilSystem, got {type(coils).__name__}")
        if not callable(getattr(controller, "command", None)):
            raise ConfigError(
                "controller must have command(t, desired, motion) (e.g. D2OIC3D), got "
                f"{type(controller).__name__}"
            )
        if chirality not in (1, -1):
            raise ConfigError(f"chirality must be 1 or -1, got {chirality!r}")
        self.config = config
        self.coils = coils
        self.controller = controller
        self.chirality = int(chirality)
        self.n_coils = int(coils.n_coils)
        self.info = dict(info or {})
        self.allocator = FieldAllocator3D(
            coils, zero_gradient=config.zero_gradient, policy=config.allocation_policy
        )
        self._gate = PositionGate(
            speed_bound=config.gate_speed_factor * config.speed,
            k_sigma=config.gate_sigma * config.gate_position_noise,
            stale_after=config.stale_after_s,
            frozen_frames=config.frozen_frames,
            reacquire_frames=config.reacquire_frames,
            contains=self._in_workspace,
            workspace=coils.workspace_text().replace(",", ";"),
        )
        self._motion = _Motion3D(config.direction_window)
        self._gen = RotatingField3D()
        self._tripped: tuple[int, ...] = ()
        self._trip_allocator: FieldAllocator3D | None = None
        self._trips: list[dict[str, Any]] = []
        self._follower: PathFollower3D | None = None
        self._path: Path3D | None = None
        self._mode: str | None = None
        self._directions: DirectionSchedule3D | None = None
        self._acquisition: AcquisitionSchedule3D | None = None
        self._reset_run()

    # -- loading -------------------------------------------------------------------------------
    @classmethod
    def load(cls, bundle: str | Path, *, n_coils: int | None = None) -> Runtime3D:
        """The runtime of a 3-D bundle folder (:func:`~helixopt.runtime.bundle3d.load_bundle3d`).

        Raises
        ------
        ConfigError
            The bundle is invalid, is a 2-D bundle, or allocates for another coil count.
        """
        b = load_bundle3d(bundle)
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
        try:
            return cls(b.coils(), b.controller(), b.config(), chirality=b.chirality, info=info)
        except ConfigError as exc:  # e.g. zero_gradient on fewer than 8 coils
            raise ConfigError(f"{Path(bundle) / 'manifest.json'}: {exc}") from None

    @classmethod
    def for_acquisition(cls, folder: str | Path) -> Runtime3D:
        """The runtime that plays an acquisition folder (``schedule.csv`` + ``manifest.json``).

        The manifest gives the coil system, the robot's handedness and the runtime settings;
        :meth:`play_acquisition` is called with the schedule.

        Raises
        ------
        ConfigError
            A missing file, a schedule that is not its manifest's, a bad coil system.
        """
        schedule, doc = read_acquisition3d(folder)
        where = str(Path(folder) / "manifest.json")
        for key in ("n_coils", "coil_system", "robot", "runtime"):
            if key not in doc:
                raise ConfigError(f"{where}: lacks {key!r}; write it again")
        coils = _check_coils(doc, where)
        config = RuntimeConfig3D.from_dict(doc["runtime"], where=f"{where}.runtime")
        robot = doc["robot"]
        if not isinstance(robot, Mapping) or robot.get("chirality") not in (1, -1):
            raise ConfigError(f"{where}.robot.chirality must be 1 or -1")
        info = {"acquisition": str(folder), "robot": robot.get("name"),
                "schedule_sha256": doc.get("schedule_sha256")}  # fmt: skip
        rt = cls(coils, None, config, chirality=int(robot["chirality"]), info=info)
        rt.play_acquisition(schedule)
        return rt

    # -- what to follow ------------------------------------------------------------------------
    def follow_path(self, points_m: ArrayLike | Path3D) -> None:
        """Track a 3-D path from the next :meth:`step` on.

        Parameters
        ----------
        points_m : array_like (k, 3) or Path3D
            The path's points, m (coil centre at the origin).

        Raises
        ------
        ConfigError
            Not (k, 3) finite distinct points, or a point outside the coil system's workspace
            (the message names the point).
        """
        path = points_m if isinstance(points_m, Path3D) else _as_path(points_m)
        check_in_workspace(path, self.coils, name="follow_path: points_m")
        cfg = self.config
        self._mode, self._directions, self._acquisition = "path", None, None
        self._path = path
        self._follower = PathFollower3D(
            path,
            cfg.guidance_gain,
            speed=cfg.speed,
            finish_tolerance=cfg.finish_tolerance,
            window=cfg.search_window,
            lookahead=cfg.lookahead,
        )
        self._reset_run()

    def follow_directions(self, schedule: DirectionSchedule3D | ArrayLike | str | Path) -> None:
        """Steer by a schedule of desired directions (no path) from the next :meth:`step` on.

        Parameters
        ----------
        schedule : DirectionSchedule3D, array_like (k, 3) or path
            Rows ``(t_s, azimuth_rad, elevation_rad)`` held row to row on the schedule's clock
            (0 at the first step), the last marking the end (:attr:`finished` then); or the
            CSV ``helixopt protocol vrft`` wrote for a 3-D bundle.
        """
        if isinstance(schedule, str | Path):
            schedule = DirectionSchedule3D.read(schedule)
        elif not isinstance(schedule, DirectionSchedule3D):
            schedule = DirectionSchedule3D(schedule)
        self._mode, self._directions, self._acquisition = "directions", schedule, None
        self._follower, self._path = None, None
        self._reset_run()

    def play_acquisition(self, schedule: AcquisitionSchedule3D | str | Path) -> None:
        """Play an acquisition schedule (see :mod:`helixopt.runtime.modes3d`) from the next step.

        Each set: homing to its ``home`` (a plain position feedback, the log's ``homing``
        column 1), then the set's propulsion axis and frequency, allocated at the measured
        position. The controller is not used. :attr:`finished` after the last set.

        Parameters
        ----------
        schedule : AcquisitionSchedule3D or path
            The schedule, or its ``schedule.csv`` (read without its manifest; use
            :meth:`for_acquisition` on the folder to have it checked).
        """
        if not isinstance(schedule, AcquisitionSchedule3D):
            schedule = AcquisitionSchedule3D.read(schedule)
        self._mode, self._directions, self._acquisition = "acquisition", None, schedule
        self._follower, self._path = None, None
        self._reset_run()

    def _reset_run(self) -> None:
        reset = getattr(self.controller, "reset", None)
        if callable(reset):
            reset()
        self._gate.reset()
        self._motion.reset()
        self._gen.reset()
        if self._follower is not None:
            self._follower.reset()
        path = self._path
        self._p = path.start if path is not None else np.zeros(3)
        self._desired = path.tangent_at(0.0) if path is not None else np.array([1.0, 0.0, 0.0])
        self._distance = math.nan
        self._finished = False
        self._t_last: float | None = None
        self._t_fix: float | None = None
        self._predicted: tuple[NDArray[np.float64], float] | None = None
        self._status: list[tuple[str, str]] = []
        self._rows: list[list[float]] = []
        self._currents: list[NDArray[np.float64]] = []
        self._t0: float | None = None
        self._phase: list[tuple[int, int]] = []
        self._home_axis: NDArray[np.float64] | None = None

    @property
    def path(self) -> Path3D | None:
        """Path3D or None: the path being tracked."""
        return self._path

    @property
    def schedule(self) -> AcquisitionSchedule3D | DirectionSchedule3D | None:
        """The acquisition or direction schedule being played (None on a path)."""
        return self._acquisition if self._mode == "acquisition" else self._directions

    @property
    def finished(self) -> bool:
        """bool: the path's end is reached."""
        return self._finished

    @property
    def failed_coils(self) -> tuple[int, ...]:
        """tuple of int: the coils tripped at run time."""
        return self._tripped

    def status_counts(self) -> dict[str, int]:
        """Ticks of the run so far per status."""
        counts = dict.fromkeys(STATUSES, 0)
        for status, _ in self._status:
            counts[status] += 1
        return counts

    def log_columns(self) -> dict[str, np.ndarray]:
        """The run so far as named columns (:data:`LOG_COLUMNS_3D`, currents, status)."""
        n = len(self._rows)
        table = np.array(self._rows, dtype=float).reshape(n, len(LOG_COLUMNS_3D))
        out: dict[str, np.ndarray] = {k: table[:, j] for j, k in enumerate(LOG_COLUMNS_3D)}
        out["frame"] = out["frame"].astype(np.int64)
        cur = np.array(self._currents, dtype=float).reshape(n, self.n_coils)
        for k, name in enumerate(current_columns(self.n_coils)):
            out[name] = cur[:, k]
        if self._mode == "acquisition":  # which set, and the homing ticks the design skips
            ph = np.array(self._phase, dtype=np.int64).reshape(n, 2)
            out["set"], out["homing"] = ph[:, 0], ph[:, 1]
        out["status"] = np.array([p[0] for p in self._status], dtype=object)
        # a log's text cells hold no comma: a coil list [0, 1] is written [0; 1]
        out["reason"] = np.array([p[1].replace(",", ";") for p in self._status], dtype=object)
        return out

    def write_log(self, path: str | Path) -> Path:
        """Write the run log (CSV and its JSON manifest, :func:`helixopt.runtime.log.write_log`)."""
        meta = {
            "dimension": 3,
            "control_rate_Hz": self.config.control_rate,
            "field_rate_Hz": self.config.field_rate,
            "n_coils": self.n_coils,
            "controller": type(self.controller).__name__,
            "mode": self._mode,
            "finished": bool(self._finished),
            "bundle": self.info,
            "status_counts": self.status_counts(),
            "coil_trips": list(self._trips),
        }
        return write_log(path, self.log_columns(), meta)

    def set_failed_coils(self, indices: ArrayLike) -> None:
        """Tell the runtime that coils tripped (``[]`` clears the trip); see 2-D.

        Raises
        ------
        ConfigError
            An index that is not a coil, or healthy coils that cannot make the field.
        """
        idx = coil_indices(indices, self.n_coils)
        if not idx:
            self._tripped, self._trip_allocator = (), None
            self._trips.append({"t_s": self._t_last, "coils": []})
            return
        try:
            system = self.coils.with_failed(idx)
            zg = self.config.zero_gradient and int(system.healthy.sum()) >= 8
            alloc = FieldAllocator3D(system, zero_gradient=zg, policy="scale")
            np.asarray(alloc(self._p, np.array([[0.0, 0.0, self.config.field_magnitude]])))
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise ConfigError(f"set_failed_coils({list(idx)}): {exc}; stop the rig") from exc
        self._tripped, self._trip_allocator = idx, alloc
        self._trips.append({"t_s": self._t_last, "coils": list(idx)})

    # -- the control period --------------------------------------------------------------------
    def _in_workspace(self, x: float, y: float, z: float) -> bool:
        return bool(self.coils.contains(np.array([x, y, z])))

    def _check_inputs(
        self, t_s: Any, position_m: Any
    ) -> tuple[float, tuple[float, float, float] | None]:
        t = tick_time(t_s, self._t_last)
        if position_m is None:
            return t, None
        fix = (
            "position_m must be (x, y, z) in m or None for no frame (a 3-D runtime); a 2-D "
            "position (x, y) needs a 2-D bundle and helixopt.runtime.Runtime"
        )
        if isinstance(position_m, np.ndarray) and position_m.shape != (3,):
            raise ConfigError(f"{fix}; got shape {position_m.shape}")
        try:
            x, y, z = position_m
            return t, (float(x), float(y), float(z))
        except (TypeError, ValueError):
            raise ConfigError(f"{fix}; got {position_m!r}") from None

    def step(self, t_s: float, position_m: ArrayLike | None = None) -> StepOutput3D:
        """One control period starting at ``t_s`` (s, not decreasing).

        Parameters
        ----------
        t_s : float
            Time of this tick, s.
        position_m : (x, y, z) or None
            The robot's position that came since the last tick, m; ``None`` when no frame.

        Returns
        -------
        StepOutput3D

        Raises
        ------
        ConfigError
            Nothing to follow; ``t_s`` not finite or before the last tick; ``position_m`` not
            three numbers. Nothing changes then.
        """
        if self._mode is None:
            raise ConfigError(
                "call follow_path(), follow_directions() or play_acquisition() before step()"
            )
        t, pos = self._check_inputs(t_s, position_m)
        self._t_last = t
        if self._t0 is None:
            self._t0 = t
        follower = self._follower
        verdict = self._gate.judge(t, pos)
        accepted = verdict.position
        if verdict.restart:
            self._motion.reset()
        motion = self._motion.direction
        if accepted is not None:
            p = np.array(accepted, dtype=float)
            self._p, self._t_fix, self._predicted = p, t, None
            motion = self._motion.update(t, accepted)  # type: ignore[arg-type]
            if follower is not None:
                g = follower(p)
                self._desired, self._distance = g.direction, g.distance
                self._finished = g.finished
        elif (
            follower is not None and verdict.status != "stale" and self._dead_reckoning(follower, t)
        ):
            motion = self._desired  # the predicted motion: no error
        status, reason = verdict.status, verdict.reason
        n = self.config.samples_per_period
        cfg = self.config
        command: tuple[Any, ...] | None = ()
        if self._mode != "path":
            command, note = self._schedule_command(t - self._t0)
            if note:
                reason = f"{reason}; {note}" if reason else note
        if status == "stale" or command is None:
            currents = np.zeros((n, self.n_coils))
            axis, freq = _NAN3, math.nan
        else:
            if command:  # the acquisition's field command
                axis, freq, magnitude = command
            else:
                axis, freq = self.controller.command(t, self._desired, motion)
                magnitude = cfg.field_magnitude
            axis = np.asarray(axis, dtype=float)
            B = self._gen.samples(self.chirality * axis, freq, magnitude, n, 1.0 / cfg.field_rate)
            where = self._p if self._predicted is None else self._predicted[0]
            if self._trip_allocator is None:
                currents = self.allocator(where, B)
            else:
                currents, reason = self._allocate_tripped(where, B, reason)
        self._status.append((status, reason))
        peak = float(np.abs(currents).max())
        mot = _NAN3 if motion is None else np.asarray(motion, dtype=float)
        frame = 1.0 if accepted is not None else 0.0
        self._rows.append(
            [t, frame, *self._p.tolist(), *self._desired.tolist(), *axis.tolist(), float(freq),
             *mot.tolist(), self._distance, peak]
        )  # fmt: skip
        self._currents.append(currents[0].copy())
        return StepOutput3D(
            currents, self._desired, axis, float(freq), mot, self._distance, self._finished,
            peak, status, reason,
        )  # fmt: skip

    def _schedule_command(self, ts: float) -> tuple[tuple[Any, ...] | None, str]:
        """A schedule's command at ``ts`` s on its clock: ``()`` (the controller on the held
        desired direction), ``(axis, frequency, field)`` (an acquisition's), or None (zero
        currents: the schedule ended, or no position yet to home from); and a note."""
        if self._mode == "directions":
            sch = self._directions
            assert sch is not None
            if ts >= sch.duration - 1e-9:
                self._finished = True
                return None, "the direction schedule ended"
            self._desired = sch(ts)
            return (), ""
        acq = self._acquisition
        assert acq is not None
        phase = acq.phase(ts)
        if phase is None:
            self._phase.append((-1, 0))
            self._finished = True
            return None, "the acquisition schedule ended"
        k, homing = phase
        self._phase.append((k, int(homing)))
        c = acq.columns
        if not homing:
            self._home_axis = None
            self._desired = np.array(c["axis"][k], dtype=float)
            return (self._desired, float(c["frequency_Hz"][k]), float(c["field_T"][k])), ""
        if self._t_fix is None:
            return None, "homing: no position yet"
        d = c["home"][k] - self._p  # plain position feedback: swim towards the home
        dist = float(np.linalg.norm(d))
        if self._home_axis is None or (dist >= HOME_TOLERANCE and dist > 0.0):
            self._home_axis = d / dist if dist > 0.0 else np.array(c["axis"][k], dtype=float)
        self._desired = self._home_axis
        return (self._home_axis, float(c["home_frequency_Hz"][k]), float(c["field_T"][k])), ""

    def _dead_reckoning(self, follower: PathFollower3D, t: float) -> bool:
        """As 2-D: after :data:`DEAD_RECKONING_AFTER_S` without a frame, run the guidance on
        the position predicted at ``speed`` along each tick's ``n*`` (it never finishes)."""
        t_fix = self._t_fix
        if t_fix is None or t - t_fix <= DEAD_RECKONING_AFTER_S:
            return False
        v = self.config.speed
        if self._predicted is None:
            q = self._p + v * (t - t_fix) * self._desired
        else:
            q0, tp = self._predicted
            q = q0 + v * (t - tp) * self._desired
        self._predicted = (q, t)
        g = follower(q)
        self._desired, self._distance = g.direction, g.distance
        return True

    def _allocate_tripped(
        self, p: NDArray[np.float64], B: NDArray[np.float64], reason: str
    ) -> tuple[NDArray[np.float64], str]:
        """The period's currents on the healthy coils, and the reason saying so (as 2-D)."""
        alloc = self._trip_allocator
        assert alloc is not None
        currents = np.array(alloc(p, B))
        currents[:, list(self._tripped)] = 0.0
        made = currents @ alloc.system.field_matrix(p).T
        if alloc.system.has_offset:
            made = made + alloc.system.offset_field(p)
        asked = np.einsum("ij,ij->i", B, B)
        scale = float(np.sqrt(np.min(np.einsum("ij,ij->i", made, made) / asked)))
        note = f"coils {list(self._tripped)} tripped"
        if scale < 1.0 - 1e-6:
            note += f"; field scaled to {100.0 * scale:.0f} % (coil trip)"
        return currents, f"{reason}; {note}" if reason else note


def _as_path(points: ArrayLike) -> Path3D:
    try:
        arr = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(
            f"follow_path: points_m must be (k, 3) numbers in m, got {points!r}"
        ) from None
    if arr.ndim == 2 and arr.shape[1] == 2:
        raise ConfigError(
            f"follow_path: points_m has shape {arr.shape}, 2-D points (x, y); a 3-D runtime "
            "needs (k, 3) points in m (or load a 2-D bundle with helixopt.runtime.Runtime)"
        )
    try:
        return Path3D(arr)
    except ConfigError as exc:
        raise ConfigError(f"follow_path: points_m: {exc}") from None
