"""The simulated physical system: a helical microrobot on a dish floor, driven by coil currents.

The plant is the stand-in for the paper's bench (§V). It receives what the lab really sends, the
eight coil currents, and computes the field that is *actually* present at the robot with its own
hidden "true" coils (``coils.perturbed(...)``: per-coil gain, axis and position errors, so
``G_true(p) ≠ G_model(p)``) plus Gaussian field noise (Fig. 2). From those field samples it infers
the field's effective rotation axis, rate and magnitude the way the robot "feels" them (a
≈ 10 ms filter on the consecutive-sample rotation ``B_{k-1} × B_k``), and moves the robot.

Averaged mode (default) — planar kinematics, eq. (7)
----------------------------------------------------
Stepped at ``dt`` ≈ 1 ms::

    ẋ = F(f, |B|) cos φ cos θ_R + v_roll,x + D_x + Brownian
    ẏ = F(f, |B|) cos φ sin θ_R + v_roll,y + D_y + Brownian
    θ̇_R = wrap(θ_field − θ_R) / τ_lag + D_r + spin-top jitter

``F`` is the robot's step-out law (:meth:`hardware.robot.Robot.mean_speed`; the step-out rate
scales with the field magnitude actually present, so field lost to allocation limits can step
the robot out), ``φ`` the elevation of the true field axis, ``θ_field`` its in-plane angle (the
body axis is a line, so it turns the short way and the rotation sense picks the swim direction).

Disturbances (all in :class:`Disturbances`, each seedable and documented there): coil calibration
errors; field noise; robot-specific wall-rolling lateral drift ``v_roll = κ(θ) ω R`` to the right
of the field axis (a rotating body touching the floor rolls like a wheel with efficiency κ; the
floor texture makes κ depend on the axis direction); magnetisation misalignment (wobble of the
axis on a cone whose angle follows :meth:`Robot.wobble_angle`, plus spin-top heading jitter);
slowly varying Ornstein-Uhlenbeck drift ``D_x, D_y`` around a mean convective flow and ``D_r``;
the body axis lagging the field axis (``τ_lag`` from the tumbling drag and the magnetic torque,
times a floor-friction factor); Brownian translation and rotation from the mobility; moving,
sometimes sticky impurities (Fig. 10); the dish wall at ``r = 15 mm``.

Under ``"bench"``, commanding the field axis straight at a target direction (open loop) misses
by a smooth, robot-specific function of the command angle: wall rolling and floor anisotropy
rotate the motion away from the axis, the convective flow adds a world-fixed velocity that
matters more for the slower robot, and the true coils bend the axis by a degree or two.

Rotation-resolved mode (``mode="resolved"``)
--------------------------------------------
A 6-DOF overdamped rigid body: the body-frame resistance matrix of
:meth:`Robot.resistance_6x6` (propulsion matrix, eqs. 5-6), the magnetic torque ``m × B`` on a
moment tilted by the magnetisation misalignment, integrated with a midpoint rule on the rotation
group at ``dt / substeps``. It resolves every rotation (phase slip above step-out, wobble of a
tilted moment) and is used to check the averaged model: the mean speeds agree within 3 % from
1 Hz to twice step-out (tests). The body is free in orientation (only its height is held on
the floor), so at low frequency a tilted moment makes it tumble: the axis swings by much more
than the tilt. The averaged model instead applies the synchronous wobble cone of
:meth:`Robot.wobble_angle`, which the resolved mode reproduces near step-out (within 15 %) and
which is an underestimate of the free body's low-frequency wobble (the floor, not modelled in
6-DOF, suppresses tumbling). Impurities are not supported in this mode (a
:class:`~helixopt.core.exceptions.ConfigError` says so).

What a controller may read (measurable)
---------------------------------------
``Plant.state`` (pose, speed and the status flags, as a perfect tracker would see them),
``Plant.impurities`` (as seen by the camera), ``Plant.robot`` (nominal public geometry),
``Plant.events``, ``Plant.t``, ``Plant.dt``, ``Plant.mode``, ``Plant.coils`` (the lab's model).
Everything else (``_true_coils``, ``_params``, ``_dist`` ...) is hidden and must not be read by
controllers or learning code.
"""

from __future__ import annotations

import math
import zlib
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from helixopt.core.checks import finite, positive, positive_int, wrap_angle
from helixopt.core.exceptions import ConfigError
from helixopt.hardware.coils import EightCoilSystem
from helixopt.hardware.robot import Robot
from helixopt.hardware.system import CoilSystem
from helixopt.sim.disturbances import DISTURBANCE_PRESETS, Disturbances
from helixopt.sim.kernels import (
    _ALPHA,
    _E,
    _GNEAR,
    _HEAD,
    _HEADW,
    _IND,
    _MHEAD,
    _NC,
    _NC0,
    _NOISE0,
    _NPARAM,
    _NREPORT,
    _NSAMP,
    _NSTATE,
    _P_A,
    _P_ANISO,
    _P_APERP,
    _P_B,
    _P_BREF,
    _P_C,
    _P_CHI,
    _P_CPERP,
    _P_DIMP,
    _P_DPAR,
    _P_DPERP,
    _P_DPR,
    _P_DROT,
    _P_DRS,
    _P_DRTAU,
    _P_DST,
    _P_FLOWX,
    _P_FLOWY,
    _P_GDIST,
    _P_GX,
    _P_GY,
    _P_HS,
    _P_KAPPA,
    _P_KW,
    _P_M,
    _P_NOISE,
    _P_NSUB,
    _P_OUS,
    _P_OUTAU,
    _P_PSTICK,
    _P_R,
    _P_REGION,
    _P_RMAX,
    _P_TAU0,
    _P_TAUF,
    _P_TAUV,
    _P_TEX,
    _P_TILT,
    _P_TSTICK,
    _P_WSO_PER_T,
    _P_X0,
    _P_Y0,
    _Q,
    _SENSE,
    _SO,
    _STEP,
    _STUCKI,
    _T,
    _W_IMP,
    _X,
    _Y,
    NEED_ROWS,
    NOISE_EVERY,
    NOT_FINITE,
    _Pool,
    _resolved_kernel,
    averaged_step,
)
from helixopt.sim.states import PlantEvent, PlantState, PlantTrace

__all__ = [
    "Disturbances",
    "DISTURBANCE_PRESETS",
    "Plant",
    "PlantState",
    "PlantTrace",
    "PlantEvent",
    "MODES",
]

MODES = ("averaged", "resolved")

#: Time constant with which the robot "feels" the field's rotation axis, rate and magnitude, s.
FIELD_FILTER_TIME = 10e-3
#: Time constant of the reported speed / motion heading (a short velocity average), s.
VELOCITY_FILTER_TIME = 20e-3
#: The true field matrix is re-evaluated when the robot moved this far, m.
FIELD_REFRESH_DISTANCE = 50e-6
#: Longest block handed to the integrator between field-matrix refreshes, s.
_CHUNK_TIME = 0.5
#: Longest integration step accepted, s (the field filter and the 20 ms velocity average need
#: several steps per time constant).
MAX_DT = 0.05


# ====================================================================== plant
#: Random streams that belong to one run (re-drawn per ``trial``), not to the bench.
_RUN_STREAMS = frozenset({"noise", "kinematics", "impurities", "contacts", "impurity-walk"})


def _as_robot(robot: Robot | str) -> Robot:
    if isinstance(robot, Robot):
        return robot
    if isinstance(robot, str):
        return Robot.preset(robot)
    raise ConfigError(f"robot must be a Robot or a preset name ('TS', 'HS'), got {robot!r}")


def _as_disturbances(d: Disturbances | str) -> Disturbances:
    if isinstance(d, Disturbances):
        return d
    if isinstance(d, str):
        return Disturbances.preset(d)
    raise ConfigError(
        f"disturbances must be a Disturbances or a preset name, got {type(d).__name__}"
    )


_NO_NOISE = np.zeros((0, 3))
_hypot = math.hypot
_F64 = np.dtype(np.float64)
_new_state = object.__new__
_set_dict = object.__setattr__
_EVENT_BITS = ((1, "stepped_out", "resynchronised"), (4, "stuck", "released"))


class Plant:
    """The simulated bench: one robot on the dish floor inside the eight-coil system.

    Parameters
    ----------
    robot : Robot or str, optional
        The robot or a preset name (``"TS"``, ``"HS"``).
    disturbances : Disturbances or str, optional
        ``"bench"`` (default), ``"ideal"``, ``"harsh"`` or a :class:`Disturbances`.
    seed : int, optional
        Seed of every hidden draw and noise stream (same seed → same run).
    coils : CoilSystem, optional
        The lab's model of the coils (default ``EightCoilSystem()``); the plant's hidden true
        coils are ``coils.perturbed(...)`` with the disturbance sigmas.
    start : tuple of float, optional
        Initial ``(x, y, heading)`` in m, m, rad; must lie inside the dish.
    dt : float, optional
        Integration step, s (default 1 ms).
    mode : {"averaged", "resolved"}, optional
        Planar averaged kinematics (eq. 7) or the rotation-resolved 6-DOF model.
    substeps : int, optional
        Resolved mode: sub-steps per field sample (default 20).
    trial : int, optional
        Repetition number of an experiment on the same bench: the bench (true coils, floor
        texture, flow, the robot's rolling efficiency) is drawn from ``seed`` alone, while the
        run-level noise streams (field noise, drifts, Brownian motion, impurities) also depend
        on ``trial``. ``trial=0`` (default) is the bench's first run. A second experiment with
        the same input and another ``trial`` is what VRFT's instrumental variables need.

    Notes
    -----
    Measurable attributes: :attr:`state`, :attr:`impurities`, :attr:`robot`, :attr:`events`,
    :attr:`t`, :attr:`dt`, :attr:`mode`, :attr:`coils`. Everything with a leading underscore is
    hidden physics and must not be read by controllers.
    """

    MEASURABLE = ("state", "impurities", "robot", "events", "t", "dt", "mode", "coils", "trial")

    def __init__(
        self,
        robot: Robot | str = "TS",
        disturbances: Disturbances | str = "bench",
        *,
        seed: int = 0,
        coils: CoilSystem | None = None,
        start: tuple[float, float, float] = (0.0, 0.0, 0.0),
        dt: float = 1e-3,
        mode: str = "averaged",
        substeps: int = 20,
        trial: int = 0,
    ) -> None:
        self._trial = positive_int(trial, "trial", minimum=0)
        self._robot = _as_robot(robot)
        self._dist = _as_disturbances(disturbances)
        self._field_noise = self._dist.field_noise
        if coils is None:
            coils = EightCoilSystem()
        if not isinstance(coils, CoilSystem):
            raise ConfigError(f"coils must be a CoilSystem, got {type(coils).__name__}")
        self._coils = coils
        self._n_coils = int(coils.n_coils)
        self._dt = positive(dt, "dt")
        if self._dt > MAX_DT:
            raise ConfigError(f"dt must be a time step in s in (0, {MAX_DT:g}], got {dt!r}")
        if mode not in MODES:
            raise ConfigError(f"mode must be one of {MODES}, got {mode!r}")
        self._mode = mode
        self._averaged = mode == "averaged"
        self._substeps = positive_int(substeps, "substeps")
        if mode == "resolved" and self._dist.impurity_count > 0:
            raise ConfigError(
                "the resolved mode does not model impurities; use mode='averaged' or "
                "Disturbances.replace(impurity_count=0)"
            )
        self._seed = positive_int(seed, "seed", minimum=0)
        self._start = self._check_start(start)
        self._build_hidden()
        self._reset_state()

    # ------------------------------------------------------------------ public, measurable
    @property
    def robot(self) -> Robot:
        """The robot's nominal public geometry and calibration."""
        return self._robot

    @property
    def trial(self) -> int:
        """int: Repetition number of the run on this bench (see ``trial`` in the class doc)."""
        return self._trial

    @property
    def coils(self) -> CoilSystem:
        """The lab's model of the coils (not the plant's true coils)."""
        return self._coils

    @property
    def dt(self) -> float:
        """Integration step, s."""
        return self._dt

    @property
    def mode(self) -> str:
        """``"averaged"`` or ``"resolved"``."""
        return self._mode

    @property
    def t(self) -> float:
        """Current time, s."""
        return float(self._S[_T])

    @property
    def disturbance_name(self) -> str:
        """Name of the disturbance preset (the label only, not its hidden values)."""
        return self._dist.name

    @property
    def state(self) -> PlantState:
        """The current :class:`PlantState`."""
        # the kernels wrap the heading and compute the motion heading; math.hypot stays here
        # (numba's hypot is the C library's, which differs from CPython's in the last bit)
        t, x, y, head, mh, phase, vx, vy, so, ind, stuck_i = self._report.tolist()
        st = _new_state(PlantState)
        # a frozen dataclass built without its __init__ (a fraction of the cost, same fields)
        _set_dict(
            st,
            "__dict__",
            {
                "t": t,
                "x": x,
                "y": y,
                "heading": head,
                "motion_heading": mh,
                "phase": phase,
                "speed": _hypot(vx, vy),
                "stepped_out": so > 0.5,
                "in_dish": ind > 0.5,
                "stuck": stuck_i >= 0,
            },
        )
        return st

    @property
    def impurities(self) -> NDArray[np.float64]:
        """Impurities as the camera sees them: (m, 3) array of x, y, radius in m."""
        return self._imp[:, :3].copy()

    @property
    def events(self) -> tuple[PlantEvent, ...]:
        """Status changes so far (step-out, wall contact, trapping), oldest first."""
        return tuple(self._events)

    # ------------------------------------------------------------------ set-up
    def _check_start(self, start: Any) -> tuple[float, float, float]:
        try:
            x, y, th = (finite(v, "start") for v in start)
        except ConfigError:
            raise
        except (TypeError, ValueError):
            raise ConfigError(
                f"start must be (x, y, heading) in m, m, rad, got {start!r}"
            ) from None
        rmax = self._dist.dish_radius - self._robot.radius
        if math.hypot(x, y) >= rmax:
            raise ConfigError(
                f"start ({x * 1e3:.3f}, {y * 1e3:.3f}) mm lies outside the dish: |p| must be < "
                f"{rmax * 1e3:.3f} mm (dish radius minus the robot radius); positions are in m"
            )
        return x, y, th

    def _stream(self, tag: str) -> np.random.Generator:
        if self._trial and tag in _RUN_STREAMS:
            return np.random.default_rng([self._seed, self._trial, zlib.crc32(tag.encode())])
        return np.random.default_rng([self._seed, zlib.crc32(tag.encode())])

    def _build_hidden(self) -> None:
        d, rb = self._dist, self._robot
        dish = self._stream("dish")
        coil_seed = int(dish.integers(0, 2**31 - 1))
        self._true_coils = self._coils.perturbed(
            coil_seed,
            gain_sigma=d.coil_gain_sigma,
            axis_sigma=d.coil_axis_sigma,
            position_sigma=d.coil_position_sigma,
        )
        self._has_offset = bool(self._true_coils.has_offset)
        tex = float(dish.uniform(-math.pi, math.pi))
        flow_dir = float(dish.uniform(-math.pi, math.pi))
        if d.floor_texture_angle is not None:
            tex = float(d.floor_texture_angle)
        if d.flow_angle is not None:
            flow_dir = float(d.flow_angle)
        own = self._stream("robot:" + rb.name)
        kappa = d.rolling_for(rb.name) * max(0.0, 1.0 + d.rolling_spread * own.standard_normal())
        tilt = d.magnetisation_tilt
        a_perp, c_perp = rb.transverse_drag()
        c_eff = rb.effective_rotational_drag
        if d.brownian:
            dpar, dperp, drot = rb.diffusion(d.temperature)
        else:
            dpar = dperp = drot = 0.0
        P = np.zeros(_NPARAM)
        P[_P_NOISE] = self._field_noise
        P[_P_GDIST] = FIELD_REFRESH_DISTANCE
        P[_P_TAUF] = FIELD_FILTER_TIME
        P[_P_DPR] = rb.distance_per_radian
        P[_P_WSO_PER_T] = rb.magnetic_moment * math.cos(tilt) / c_eff
        P[_P_CHI] = rb.chirality
        P[_P_R] = rb.radius
        P[_P_KAPPA] = kappa
        P[_P_ANISO] = d.floor_anisotropy * d.coupling_for(rb.name)
        P[_P_TEX] = tex
        P[_P_TAU0] = d.axis_lag_factor * c_perp / (0.5 * rb.magnetic_moment * rb.reference_field)
        P[_P_BREF] = rb.reference_field
        P[_P_TILT] = abs(tilt)
        P[_P_KW] = (c_perp - c_eff) / rb.magnetic_moment
        P[_P_DST] = d.spintop_diffusion
        P[_P_FLOWX] = d.flow_speed * math.cos(flow_dir)
        P[_P_FLOWY] = d.flow_speed * math.sin(flow_dir)
        P[_P_OUS] = d.drift_sigma
        P[_P_OUTAU] = d.drift_tau
        P[_P_DRS] = d.heading_drift_sigma
        P[_P_DRTAU] = d.heading_drift_tau
        P[_P_DPAR], P[_P_DPERP], P[_P_DROT] = dpar, dperp, drot
        P[_P_RMAX] = d.dish_radius - rb.radius
        P[_P_PSTICK] = d.stick_probability
        P[_P_TSTICK] = d.stick_time
        P[_P_DIMP] = d.impurity_diffusion
        P[_P_REGION] = d.impurity_region
        P[_P_TAUV] = VELOCITY_FILTER_TIME
        rm = rb.resistance_matrix()
        P[_P_A], P[_P_B], P[_P_C] = rm[0, 0], rm[0, 1], rm[1, 1]
        P[_P_APERP], P[_P_CPERP] = a_perp, c_perp
        P[_P_M] = rb.magnetic_moment
        self._params = P
        self._cperp_resolved = c_perp * max(1.0, d.axis_lag_factor)

    def _reset_state(self) -> None:
        x, y, th = self._start
        m = self._dist.impurity_count
        # S, P and the impurities are views of one buffer (the averaged kernel's argument W)
        W = self._W = np.zeros(_W_IMP + 6 * m)
        W[_NSTATE:_W_IMP] = self._params
        self._params = W[_NSTATE:_W_IMP]
        S = W[:_NSTATE]
        S[_X], S[_Y], S[_ALPHA], S[_HEAD] = x, y, th, th
        S[_HEADW], S[_MHEAD] = wrap_angle(th), math.atan2(0.0, 0.0)  # what the kernels report
        S[_E], S[_E + 1] = math.cos(th), math.sin(th)
        S[_STUCKI] = -1.0
        S[_IND] = 1.0
        S[_SENSE] = 1.0
        # resolved: body x along the heading (for χ = +1), body y up (the moment), z = x × y
        e1 = np.array([math.cos(th), math.sin(th), 0.0]) * self._robot.chirality
        e2 = np.array([0.0, 0.0, 1.0])
        e3 = np.cross(e1, e2)
        S[_Q : _Q + 9] = np.column_stack([e1, e2, e3]).ravel()
        self._S = S
        self._report = S[:_NREPORT]  # a view: what ``state`` reports (see kernels._NREPORT)
        self._P_start = (x, y)
        self._params[_P_X0], self._params[_P_Y0] = x, y
        # random streams indexed by global sample / noise-block number, so the draws do not
        # depend on how the currents are split into calls
        self._noise = _Pool((self._stream("noise"), (3,), False))
        self._rows = _Pool(
            (self._stream("kinematics"), (7,), False),
            (self._stream("contacts"), (2 if m else 0,), True),  # unused without impurities
            (self._stream("impurity-walk"), (m, 2), False),
        )
        # what the averaged kernel reads (whole buffers, offsets in S); refilled by _draw_rows
        self._noise_rows = _NO_NOISE
        self._R = self._rows.cover(0, 0)
        d = self._dist
        imp_rng = self._stream("impurities")
        imp = self._imp = W[_W_IMP:].reshape(m, 6)
        if m:
            imp[:, 0] = x + imp_rng.uniform(-d.impurity_region, d.impurity_region, m)
            imp[:, 1] = y + imp_rng.uniform(-d.impurity_region, d.impurity_region, m)
            imp[:, 2] = imp_rng.uniform(*d.impurity_radius, m)
            imp[:, 3] = imp_rng.uniform(size=m) < d.sticky_fraction
            # keep the start free
            dist = np.hypot(imp[:, 0] - x, imp[:, 1] - y)
            close = dist < imp[:, 2] + 3 * self._robot.radius
            imp[close, 0] += np.sign(imp[close, 0] - x + 1e-12) * 4 * self._robot.radius
        self._G_pos: tuple[float, float] | None = None
        self._GT = np.zeros((self._coils.n_coils, 3))  # the true field matrix, transposed
        self._B_off = np.zeros(3)
        self._events: list[PlantEvent] = []
        self._flags = self._current_flags()
        self._dtf = math.nan  # the sample period of the last call (set by _set_period)
        self._bufs: dict[int, np.ndarray] = {}

    def reset(
        self,
        start: tuple[float, float, float] | None = None,
        seed: int | None = None,
        *,
        trial: int | None = None,
    ) -> PlantState:
        """Restart the plant at ``start`` (default the original start), optionally re-seeded.

        ``seed`` draws a new bench; ``trial`` keeps the bench and draws new run-level noise.

        Returns
        -------
        PlantState
        """
        if trial is not None:
            self._trial = positive_int(trial, "trial", minimum=0)
        if seed is not None:
            self._seed = positive_int(seed, "seed", minimum=0)
            self._build_hidden()
        if start is not None:
            self._start = self._check_start(start)
        self._reset_state()
        return self.state

    # ------------------------------------------------------------------ stepping
    def _current_flags(self) -> int:
        S = self._S
        return int(S[_SO] > 0.5) | (int(S[_IND] > 0.5) << 1) | (int(S[_STUCKI] >= 0) << 2)

    def _noiseless_field(self, block: np.ndarray) -> NDArray[np.float64]:
        """The true coils' field at the robot for each row of currents, (k, 3) in T.

        The true field matrix is re-evaluated when the robot moved more than
        :data:`FIELD_REFRESH_DISTANCE` since the last evaluation.
        """
        if not self._S.item(_GNEAR):
            self._refresh_field()
        B = block.dot(self._GT)  # the same BLAS product as block @ G.T, without the ufunc
        if self._has_offset:
            B += self._B_off
        return B

    def _refresh_field(self) -> None:
        """Re-evaluate the true field matrix (and the background field) at the robot if it moved
        more than :data:`FIELD_REFRESH_DISTANCE` since the last evaluation.

        Called when the kernels' ``S[_GNEAR]`` (a test with a margin) is not 1, so it decides.
        """
        S, pos = self._S, self._G_pos
        x, y = S.item(_X), S.item(_Y)
        if pos is not None and math.hypot(x - pos[0], y - pos[1]) <= FIELD_REFRESH_DISTANCE:
            return
        self._GT = self._true_coils.field_matrix((x, y, 0.0)).T
        if self._has_offset:  # background field, present at zero current
            self._B_off = self._true_coils.offset_field((x, y, 0.0))
        self._G_pos = (x, y)
        self._params[_P_GX], self._params[_P_GY] = x, y
        S[_GNEAR] = 1.0  # the robot is where the matrix was evaluated

    def _check_currents(self, currents: ArrayLike, dt_field: float) -> tuple[np.ndarray, float]:
        """Shape, type and sample period; finiteness is checked by the kernels' callers.

        :meth:`apply_currents` has a shortcut for what the loop sends every control period.
        """
        n = self._n_coils
        arr = np.asarray(currents)
        if arr.dtype.kind not in "fiu":
            raise ConfigError(
                f"currents must be numbers in A of shape (k, {n}), got dtype {arr.dtype}"
            )
        cur = arr.astype(float, copy=False)
        if cur.ndim == 1 and cur.shape == (n,):
            cur = cur[None, :]
        if cur.ndim != 2 or cur.shape[1] != n or cur.shape[0] < 1:
            raise ConfigError(f"currents must have shape (k, {n}) in A with k ≥ 1, got {cur.shape}")
        return cur, positive(dt_field, "dt_field")

    @staticmethod
    def _refuse_currents(cur: np.ndarray) -> None:
        """Raise the ConfigError for currents whose field is not finite."""
        ok = np.isfinite(cur).all(axis=1)
        if not ok.all():
            bad = int(np.flatnonzero(~ok)[0])
            raise ConfigError(
                f"currents contain NaN or Inf (first at sample {bad}); give finite currents in A"
            )
        raise ConfigError(
            "currents are so large that the field overflows (not finite); give currents in A"
        )

    def _set_period(self, dt_field: float) -> None:
        """Sub-steps per field sample and the block length for the sample period ``dt_field``."""
        n = max(1, math.ceil(dt_field / self._dt - 1e-9))
        self._nsub = n if self._mode == "averaged" else self._substeps * n
        self._params[_P_NSUB] = self._nsub
        self._chunk = max(1, int(_CHUNK_TIME / dt_field))
        self._params[_P_HS] = dt_field
        self._dtf = dt_field

    def _buffers(self, nsteps: int) -> np.ndarray:
        """New output rows (flags in column 7) for ``nsteps`` steps, kept in ``_bufs`` for reuse."""
        if len(self._bufs) > 8:
            self._bufs.clear()
        buf = self._bufs[nsteps] = np.empty((nsteps, 8))
        return buf

    def _run(self, cur: np.ndarray, dt_field: float, sample_every: int | None) -> np.ndarray | None:
        if dt_field != self._dtf:
            self._set_period(dt_field)
        chunk = self._chunk
        if cur.shape[0] > chunk and not np.isfinite(cur).all():
            self._refuse_currents(cur)  # several blocks: refuse before integrating any
        pieces: list[np.ndarray] = []
        for start in range(0, cur.shape[0], chunk):
            base = int(self._S[_STEP])
            out = self._block(cur[start : start + chunk])
            if sample_every is not None:
                nsteps = out.shape[0]
                idx = np.flatnonzero((base + np.arange(1, nsteps + 1)) % sample_every == 0)
                pieces.append(out[idx])
        return None if sample_every is None else np.concatenate(pieces)

    def _block(self, block: np.ndarray) -> np.ndarray:
        """Integrate one block of currents (at most ``_CHUNK_TIME`` s) with the kernel.

        The output rows it returns (flags in column 7) are reused by the next call of the same
        size.
        """
        if not self._averaged:
            return self._resolved_block(block)
        B = self._noiseless_field(block)
        nsteps = block.shape[0] * self._nsub
        out = self._bufs.get(nsteps)
        if out is None:
            out = self._buffers(nsteps)
        change = averaged_step(B, self._noise_rows, self._W, self._R, out)
        if change != -1:
            while change == NEED_ROWS:  # the pre-drawn random numbers ran out: draw more
                self._draw_rows(block.shape[0], nsteps)
                change = averaged_step(B, self._noise_rows, self._W, self._R, out)
            if change == NOT_FINITE:
                self._refuse_currents(block)
            if change >= 0:
                self._log_events(out)
        return out

    def _draw_rows(self, k: int, nsteps: int) -> None:
        """Make the averaged kernel's random-number arrays hold the next ``k`` samples' rows."""
        S = self._S
        if self._field_noise > 0.0:
            self._noise_rows = self._noise.cover(int(S[_NSAMP]), k)
            S[_NOISE0] = self._noise.base
        nc = int(S[_NC])
        first = nc // NOISE_EVERY
        rows = (nc + nsteps - 1) // NOISE_EVERY - first + 1
        self._R = self._rows.cover(first, rows)
        S[_NC0] = self._rows.base

    def _resolved_block(self, block: np.ndarray) -> np.ndarray:
        """:meth:`_block` of the rotation-resolved mode (one output row per field sample)."""
        S, k = self._S, block.shape[0]
        n = int(S[_NSAMP])
        B = self._noiseless_field(block)
        if self._field_noise > 0.0:
            noise = self._noise.cover(n, k)
            B += self._field_noise * noise[n - self._noise.base : n - self._noise.base + k]
        if not np.isfinite(B).all():
            self._refuse_currents(block)
        R = self._rows.cover(n, k)
        r0 = n - self._rows.base
        out = self._bufs.get(k)
        if out is None:
            out = self._buffers(k)
        _resolved_kernel(B, self._nsub, S, self._params, R[r0 : r0 + k], out, self._cperp_resolved)
        S[_STEP] += k
        S[_NSAMP] += k
        self._log_events(out)
        return out

    def _log_events(self, out: np.ndarray) -> None:
        prev = self._flags
        flags = out[:, 7]
        last = int(flags[-1])
        if last == prev and not (flags != prev).any():
            return
        f = np.concatenate([[prev], flags.astype(np.int16)])
        change = np.flatnonzero(np.diff(f) != 0)
        for i in change:
            before, after = int(f[i]), int(f[i + 1])
            t, x, y = float(out[i, 0]), float(out[i, 1]), float(out[i, 2])
            for bit, on, off in _EVENT_BITS:
                if (after & bit) and not (before & bit):
                    self._events.append(PlantEvent(t, on, x, y))
                elif (before & bit) and not (after & bit):
                    self._events.append(PlantEvent(t, off, x, y))
            if (before & 2) and not (after & 2):
                self._events.append(PlantEvent(t, "wall_contact", x, y))
            elif (after & 2) and not (before & 2):
                self._events.append(PlantEvent(t, "back_in_dish", x, y))
        self._flags = last

    def apply_currents(self, currents: ArrayLike, dt_field: float = 1e-3) -> PlantState:
        """Drive the coils with ``currents`` sampled every ``dt_field`` s and integrate.

        Parameters
        ----------
        currents : array_like (k, 8)
            Coil currents, A, zero-order held for ``dt_field`` each.
        dt_field : float, optional
            Sample period of the currents, s (default 1 ms).

        Returns
        -------
        PlantState
            The state after ``k · dt_field`` s.

        Raises
        ------
        ConfigError
            Wrong shape, NaN/Inf currents, non-positive ``dt_field``.
        """
        if (
            type(currents) is np.ndarray
            and currents.dtype is _F64
            and type(dt_field) is float
            and dt_field == self._dtf
            and currents.ndim == 2
            and 1 <= len(currents) <= self._chunk
            and currents.shape[1] == self._n_coils
        ):  # the loop's call: one block of float64 currents at the previous period, which
            # _check_currents would pass unchanged (the kernel checks finiteness)
            self._block(currents)
        else:
            cur, dtf = self._check_currents(currents, dt_field)
            self._run(cur, dtf, None)
        return self.state

    def simulate(
        self, currents: ArrayLike, dt_field: float = 1e-3, *, sample_every: int = 1
    ) -> PlantTrace:
        """Like :meth:`apply_currents` but return the trajectory.

        Parameters
        ----------
        currents : array_like (k, 8)
            Coil currents, A.
        dt_field : float, optional
            Their sample period, s.
        sample_every : int, optional
            Keep one state every this many plant steps (e.g. 10 at dt = 1 ms gives 0.01 s).

        Returns
        -------
        PlantTrace
        """
        sample_every = positive_int(sample_every, "sample_every")
        cur, dtf = self._check_currents(currents, dt_field)
        out = self._run(cur, dtf, sample_every)
        assert out is not None
        flags = out[:, 7].astype(np.int8)
        return PlantTrace(
            t=out[:, 0].copy(),
            x=out[:, 1].copy(),
            y=out[:, 2].copy(),
            heading=wrap_angle(out[:, 3]),
            motion_heading=np.arctan2(out[:, 6], out[:, 4]),
            phase=out[:, 5].copy(),
            speed=np.hypot(out[:, 4], out[:, 6]),
            stepped_out=(flags & 1).astype(bool),
            in_dish=(flags & 2).astype(bool),
            stuck=(flags & 4).astype(bool),
        )

    def __repr__(self) -> str:
        s = self.state
        return (
            f"Plant(robot={self._robot.name!r}, disturbances={self._dist.name!r}, "
            f"mode={self._mode!r}, t={s.t:.3f} s, x={s.x * 1e6:.1f} µm, y={s.y * 1e6:.1f} µm)"
        )
