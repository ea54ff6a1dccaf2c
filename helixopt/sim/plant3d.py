"""The 3-D bench: a helical microrobot swimming in the bulk of the fluid, sinking under gravity.

The robot receives what a lab sends, the coil currents, and feels the field that its hidden true
coils (``coils.perturbed(...)``) make at its position, plus field noise. As in the planar
:class:`~helixopt.sim.plant.Plant` it infers the field's rotation axis, rate and magnitude with
a ≈ 10 ms filter on consecutive samples (``B_{k-1} × B_k``).

Averaged mode (default)
-----------------------
The body axis ``ê`` (a line) follows the field's rotation axis ``n̂`` with the lag
``τ = λ_lag c⊥ / (½ m |B|)`` (the 2-D plant's law without the floor factor). Along ``ê`` the
axial propulsion matrix ``[F; T] = [[a, b], [b, c]] [V; ω]`` (:meth:`Robot.resistance_matrix`)
with the axial force ``F∥ = F·ê`` gives the exact phase-averaged rotation rate (Adler equation
with the offset ``β = b F∥ / (ac − b²)``)::

    ω̄ = Ω                                  if |Ω + β| ≤ ω_so
    ω̄ = Ω − sgn(Ω + β) √((Ω + β)² − ω_so²)   above step-out,    ω_so = m |B| cos ψ / (c − b²/a)

and the velocity ``v = (F∥ − b ω̄)/a ê_w + (F − F∥ ê)/a⊥`` (``ê_w`` the axis on its wobble cone
of :meth:`Robot.wobble_angle`, ψ the magnetisation tilt). Below step-out the robot advances
``pitch × f`` per the calibration (``|b|/a`` per radian), above it follows the step-out law.
``F`` is the weight minus the buoyancy ``(ρ_robot − ρ_fluid) g V ẑ`` (``V`` the filament's
volume, :func:`helix_volume`) plus the gradient force ``(m·∇)B`` on the moment, which lags the
field by the synchronous angle ``δ = asin(ω̄/ω_so)`` in the rotation plane. Added: a slowly
varying 3-D Ornstein-Uhlenbeck drift around a mean convective flow, Brownian translation and
rotation of the axis from the mobility, a floor (no penetration; rolling ``κ ω̄ R`` to the right
of the axis while in contact, as in 2-D) and a fluid ceiling (the free surface).

Rotation-resolved mode (``mode="resolved"``)
--------------------------------------------
A 6-DOF overdamped rigid body: the body-frame resistance of :meth:`Robot.resistance_6x6`, the
magnetic torque ``m × B`` on a moment tilted by ψ, gravity and the gradient force, integrated
with a midpoint rule on the rotation group at ``dt_field / substeps``. It checks the averaged
model: the sinking speed and the step-out frequency agree within 3 % (tests). It models the
magnetics, the hydrodynamics, gravity, the gradient force, field noise and the floor and
ceiling; the drift, Brownian motion and rolling are refused (use ``Disturbances3D.ideal()``).

Parameters and their sources
----------------------------
The default robot is the paper's TS screw (geometry of :data:`~helixopt.hardware.robot.TS`,
calibrated to the paper's 30 Hz / 272 µm/s at 10 mT) swimming in water, made of a two-photon
photoresist (IP-Dip class, ρ ≈ 1190 kg/m³, manufacturer data, approximate) with a 20 nm nickel
coat (ρ = 8908 kg/m³, CRC Handbook) on its 5 µm filament: effective density
:data:`TS_DENSITY` ≈ 1253 kg/m³. Water at 25 °C: ρ = 997.05 kg/m³, μ = 0.890 mPa·s (CRC
Handbook). The 258 µm filament holds 2.0e-14 m³; weight minus buoyancy ≈ 5.1e-11 N; the
transverse drag a⊥ ≈ 0.98 µN·s/m gives a sinking speed ≈ 52 µm/s across the axis.

What a controller may read: :attr:`state`, :attr:`robot`, :attr:`coils`, :attr:`t`,
:attr:`fluid`, :attr:`floor`, :attr:`ceiling`. The oracle baseline alone reads
:meth:`oracle_parameters` (the bench's true density excess and drags, which no lab has).
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from helixopt.core.checks import finite, positive, positive_int
from helixopt.core.exceptions import ConfigError
from helixopt.hardware.coils import EightCoilSystem
from helixopt.hardware.robot import Robot
from helixopt.hardware.system import CoilSystem
from helixopt.runtime.field3d import ALLOCATION_REFRESH, FieldAllocator3D, RotatingField3D
from helixopt.sim.kernels3d import (
    _A,
    _AP,
    _B,
    _C,
    _CE,
    _CEFF,
    _CP,
    _DPAR,
    _DPERP,
    _DROT,
    _E,
    _FG,
    _FL,
    _FLOW,
    _H,
    _KAP,
    _KW,
    _LAG,
    _M,
    _NP,
    _NS,
    _NSUB,
    _OUS,
    _OUT,
    _P,
    _PH,
    _Q,
    _RC,
    _SO,
    _T,
    _TAUF,
    _TAUV,
    _TILT,
    _VF,
    _ZC,
    _ZF,
    STALE_FIELD,
    STALE_MAP,
    drive_kernel,
    kernels,
)

__all__ = [
    "Fluid",
    "WATER",
    "TS_DENSITY",
    "GRAVITY",
    "Disturbances3D",
    "Plant3D",
    "PlantState3D",
    "helix_volume",
    "robot_in",
]

#: Standard gravity, m/s².
GRAVITY = 9.80665
#: Effective density of the TS helix: IP-Dip class resist (1190 kg/m³) with a 20 nm Ni coat
#: (8908 kg/m³) on a 5 µm filament (coat fraction 2t/a = 0.8 %), kg/m³.
TS_DENSITY = 1190.0 * (1 - 0.008) + 8908.0 * 0.008
FIELD_FILTER_TIME = 10e-3
VELOCITY_FILTER_TIME = 20e-3
#: The true field and gradient matrices are re-evaluated when the robot moved this far, m.
FIELD_REFRESH_DISTANCE = 100e-6
MODES = ("averaged", "resolved")


@dataclass(frozen=True)
class Fluid:
    """A Newtonian fluid: density (kg/m³) and dynamic viscosity (Pa·s).

    Raises
    ------
    ConfigError
        A non-positive density or viscosity (the message names it).
    """

    density: float = 997.05
    viscosity: float = 0.890e-3
    name: str = "water, 25 °C"

    def __post_init__(self) -> None:
        for key in ("density", "viscosity"):
            value = getattr(self, key)
            ok = isinstance(value, int | float) and not isinstance(value, bool)
            if not ok or not math.isfinite(value) or value <= 0:
                unit = "kg/m³" if key == "density" else "Pa·s"
                raise ConfigError(
                    f"fluid {key} must be a finite number > 0 ({unit}), got {value!r}"
                )


#: Water at 25 °C (CRC Handbook).
WATER = Fluid()


def helix_volume(robot: Robot) -> float:
    """Volume of the robot's helical filament, ``π a² ℓ``, m³."""
    return math.pi * robot.filament_radius**2 * robot.filament_length


def robot_in(fluid: Fluid, name: str = "TS") -> Robot:
    """The TS or HS preset re-calibrated in ``fluid`` (same step-out and speed, same geometry).

    The paper's presets are calibrated in its 4.9 mPa·s fluid; the drags scale with the
    viscosity, so the magnetic moment that gives the same 30 Hz / 272 µm/s scales with it too.
    """
    base = Robot.preset(name)
    geometry = {
        f.name: getattr(base, f.name)
        for f in dataclasses.fields(Robot)
        if f.name not in ("magnetic_moment", "wall_drag_factor", "viscosity", "reference_field")
    }
    return Robot.calibrated(
        base.step_out_frequency,
        base.max_speed,
        reference_field=base.reference_field,
        viscosity=fluid.viscosity,
        **geometry,
    )


@dataclass(frozen=True)
class Disturbances3D:
    """What makes the 3-D bench differ from the ideal model (SI units, seedable).

    Attributes
    ----------
    coil_gain_sigma, coil_axis_sigma, coil_position_sigma : float
        Calibration errors of the true coils (relative, rad, m).
    field_noise : float
        Gaussian field noise per sample and axis, T.
    magnetisation_tilt : float
        Tilt ψ of the moment towards the axis, rad (wobble; lowers step-out by cos ψ).
    density_spread : float
        Bench-to-bench relative spread of the robot's density excess (coat thickness).
    flow_speed : float
        Mean convective flow, m/s, in a direction drawn per bench (mostly horizontal).
    drift_sigma, drift_tau : float
        3-D Ornstein-Uhlenbeck drift: standard deviation (m/s) and correlation time (s).
    axis_lag_factor : float
        Multiplier of the axis lag (1 in the bulk).
    rolling : float
        Rolling efficiency κ on the floor.
    brownian : bool
        Brownian translation and axis rotation.
    temperature : float
        K.
    floor, ceiling : float
        Heights of the dish floor and the free surface, m.
    """

    name: str = "bench"
    coil_gain_sigma: float = 0.05
    coil_axis_sigma: float = math.radians(3.0)
    coil_position_sigma: float = 0.5e-3
    field_noise: float = 0.1e-3
    magnetisation_tilt: float = math.radians(6.0)
    density_spread: float = 0.05
    flow_speed: float = 5e-6
    drift_sigma: float = 2e-6
    drift_tau: float = 5.0
    axis_lag_factor: float = 1.0
    rolling: float = 0.05
    brownian: bool = True
    temperature: float = 298.15
    floor: float = -1.5e-3
    ceiling: float = 1.5e-3

    def __post_init__(self) -> None:
        for key in ("temperature", "axis_lag_factor", "drift_tau"):
            positive(getattr(self, key), key)
        for key in (
            "coil_gain_sigma",
            "coil_axis_sigma",
            "coil_position_sigma",
            "field_noise",
            "density_spread",
            "flow_speed",
            "drift_sigma",
            "rolling",
        ):
            positive(getattr(self, key), key, allow_zero=True)
        finite(self.magnetisation_tilt, "magnetisation_tilt")
        if not finite(self.floor, "floor") < finite(self.ceiling, "ceiling"):
            raise ConfigError(
                f"floor ({self.floor!r} m) must lie below ceiling ({self.ceiling!r} m)"
            )

    @classmethod
    def ideal(cls, **changes: Any) -> Disturbances3D:
        """No calibration error, noise, drift, flow, Brownian motion or rolling (tilt 0)."""
        base: dict[str, Any] = dict(
            name="ideal",
            coil_gain_sigma=0.0,
            coil_axis_sigma=0.0,
            coil_position_sigma=0.0,
            field_noise=0.0,
            magnetisation_tilt=0.0,
            density_spread=0.0,
            flow_speed=0.0,
            drift_sigma=0.0,
            rolling=0.0,
            brownian=False,
        )
        base.update(changes)
        return cls(**base)


@dataclass(frozen=True)
class PlantState3D:
    """What a perfect tracker would see (all measurable).

    Attributes
    ----------
    t : float
        Time, s.
    position : numpy.ndarray (3,)
        Centre of the robot, m.
    axis : numpy.ndarray (3,)
        Unit body axis (a line; oriented along the current rotation axis).
    velocity : numpy.ndarray (3,)
        Recent velocity (≈ 20 ms average), m/s.
    stepped_out : bool
        The field rotates faster than the robot can follow.
    on_floor, at_ceiling : bool
        In contact with the floor / at the free surface.
    """

    t: float
    position: NDArray[np.float64]
    axis: NDArray[np.float64]
    velocity: NDArray[np.float64]
    stepped_out: bool
    on_floor: bool
    at_ceiling: bool


_PRESETS: dict[str, Callable[[], Disturbances3D]] = {
    "bench": Disturbances3D,
    "ideal": Disturbances3D.ideal,
}


def _as_disturbances(d: Disturbances3D | str) -> Disturbances3D:
    if isinstance(d, Disturbances3D):
        return d
    if isinstance(d, str) and d in _PRESETS:
        return _PRESETS[d]()
    raise ConfigError(
        f"disturbances must be a Disturbances3D or one of {sorted(_PRESETS)}, got {d!r}"
    )


def _unit(v: Any, name: str) -> NDArray[np.float64]:
    try:
        a = np.asarray(v, dtype=float).reshape(3)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a 3-vector, got {v!r}") from None
    n = float(np.linalg.norm(a))
    if not (np.all(np.isfinite(a)) and n > 0):
        raise ConfigError(f"{name} must be a finite non-zero 3-vector, got {v!r}")
    return a / n


class Plant3D:
    """The 3-D bench: one robot in the bulk of the fluid inside a coil system.

    Parameters
    ----------
    robot : Robot, optional
        Default :func:`robot_in` ``(fluid)``, the TS screw calibrated in the fluid. Its
        viscosity must be the fluid's.
    disturbances : Disturbances3D or {"bench", "ideal"}, optional
        The bench's imperfections (default ``"bench"``).
    seed : int, optional
        Seed of every hidden draw (true coils, density excess, flow, rolling).
    coils : CoilSystem, optional
        The lab's model of the coils (default ``EightCoilSystem()``); the hidden true coils are
        ``coils.perturbed(...)``.
    fluid : Fluid, optional
        Default :data:`WATER`.
    robot_density : float, optional
        Nominal density of the robot, kg/m³ (default :data:`TS_DENSITY`).
    start : array_like (3,), optional
        Initial position, m; inside the coil system's workspace and the fluid.
    axis : array_like (3,), optional
        Initial body axis.
    dt : float, optional
        Longest integration step, s (default 1 ms).
    mode : {"averaged", "resolved"}, optional
        The averaged model or the 6-DOF rotation-resolved check.
    substeps : int, optional
        Resolved mode: sub-steps per integration step (default 20).
    trial : int, optional
        Run number on the same bench (new run-level noise, same bench).

    Raises
    ------
    ConfigError
        A non-positive density, a robot calibrated in another fluid, a start outside the
        workspace or the fluid, the resolved mode with drift, Brownian motion or rolling.
    """

    MEASURABLE = ("state", "robot", "coils", "t", "fluid", "floor", "ceiling", "dt")

    def __init__(
        self,
        robot: Robot | None = None,
        disturbances: Disturbances3D | str = "bench",
        *,
        seed: int = 0,
        coils: CoilSystem | None = None,
        fluid: Fluid = WATER,
        robot_density: float = TS_DENSITY,
        start: ArrayLike = (0.0, 0.0, 0.0),
        axis: ArrayLike = (1.0, 0.0, 0.0),
        dt: float = 1e-3,
        mode: str = "averaged",
        substeps: int = 20,
        trial: int = 0,
    ) -> None:
        if not isinstance(fluid, Fluid):
            raise ConfigError(f"fluid must be a Fluid, got {type(fluid).__name__}")
        self._fluid = fluid
        self._robot = robot_in(fluid) if robot is None else robot
        if not isinstance(self._robot, Robot):
            raise ConfigError(f"robot must be a Robot, got {type(self._robot).__name__}")
        if not math.isclose(self._robot.viscosity, fluid.viscosity, rel_tol=1e-9):
            raise ConfigError(
                f"robot viscosity {self._robot.viscosity!r} Pa·s differs from the fluid's "
                f"{fluid.viscosity!r} Pa·s; build the robot with robot_in(fluid)"
            )
        ok = isinstance(robot_density, int | float) and not isinstance(robot_density, bool)
        if not ok or not math.isfinite(robot_density) or robot_density <= 0:
            raise ConfigError(
                f"robot_density must be a finite number > 0 (kg/m³), got {robot_density!r}"
            )
        self._density = float(robot_density)
        self._dist = _as_disturbances(disturbances)
        coils = EightCoilSystem() if coils is None else coils
        if not isinstance(coils, CoilSystem):
            raise ConfigError(f"coils must be a CoilSystem, got {type(coils).__name__}")
        self._coils = coils
        if mode not in MODES:
            raise ConfigError(f"mode must be one of {MODES}, got {mode!r}")
        self._mode = mode
        d = self._dist
        if mode == "resolved" and (d.brownian or d.drift_sigma or d.flow_speed or d.rolling):
            raise ConfigError(
                "the resolved mode does not model drift, flow, Brownian motion or rolling; "
                "use disturbances=Disturbances3D.ideal(...) (tilt, coil errors and field noise "
                "are allowed)"
            )
        self._dt = positive(dt, "dt")
        self._substeps = positive_int(substeps, "substeps")
        self._seed = positive_int(seed, "seed", minimum=0)
        self._trial = positive_int(trial, "trial", minimum=0)
        self._start = self._check_start(start)
        self._axis0 = _unit(axis, "axis")
        self._build_hidden()
        self.reset()

    # ------------------------------------------------------------------ measurable
    @property
    def robot(self) -> Robot:
        """The robot's nominal public geometry and calibration."""
        return self._robot

    @property
    def coils(self) -> CoilSystem:
        """The lab's model of the coils."""
        return self._coils

    @property
    def fluid(self) -> Fluid:
        """The fluid (public: a lab knows its medium)."""
        return self._fluid

    @property
    def floor(self) -> float:
        """Height of the dish floor, m."""
        return self._dist.floor

    @property
    def ceiling(self) -> float:
        """Height of the free surface, m."""
        return self._dist.ceiling

    @property
    def dt(self) -> float:
        """Longest integration step, s."""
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
    def state(self) -> PlantState3D:
        """The current :class:`PlantState3D`."""
        S = self._S
        st = object.__new__(PlantState3D)  # a frozen dataclass without its __init__ (same fields)
        object.__setattr__(
            st,
            "__dict__",
            {
                "t": float(S[_T]),
                "position": S[_P : _P + 3].copy(),
                "axis": S[_E : _E + 3].copy(),
                "velocity": S[_VF : _VF + 3].copy(),
                "stepped_out": bool(S[_SO] > 0.5),
                "on_floor": bool(S[_FL] > 0.5),
                "at_ceiling": bool(S[_CE] > 0.5),
            },
        )
        return st

    def oracle_parameters(self) -> dict[str, Any]:
        """The bench's TRUE physics, for the model-based oracle baseline only.

        Returns
        -------
        dict
            ``gravity_force`` (3,) N (weight minus buoyancy, with this bench's density
            excess), ``a``, ``b``, ``c`` (axial propulsion matrix), ``a_perp``,
            ``step_out_rate_per_tesla`` (rad/s/T, tilt included), ``distance_per_radian``.
        """
        P = self._params
        return {
            "gravity_force": P[_FG : _FG + 3].copy(),
            "a": float(P[_A]),
            "b": float(P[_B]),
            "c": float(P[_C]),
            "a_perp": float(P[_AP]),
            "step_out_rate_per_tesla": float(P[_M] * math.cos(P[_TILT]) / P[_CEFF]),
            "distance_per_radian": float(abs(P[_B]) / P[_A]),
        }

    # ------------------------------------------------------------------ set-up
    def _check_start(self, start: Any) -> NDArray[np.float64]:
        try:
            p = np.asarray(start, dtype=float).reshape(3)
        except (TypeError, ValueError):
            raise ConfigError(f"start must be (x, y, z) in m, got {start!r}") from None
        if not np.all(np.isfinite(p)):
            raise ConfigError(f"start must be finite (x, y, z) in m, got {start!r}")
        if not bool(self._coils.contains(p)):
            raise ConfigError(
                f"start ({', '.join(f'{v * 1e3:.3f}' for v in p)}) mm lies outside the coil "
                f"system's workspace ({self._coils.workspace_text()})"
            )
        lo, hi = self._dist.floor + self._robot.radius, self._dist.ceiling - self._robot.radius
        if not lo <= p[2] <= hi:
            raise ConfigError(
                f"start height {p[2] * 1e6:.1f} µm lies outside the fluid: z must be in "
                f"[{lo * 1e6:.1f}, {hi * 1e6:.1f}] µm (floor/ceiling ± the robot radius)"
            )
        return p

    def _stream(self, tag: str) -> np.random.Generator:
        if self._trial and tag == "noise":
            return np.random.default_rng([self._seed, self._trial, zlib.crc32(tag.encode())])
        return np.random.default_rng([self._seed, zlib.crc32(tag.encode())])

    def _build_hidden(self) -> None:
        d, rb, fl = self._dist, self._robot, self._fluid
        bench = self._stream("bench")
        self._true_coils = self._coils.perturbed(
            int(bench.integers(0, 2**31 - 1)),
            gain_sigma=d.coil_gain_sigma,
            axis_sigma=d.coil_axis_sigma,
            position_sigma=d.coil_position_sigma,
        )
        excess = (self._density - fl.density) * (1.0 + d.density_spread * bench.standard_normal())
        az = bench.uniform(-math.pi, math.pi)
        el = bench.uniform(-0.2, 0.2)
        flow = d.flow_speed * np.array(
            [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
        )
        kappa = d.rolling * max(0.0, 1.0 + 0.1 * bench.standard_normal())
        rm = rb.resistance_matrix()
        a_perp, c_perp = rb.transverse_drag()
        P = np.zeros(_NP)
        P[_TAUF], P[_TAUV] = FIELD_FILTER_TIME, VELOCITY_FILTER_TIME
        P[_A], P[_B], P[_C] = rm[0, 0], rm[0, 1], rm[1, 1]
        P[_AP], P[_CP] = a_perp, c_perp
        P[_LAG] = d.axis_lag_factor * c_perp / (0.5 * rb.magnetic_moment)
        P[_M], P[_CEFF] = rb.magnetic_moment, rb.effective_rotational_drag
        P[_TILT] = abs(d.magnetisation_tilt)
        P[_FG + 2] = -excess * GRAVITY * helix_volume(rb)
        if d.brownian:
            P[_DPAR], P[_DPERP], P[_DROT] = rb.diffusion(d.temperature)
        P[_ZF], P[_ZC], P[_RC] = d.floor, d.ceiling, rb.radius
        P[_KAP] = kappa
        P[_FLOW : _FLOW + 3] = flow
        P[_OUS], P[_OUT] = d.drift_sigma, d.drift_tau
        P[_KW] = (c_perp - rb.effective_rotational_drag) / rb.magnetic_moment
        self._params = P
        self._minv = np.linalg.inv(rb.resistance_6x6())
        psi = abs(d.magnetisation_tilt)
        self._mb = rb.magnetic_moment * np.array([math.sin(psi), math.cos(psi), 0.0])

    def reset(self, start: ArrayLike | None = None, *, trial: int | None = None) -> PlantState3D:
        """Restart at ``start`` (default the original start); ``trial`` re-draws the run noise.

        Returns
        -------
        PlantState3D
        """
        if trial is not None:
            self._trial = positive_int(trial, "trial", minimum=0)
        if start is not None:
            self._start = self._check_start(start)
        S = self._S = np.zeros(_NS)
        S[_P : _P + 3] = self._start
        e = self._axis0
        S[_E : _E + 3] = e
        ref = np.array([0.0, 0.0, 1.0]) if abs(e[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        y = np.cross(ref, e)
        y /= np.linalg.norm(y)
        S[_Q : _Q + 9] = np.column_stack([e, y, np.cross(e, y)]).ravel()
        self._noise = self._stream("noise")
        self._pool = np.zeros((0, 12))  # pre-drawn normals, consumed in order
        self._pi = 0
        self._G_pos: tuple[float, ...] | None = None
        self._G_at = np.full(3, np.nan)  # where the true field was evaluated (NaN: not yet)
        self._F = np.zeros((self._coils.n_coils + 1, 12))  # set by _refresh before any use
        self._drive: tuple | None = None  # apply_rotating_field's checked context
        self._params[_H] = math.nan  # the first call checks dt_field (NaN equals nothing)
        return self.state

    # ------------------------------------------------------------------ stepping
    def _refresh(self) -> None:
        p = self._S[_P : _P + 3].copy()
        tc = self._true_coils
        if not bool(tc.contains(p)):
            raise ConfigError(
                f"the robot reached ({', '.join(f'{v * 1e3:.3f}' for v in p)}) mm, outside the "
                f"coil system's workspace ({self._coils.workspace_text()}); keep paths inside it"
            )
        self._GT = np.ascontiguousarray(tc.field_matrix(p).T)
        self._JT = np.ascontiguousarray(tc.field_jacobian(p).reshape(9, -1).T)
        off = np.zeros(12)
        if tc.has_offset:  # background field and its gradient, present at zero current
            off[:3] = tc.offset_field(p)
            _, J = tc._offset_model(p[None, :], jac=True)
            off[3:] = np.asarray(J).reshape(9)
        self._off = off
        self._F = np.ascontiguousarray(np.vstack([np.hstack([self._GT, self._JT]), off]))
        self._G_pos = tuple(p.tolist())
        self._G_at[:] = p

    def apply_currents(self, currents: ArrayLike, dt_field: float = 1e-3) -> PlantState3D:
        """Drive the coils with ``currents`` (k, N) A sampled every ``dt_field`` s and integrate.

        Returns
        -------
        PlantState3D

        Raises
        ------
        ConfigError
            Wrong shape, NaN/Inf, a non-positive ``dt_field``, the robot leaving the workspace.
        """
        n = self._coils.n_coils
        cur = currents
        if not (type(cur) is np.ndarray and cur.dtype == np.float64 and cur.ndim == 2):
            cur = np.asarray(currents, dtype=float)
            if cur.ndim == 1 and cur.shape == (n,):
                cur = cur[None, :]
        if cur.ndim != 2 or cur.shape[1] != n or cur.shape[0] < 1:
            raise ConfigError(f"currents must have shape (k, {n}) in A, got {cur.shape}")
        if not math.isfinite(float(cur.sum())):  # NaN or Inf anywhere makes the sum so
            if not np.isfinite(cur).all():
                raise ConfigError("currents contain NaN or Inf; give finite currents in A")
            raise ConfigError("currents are so large that their sum overflows; give A")
        P = self._params
        if dt_field != P[_H]:
            hs = positive(dt_field, "dt_field")
            P[_H] = hs
            nsub = max(1, math.ceil(hs / self._dt - 1e-9))
            P[_NSUB] = nsub if self._mode == "averaged" else nsub * self._substeps
        hs = P[_H]
        avg, res = kernels()
        chunk = max(1, int(0.1 / hs))
        sigma = self._dist.field_noise
        S = self._S
        for i in range(0, cur.shape[0], chunk):
            block = cur[i : i + chunk] if cur.shape[0] > chunk else cur
            g = self._G_pos
            if g is None or math.dist(g, (S[_P], S[_P + 1], S[_P + 2])) > FIELD_REFRESH_DISTANCE:
                self._refresh()
            if self._mode == "averaged":
                k = block.shape[0]
                if self._pi + k > self._pool.shape[0]:
                    self._pool = self._noise.standard_normal((max(4096, k), 12))
                    self._pi = 0
                avg(block, self._F, self._pool, self._pi, sigma, S, P)
                self._pi += k
            else:
                B = block @ self._GT + self._off[:3]
                J = block @ self._JT + self._off[3:]
                if sigma > 0:
                    B += sigma * self._noise.standard_normal(B.shape)
                res(B, J, S, P, self._minv, self._mb)
        return self.state

    @property
    def position(self) -> NDArray[np.float64]:
        """The robot's centre, m (a copy; :attr:`state` without the rest)."""
        return self._S[_P : _P + 3].copy()

    @property
    def pose(self) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
        """What a camera sees: position (m), body axis and rotation phase about it (rad)."""
        S = self._S
        return S[_P : _P + 3].copy(), S[_E : _E + 3].copy(), float(S[_PH])

    def apply_rotating_field(
        self,
        field: Any,
        allocator: Any,
        p: NDArray[np.float64],
        axis: NDArray[np.float64],
        frequency: float,
        magnitude: float,
        n: int,
        dt_field: float,
    ) -> None:
        """``apply_currents(allocator(p, field.samples(axis, frequency, magnitude, n, dt)), dt)``.

        The 3-D loop's tick: ``n`` samples of ``field`` (a
        :class:`~helixopt.runtime.field3d.RotatingField3D`) allocated at the measured
        position ``p`` by ``allocator`` (a :class:`~helixopt.runtime.field3d.FieldAllocator3D`)
        and integrated. With a zero-gradient allocator in the averaged mode the three run in
        one compiled call (:func:`~helixopt.sim.kernels3d.drive_kernel`: equal to the
        composition within floating-point rounding, tested); otherwise it is that composition.
        Read the result from :attr:`position`, :attr:`pose` or :attr:`state`.

        Raises
        ------
        OutOfReachError
            A zero-gradient current beyond its coil's limit (the allocator's error; nothing is
            integrated).
        ConfigError
            As :meth:`apply_currents`.
        """
        ctx = self._drive
        if (
            ctx is None
            or ctx[0] is not field
            or ctx[1] is not allocator
            or ctx[2:4] != (n, dt_field)
        ):
            ctx = self._drive = self._drive_context(field, allocator, n, dt_field)
        kern, B, cur = ctx[4:]
        if kern is None:  # not the compiled case: the composition itself
            self.apply_currents(
                allocator(p, field.samples(axis, frequency, magnitude, n, dt_field)), dt_field
            )
            return
        P, S = self._params, self._S
        if dt_field != P[_H]:
            P[_H] = dt_field
            P[_NSUB] = max(1, math.ceil(dt_field / self._dt - 1e-9))
        if self._pi + n > self._pool.shape[0]:
            self._pool = self._noise.standard_normal((max(4096, n), 12))
            self._pi = 0
        ax, ay, az = (axis if type(axis) is np.ndarray else np.asarray(axis, dtype=float)).tolist()
        q = p if type(p) is np.ndarray else np.asarray(p, dtype=float)
        px, py, pz = q.tolist()
        for _ in range(3):  # at most one rebuild of the allocation map and one field refresh
            code = kern(
                field._b, ax, ay, az, frequency * dt_field, magnitude, px, py, pz,
                allocator.built_at, ALLOCATION_REFRESH, allocator.cached_map(), allocator.limit,
                self._G_at, FIELD_REFRESH_DISTANCE, B, cur, self._F, self._pool, self._pi,
                self._dist.field_noise, S, P,
            )  # fmt: skip
            if code == STALE_MAP:
                allocator.linear_map(q)
            elif code == STALE_FIELD:
                self._refresh()
            else:
                break
        if code == -1:
            self._pi += n
            return
        if code < -1:  # a cache still stale (a NaN position): the composition, as it is
            B = field.samples(axis, frequency, magnitude, n, dt_field)
        # a current beyond its limit or NaN: the composition raises (or runs)
        self.apply_currents(allocator(q, B), dt_field)

    def _drive_context(self, field: Any, allocator: Any, n: int, dt_field: float) -> tuple:
        """:meth:`apply_rotating_field`'s checks for one (field, allocator, n, dt_field): the
        compiled kernel and its sample and current buffers, or None for the composition."""
        ok = (
            isinstance(field, RotatingField3D)
            and isinstance(allocator, FieldAllocator3D)
            and allocator.zero_gradient
            and self._mode == "averaged"
            and isinstance(n, int)
            and isinstance(dt_field, float)
            and dt_field > 0.0
            and 1 <= n <= max(1, int(0.1 / dt_field))
        )
        if ok and allocator.system.n_coils != self._coils.n_coils:
            raise ConfigError(
                f"allocator drives {allocator.system.n_coils} coils, the plant has "
                f"{self._coils.n_coils}"
            )
        kern = drive_kernel() if ok else None
        bufs = (np.empty((n, 3)), np.empty((n, self._coils.n_coils))) if ok else (None, None)
        return (field, allocator, n, dt_field, kern, *bufs)

    def __repr__(self) -> str:
        p = self._S[_P : _P + 3] * 1e6
        return (
            f"Plant3D(robot={self._robot.name!r}, disturbances={self._dist.name!r}, "
            f"mode={self._mode!r}, t={self.t:.3f} s, p=({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) µm)"
        )
