"""What makes the simulated bench differ from the ideal model: :class:`Disturbances`.

Coil calibration errors, field noise, wall rolling and floor texture, magnetisation tilt, drifts,
Brownian motion, impurities and the dish wall, each with its value in SI units, and the presets
``"bench"``, ``"ideal"`` and ``"harsh"``. The plant (:mod:`helixopt.sim.plant`) draws every random
quantity from its seed; this module only holds the configuration and checks it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from helixopt.core.checks import finite, fraction, positive, positive_int
from helixopt.core.exceptions import ConfigError
from helixopt.hardware.system import PERTURB_AXIS_SIGMA, PERTURB_GAIN_SIGMA, PERTURB_POSITION_SIGMA

__all__ = ["Disturbances", "DISTURBANCE_PRESETS"]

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
    coil_gain_sigma: float = PERTURB_GAIN_SIGMA
    coil_axis_sigma: float = PERTURB_AXIS_SIGMA
    coil_position_sigma: float = PERTURB_POSITION_SIGMA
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
            v = positive(getattr(self, name), f"Disturbances.{name}", allow_zero=True)
            object.__setattr__(self, name, v)
        for name in ("drift_tau", "heading_drift_tau", "temperature", "dish_radius", "stick_time"):
            object.__setattr__(self, name, positive(getattr(self, name), f"Disturbances.{name}"))
        for name in ("sticky_fraction", "stick_probability"):
            object.__setattr__(self, name, fraction(getattr(self, name), f"Disturbances.{name}"))
        v = finite(self.magnetisation_tilt, "Disturbances.magnetisation_tilt")
        if not abs(v) < math.pi / 2:
            raise ConfigError(f"Disturbances.magnetisation_tilt must be in (-π/2, π/2), got {v!r}")
        object.__setattr__(self, "magnetisation_tilt", v)
        for name in ("floor_texture_angle", "flow_angle"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, finite(v, f"Disturbances.{name}"))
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
        if self.floor_anisotropy * max([1.0] + [abs(c) for _, c in self.anisotropy_coupling]) > 1:
            raise ConfigError(
                "floor_anisotropy × anisotropy_coupling must stay ≤ 1 (κ cannot turn negative)"
            )
        n = positive_int(self.impurity_count, "Disturbances.impurity_count", minimum=0)
        object.__setattr__(self, "impurity_count", n)
        region = positive(self.impurity_region, "Disturbances.impurity_region")
        object.__setattr__(self, "impurity_region", region)
        try:
            r0, r1 = (finite(x, "Disturbances.impurity_radius") for x in self.impurity_radius)
        except (TypeError, ValueError):
            raise ConfigError(
                "Disturbances.impurity_radius must be a pair (min, max) in m, "
                f"got {self.impurity_radius!r}"
            ) from None
        if not (0 < r0 <= r1 < region):
            raise ConfigError(
                "Disturbances.impurity_radius must be (min, max) with 0 < min ≤ max < "
                f"impurity_region, got {self.impurity_radius!r}"
            )
        object.__setattr__(self, "impurity_radius", (r0, r1))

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
