"""Helical microrobots: geometry, propulsion matrix (eqs. 5-6), step-out law, TS and HS presets.

Model
-----
A helix of radius ``R``, pitch ``λ`` and ``N`` turns has the helix angle
``θ = arctan(2πR/λ)`` (the angle between the filament tangent and the helix axis, as defined in
the paper §V-A) and a filament of length ``ℓ = 2πRN / sin θ``. Resistive-force theory gives the
drag per unit filament length for motion along and across the filament; Lighthill's slender-body
coefficients are used (M. J. Lighthill, *Flagellar hydrodynamics*, SIAM Review 18 (1976) 161-230,
eqs. for a helix):

    ξ∥ = 2πμ / ln(0.36 πλ / (a sin θ)),   ξ⊥ = 4πμ / (ln(0.36 πλ / (a sin θ)) + 1/2),

with ``a`` the filament radius and ``μ`` the viscosity. Integrating them along the helix gives
the axial propulsion (resistance) matrix of a single helix (Purcell, *PNAS* 94 (1997) 11307;
Abbott et al., *Int. J. Robot. Res.* 28 (2009) 1434, eq. 4):

    a = ℓ (ξ∥ cos²θ + ξ⊥ sin²θ)
    b = χ ℓ R (ξ∥ − ξ⊥) sin θ cos θ          (χ = +1 right-handed, −1 left-handed)
    c = ℓ R² (ξ∥ sin²θ + ξ⊥ cos²θ)

so that ``[F; T] = [[a, b], [b, c]] [V; ω]`` along the axis. The paper's eq. (5) is the inverse
(mobility) form of the same matrix, and eq. (6), ``V/ω = −b/a``, is the free-swimming speed per
radian. Across the axis the helix phase averages to ``a⊥ = ℓ(ξ⊥ − ½(ξ⊥ − ξ∥) sin²θ)`` and, for
tumbling about a transverse axis, the slender-body estimate ``c⊥ = a⊥ (L²/12 + R²/2)``.

Calibration
-----------
The robots swim on the dish floor. The paper notes (§V-A) that the boundary and friction make
the advancing speed differ from the bulk value; this is one factor ``wall_drag_factor`` ≥ 1 that
multiplies the axial translational drag ``a``. With the magnetic moment ``m`` it is solved in
closed form by :meth:`Robot.calibrated` from a measured step-out frequency and maximum speed:

    γ = (−b/a)_bulk / (v_max / ω_so),      m = (c − b²/(γ a)) ω_so / B_ref,

since the synchronous torque balance of a free swimmer is ``m B sin(lag) = (c − b²/a) ω`` and
step-out happens at ``sin(lag) = 1``. ``B_ref`` (default 10 mT) is the field magnitude at which
the paper's figures are taken to hold; the paper does not state it. The step-out frequency
scales with the field magnitude, ``f_so(B) = f_so · B / B_ref``. Above step-out the robot slips
(Adler equation ``dδ/dt = ω − ω_so sin δ``) and the mean rotation rate is ``ω − √(ω² − ω_so²)``,
so the mean speed is ``v_max (f/f_so − √((f/f_so)² − 1))``.

The paper gives no filament thickness; the presets take 5 µm for the twist-type screw (TS) and
3 µm for the single-helix screw (HS). Both are right-handed.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from helixopt.core.checks import finite, positive
from helixopt.core.exceptions import ConfigError

__all__ = [
    "Robot",
    "TS",
    "HS",
    "PRESETS",
    "BOLTZMANN",
    "mean_rotation_rate",
]

#: Boltzmann constant, J/K.
BOLTZMANN = 1.380649e-23


def mean_rotation_rate(omega: ArrayLike, omega_so: ArrayLike) -> NDArray[np.float64]:
    """Mean body rotation rate of a magnetic rotor driven at ``omega`` (Adler equation).

    Parameters
    ----------
    omega : array_like
        Field rotation rate, rad/s (≥ 0).
    omega_so : array_like
        Step-out rotation rate, rad/s (≥ 0).

    Returns
    -------
    ndarray
        ``omega`` below step-out, ``omega − sqrt(omega² − omega_so²)`` above, rad/s.
    """
    w = np.asarray(omega, dtype=float)
    ws = np.asarray(omega_so, dtype=float)
    slip = np.sqrt(np.maximum(w * w - ws * ws, 0.0))
    return np.where(w <= ws, w, w - slip)


@dataclass(frozen=True)
class Robot:
    """A magnetic helical microrobot (public, nominal properties).

    Parameters
    ----------
    name : str
        Label, e.g. ``"TS"``.
    length : float
        Body length L, m (used for the tumbling drag).
    radius : float
        Helix radius R, m.
    pitch : float
        Helix pitch λ, m.
    turns : float
        Number of turns N.
    filament_radius : float
        Radius of the helical filament, m (must be below ``radius``).
    viscosity : float
        Fluid viscosity μ, Pa·s (4.9 cP in the paper).
    magnetic_moment : float
        Magnitude of the magnetic moment, A·m² (perpendicular to the axis nominally).
    wall_drag_factor : float
        Multiplier (≥ 1 expected) of the axial translational drag from the floor (boundary
        effect and friction); see the module docstring.
    chirality : int
        +1 right-handed (swims along +axis when spinning positively about it), −1 left-handed.
    reference_field : float
        Field magnitude, T, at which :attr:`step_out_frequency` and :attr:`max_speed` hold.
    """

    name: str = "custom"
    length: float = 75e-6
    radius: float = 15.75e-6
    pitch: float = 30e-6
    turns: float = 2.5
    filament_radius: float = 4e-6
    viscosity: float = 4.9e-3
    magnetic_moment: float = 2e-11
    wall_drag_factor: float = 1.0
    chirality: int = 1
    reference_field: float = 10e-3

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"name must be a non-empty string, got {self.name!r}")
        for field in (
            "length",
            "radius",
            "pitch",
            "turns",
            "filament_radius",
            "viscosity",
            "magnetic_moment",
            "wall_drag_factor",
            "reference_field",
        ):
            object.__setattr__(self, field, positive(getattr(self, field), field))
        if self.filament_radius >= self.radius:
            raise ConfigError(
                f"filament_radius ({self.filament_radius:.3g} m) must be below the helix radius "
                f"({self.radius:.3g} m)"
            )
        if self.chirality not in (1, -1):
            raise ConfigError(f"chirality must be +1 or -1, got {self.chirality!r}")
        if 0.36 * math.pi * self.pitch / (self.filament_radius * math.sin(self.helix_angle)) <= 2:
            raise ConfigError(
                "filament_radius is too large for slender-body theory: need "
                "0.36·π·pitch/(filament_radius·sin θ) > 2; use a thinner filament or longer pitch"
            )

    # ------------------------------------------------------------------ construction
    @classmethod
    def preset(cls, name: str) -> Robot:
        """Return the preset ``"TS"`` or ``"HS"`` (case-insensitive).

        Raises
        ------
        ConfigError
            For an unknown name.
        """
        key = str(name).upper()
        if key not in PRESETS:
            raise ConfigError(
                f"unknown robot preset {name!r}; choose one of {sorted(PRESETS)} or build a "
                "Robot(...) / Robot.calibrated(...)"
            )
        return PRESETS[key]

    @classmethod
    def calibrated(
        cls,
        step_out_frequency: float,
        max_speed: float,
        *,
        reference_field: float = 10e-3,
        **geometry: Any,
    ) -> Robot:
        """Build a robot whose step-out frequency and maximum speed match measurements.

        Parameters
        ----------
        step_out_frequency : float
            Measured step-out frequency at ``reference_field``, Hz.
        max_speed : float
            Measured speed at step-out, m/s.
        reference_field : float, optional
            Field magnitude of the measurement, T.
        **geometry
            Any other :class:`Robot` field except ``magnetic_moment`` and ``wall_drag_factor``.

        Returns
        -------
        Robot

        Raises
        ------
        ConfigError
            If the geometry swims slower in bulk than measured (the floor factor would be < 1),
            or an argument is invalid.
        """
        f_so = positive(step_out_frequency, "step_out_frequency")
        v_max = positive(max_speed, "max_speed")
        for bad in ("magnetic_moment", "wall_drag_factor"):
            if bad in geometry:
                raise ConfigError(f"{bad} is solved by Robot.calibrated; do not pass it")
        unknown = set(geometry) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ConfigError(f"unknown Robot field(s) {sorted(unknown)}")
        base = cls(reference_field=reference_field, **geometry)
        omega_so = 2 * math.pi * f_so
        bulk_per_rad = abs(base._b_raw) / base._a_raw
        target_per_rad = v_max / omega_so
        gamma = bulk_per_rad / target_per_rad
        if gamma < 1.0:
            raise ConfigError(
                f"the geometry swims {bulk_per_rad * 2e6 * math.pi:.3g} µm/rev in bulk, below the "
                f"requested {target_per_rad * 2e6 * math.pi:.3g} µm/rev; the floor can only slow "
                "it: check max_speed, pitch or filament_radius"
            )
        c_eff = base._c_raw - base._b_raw**2 / (gamma * base._a_raw)
        moment = c_eff * omega_so / base.reference_field
        return dataclasses.replace(base, wall_drag_factor=gamma, magnetic_moment=moment)

    def to_dict(self) -> dict[str, Any]:
        """The fields as a plain dict (SI units), for TOML/JSON."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Robot:
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`ConfigError`."""
        unknown = set(data) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ConfigError(f"unknown Robot field(s) {sorted(unknown)}")
        return cls(**data)

    # ------------------------------------------------------------------ geometry
    @property
    def helix_angle(self) -> float:
        """Helix angle θ = arctan(2πR/λ), rad."""
        return math.atan(2 * math.pi * self.radius / self.pitch)

    @property
    def filament_length(self) -> float:
        """Arc length of the helical filament, m."""
        return 2 * math.pi * self.radius * self.turns / math.sin(self.helix_angle)

    @property
    def drag_coefficients(self) -> tuple[float, float]:
        """Lighthill's resistive-force coefficients (ξ∥, ξ⊥), N·s/m²."""
        lnq = math.log(
            0.36 * math.pi * self.pitch / (self.filament_radius * math.sin(self.helix_angle))
        )
        xi_par = 2 * math.pi * self.viscosity / lnq
        xi_perp = 4 * math.pi * self.viscosity / (lnq + 0.5)
        return xi_par, xi_perp

    @property
    def _a_raw(self) -> float:
        xa, xp = self.drag_coefficients
        th = self.helix_angle
        return self.filament_length * (xa * math.cos(th) ** 2 + xp * math.sin(th) ** 2)

    @property
    def _b_raw(self) -> float:
        xa, xp = self.drag_coefficients
        th = self.helix_angle
        return (
            self.chirality
            * self.filament_length
            * self.radius
            * (xa - xp)
            * math.sin(th)
            * math.cos(th)
        )

    @property
    def _c_raw(self) -> float:
        xa, xp = self.drag_coefficients
        th = self.helix_angle
        return (
            self.filament_length
            * self.radius**2
            * (xa * math.sin(th) ** 2 + xp * math.cos(th) ** 2)
        )

    # ------------------------------------------------------------------ propulsion matrix
    def resistance_matrix(self) -> NDArray[np.float64]:
        """Axial resistance matrix ``[[a, b], [b, c]]`` with the floor factor on ``a``.

        Returns
        -------
        ndarray (2, 2)
            Maps (V in m/s, ω in rad/s) to (F in N, T in N·m) along the axis.
        """
        return np.array(
            [[self.wall_drag_factor * self._a_raw, self._b_raw], [self._b_raw, self._c_raw]]
        )

    def mobility_matrix(self) -> NDArray[np.float64]:
        """Axial mobility matrix, the paper's eq. (5): (F, T) -> (V, ω)."""
        return np.asarray(np.linalg.inv(self.resistance_matrix()), dtype=np.float64)

    def transverse_drag(self) -> tuple[float, float]:
        """Transverse translational drag a⊥ (N·s/m) and tumbling drag c⊥ (N·m·s)."""
        xa, xp = self.drag_coefficients
        a_perp = self.filament_length * (xp - 0.5 * (xp - xa) * math.sin(self.helix_angle) ** 2)
        c_perp = a_perp * (self.length**2 / 12 + self.radius**2 / 2)
        return a_perp, c_perp

    def resistance_6x6(self) -> NDArray[np.float64]:
        """Body-frame 6×6 resistance matrix, body x along the helix axis.

        Rows/columns are (Vx, Vy, Vz, ωx, ωy, ωz); only the axial coupling ``b`` is kept
        (the transverse couplings of a helix average out over a turn).
        """
        a, b, c = self.wall_drag_factor * self._a_raw, self._b_raw, self._c_raw
        a_perp, c_perp = self.transverse_drag()
        r = np.diag([a, a_perp, a_perp, c, c_perp, c_perp]).astype(float)
        r[0, 3] = r[3, 0] = b
        return r

    @property
    def effective_rotational_drag(self) -> float:
        """Torque per rotation rate of a free swimmer, ``c − b²/a``, N·m·s."""
        a, b, c = self.wall_drag_factor * self._a_raw, self._b_raw, self._c_raw
        return c - b * b / a

    @property
    def distance_per_radian(self) -> float:
        """Free-swimming advance per radian of rotation, ``|b|/a`` (eq. 6), m/rad."""
        return abs(self._b_raw) / (self.wall_drag_factor * self._a_raw)

    @property
    def distance_per_revolution(self) -> float:
        """Advance per revolution, m."""
        return 2 * math.pi * self.distance_per_radian

    # ------------------------------------------------------------------ step-out
    def step_out_rate(self, field: float | None = None, tilt: float = 0.0) -> float:
        """Step-out rotation rate ω_so = m B cos(tilt) / (c − b²/a), rad/s.

        Parameters
        ----------
        field : float, optional
            Field magnitude, T (default :attr:`reference_field`).
        tilt : float, optional
            Tilt of the moment out of the plane perpendicular to the axis, rad.
        """
        b_mag = self.reference_field if field is None else positive(field, "field", allow_zero=True)
        tilt = finite(tilt, "tilt")
        return self.magnetic_moment * b_mag * math.cos(tilt) / self.effective_rotational_drag

    @property
    def step_out_frequency(self) -> float:
        """Step-out frequency at :attr:`reference_field`, Hz."""
        return self.step_out_rate() / (2 * math.pi)

    @property
    def max_speed(self) -> float:
        """Speed at step-out at :attr:`reference_field`, m/s."""
        return self.distance_per_radian * self.step_out_rate()

    def mean_speed(
        self, frequency: ArrayLike, field: float | None = None, *, tilt: float = 0.0
    ) -> NDArray[np.float64]:
        """Mean free-swimming speed against field rotation frequency (the step-out law).

        Parameters
        ----------
        frequency : array_like
            Field rotation frequency, Hz (≥ 0).
        field : float, optional
            Field magnitude, T (default :attr:`reference_field`).
        tilt : float, optional
            Moment tilt, rad (lowers the step-out by cos(tilt)).

        Returns
        -------
        ndarray
            Speed, m/s: linear up to step-out, ``v_max (r − √(r² − 1))`` above, r = f/f_so.
        """
        f = np.asarray(frequency, dtype=float)
        if not np.all(np.isfinite(f)) or np.any(f < 0):
            raise ConfigError("frequency must be finite and ≥ 0 Hz")
        ws = self.step_out_rate(field, tilt)
        return self.distance_per_radian * mean_rotation_rate(2 * math.pi * f, ws)

    def wobble_angle(self, frequency: float, tilt: float, field: float | None = None) -> float:
        """Cone half-angle of the axis precession for a moment tilted by ``tilt``, rad.

        In the frame rotating with the field the synchronous robot is at rest; the transverse
        torque balance ``m B sin(tilt − β) = ω (c⊥ − c_eff) sin β cos β`` fixes the angle β
        between the body axis and the field's rotation axis: β → tilt at low frequency (the
        moment lies in the field plane and the axis wobbles) and β → 0 at high frequency
        (Mahoney et al., *Appl. Phys. Lett.* 99 (2011) 134103, qualitatively).

        Parameters
        ----------
        frequency : float
            Field rotation frequency, Hz (≥ 0).
        tilt : float
            Moment tilt towards the axis, rad, ``|tilt|`` < π/2.
        field : float, optional
            Field magnitude, T.
        """
        b_mag = self.reference_field if field is None else positive(field, "field", allow_zero=True)
        tilt = finite(tilt, "tilt")
        psi = abs(tilt)
        if psi == 0.0 or b_mag == 0.0:
            return 0.0
        omega = 2 * math.pi * positive(frequency, "frequency", allow_zero=True)
        k = omega * (self.transverse_drag()[1] - self.effective_rotational_drag)
        mb = self.magnetic_moment * b_mag

        def g(beta: float) -> float:
            return mb * math.sin(psi - beta) - k * math.sin(beta) * math.cos(beta)

        lo, hi = 0.0, psi
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if g(mid) > 0:
                lo = mid
            else:
                hi = mid
        return math.copysign(0.5 * (lo + hi), tilt)

    # ------------------------------------------------------------------ thermal
    def diffusion(self, temperature: float = 298.15) -> tuple[float, float, float]:
        """Brownian diffusion coefficients from the mobility (Stokes-Einstein).

        Returns
        -------
        tuple of float
            (D along the axis m²/s, D across the axis m²/s, rotational D about the vertical
            rad²/s).
        """
        kt = BOLTZMANN * positive(temperature, "temperature")
        mob = self.mobility_matrix()
        a_perp, c_perp = self.transverse_drag()
        return kt * mob[0, 0], kt / a_perp, kt / c_perp

    def summary(self) -> str:
        """A one-line human-readable description (µm, Hz, µm/s)."""
        return (
            f"{self.name}: L={self.length * 1e6:.2f} µm R={self.radius * 1e6:.2f} µm "
            f"λ={self.pitch * 1e6:.2f} µm N={self.turns:g} θ={math.degrees(self.helix_angle):.1f}° "
            f"f_so={self.step_out_frequency:.2f} Hz v_max={self.max_speed * 1e6:.1f} µm/s "
            f"({self.distance_per_revolution * 1e6:.2f} µm/rev) at "
            f"{self.reference_field * 1e3:.3g} mT"
        )


#: Twist-type screw, calibrated to the paper's 30 Hz / 272 µm/s (§V-A).
TS: Robot = Robot.calibrated(30.0, 272e-6, name="TS", filament_radius=5e-6)
#: Single-helix-type screw, calibrated to the paper's 25 Hz / 144.6 µm/s (§V-A).
HS: Robot = Robot.calibrated(25.0, 144.6e-6, name="HS", filament_radius=3e-6)

#: Presets by name.
PRESETS: dict[str, Robot] = {"TS": TS, "HS": HS}
