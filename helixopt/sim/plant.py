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

import dataclasses
import math
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from helixopt.core.exceptions import ConfigError
from helixopt.hardware.coils import EightCoilSystem
from helixopt.hardware.robot import Robot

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
#: Field rotation rates below this (rad/s) never count as a step-out.
_MIN_RATE = 0.1
#: Time constant of the reported speed / motion heading (a short velocity average), s.
VELOCITY_FILTER_TIME = 20e-3
#: The true field matrix is re-evaluated when the robot moved this far, m.
FIELD_REFRESH_DISTANCE = 50e-6
#: Longest block handed to the integrator between field-matrix refreshes, s.
_CHUNK_TIME = 0.5

_DEG = math.pi / 180.0


# ====================================================================== disturbances
RobotTable = tuple[tuple[str, float], ...]


@dataclass(frozen=True)
class Disturbances:
    """Everything that makes the bench differ from the ideal model (SI units).

    Every random quantity is drawn from the plant's ``seed``; the dish-level draws (texture,
    flow direction, true coils, impurities) do not depend on the robot, so TS and HS with the
    same seed sit in the same dish.

    Parameters
    ----------
    name : str
        Label.
    coil_gain_sigma, coil_axis_sigma, coil_position_sigma : float
        Calibration errors of the true coils: relative pole-strength s.d., axis tilt s.d. (rad),
        tip position s.d. (m), passed to :meth:`EightCoilSystem.perturbed`.
    field_noise : float
        Gaussian noise per field component per sample, T (the bench's accuracy is 0.1 mT).
    wall_rolling : tuple of (robot name, float)
        Rolling efficiency κ on the floor, per robot: fraction of the no-slip rolling speed
        ``ω R`` that the robot drifts sideways (to the right of the field's rotation axis).
    wall_rolling_default : float
        κ of robots not named in ``wall_rolling``.
    rolling_spread : float
        Relative s.d. of a per-seed variation of κ (robot-to-robot fabrication spread).
    floor_anisotropy : float
        Relative modulation of κ with the axis direction θ: ``κ(θ) = κ (1 + A c cos 2(θ − θ_t))``
        (polishing/moulding texture of the dish floor), A this value.
    anisotropy_coupling : tuple of (robot name, float)
        Robot-specific sensitivity ``c`` to the texture (default 1 for robots not listed).
    floor_texture_angle : float or None
        Texture direction θ_t, rad; None draws it uniformly from the seed.
    magnetisation_tilt : float
        Tilt of the magnetic moment from the plane perpendicular to the axis, rad: causes the
        wobble (cone angle :meth:`Robot.wobble_angle`) and lowers step-out by cos(tilt).
    spintop_diffusion : float
        Heading diffusion while spinning on the floor (spin-top jitter), rad²/s.
    flow_speed : float
        Mean convective flow at the floor (the mean of D_x, D_y), m/s.
    flow_angle : float or None
        Its direction, rad; None draws it from the seed.
    drift_sigma, drift_tau : float
        Stationary s.d. (m/s) and correlation time (s) of the OU parts of D_x and D_y.
    heading_drift_sigma, heading_drift_tau : float
        Stationary s.d. (rad/s) and correlation time (s) of the OU heading drift D_r.
    axis_lag_factor : float
        Floor friction factor on the axis-alignment time constant
        ``τ_lag = factor · c⊥ / (½ m |B|)``; 0 makes the axis follow the field instantly
        (the resolved mode uses ``max(1, factor)`` on the tumbling drag).
    brownian : bool
        Thermal translation and rotation from the robot's mobility.
    temperature : float
        Fluid temperature, K.
    impurity_count : int
        Number of impurities in a square of half-width ``impurity_region`` around the robot.
    impurity_region : float
        Half-width of that square, m. The medium is homogeneous: an impurity that falls
        outside the square around the robot's current position re-enters on the other side.
    impurity_radius : tuple of float
        Range of impurity radii, m (uniform).
    sticky_fraction : float
        Fraction of impurities that can trap the robot (e.g. with magnetic particles).
    stick_probability : float
        Probability that a contact with a sticky impurity traps the robot.
    stick_time : float
        Mean trapping time, s (exponential); afterwards the impurity cannot re-trap for
        ``stick_time`` s.
    impurity_diffusion : float
        Random-walk diffusion of impurities, m²/s (they also move with the flow).
    dish_radius : float
        Dish wall radius, m.
    """

    name: str = "bench"
    coil_gain_sigma: float = 0.05
    coil_axis_sigma: float = 3.0 * _DEG
    coil_position_sigma: float = 0.5e-3
    field_noise: float = 0.1e-3
    wall_rolling: RobotTable = (("TS", 0.05), ("HS", 0.018))
    wall_rolling_default: float = 0.03
    rolling_spread: float = 0.1
    floor_anisotropy: float = 0.5
    anisotropy_coupling: RobotTable = (("TS", 1.0), ("HS", 0.6))
    floor_texture_angle: float | None = None
    magnetisation_tilt: float = 6.0 * _DEG
    spintop_diffusion: float = 0.05
    flow_speed: float = 9e-6
    flow_angle: float | None = None
    drift_sigma: float = 2e-6
    drift_tau: float = 5.0
    heading_drift_sigma: float = 0.1
    heading_drift_tau: float = 3.0
    axis_lag_factor: float = 5.0
    brownian: bool = True
    temperature: float = 298.15
    impurity_count: int = 0
    impurity_region: float = 400e-6
    impurity_radius: tuple[float, float] = (3e-6, 12e-6)
    sticky_fraction: float = 0.3
    stick_probability: float = 0.5
    stick_time: float = 2.0
    impurity_diffusion: float = 0.05e-12
    dish_radius: float = 15e-3

    def __post_init__(self) -> None:
        nonneg = (
            "coil_gain_sigma",
            "coil_axis_sigma",
            "coil_position_sigma",
            "field_noise",
            "wall_rolling_default",
            "rolling_spread",
            "floor_anisotropy",
            "spintop_diffusion",
            "flow_speed",
            "drift_sigma",
            "heading_drift_sigma",
            "axis_lag_factor",
            "impurity_diffusion",
        )
        for name in nonneg:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ConfigError(f"Disturbances.{name} must be a finite number, got {v!r}")
            if v < 0:
                raise ConfigError(f"Disturbances.{name} must be ≥ 0, got {v!r}")
            object.__setattr__(self, name, float(v))
        for name in ("drift_tau", "heading_drift_tau", "temperature", "dish_radius", "stick_time"):
            v = getattr(self, name)
            if (
                isinstance(v, bool)
                or not isinstance(v, int | float)
                or not (math.isfinite(v) and v > 0)
            ):
                raise ConfigError(f"Disturbances.{name} must be a positive number, got {v!r}")
            object.__setattr__(self, name, float(v))
        for name in ("sticky_fraction", "stick_probability"):
            v = float(getattr(self, name))
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"Disturbances.{name} must be in [0, 1], got {v!r}")
            object.__setattr__(self, name, v)
        v = self.magnetisation_tilt
        if not (math.isfinite(v) and abs(v) < math.pi / 2):
            raise ConfigError(f"Disturbances.magnetisation_tilt must be in (-π/2, π/2), got {v!r}")
        for name in ("floor_texture_angle", "flow_angle"):
            v = getattr(self, name)
            if v is not None and not math.isfinite(float(v)):
                raise ConfigError(f"Disturbances.{name} must be finite or None, got {v!r}")
        if self.floor_anisotropy * max([1.0] + [abs(c) for _, c in self.anisotropy_coupling]) > 1:
            raise ConfigError(
                "floor_anisotropy × anisotropy_coupling must stay ≤ 1 (κ cannot turn negative)"
            )
        for name in ("wall_rolling", "anisotropy_coupling"):
            table = getattr(self, name)
            if isinstance(table, Mapping):
                table = tuple(table.items())
            try:
                table = tuple((str(k), float(x)) for k, x in table)
            except (TypeError, ValueError):
                raise ConfigError(
                    f"Disturbances.{name} must be pairs (robot name, number), got {table!r}"
                ) from None
            if any(not math.isfinite(x) for _, x in table) or (
                name == "wall_rolling" and any(x < 0 for _, x in table)
            ):
                raise ConfigError(f"Disturbances.{name} has an invalid value: {table!r}")
            object.__setattr__(self, name, table)
        n = self.impurity_count
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
            raise ConfigError(f"Disturbances.impurity_count must be an integer ≥ 0, got {n!r}")
        r0, r1 = (float(x) for x in self.impurity_radius)
        if not (0 < r0 <= r1 < self.impurity_region):
            raise ConfigError(
                "Disturbances.impurity_radius must be (min, max) with 0 < min ≤ max < "
                f"impurity_region, got {self.impurity_radius!r}"
            )
        object.__setattr__(self, "impurity_radius", (r0, r1))
        if not (math.isfinite(self.impurity_region) and self.impurity_region > 0):
            raise ConfigError("Disturbances.impurity_region must be a positive length in m")

    @classmethod
    def preset(cls, name: str) -> Disturbances:
        """``"bench"``, ``"ideal"`` (every disturbance off) or ``"harsh"``.

        Raises
        ------
        ConfigError
            For an unknown name.
        """
        if not isinstance(name, str) or name.lower() not in DISTURBANCE_PRESETS:
            raise ConfigError(
                f"unknown disturbance preset {name!r}; choose one of "
                f"{sorted(DISTURBANCE_PRESETS)} or build Disturbances(...)"
            )
        return DISTURBANCE_PRESETS[name.lower()]

    def replace(self, **changes: Any) -> Disturbances:
        """A copy with some fields changed; unknown names raise :class:`ConfigError`."""
        known = {f.name for f in dataclasses.fields(self)}
        unknown = set(changes) - known
        if unknown:
            raise ConfigError(
                f"Disturbances has no field(s) {sorted(unknown)}; known: {sorted(known)}"
            )
        return dataclasses.replace(self, **changes)

    def rolling_for(self, robot: str) -> float:
        """Nominal rolling efficiency κ of the named robot."""
        return dict(self.wall_rolling).get(robot, self.wall_rolling_default)

    def coupling_for(self, robot: str) -> float:
        """Texture sensitivity of the named robot."""
        return dict(self.anisotropy_coupling).get(robot, 1.0)


DISTURBANCE_PRESETS: dict[str, Disturbances] = {
    "bench": Disturbances(),
    "ideal": Disturbances(
        name="ideal",
        coil_gain_sigma=0.0,
        coil_axis_sigma=0.0,
        coil_position_sigma=0.0,
        field_noise=0.0,
        wall_rolling=(),
        wall_rolling_default=0.0,
        rolling_spread=0.0,
        floor_anisotropy=0.0,
        magnetisation_tilt=0.0,
        spintop_diffusion=0.0,
        flow_speed=0.0,
        drift_sigma=0.0,
        heading_drift_sigma=0.0,
        axis_lag_factor=0.0,
        brownian=False,
        impurity_count=0,
    ),
    "harsh": Disturbances(
        name="harsh",
        coil_gain_sigma=0.08,
        coil_axis_sigma=5.0 * _DEG,
        coil_position_sigma=1e-3,
        field_noise=0.3e-3,
        wall_rolling=(("TS", 0.055), ("HS", 0.03)),
        wall_rolling_default=0.045,
        rolling_spread=0.2,
        floor_anisotropy=0.6,
        magnetisation_tilt=10.0 * _DEG,
        spintop_diffusion=0.15,
        flow_speed=12e-6,
        drift_sigma=5e-6,
        drift_tau=3.0,
        heading_drift_sigma=0.3,
        heading_drift_tau=2.0,
        axis_lag_factor=10.0,
        impurity_count=40,
        sticky_fraction=0.4,
    ),
}


# ====================================================================== records
@dataclass(frozen=True)
class PlantState:
    """What a perfect tracker would see at time ``t`` (all measurable).

    Attributes
    ----------
    t : float
        Time, s.
    x, y : float
        Position of the robot's centre, m (dish centre at the origin).
    heading : float
        Angle of the robot's axis, oriented along its current swim direction, rad in (−π, π].
    motion_heading : float
        Direction of the recent velocity (≈ 20 ms average), rad.
    phase : float
        Body rotation phase about the axis, rad (for rendering).
    speed : float
        Recent speed, m/s.
    stepped_out : bool
        The field rotates faster than the robot can follow (phase slip).
    in_dish : bool
        False while the robot is pressed against the dish wall (it left the workspace).
    stuck : bool
        The robot is trapped by a sticky impurity.
    """

    t: float
    x: float
    y: float
    heading: float
    motion_heading: float
    phase: float
    speed: float
    stepped_out: bool
    in_dish: bool
    stuck: bool


@dataclass(frozen=True)
class PlantEvent:
    """A change of status: ``kind`` in {"stepped_out", "resynchronised", "wall_contact",
    "back_in_dish", "stuck", "released"} at time ``t`` (s), position ``x, y`` (m)."""

    t: float
    kind: str
    x: float
    y: float


@dataclass(frozen=True, eq=False)
class PlantTrace:
    """Samples of the plant state over one :meth:`Plant.simulate` call (arrays, SI units).

    Attributes
    ----------
    t, x, y, heading, motion_heading, phase, speed : ndarray (n,)
        As in :class:`PlantState`.
    stepped_out, in_dish, stuck : ndarray of bool (n,)
        Status flags.
    """

    t: NDArray[np.float64]
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    heading: NDArray[np.float64]
    motion_heading: NDArray[np.float64]
    phase: NDArray[np.float64]
    speed: NDArray[np.float64]
    stepped_out: NDArray[np.bool_]
    in_dish: NDArray[np.bool_]
    stuck: NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.t.shape[0])


# ====================================================================== kernels
# state vector layout (shared by both kernels where it makes sense)
_T, _X, _Y, _ALPHA, _PHASE = 0, 1, 2, 3, 4
_NF = 5  # 5, 6, 7 filtered normalised B_{k-1} x B_k
_WF, _MF = 8, 9
_BP = 10  # 10, 11, 12 previous field sample
_HASPREV = 13
_DX, _DY, _DR = 14, 15, 16
_VXF, _VYF = 17, 18
_STUCKT, _STUCKI = 19, 20
_SO, _IND = 21, 22
_SENSE = 23  # rotation sense of the field axis relative to the body axis
_E = 24  # 24, 25, 26 last valid field axis
_BETA = 28
_HEAD = 29
_AXF = 30  # resolved: filtered axial rotation rate
_Q = 31  # resolved: 31..39 rotation matrix (row-major)
_STEP = 40
_NC = 41  # averaged: global step counter for the noise blocks
_NC0 = 42  # noise block index of the first row of the current call
_NSTATE = 43

# parameter vector layout
(
    _P_HS,
    _P_TAUF,
    _P_DPR,
    _P_WSO_PER_T,
    _P_CHI,
    _P_R,
    _P_KAPPA,
    _P_ANISO,
    _P_TEX,
    _P_TAU0,
    _P_BREF,
    _P_TILT,
    _P_KW,
    _P_DST,
    _P_FLOWX,
    _P_FLOWY,
    _P_OUS,
    _P_OUTAU,
    _P_DRS,
    _P_DRTAU,
    _P_DPAR,
    _P_DPERP,
    _P_DROT,
    _P_RMAX,
    _P_PSTICK,
    _P_TSTICK,
    _P_DIMP,
    _P_REGION,
    _P_X0,
    _P_Y0,
    _P_TAUV,
    _P_A,
    _P_B,
    _P_C,
    _P_APERP,
    _P_CPERP,
    _P_M,
) = range(37)
_NPARAM = 37


@njit(cache=True)
def _wrap(a: float) -> float:
    return a - 2.0 * math.pi * math.floor((a + math.pi) / (2.0 * math.pi))


@njit(cache=True)
def _field_update(S, P, bx, by, bz):  # pragma: no cover - numba
    """Update the robot's filtered view of the field with one sample."""
    hs = P[_P_HS]
    af = hs / P[_P_TAUF]
    if af > 1.0:
        af = 1.0
    bm = math.sqrt(bx * bx + by * by + bz * bz)
    if S[_HASPREV] > 0.5:
        px, py, pz = S[_BP], S[_BP + 1], S[_BP + 2]
        nx = py * bz - pz * by
        ny = pz * bx - px * bz
        nz = px * by - py * bx
        d = px * bx + py * by + pz * bz
        den = math.sqrt(px * px + py * py + pz * pz) * bm
        if den > 0.0:
            S[_NF] += af * (nx / den - S[_NF])
            S[_NF + 1] += af * (ny / den - S[_NF + 1])
            S[_NF + 2] += af * (nz / den - S[_NF + 2])
        else:
            S[_NF] -= af * S[_NF]
            S[_NF + 1] -= af * S[_NF + 1]
            S[_NF + 2] -= af * S[_NF + 2]
        nn = math.sqrt(S[_NF] ** 2 + S[_NF + 1] ** 2 + S[_NF + 2] ** 2)
        if nn > 1e-9:
            S[_E] = S[_NF] / nn
            S[_E + 1] = S[_NF + 1] / nn
            S[_E + 2] = S[_NF + 2] / nn
        if den > 0.0:
            dphi = math.atan2(nx * S[_E] + ny * S[_E + 1] + nz * S[_E + 2], d)
        else:
            dphi = 0.0
        S[_WF] += af * (dphi / hs - S[_WF])
        S[_MF] += af * (bm - S[_MF])
    else:
        S[_MF] = bm
        S[_HASPREV] = 1.0
    S[_BP] = bx
    S[_BP + 1] = by
    S[_BP + 2] = bz


@njit(cache=True)
def _common_drifts(S, P, h, nrm_row):  # pragma: no cover - numba
    """OU updates of D_x, D_y, D_r (exact discretisation)."""
    if P[_P_OUS] > 0.0:
        r = math.exp(-h / P[_P_OUTAU])
        q = P[_P_OUS] * math.sqrt(1.0 - r * r)
        S[_DX] = S[_DX] * r + q * nrm_row[3]
        S[_DY] = S[_DY] * r + q * nrm_row[4]
    if P[_P_DRS] > 0.0:
        r = math.exp(-h / P[_P_DRTAU])
        S[_DR] = S[_DR] * r + P[_P_DRS] * math.sqrt(1.0 - r * r) * nrm_row[5]


#: Share of a steric overlap taken up by the robot (the rest displaces the lighter impurity).
_ROBOT_SHARE = 0.3


@njit(cache=True)
def _impurities_and_wall(S, P, h, vx, vy, imp, imp_row, uni_row, hn):  # pragma: no cover
    """Move impurities, apply steric contact / trapping and the dish wall; return the position.

    ``imp_row`` (m, 2) holds this noise block's normals and ``hn`` its random-walk step (m),
    zero on steps without a noise update.
    """
    m = imp.shape[0]
    rr = P[_P_R]
    fx = P[_P_FLOWX] + S[_DX]
    fy = P[_P_FLOWY] + S[_DY]
    reg = P[_P_REGION]
    cx, cy = S[_X], S[_Y]  # the medium is homogeneous: impurities wrap around the robot
    stuck_i = int(S[_STUCKI])
    dxs, dys = 0.0, 0.0
    for i in range(m):
        ox, oy = imp[i, 0], imp[i, 1]
        imp[i, 0] += fx * h + hn * imp_row[i, 0]
        imp[i, 1] += fy * h + hn * imp_row[i, 1]
        # leaving the square around the robot, an impurity re-enters on the other side
        if i != stuck_i:
            if imp[i, 0] - cx > reg:
                imp[i, 0] -= 2 * reg
            elif imp[i, 0] - cx < -reg:
                imp[i, 0] += 2 * reg
            if imp[i, 1] - cy > reg:
                imp[i, 1] -= 2 * reg
            elif imp[i, 1] - cy < -reg:
                imp[i, 1] += 2 * reg
        if imp[i, 5] > 0.0:
            imp[i, 5] -= h
        if i == stuck_i:
            dxs = imp[i, 0] - ox
            dys = imp[i, 1] - oy
    x, y = S[_X], S[_Y]
    if stuck_i >= 0:
        S[_STUCKT] -= h
        x += dxs
        y += dys
        if S[_STUCKT] <= 0.0:
            imp[stuck_i, 5] = P[_P_TSTICK]
            S[_STUCKI] = -1.0
            S[_STUCKT] = 0.0
    else:
        x += vx * h
        y += vy * h
        for i in range(m):
            ddx = x - imp[i, 0]
            ddy = y - imp[i, 1]
            d = math.sqrt(ddx * ddx + ddy * ddy)
            lim = imp[i, 2] + rr
            if d < lim:
                if imp[i, 4] < 0.5:  # a new contact
                    imp[i, 4] = 1.0
                    if imp[i, 3] > 0.5 and imp[i, 5] <= 0.0 and uni_row[0] < P[_P_PSTICK]:
                        S[_STUCKI] = float(i)
                        S[_STUCKT] = -P[_P_TSTICK] * math.log(max(uni_row[1], 1e-300))
                        break
                if d > 1e-12:  # steric: the robot shoves the impurity aside and is deflected
                    ov = lim - d
                    x += _ROBOT_SHARE * ov * ddx / d
                    y += _ROBOT_SHARE * ov * ddy / d
                    imp[i, 0] -= (1.0 - _ROBOT_SHARE) * ov * ddx / d
                    imp[i, 1] -= (1.0 - _ROBOT_SHARE) * ov * ddy / d
            else:
                imp[i, 4] = 0.0
    r = math.sqrt(x * x + y * y)
    if r > P[_P_RMAX]:
        x *= P[_P_RMAX] / r
        y *= P[_P_RMAX] / r
        S[_IND] = 0.0
    elif r < P[_P_RMAX] - 1e-7:
        S[_IND] = 1.0
    return x, y


@njit(cache=True)
def _record(S, P, h, x, y, out, flags, idx):  # pragma: no cover - numba
    """Velocity filter, position/time update and one output row (raw; finished in NumPy)."""
    av = h / P[_P_TAUV]
    if av > 1.0:
        av = 1.0
    S[_VXF] += av * ((x - S[_X]) / h - S[_VXF])
    S[_VYF] += av * ((y - S[_Y]) / h - S[_VYF])
    S[_X] = x
    S[_Y] = y
    S[_T] += h
    out[idx, 0] = S[_T]
    out[idx, 1] = x
    out[idx, 2] = y
    out[idx, 3] = S[_HEAD]
    out[idx, 4] = S[_VXF]
    out[idx, 5] = S[_PHASE]
    out[idx, 6] = S[_VYF]
    fl = 0
    if S[_SO] > 0.5:
        fl |= 1
    if S[_IND] > 0.5:
        fl |= 2
    if S[_STUCKI] >= 0.0:
        fl |= 4
    flags[idx] = fl


#: The slow and white-noise disturbances are updated every this many plant steps (exactly
#: discretised over the longer interval), which keeps the random-number cost low.
NOISE_EVERY = 10


@njit(cache=True)
def _averaged_kernel(B, nsub, S, P, imp, nrm, uni, imp_nrm, out, flags):  # pragma: no cover
    h = P[_P_HS] / nsub
    hn = NOISE_EVERY * h
    r_ou = math.exp(-hn / P[_P_OUTAU])
    q_ou = P[_P_OUS] * math.sqrt(1.0 - r_ou * r_ou)
    r_dr = math.exp(-hn / P[_P_DRTAU])
    q_dr = P[_P_DRS] * math.sqrt(1.0 - r_dr * r_dr)
    s_par = math.sqrt(2.0 * P[_P_DPAR] * hn)
    s_perp = math.sqrt(2.0 * P[_P_DPERP] * hn)
    s_imp = math.sqrt(2.0 * P[_P_DIMP] * hn)
    psi = P[_P_TILT]
    chi = P[_P_CHI]
    step = 0
    for k in range(B.shape[0]):
        _field_update(S, P, B[k, 0], B[k, 1], B[k, 2])
        for _ in range(nsub):
            omega = S[_WF]
            if omega < 0.0:
                omega = 0.0
            mf = S[_MF]
            wso = P[_P_WSO_PER_T] * mf
            if omega <= wso:
                wr = omega
                S[_SO] = 0.0
            else:
                wr = omega - math.sqrt(omega * omega - wso * wso)
                # a field that has (nearly) stopped rotating does not step the robot out
                S[_SO] = 1.0 if omega > _MIN_RATE else 0.0
            ex, ey = S[_E], S[_E + 1]
            ce = math.sqrt(ex * ex + ey * ey)
            alpha = S[_ALPHA]
            if ce > 1e-9 and omega > 0.0:
                thf = math.atan2(ey, ex)
                diff = thf - alpha
                turns = math.floor(diff / math.pi + 0.5)
                diff = diff - math.pi * turns
                if P[_P_TAU0] <= 0.0:
                    alpha += diff
                elif mf > 0.0:
                    g = h * ce * mf / (P[_P_TAU0] * P[_P_BREF])
                    if g > 1.0:
                        g = 1.0
                    alpha += diff * g
                # field axis along the body axis (even number of half turns) or against it
                sense = 1.0 if (abs(int(turns)) % 2) == 0 else -1.0
                S[_SENSE] = sense
            else:
                sense = S[_SENSE]
            noisy = int(S[_NC]) % NOISE_EVERY == 0
            row = int(S[_NC]) // NOISE_EVERY - int(S[_NC0])
            hn_imp = 0.0
            if noisy:
                # OU drifts D_x, D_y, D_r; spin-top jitter and rotational Brownian as one kick
                S[_DX] = S[_DX] * r_ou + q_ou * nrm[row, 3]
                S[_DY] = S[_DY] * r_ou + q_ou * nrm[row, 4]
                S[_DR] = S[_DR] * r_dr + q_dr * nrm[row, 5]
                var = P[_P_DROT]
                if P[_P_DST] > 0.0 and wso > 0.0:
                    q = wr / wso
                    if q > 1.0:
                        q = 1.0
                    var += P[_P_DST] * q
                alpha += math.sqrt(2.0 * var * hn) * nrm[row, 2]
                hn_imp = s_imp
            S[_NC] += 1.0
            alpha += S[_DR] * h
            S[_ALPHA] = alpha
            # wobble cone: one Newton step per plant step on the transverse torque balance
            beta = 0.0
            if psi > 0.0 and mf > 0.0:
                beta = S[_BETA]
                qk = omega * P[_P_KW]
                sb, cb = math.sin(beta), math.cos(beta)
                sp_, cp_ = math.sin(psi - beta), math.cos(psi - beta)
                gb = mf * sp_ - qk * sb * cb
                dg = -mf * cp_ - qk * (cb * cb - sb * sb)
                if dg != 0.0:
                    beta -= gb / dg
                if beta < 0.0:
                    beta = 0.0
                elif beta > psi:
                    beta = psi
                S[_BETA] = beta
            S[_PHASE] += wr * h
            # swim direction: body axis oriented by the rotation sense and chirality
            ca, sa = math.cos(alpha), math.sin(alpha)
            ux, uy = sense * ca, sense * sa  # field axis direction (with its sense)
            sw = sense * chi
            hd = alpha + (0.0 if sw > 0 else math.pi)
            wob = beta * math.sin(S[_PHASE])
            hd += wob
            S[_HEAD] = hd
            vf = P[_P_DPR] * wr * ce * math.cos(beta)
            # swim velocity along (sw·u) rotated by the wobble (small-angle form)
            dxs, dys = sw * ca, sw * sa
            vx = vf * (dxs - wob * dys)
            vy = vf * (dys + wob * dxs)
            c2 = math.cos(2.0 * (alpha - P[_P_TEX]))
            vl = P[_P_KAPPA] * (1.0 + P[_P_ANISO] * c2) * wr * P[_P_R] * ce
            vx += vl * uy
            vy -= vl * ux
            vx += P[_P_FLOWX] + S[_DX]
            vy += P[_P_FLOWY] + S[_DY]
            if noisy and s_par > 0.0:
                bp = s_par * nrm[row, 0]
                bn = s_perp * nrm[row, 1]
                vx += (bp * ca - bn * sa) / h
                vy += (bp * sa + bn * ca) / h
            x, y = _impurities_and_wall(S, P, h, vx, vy, imp, imp_nrm[row], uni[row], hn_imp)
            _record(S, P, h, x, y, out, flags, step)
            step += 1


@njit(cache=True)
def _rot_apply(Q, wx, wy, wz, h, Qn):  # pragma: no cover - numba
    """Qn = exp([w]× h) Q (Rodrigues), Q and Qn row-major 3x3 in flat arrays."""
    th = math.sqrt(wx * wx + wy * wy + wz * wz) * h
    if th < 1e-300:
        for i in range(9):
            Qn[i] = Q[i]
        return
    kx, ky, kz = wx * h / th, wy * h / th, wz * h / th
    c, s = math.cos(th), math.sin(th)
    t = 1.0 - c
    R00 = c + kx * kx * t
    R01 = kx * ky * t - kz * s
    R02 = kx * kz * t + ky * s
    R10 = ky * kx * t + kz * s
    R11 = c + ky * ky * t
    R12 = ky * kz * t - kx * s
    R20 = kz * kx * t - ky * s
    R21 = kz * ky * t + kx * s
    R22 = c + kz * kz * t
    for j in range(3):
        q0, q1, q2 = Q[j], Q[3 + j], Q[6 + j]
        Qn[j] = R00 * q0 + R01 * q1 + R02 * q2
        Qn[3 + j] = R10 * q0 + R11 * q1 + R12 * q2
        Qn[6 + j] = R20 * q0 + R21 * q1 + R22 * q2


@njit(cache=True)
def _body_rates(Q, P, mb0, mb1, mb2, bx, by, bz, cperp):  # pragma: no cover - numba
    """World angular velocity and axial speed of the overdamped body under m × B."""
    # moment in world = Q mb
    mx = Q[0] * mb0 + Q[1] * mb1 + Q[2] * mb2
    my = Q[3] * mb0 + Q[4] * mb1 + Q[5] * mb2
    mz = Q[6] * mb0 + Q[7] * mb1 + Q[8] * mb2
    tx = my * bz - mz * by
    ty = mz * bx - mx * bz
    tz = mx * by - my * bx
    # body-frame torque = Q^T T
    t0 = Q[0] * tx + Q[3] * ty + Q[6] * tz
    t1 = Q[1] * tx + Q[4] * ty + Q[7] * tz
    t2 = Q[2] * tx + Q[5] * ty + Q[8] * tz
    a, b, c = P[_P_A], P[_P_B], P[_P_C]
    det = a * c - b * b
    vax = -b / det * t0
    wax = a / det * t0
    w1 = t1 / cperp
    w2 = t2 / cperp
    wx = Q[0] * wax + Q[1] * w1 + Q[2] * w2
    wy = Q[3] * wax + Q[4] * w1 + Q[5] * w2
    wz = Q[6] * wax + Q[7] * w1 + Q[8] * w2
    return wx, wy, wz, vax, wax


@njit(cache=True)
def _resolved_kernel(B, nsub, S, P, imp, nrm, uni, imp_nrm, out, flags, cperp):  # pragma: no cover
    hs = P[_P_HS]
    h = hs / nsub
    psi = P[_P_TILT]
    mm = P[_P_M]
    mb0, mb1, mb2 = mm * math.sin(psi), mm * math.cos(psi), 0.0
    Q = S[_Q : _Q + 9].copy()
    Qh = np.empty(9)
    Qn = np.empty(9)
    step = 0
    sub = 0
    for k in range(B.shape[0]):
        _field_update(S, P, B[k, 0], B[k, 1], B[k, 2])
        bx, by, bz = B[k, 0], B[k, 1], B[k, 2]
        xs, ys = S[_X], S[_Y]
        for _ in range(nsub):
            wx, wy, wz, vax, wax = _body_rates(Q, P, mb0, mb1, mb2, bx, by, bz, cperp)
            _rot_apply(Q, wx, wy, wz, 0.5 * h, Qh)
            wx, wy, wz, vax, wax = _body_rates(Qh, P, mb0, mb1, mb2, bx, by, bz, cperp)
            _rot_apply(Q, wx, wy, wz, h, Qn)
            for i in range(9):
                Q[i] = Qn[i]
            sub += 1
            if sub % 64 == 0:  # re-orthonormalise (Gram-Schmidt on the columns)
                c0 = math.sqrt(Q[0] ** 2 + Q[3] ** 2 + Q[6] ** 2)
                Q[0] /= c0
                Q[3] /= c0
                Q[6] /= c0
                d = Q[0] * Q[1] + Q[3] * Q[4] + Q[6] * Q[7]
                Q[1] -= d * Q[0]
                Q[4] -= d * Q[3]
                Q[7] -= d * Q[6]
                c1 = math.sqrt(Q[1] ** 2 + Q[4] ** 2 + Q[7] ** 2)
                Q[1] /= c1
                Q[4] /= c1
                Q[7] /= c1
                Q[2] = Q[3] * Q[7] - Q[6] * Q[4]
                Q[5] = Q[6] * Q[1] - Q[0] * Q[7]
                Q[8] = Q[0] * Q[4] - Q[3] * Q[1]
            S[_PHASE] += wax * h
            at = h / 0.05
            S[_AXF] += (at if at < 1.0 else 1.0) * (wax - S[_AXF])
            e1x, e1y = Q[0], Q[3]
            vx = vax * e1x
            vy = vax * e1y
            # wall rolling: κ ω_axial R to the right of the (signed) rotation axis
            alpha = math.atan2(e1y, e1x)
            kap = P[_P_KAPPA] * (1.0 + P[_P_ANISO] * math.cos(2.0 * (alpha - P[_P_TEX])))
            vx += kap * wax * P[_P_R] * e1y
            vy -= kap * wax * P[_P_R] * e1x
            if sub % nsub == 0:
                # slow disturbances and the record once per field sample
                _common_drifts(S, P, hs, nrm[step])
            vx += P[_P_FLOWX] + S[_DX]
            vy += P[_P_FLOWY] + S[_DY]
            if sub % nsub == 0:
                if P[_P_DPAR] > 0.0:
                    sp = math.sqrt(2.0 * P[_P_DPAR] / hs) * nrm[step, 0]
                    sn = math.sqrt(2.0 * P[_P_DPERP] / hs) * nrm[step, 1]
                    ca, sa = math.cos(alpha), math.sin(alpha)
                    # the kick is applied over this sub-step only, so scale to the sample
                    vx += (sp * ca - sn * sa) * nsub
                    vy += (sp * sa + sn * ca) * nsub
                if P[_P_DROT] > 0.0 or S[_DR] != 0.0:
                    dth = S[_DR] * hs + math.sqrt(2.0 * P[_P_DROT] * hs) * nrm[step, 2]
                    _rot_apply(Q, 0.0, 0.0, dth, 1.0, Qn)
                    for i in range(9):
                        Q[i] = Qn[i]
            omega = S[_WF]
            S[_SO] = 1.0 if (omega > _MIN_RATE and abs(S[_AXF]) < 0.95 * omega) else 0.0
            sgn = 1.0 if S[_AXF] * P[_P_CHI] >= 0.0 else -1.0
            S[_HEAD] = alpha if sgn > 0 else alpha + math.pi
            x = xs + vx * h
            y = ys + vy * h
            r = math.sqrt(x * x + y * y)
            if r > P[_P_RMAX]:
                x *= P[_P_RMAX] / r
                y *= P[_P_RMAX] / r
                S[_IND] = 0.0
            elif r < P[_P_RMAX] - 1e-7:
                S[_IND] = 1.0
            xs, ys = x, y
        _record(S, P, hs, xs, ys, out, flags, step)
        step += 1
    for i in range(9):
        S[_Q + i] = Q[i]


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


def _check_seed(seed: Any, name: str = "seed") -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ConfigError(f"{name} must be a non-negative integer, got {seed!r}")
    return int(seed)


class _Pool:
    """Rows of random numbers addressed by a global index (drawn in large batches)."""

    def __init__(
        self, rng: np.random.Generator, shape: tuple[int, ...], *, uniform: bool = False
    ) -> None:
        self._rng, self._shape, self._uniform = rng, shape, uniform
        self._base = 0
        self._buf = np.empty((0, *shape))

    def get(self, start: int, count: int) -> np.ndarray:
        if start < self._base:
            raise RuntimeError("random rows were already discarded")  # pragma: no cover
        if start > self._base:
            self._buf = self._buf[start - self._base :]
            self._base = start
        need = count - self._buf.shape[0]
        if need > 0:
            size = (max(need, 4096), *self._shape)
            new = self._rng.uniform(size=size) if self._uniform else self._rng.standard_normal(size)
            self._buf = np.concatenate([self._buf, new])
        return self._buf[:count]


_NO_UNI = np.zeros((1 << 16, 2))
_NO_IMP = np.zeros((1 << 16, 0, 2))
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
    coils : EightCoilSystem, optional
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
        coils: EightCoilSystem | None = None,
        start: tuple[float, float, float] = (0.0, 0.0, 0.0),
        dt: float = 1e-3,
        mode: str = "averaged",
        substeps: int = 20,
        trial: int = 0,
    ) -> None:
        self._trial = _check_seed(trial, "trial")
        self._robot = _as_robot(robot)
        self._dist = _as_disturbances(disturbances)
        if coils is None:
            coils = EightCoilSystem()
        if not isinstance(coils, EightCoilSystem):
            raise ConfigError(f"coils must be an EightCoilSystem, got {type(coils).__name__}")
        self._coils = coils
        if (
            isinstance(dt, bool)
            or not isinstance(dt, int | float)
            or not (math.isfinite(dt) and 0 < dt <= 0.05)
        ):
            raise ConfigError(f"dt must be a time step in s in (0, 0.05], got {dt!r}")
        self._dt = float(dt)
        if mode not in MODES:
            raise ConfigError(f"mode must be one of {MODES}, got {mode!r}")
        self._mode = mode
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ConfigError(f"substeps must be a positive integer, got {substeps!r}")
        self._substeps = substeps
        if mode == "resolved" and self._dist.impurity_count > 0:
            raise ConfigError(
                "the resolved mode does not model impurities; use mode='averaged' or "
                "Disturbances.replace(impurity_count=0)"
            )
        self._seed = _check_seed(seed)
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
    def coils(self) -> EightCoilSystem:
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
        S = self._S
        return PlantState(
            t=float(S[_T]),
            x=float(S[_X]),
            y=float(S[_Y]),
            heading=float(math.remainder(S[_HEAD], 2 * math.pi)),
            motion_heading=float(math.atan2(S[_VYF], S[_VXF])),
            phase=float(S[_PHASE]),
            speed=float(math.hypot(S[_VXF], S[_VYF])),
            stepped_out=bool(S[_SO] > 0.5),
            in_dish=bool(S[_IND] > 0.5),
            stuck=bool(S[_STUCKI] >= 0),
        )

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
            x, y, th = (float(v) for v in start)
        except (TypeError, ValueError):
            raise ConfigError(
                f"start must be (x, y, heading) in m, m, rad, got {start!r}"
            ) from None
        if not all(math.isfinite(v) for v in (x, y, th)):
            raise ConfigError(f"start must be finite, got {start!r}")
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
        S = np.zeros(_NSTATE)
        S[_X], S[_Y], S[_ALPHA], S[_HEAD] = x, y, th, th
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
        self._P_start = (x, y)
        self._params[_P_X0], self._params[_P_Y0] = x, y
        m = self._dist.impurity_count
        # random streams indexed by global sample / noise-block number, so the draws do not
        # depend on how the currents are split into calls
        self._noise = _Pool(self._stream("noise"), (3,))
        self._nrm = _Pool(self._stream("kinematics"), (7,))
        self._uni = _Pool(self._stream("contacts"), (2,), uniform=True)
        self._imp_nrm = _Pool(self._stream("impurity-walk"), (m, 2))
        self._samples = 0
        d = self._dist
        imp_rng = self._stream("impurities")
        m = d.impurity_count
        imp = np.zeros((m, 6))
        if m:
            imp[:, 0] = x + imp_rng.uniform(-d.impurity_region, d.impurity_region, m)
            imp[:, 1] = y + imp_rng.uniform(-d.impurity_region, d.impurity_region, m)
            imp[:, 2] = imp_rng.uniform(*d.impurity_radius, m)
            imp[:, 3] = imp_rng.uniform(size=m) < d.sticky_fraction
            # keep the start free
            dist = np.hypot(imp[:, 0] - x, imp[:, 1] - y)
            close = dist < imp[:, 2] + 3 * self._robot.radius
            imp[close, 0] += np.sign(imp[close, 0] - x + 1e-12) * 4 * self._robot.radius
        self._imp = imp
        self._G_pos: tuple[float, float] | None = None
        self._G = np.zeros((3, 8))
        self._events: list[PlantEvent] = []
        self._flags = self._current_flags()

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
            self._trial = _check_seed(trial, "trial")
        if seed is not None:
            self._seed = _check_seed(seed)
            self._build_hidden()
        if start is not None:
            self._start = self._check_start(start)
        self._reset_state()
        return self.state

    # ------------------------------------------------------------------ stepping
    def _current_flags(self) -> int:
        S = self._S
        return int(S[_SO] > 0.5) | (int(S[_IND] > 0.5) << 1) | (int(S[_STUCKI] >= 0) << 2)

    def _true_field_matrix(self) -> NDArray[np.float64]:
        x, y = float(self._S[_X]), float(self._S[_Y])
        if self._G_pos is None or math.hypot(x - self._G_pos[0], y - self._G_pos[1]) > (
            FIELD_REFRESH_DISTANCE
        ):
            self._G = self._true_coils.field_matrix((x, y, 0.0))
            self._G_pos = (x, y)
        return self._G

    def _check_currents(self, currents: ArrayLike, dt_field: float) -> tuple[np.ndarray, float]:
        try:
            cur = np.asarray(currents, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError("currents must be numbers in A of shape (k, 8)") from None
        if cur.ndim == 1 and cur.shape == (8,):
            cur = cur[None, :]
        if cur.ndim != 2 or cur.shape[1] != 8 or cur.shape[0] < 1:
            raise ConfigError(f"currents must have shape (k, 8) in A with k ≥ 1, got {cur.shape}")
        if not np.isfinite(cur).all():
            bad = int(np.flatnonzero(~np.isfinite(cur).all(axis=1))[0])
            raise ConfigError(
                f"currents contain NaN or Inf (first at sample {bad}); give finite currents in A"
            )
        if (
            isinstance(dt_field, bool)
            or not isinstance(dt_field, int | float)
            or not (math.isfinite(dt_field) and dt_field > 0)
        ):
            raise ConfigError(f"dt_field must be a positive sample period in s, got {dt_field!r}")
        return cur, float(dt_field)

    def _run(
        self, cur: np.ndarray, dt_field: float, sample_every: int | None
    ) -> list[np.ndarray] | None:
        if self._mode == "averaged":
            nsub = max(1, math.ceil(dt_field / self._dt - 1e-9))
        else:
            nsub = self._substeps * max(1, math.ceil(dt_field / self._dt - 1e-9))
        steps_per_sample = nsub if self._mode == "averaged" else 1
        self._params[_P_HS] = dt_field
        chunk = max(1, int(_CHUNK_TIME / dt_field))
        d = self._dist
        m = self._imp.shape[0]
        pieces: list[np.ndarray] = []
        flag_pieces: list[np.ndarray] = []
        for start in range(0, cur.shape[0], chunk):
            block = cur[start : start + chunk]
            k = block.shape[0]
            G = self._true_field_matrix()
            B = block @ G.T
            if d.field_noise > 0:
                B += d.field_noise * self._noise.get(self._samples, k)
            nsteps = k * steps_per_sample
            if self._mode == "averaged":
                nc = int(self._S[_NC])
                first = nc // NOISE_EVERY
                self._S[_NC0] = first
                rows = (nc + nsteps - 1) // NOISE_EVERY - first + 1
            else:
                first, rows = self._samples, nsteps
            nrm = self._nrm.get(first, rows)
            if m:
                uni, imp_nrm = self._uni.get(first, rows), self._imp_nrm.get(first, rows)
            else:
                uni, imp_nrm = _NO_UNI, _NO_IMP
            self._samples += k
            out = np.empty((nsteps, 7))
            flags = np.empty(nsteps, dtype=np.int8)
            if self._mode == "averaged":
                _averaged_kernel(B, nsub, self._S, self._params, self._imp, nrm, uni, imp_nrm,
                                 out, flags)  # fmt: skip
            else:
                _resolved_kernel(B, nsub, self._S, self._params, self._imp, nrm, uni, imp_nrm,
                                 out, flags, self._cperp_resolved)  # fmt: skip
            self._log_events(out, flags)
            if sample_every is not None:
                base = int(self._S[_STEP])
                idx = np.flatnonzero((base + np.arange(1, nsteps + 1)) % sample_every == 0)
                pieces.append(out[idx])
                flag_pieces.append(flags[idx])
            self._S[_STEP] += nsteps
        if sample_every is None:
            return None
        return [np.concatenate(pieces), np.concatenate(flag_pieces)]

    def _log_events(self, out: np.ndarray, flags: np.ndarray) -> None:
        prev = self._flags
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
        if isinstance(sample_every, bool) or not isinstance(sample_every, int) or sample_every < 1:
            raise ConfigError(f"sample_every must be a positive integer, got {sample_every!r}")
        cur, dtf = self._check_currents(currents, dt_field)
        res = self._run(cur, dtf, sample_every)
        assert res is not None
        out, flags = res
        return PlantTrace(
            t=out[:, 0].copy(),
            x=out[:, 1].copy(),
            y=out[:, 2].copy(),
            heading=np.angle(np.exp(1j * out[:, 3])),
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
