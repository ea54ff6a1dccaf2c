"""Controller classes of VRFT: C(z, θ) = Σ θ_i β_i(z), linear in θ.

:class:`ExtendedPID` is the paper's class (eq. 23); :class:`LinearBasis` takes any list of
discrete transfer functions. Both give their basis elements as polynomials in z, their
frequency responses and the controller for a θ as a ``control.TransferFunction``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import control
import numpy as np
from numpy.typing import ArrayLike

from helixopt.core.checks import positive_int
from helixopt.core.exceptions import ConfigError, TimebaseError
from helixopt.core.polynomials import basis_sum
from helixopt.datadriven.vrft_signals import Poly, tf_polys

__all__ = ["ExtendedPID", "LinearBasis"]


class Basis:
    """Common behaviour of controller classes linear in θ."""

    names: tuple[str, ...]
    integrator: bool = False
    supports_zero_location: bool = False

    @property
    def n_params(self) -> int:
        """int: number of parameters θ."""
        return len(self.names)

    def polys(self) -> list[tuple[Poly, Poly]]:  # pragma: no cover - abstract
        raise NotImplementedError

    def check_dt(self, dt: float) -> None:
        """Raise :class:`TimebaseError` if an element's timebase differs from ``dt``."""

    def frequency_response(self, w: np.ndarray) -> np.ndarray:
        """β_i(e^{jw}) at normalised frequencies ``w`` (rad/sample), shape (len(w), p)."""
        z = np.exp(1j * np.asarray(w, dtype=float))
        return np.column_stack([np.polyval(n, z) / np.polyval(d, z) for n, d in self.polys()])

    def controller(self, theta: ArrayLike, dt: float) -> control.TransferFunction:
        """C(z, θ) = Σ θ_i β_i(z) as a discrete ``control.TransferFunction``.

        Parameters
        ----------
        theta : array_like, shape (p,)
            Parameters.
        dt : float
            Sampling time in s.

        Returns
        -------
        control.TransferFunction
        """
        theta = np.asarray(theta, dtype=float).reshape(-1)
        if theta.size != self.n_params:
            raise ConfigError(f"theta needs {self.n_params} entries, got {theta.size}")
        num, den = basis_sum(self.polys(), theta)  # over the distinct denominators' product
        return control.tf(num, den, dt)


@dataclass(frozen=True)
class ExtendedPID(Basis):
    """The extended PID class of eq. 23: C(z) = Σ_{i=0..n} χ_i z⁻ⁱ / (1 − z⁻¹).

    Equivalently u_t = u_{t−1} + Σ χ_i e_{t−i}; θ = (χ₀, …, χ_n). Order 1 is a PI, order 2 a
    PID with filtered-free derivative.

    Parameters
    ----------
    order : int, optional
        n ≥ 1 (default 1).
    """

    order: int = 1
    names: tuple[str, ...] = field(init=False)
    integrator: bool = field(default=True, init=False)
    supports_zero_location: bool = field(default=True, init=False)

    def __post_init__(self) -> None:
        n = positive_int(self.order, "ExtendedPID order")
        object.__setattr__(self, "names", tuple(f"chi_{i}" for i in range(n + 1)))

    def polys(self) -> list[tuple[Poly, Poly]]:
        """Basis elements z^{n−i} / (z^{n−1}(z − 1)) as (num, den) in powers of z."""
        n = self.order
        den = np.polymul([1.0, -1.0], np.r_[1.0, np.zeros(n - 1)])
        return [(np.r_[1.0, np.zeros(n - i)], den) for i in range(n + 1)]

    def elements(self, dt: float | bool = True) -> list[control.TransferFunction]:
        """The basis as ``control.TransferFunction`` objects with timebase ``dt``."""
        return [control.tf(n, d, dt) for n, d in self.polys()]


class LinearBasis(Basis):
    """A general controller class C(z, θ) = Σ θ_i β_i(z) from discrete transfer functions.

    Parameters
    ----------
    elements : sequence of control.TransferFunction
        Proper, SISO, discrete basis elements (all with the data's ``dt``, or ``dt=True``).
    names : sequence of str, optional
        Parameter names (default ``theta_0``, …).
    """

    def __init__(
        self,
        elements: Sequence[control.TransferFunction],
        names: Sequence[str] | None = None,
    ) -> None:
        elements = list(elements)
        if not elements:
            raise ConfigError("controller basis must contain at least one transfer function")
        self._elements = tuple(elements)
        self._polys = []
        for k, g in enumerate(elements):
            if not isinstance(g, control.TransferFunction):
                raise ConfigError(
                    f"controller basis element {k} must be a control.TransferFunction, "
                    f"got {type(g).__name__}"
                )
            if g.ninputs != 1 or g.noutputs != 1:
                raise ConfigError(f"controller basis element {k} must be SISO")
            if not control.isdtime(g, strict=True) and g.dt is not True:
                raise TimebaseError(
                    f"controller basis element {k} is continuous-time; give discrete elements"
                )
            num, den = tf_polys(g)
            if len(num) > len(den):
                raise ConfigError(f"controller basis element {k} is improper (non-causal)")
            self._polys.append((num, den))
        self.names = (
            tuple(names) if names is not None else tuple(f"theta_{i}" for i in range(len(elements)))
        )
        if len(self.names) != len(elements):
            raise ConfigError("names must have one entry per basis element")
        self.integrator = all(np.isclose(np.polyval(d, 1.0), 0.0) for _, d in self._polys)

    def polys(self) -> list[tuple[Poly, Poly]]:
        """Basis elements as (num, den) in powers of z."""
        return list(self._polys)

    def check_dt(self, dt: float) -> None:
        """Raise :class:`TimebaseError` if an element's timebase differs from ``dt``."""
        for k, g in enumerate(self._elements):
            if g.dt is not True and not math.isclose(float(g.dt), dt, rel_tol=1e-9):
                raise TimebaseError(
                    f"controller basis element {k} has dt={g.dt} s but the data have dt={dt} s"
                )

    def __repr__(self) -> str:
        return f"LinearBasis({len(self._elements)} elements, names={self.names})"


def as_basis(controller: Any) -> Basis:
    if isinstance(controller, Basis):
        return controller
    if isinstance(controller, control.TransferFunction):
        return LinearBasis([controller])
    if isinstance(controller, Sequence) and not isinstance(controller, str):
        return LinearBasis(controller)
    raise ConfigError(
        "controller must be ExtendedPID(order=n), a LinearBasis or a list of "
        f"control.TransferFunction basis elements, got {type(controller).__name__}"
    )
