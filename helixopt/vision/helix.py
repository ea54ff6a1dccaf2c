"""The helix a microscope sees: checked geometry and the wire's centre line in the body frame.

Shared by the tracker (its expected silhouette) and the simulated microscope
(:mod:`helixopt.sim.microscope`, which draws it). Lengths in m, angles in rad.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from helixopt.core.checks import positive
from helixopt.core.exceptions import ConfigError

__all__ = [
    "DEFAULT_GEOMETRY",
    "check_point",
    "helix_axial_points",
    "helix_body_points",
    "helix_geometry",
]

#: The paper's TS robot (§V-A): L = 75 µm, R = 15.75 µm, pitch 30 µm, 2.5 turns, wire 4 µm.
DEFAULT_GEOMETRY = {
    "length": 75e-6,
    "radius": 15.75e-6,
    "pitch": 30e-6,
    "turns": 2.5,
    "wire_radius": 4e-6,
}

#: Relative mismatch accepted between the length and pitch × turns (the helix spans its whole
#: length); a larger one is an inconsistent geometry.
LENGTH_TOLERANCE = 0.02


def check_point(value: Any, name: str) -> tuple[float, float]:
    """Check that ``value`` is a finite pair ``(x, y)`` in m and return it as floats.

    Raises
    ------
    ConfigError
        If ``value`` is not two finite numbers.
    """
    if isinstance(value, str | bytes):
        raise ConfigError(f"{name} must be a pair (x, y) in m, got {value!r}")
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a pair (x, y) in m, got {value!r}") from None
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} must be a finite pair (x, y) in m, got {value!r}")
    return float(arr[0]), float(arr[1])


def helix_geometry(length: Any, radius: Any, pitch: Any, turns: Any, wire_radius: Any) -> dict:
    """Check a helix's length, radius, pitch (m), turns and wire radius (m); return them.

    Raises
    ------
    ConfigError
        If a value is not a positive number, or the length differs from pitch × turns by more
        than :data:`LENGTH_TOLERANCE`.
    """
    g = {
        "length": positive(length, "length"),
        "radius": positive(radius, "radius"),
        "pitch": positive(pitch, "pitch"),
        "turns": positive(turns, "turns"),
        "wire_radius": positive(wire_radius, "wire_radius"),
    }
    span = g["pitch"] * g["turns"]
    if abs(span - g["length"]) > LENGTH_TOLERANCE * g["length"]:
        raise ConfigError(
            f"length ({g['length'] * 1e6:.2f} µm) must equal pitch × turns "
            f"({g['pitch'] * 1e6:.2f} µm × {g['turns']:g} = {span * 1e6:.2f} µm) within 2 %; "
            "pass a consistent helix (the helix spans its whole length)"
        )
    return g


def helix_axial_points(
    geometry: dict, n_per_turn: int = 48
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Axial positions ``s`` (m) of the centre line's points and their angle ``2πs/λ`` (rad).

    The part of :func:`helix_body_points` that does not depend on the phase (a renderer computes
    it once per geometry); ``angle + phase`` is that function's angle to the bit.
    """
    L, lam = geometry["length"], geometry["pitch"]
    n = max(16, int(math.ceil(geometry["turns"] * n_per_turn)) + 1)
    s = np.linspace(-0.5 * L, 0.5 * L, n)
    return s, 2.0 * math.pi * s / lam


def helix_body_points(
    geometry: dict,
    phase: float,
    n_per_turn: int = 48,
    *,
    axial: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Centre line of the helix wire in the body frame (m): axial s, lateral l, depth z.

    ``axial`` is :func:`helix_axial_points` of ``geometry`` (and ``n_per_turn``), for a caller
    that keeps it across calls; by default it is computed here.
    """
    R = geometry["radius"]
    s, ang = helix_axial_points(geometry, n_per_turn) if axial is None else axial
    ang = ang + phase
    return s, R * np.cos(ang), R * np.sin(ang)
