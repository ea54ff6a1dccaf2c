"""The shared argument checks, and the one angle wrap.

Every public function and dataclass of helixopt checks its arguments with these helpers, so a bad
value always gets the same kind of message: a :class:`~helixopt.core.exceptions.ConfigError`
(a ``ValueError``) that names the argument, says what was expected and shows what was given.
The argument order is always ``(value, name)``. Numbers must be real numbers: a string such as
``"3"`` or a bool is refused, never converted.
"""

from __future__ import annotations

import math
from numbers import Integral, Real
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from helixopt.core.exceptions import ConfigError

__all__ = ["finite", "fraction", "positive", "positive_int", "wrap_angle"]

_PI = math.pi
_TWO_PI = 2.0 * math.pi


def _real(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, Real | np.floating | np.integer):
        raise ConfigError(f"{name} must be a real number, got {value!r}")
    return float(value)


def finite(value: Any, name: str) -> float:
    """Check that ``value`` is a finite real number.

    Parameters
    ----------
    value : object
        The value to check.
    name : str
        The argument's name, for the message.

    Returns
    -------
    float
        ``value`` as a float.

    Raises
    ------
    ConfigError
        If ``value`` is not a real number (strings and bools included) or is NaN or infinite.
    """
    v = _real(value, name)
    if not math.isfinite(v):
        raise ConfigError(f"{name} must be finite, got {value!r}")
    return v


def positive(value: Any, name: str, *, allow_zero: bool = False) -> float:
    """Check that ``value`` is a finite real number > 0 (or ≥ 0 with ``allow_zero``).

    Parameters
    ----------
    value : object
        The value to check.
    name : str
        The argument's name, for the message.
    allow_zero : bool, optional
        Accept 0 (default False).

    Returns
    -------
    float
        ``value`` as a float.

    Raises
    ------
    ConfigError
        If ``value`` is not a finite real number of the right sign.
    """
    v = finite(value, name)
    if v < 0.0 or (v == 0.0 and not allow_zero):
        bound = "≥ 0" if allow_zero else "> 0"
        raise ConfigError(f"{name} must be {bound}, got {value!r}")
    return v


def fraction(value: Any, name: str) -> float:
    """Check that ``value`` is a real number in [0, 1].

    Parameters
    ----------
    value : object
        The value to check.
    name : str
        The argument's name, for the message.

    Returns
    -------
    float
        ``value`` as a float.

    Raises
    ------
    ConfigError
        If ``value`` is not a real number in [0, 1].
    """
    v = finite(value, name)
    if not 0.0 <= v <= 1.0:
        raise ConfigError(f"{name} must lie in [0, 1], got {value!r}")
    return v


def positive_int(value: Any, name: str, *, minimum: int = 1) -> int:
    """Check that ``value`` is an integer ≥ ``minimum``.

    Parameters
    ----------
    value : object
        The value to check.
    name : str
        The argument's name, for the message.
    minimum : int, optional
        The smallest accepted value (default 1).

    Returns
    -------
    int
        ``value`` as an int.

    Raises
    ------
    ConfigError
        If ``value`` is not an integer (bools and floats such as 3.0 included) or is too small.
    """
    if isinstance(value, bool) or not isinstance(value, Integral | np.integer):
        raise ConfigError(f"{name} must be an integer ≥ {minimum}, got {value!r}")
    if int(value) < minimum:
        raise ConfigError(f"{name} must be an integer ≥ {minimum}, got {value!r}")
    return int(value)


def wrap_angle(angle: ArrayLike) -> Any:
    """Wrap angles to the interval (−π, π].

    This is helixopt's one angle wrap: every heading, field angle and angle error lies in
    (−π, π], the paper's range for U and Y (§IV-C).

    Parameters
    ----------
    angle : float or array_like
        Angles, rad.

    Returns
    -------
    float or numpy.ndarray
        The same angles in (−π, π] (a float for scalar input).
    """
    if type(angle) is float:  # the per-tick case, checked first (a type test is the cheapest)
        return _PI - (_PI - angle) % _TWO_PI
    if isinstance(angle, (float, int)):
        return _PI - (_PI - float(angle)) % _TWO_PI
    a = np.asarray(angle, dtype=float)
    out = np.pi - np.mod(np.pi - a, _TWO_PI)
    return float(out) if out.ndim == 0 else out
