"""The eight-coil electromagnetic system: geometry, field and gradient per ampere, rotating fields.

Field model
-----------
Each of the eight iron-core electromagnets is modelled as a uniformly magnetised rod in the
*magnetic-charge* (Gilbert) picture: a positive charge ``+q_k I_k`` at the effective pole plane
just behind the tip face and a negative charge ``-q_k I_k`` one core length further back, on the
coil's axis. The flux density of a charge ``q`` at ``r0`` is ``B(p) = q (p - r0) / |p - r0|^3``
(``q`` in T·m²/A), so outside the cores the model field is exactly divergence-free and curl-free,
and it is linear in the currents (iron far from saturation), which is what eq. (1) assumes:
``B(p) = G(p) I``.

Geometry (paper §II, Fig. 1): four coils in a horizontal ring at azimuths 0/90/180/270°, four in
an upper ring at azimuths 45/135/225/315°, nominally 45° above the horizontal. The coil axes meet
at a *focus* that lies ``focus_depth`` below the dish plane ``z = 0``; the tips are
``tip_distance`` = 45 mm from the focus. A positive current makes the tip a north pole, so the
field of coil ``k`` at the centre points from the coil towards the workspace.

Four constants of the model were fitted once (by non-linear least squares, see
``tests/hardware/test_coils.py::test_default_constants_are_the_fit``) to the reference design:
the centre matrix (in mT/A) and the peak gradient ``max ∂xBx = 1.6 T/m`` at 8 A.
The core length is fixed at 100 mm. The fit gives charges ``q_ring = 4.654e-6`` and
``q_upper = 3.740e-6`` T·m²/A, a focus 4.72 mm below the dish, an effective pole plane 7.98 mm
behind the tip face (a finite pole face acts like a charge set back from it), and an upper-ring
elevation of 46.94° (the nominal 45° seen from the focus). With these the centre matrix matches
the reference to 1e-6 mT/A, ``cond(G) = 1.328``, the isotropic reach at 8 A is 33.6 mT and the
largest ``∂xBx`` is 1.6 T/m. The field is *not* uniform: over the 15 mm radius workspace the
per-amp field changes by tens of percent, which is why every matrix takes a point ``p``.

Gradients are returned as the five independent entries of the symmetric, traceless gradient
``∂B_i/∂x_j``: ``(∂xBx, ∂xBy, ∂xBz, ∂yBy, ∂yBz)`` (``∂zBz = -∂xBx - ∂yBy``).

A failed (open-circuit) coil carries no current, so its columns of ``G`` and of the gradient
matrix are zero; allocation also pins its current to zero (constraint ``"failed"``).

Examples
--------
>>> coils = EightCoilSystem()
>>> G = coils.field_matrix()
>>> G.shape, round(float(np.linalg.cond(G)), 2)
((3, 8), 1.33)
>>> t, B = rotating_field(in_plane_axis(0.0), 30.0, 10e-3, n=4)
>>> B.shape
(4, 3)
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from helixopt.core.checks import finite, positive
from helixopt.core.exceptions import ConfigError
from helixopt.hardware.system import (
    GRADIENT_ENTRIES,
    PERTURB_AXIS_SIGMA,
    PERTURB_GAIN_SIGMA,
    PERTURB_POSITION_SIGMA,
    CoilSystem,
    model_keywords,
    per_coil,
)

__all__ = [
    "EightCoilSystem",
    "N_COILS",
    "GRADIENT_ENTRIES",
    "REFERENCE_FIELD_MATRIX",
    "rodrigues",
    "rotating_field",
    "in_plane_axis",
]

N_COILS = 8


#: The reference centre matrix of the design note, in T/A (rows x, y, z; coils 1..8).
REFERENCE_FIELD_MATRIX = 1e-3 * np.array(
    [
        [-1.44, 0.0, 1.44, 0.0, -0.70, 0.70, 0.70, -0.70],
        [0.0, -1.44, 0.0, 1.44, -0.70, -0.70, 0.70, 0.70],
        [0.14, 0.14, 0.14, 0.14, -0.92, -0.92, -0.92, -0.92],
    ]
)
REFERENCE_FIELD_MATRIX.setflags(write=False)

_AZIMUTH_DEG = (0.0, 90.0, 180.0, 270.0, 45.0, 135.0, 225.0, 315.0)

# Fitted constants (see the module docstring).
_Q_RING = 4.653787e-06
_Q_UPPER = 3.740269e-06
_FOCUS_DEPTH = 4.724659e-03
_UPPER_ELEVATION = 0.8192142
_POLE_RECESS = 7.977232e-03
_CORE_LENGTH = 0.1
_TIP_DISTANCE = 45e-3


def _unit(v: ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(v, dtype=float)
    if arr.shape != (3,):
        raise ConfigError(f"{name} must be a 3-vector, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} contains NaN or Inf")
    n = float(np.linalg.norm(arr))
    if n == 0.0:
        raise ConfigError(f"{name} must be non-zero")
    return arr / n


def _nominal_geometry(
    tip_distance: float, focus_depth: float, upper_elevation: float
) -> tuple[np.ndarray, np.ndarray]:
    az = np.deg2rad(np.array(_AZIMUTH_DEG))
    el = np.array([0.0] * 4 + [upper_elevation] * 4)
    out = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    focus = np.array([0.0, 0.0, -focus_depth])
    tips = focus + tip_distance * out
    return tips, -out


@dataclass(frozen=True, eq=False, kw_only=True)
class EightCoilSystem(CoilSystem):
    """The paper's eight iron-core coils with their limits and a physical field model.

    Parameters
    ----------
    max_current, max_field, max_gradient, failed, resistance, inductance, supply_voltage
        The limits, as in :class:`~helixopt.hardware.system.CoilSystem` (defaults 8 A per coil,
        30 mT, 1.6 T/m, no failed coil, 1 Ω, 10 mH, 24 V).
    max_power : float, optional
        Total power cap in W (default none).
    workspace_radius : float, optional
        Radius of the spherical workspace around the dish centre, in m (default 15 mm).
    tip_distance, focus_depth, upper_elevation, pole_recess, core_length : float, optional
        Field-model geometry (m, m, rad, m, m); defaults are the fitted constants.
    charges : array_like of 8, optional
        Pole strength per ampere of each coil, T·m²/A (default: the fitted ring/upper values).
    tips, axes : array_like (8, 3), optional
        Explicit tip positions (m) and unit axes (pointing at the workspace), overriding the
        nominal geometry (used by :meth:`perturbed`).

    Attributes
    ----------
    n_coils : int
        Always 8.
    """

    kind: ClassVar[str] = "eight_coil"
    tip_distance: float = _TIP_DISTANCE
    focus_depth: float = _FOCUS_DEPTH
    upper_elevation: float = _UPPER_ELEVATION
    pole_recess: float = _POLE_RECESS
    core_length: float = _CORE_LENGTH
    charges: Any = field(default=None, repr=False)
    tips: Any = field(default=None, repr=False)
    axes: Any = field(default=None, repr=False)
    _poles: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        s = object.__setattr__
        self._init_limits()
        for name in ("tip_distance", "core_length"):
            s(self, name, positive(getattr(self, name), name))
        for name in ("focus_depth", "upper_elevation", "pole_recess"):
            s(self, name, finite(getattr(self, name), name))
        if self.charges is None:
            charges = np.array([_Q_RING] * 4 + [_Q_UPPER] * 4)
        else:
            charges = self.charges
        s(self, "charges", per_coil(charges, "charges", N_COILS))
        tips0, axes0 = _nominal_geometry(self.tip_distance, self.focus_depth, self.upper_elevation)
        tips = tips0 if self.tips is None else np.asarray(self.tips, dtype=float)
        axes = axes0 if self.axes is None else np.asarray(self.axes, dtype=float)
        for name, arr in (("tips", tips), ("axes", axes)):
            if arr.shape != (N_COILS, 3) or not np.all(np.isfinite(arr)):
                raise ConfigError(f"{name} must be a finite (8, 3) array, got shape {arr.shape}")
        axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
        tips = tips.copy()
        tips.setflags(write=False)
        axes.setflags(write=False)
        s(self, "tips", tips)
        s(self, "axes", axes)
        # pole positions (2, 8, 3): front (+) and back (-) charges
        front = tips - self.pole_recess * axes
        back = front - self.core_length * axes
        poles = np.stack([front, back])
        poles.setflags(write=False)
        s(self, "_poles", poles)

    # -- basic properties -----------------------------------------------------------------------
    @property
    def n_coils(self) -> int:
        """int: number of coils (8)."""
        return N_COILS

    @property
    def label(self) -> str:
        """str: a one-line name of the system and its model."""
        return "EightCoilSystem (magnetic-charge model of 8 iron-core coils)"

    def _model_dict(self) -> dict[str, Any]:
        return {
            "charges_T_m2_per_A": self.charges.tolist(),
            "tips_m": self.tips.tolist(),
            "axes": self.axes.tolist(),
            "pole_recess_m": self.pole_recess,
            "core_length_m": self.core_length,
        }

    @classmethod
    def _from_model_dict(cls, model: Mapping[str, Any]) -> dict[str, Any]:
        keys = {
            "charges_T_m2_per_A": "charges",
            "tips_m": "tips",
            "axes": "axes",
            "pole_recess_m": "pole_recess",
            "core_length_m": "core_length",
        }
        return model_keywords(model, keys, "eight_coil")

    def perturbed(
        self,
        seed: int,
        *,
        gain_sigma: float = PERTURB_GAIN_SIGMA,
        axis_sigma: float = PERTURB_AXIS_SIGMA,
        position_sigma: float = PERTURB_POSITION_SIGMA,
    ) -> EightCoilSystem:
        """A "true" system that differs from this model by random calibration errors.

        Parameters
        ----------
        seed : int
            Seed of the random draw (the same seed gives the same system).
        gain_sigma : float, optional
            Relative standard deviation of each coil's pole strength (default 5 %).
        axis_sigma : float, optional
            Standard deviation of each coil's axis tilt, in rad (default 3°).
        position_sigma : float, optional
            Standard deviation of each tip's position error per axis, in m (default 0.5 mm).

        Returns
        -------
        EightCoilSystem
            Same limits and failures, perturbed charges, tips and axes.
        """
        for name, v in (
            ("gain_sigma", gain_sigma),
            ("axis_sigma", axis_sigma),
            ("position_sigma", position_sigma),
        ):
            positive(v, name, allow_zero=True)
        rng = np.random.default_rng(seed)
        gains = self.charges * np.clip(1.0 + gain_sigma * rng.standard_normal(N_COILS), 0.2, None)
        tilt = rng.standard_normal((N_COILS, 3)) * axis_sigma
        axes = self.axes + tilt - np.sum(tilt * self.axes, axis=1, keepdims=True) * self.axes
        axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
        tips = self.tips + position_sigma * rng.standard_normal((N_COILS, 3))
        return replace(self, charges=gains, tips=tips, axes=axes)

    # -- field model ----------------------------------------------------------------------------
    def _model(self, pts: np.ndarray, jac: bool) -> tuple[np.ndarray, np.ndarray | None]:
        # r: (n, 2, 8, 3) from each pole to each point
        r = pts[:, None, None, :] - self._poles[None, :, :, :]
        d2 = np.sum(r * r, axis=-1)
        inv3 = d2**-1.5
        sign = np.array([1.0, -1.0])[None, :, None]
        w = sign * self.charges[None, None, :] * (self._healthy_mask[None, None, :])
        B = np.einsum("npk,npki->nik", w * inv3, r)
        if not jac:
            return B, None
        inv5 = inv3 / d2
        eye = np.eye(3)
        # dB_i/dx_j = q (delta_ij / r^3 - 3 r_i r_j / r^5)
        J = np.einsum("npk,ij->nijk", w * inv3, eye) - 3.0 * np.einsum(
            "npk,npki,npkj->nijk", w * inv5, r, r
        )
        return B, J


# -- rotating fields ---------------------------------------------------------------------------
def rodrigues(axis: ArrayLike, angle: float | ArrayLike) -> np.ndarray:
    """Rotation matrix about ``axis`` by ``angle`` (eq. 3).

    Parameters
    ----------
    axis : array_like (3,)
        Rotation axis (normalised internally).
    angle : float or array_like (n,)
        Rotation angle(s) in rad, right-handed about ``axis``.

    Returns
    -------
    numpy.ndarray
        (3, 3), or (n, 3, 3) for an array of angles.
    """
    e = _unit(axis, "axis")
    th = np.asarray(angle, dtype=float)
    if not np.all(np.isfinite(th)):
        raise ConfigError("angle contains NaN or Inf")
    c, s = np.cos(th)[..., None, None], np.sin(th)[..., None, None]
    K = np.array([[0.0, -e[2], e[1]], [e[2], 0.0, -e[0]], [-e[1], e[0], 0.0]])
    return c * np.eye(3) + s * K + (1.0 - c) * np.outer(e, e)


def _default_b_ini(e: np.ndarray) -> np.ndarray:
    z = np.array([0.0, 0.0, 1.0])
    v = z - np.dot(z, e) * e
    if np.linalg.norm(v) < 1e-9:  # vertical axis: start along +x
        v = np.array([1.0, 0.0, 0.0]) - e[0] * e
    return v / np.linalg.norm(v)


def rotating_field(
    axis: ArrayLike,
    frequency: float,
    magnitude: float,
    *,
    rate: float = 1000.0,
    duration: float | None = None,
    n: int | None = None,
    t0: float = 0.0,
    b_ini: ArrayLike | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Samples of a field rotating about ``axis``: ``B(t) = R(axis, 2π f t) B_ini`` (eq. 3).

    Parameters
    ----------
    axis : array_like (3,)
        Rotation axis (normalised). For a helical robot in the plane, ``in_plane_axis(angle)``.
    frequency : float
        Rotation frequency in Hz (negative reverses the sense).
    magnitude : float
        Field magnitude in T.
    rate : float, optional
        Sampling rate in Hz (default 1 kHz).
    duration : float, optional
        Length in s; gives ``round(duration * rate)`` samples. Give ``duration`` or ``n``.
    n : int, optional
        Number of samples.
    t0 : float, optional
        Time of the first sample in s; ``t = t0 + k / rate``. Using absolute times keeps the
        phase continuous across calls.
    b_ini : array_like (3,), optional
        Direction at ``t = 0`` (projected perpendicular to the axis). Default: the unit vector
        perpendicular to the axis closest to +z (exactly +z for horizontal axes; +x for a
        vertical axis).

    Returns
    -------
    t : numpy.ndarray (n,)
        Sample times in s.
    B : numpy.ndarray (n, 3)
        Field samples in T.
    """
    e = _unit(axis, "axis")
    for name, v in (("frequency", frequency), ("magnitude", magnitude), ("t0", t0)):
        if isinstance(v, bool) or not np.isfinite(float(v)):
            raise ConfigError(f"{name} must be a finite number, got {v!r}")
    if magnitude < 0:
        raise ConfigError(f"magnitude must be non-negative (in T), got {magnitude}")
    rate = positive(rate, "rate")
    if (duration is None) == (n is None):
        raise ConfigError("give exactly one of duration (s) or n (samples)")
    if n is None:
        duration = positive(duration, "duration")
        n = int(round(duration * rate))
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ConfigError(f"n must be a positive integer, got {n!r}")
    if b_ini is None:
        b0 = _default_b_ini(e)
    else:
        b = np.asarray(b_ini, dtype=float)
        if b.shape != (3,) or not np.all(np.isfinite(b)):
            raise ConfigError(f"b_ini must be a finite 3-vector, got shape {b.shape}")
        b = b - np.dot(b, e) * e
        if np.linalg.norm(b) < 1e-12:
            raise ConfigError("b_ini must not be parallel to the rotation axis")
        b0 = b / np.linalg.norm(b)
    t = float(t0) + np.arange(int(n)) / rate
    th = 2.0 * np.pi * float(frequency) * t
    # Rodrigues on b0 ⟂ e: R b0 = cos θ b0 + sin θ (e × b0)
    B = float(magnitude) * (np.cos(th)[:, None] * b0 + np.sin(th)[:, None] * np.cross(e, b0))
    return t, B


def in_plane_axis(angle: float) -> np.ndarray:
    """Horizontal unit axis at ``angle`` (rad) from +x: ``(cos a, sin a, 0)``."""
    if isinstance(angle, bool) or not np.isfinite(float(angle)):
        raise ConfigError(f"angle must be a finite number in rad, got {angle!r}")
    return np.array([np.cos(angle), np.sin(angle), 0.0])
