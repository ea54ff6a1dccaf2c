"""Physical quantities at the edges: parse ``"30 mT"``-style strings into SI floats.

helixopt computes in SI (m, s, T, A, rad, Pa·s) everywhere. Units appear only where people read
or write numbers: problem cards, plots and reports. :func:`parse_quantity` turns a card value into
SI and rejects a unit of the wrong dimension with an error naming the key.

Examples
--------
>>> parse_quantity("30 mT", "magnetic_flux_density")
0.03
>>> parse_quantity("1.6 T/m", "field_gradient")
1.6
>>> parse_quantity("45 deg", "angle")  # doctest: +ELLIPSIS
0.785398...
"""

from __future__ import annotations

import math
import re
from decimal import Decimal

from helixopt.core.exceptions import ConfigError

__all__ = [
    "UNITS",
    "SI_UNITS",
    "parse_quantity",
    "format_quantity",
    "show_quantity",
    "show_written",
]

#: Known units by dimension: unit symbol -> factor to SI.
UNITS: dict[str, dict[str, float]] = {
    "magnetic_flux_density": {"T": 1.0, "mT": 1e-3, "uT": 1e-6, "µT": 1e-6, "G": 1e-4},
    "field_gradient": {"T/m": 1.0, "mT/m": 1e-3, "mT/mm": 1.0, "G/cm": 1e-2},
    "current": {"A": 1.0, "mA": 1e-3},
    "current_rate": {"A/s": 1.0, "A/ms": 1e3},
    "resistance": {"Ohm": 1.0, "ohm": 1.0, "Ω": 1.0, "mOhm": 1e-3},
    "inductance": {"H": 1.0, "mH": 1e-3, "uH": 1e-6},
    "length": {"m": 1.0, "mm": 1e-3, "um": 1e-6, "µm": 1e-6, "nm": 1e-9},
    "speed": {"m/s": 1.0, "mm/s": 1e-3, "um/s": 1e-6, "µm/s": 1e-6},
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "min": 60.0},
    "frequency": {"Hz": 1.0, "kHz": 1e3, "rad/s": 1.0 / (2.0 * math.pi)},
    "angle": {"rad": 1.0, "deg": math.pi / 180.0, "°": math.pi / 180.0},
    "voltage": {"V": 1.0, "mV": 1e-3},
    "power": {"W": 1.0, "kW": 1e3, "mW": 1e-3},
    "density": {"kg/m^3": 1.0, "kg/m3": 1.0, "kg/m³": 1.0, "g/cm^3": 1e3, "g/cm3": 1e3},
    "viscosity": {"Pa s": 1.0, "Pa*s": 1.0, "Pa·s": 1.0, "mPa s": 1e-3, "cP": 1e-3},
    "dimensionless": {"": 1.0, "1": 1.0, "%": 1e-2},
}

_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_QUANTITY = re.compile(rf"^\s*({_NUMBER})\s*(.*?)\s*$")


def parse_quantity(value: object, dimension: str, *, key: str = "value") -> float:
    """Convert ``"<number> <unit>"`` into an SI float.

    Parameters
    ----------
    value : str or float
        A string with a unit, e.g. ``"30 mT"``. A bare number is accepted only for the
        ``"dimensionless"`` dimension, so a card cannot silently mean mT where T is read.
    dimension : str
        A key of :data:`UNITS`.
    key : str, optional
        The card key or argument name, used in error messages.

    Returns
    -------
    float
        The value in SI units.

    Raises
    ------
    ConfigError
        A bare number where a unit is needed, an unknown unit, or a unit of another dimension.
    """
    if dimension not in UNITS:
        raise ConfigError(f"unknown dimension {dimension!r}; known: {', '.join(UNITS)}")
    table = UNITS[dimension]
    if isinstance(value, bool):
        raise ConfigError(f"{key}: expected a {dimension.replace('_', ' ')}, got {value!r}")
    if isinstance(value, int | float):
        if dimension == "dimensionless":
            return float(value)
        units = ", ".join(u for u in table if u)
        raise ConfigError(
            f"{key}: {value!r} has no unit; write it as a string with one of: {units} "
            f'(e.g. "{value} {next(iter(table))}")'
        )
    if not isinstance(value, str):
        raise ConfigError(f"{key}: expected a quantity string like '30 mT', got {value!r}")
    match = _QUANTITY.match(value)
    if match is None:
        raise ConfigError(f"{key}: cannot read {value!r} as '<number> <unit>'")
    number, unit = match.group(1), match.group(2)
    if unit in table:
        # decimal arithmetic, so "40 um" is exactly the float 4e-05 (40 * 1e-6 is not)
        return float(Decimal(number) * Decimal(repr(table[unit])))
    other = [dim for dim, units in UNITS.items() if unit in units]
    hint = f" ({unit!r} is a unit of {other[0].replace('_', ' ')})" if other else ""
    units = ", ".join(u for u in table if u) or "no unit"
    raise ConfigError(
        f"{key}: {value!r} is not a {dimension.replace('_', ' ')}{hint}; use one of: {units}"
    )


def format_quantity(value: float, unit: str, dimension: str, *, digits: int = 4) -> str:
    """Format an SI value in a display unit, e.g. ``format_quantity(0.03, "mT", ...)``.

    Parameters
    ----------
    value : float
        Value in SI units.
    unit : str
        A unit of ``dimension`` in :data:`UNITS`.
    dimension : str
        A key of :data:`UNITS`.
    digits : int, optional
        Significant digits.

    Returns
    -------
    str
        E.g. ``"30 mT"``.
    """
    factor = UNITS[dimension][unit]
    return f"{value / factor:.{digits}g} {unit}".strip()


#: The SI unit (factor 1) of each dimension, e.g. ``"angle" -> "rad"``.
SI_UNITS: dict[str, str] = {
    dim: next(u for u, f in units.items() if f == 1.0) for dim, units in UNITS.items()
}


def show_quantity(
    value: object, dimension: str, unit: str | None = None, *, digits: int = 6
) -> str:
    """Show an SI value (or a nested tuple/list of them) in a display unit, with the unit.

    Parameters
    ----------
    value : float, sequence of float, or None
        SI value(s).
    dimension : str
        A key of :data:`UNITS`.
    unit : str, optional
        Display unit of ``dimension`` (default: the SI unit).
    digits : int, optional
        Significant digits.

    Returns
    -------
    str
        E.g. ``"15 deg"``, ``"[1, 3] s"``, ``"[(0, 90), (90, -45)] deg"``; ``"None"`` for None.

    Examples
    --------
    >>> show_quantity(0.2617993877991494, "angle", "deg")
    '15 deg'
    >>> show_quantity((1.0, 3.0), "time")
    '[1, 3] s'
    """
    if value is None:
        return "None"
    unit = SI_UNITS[dimension] if unit is None else unit
    factor = UNITS[dimension][unit]

    def fmt(v: object) -> str:
        if isinstance(v, tuple | list):
            inner = ", ".join(fmt(x) for x in v)
            return f"({inner})" if isinstance(v, tuple) else f"[{inner}]"
        return f"{float(v) / factor:.{digits}g}"  # type: ignore[arg-type]

    if isinstance(value, tuple | list):
        return f"[{', '.join(fmt(v) for v in value)}] {unit}".rstrip()
    return f"{fmt(value)} {unit}".rstrip()


def show_written(value: object) -> str:
    """Show a card value exactly as the card wrote it (``"15 deg"`` -> ``15 deg``)."""
    if isinstance(value, str):
        return value
    if isinstance(value, list):
        return "[" + ", ".join(show_written(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {show_written(v)}" for k, v in value.items()) + "}"
    return repr(value)
