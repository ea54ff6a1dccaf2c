"""A coil system whose actuation matrix is a polynomial in position (fitted from measurements).

``G(p) = Σ_f C_f φ_f(ξ)`` and ``B_off(p) = Σ_f O_f φ_f(ξ)`` with the monomials ``φ_f`` of total
degree ``<= degree`` in the scaled coordinates ``ξ = (p - centre) / scale``. Linear in the
currents, smooth, with an analytic gradient; it is what
:func:`helixopt.hardware.fitting.fit_system` returns for ``model="matrix"``. The workspace is the
box of the measurements it was fitted to (no extrapolation).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from itertools import product
from typing import Any, ClassVar

import numpy as np

from helixopt.core.checks import positive, positive_int
from helixopt.core.exceptions import ConfigError
from helixopt.hardware.system import PERTURB_GAIN_SIGMA, CoilSystem, model_keywords

__all__ = ["PolynomialFieldSystem", "monomials", "features"]


def monomials(degree: int) -> np.ndarray:
    """Exponents (F, 3) of the monomials of total degree ``<= degree`` in 3 variables."""
    exps = [e for e in product(range(degree + 1), repeat=3) if sum(e) <= degree]
    return np.array(sorted(exps, key=lambda e: (sum(e), e[::-1])), dtype=int)


def features(xi: np.ndarray, exps: np.ndarray, jac: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """Monomials (n, F) at scaled points (n, 3) and, if ``jac``, their ξ-gradients (n, F, 3)."""
    powers = xi[:, None, :] ** exps[None, :, :]  # (n, F, 3)
    phi = np.prod(powers, axis=2)
    if not jac:
        return phi, None
    grad = np.zeros(phi.shape + (3,))
    for a in range(3):
        e = exps[:, a]
        lower = np.where(e > 0, xi[:, None, a] ** np.maximum(e - 1, 0)[None, :], 0.0)
        others = np.prod(np.delete(powers, a, axis=2), axis=2)
        grad[..., a] = e[None, :] * lower * others
    return phi, grad


@dataclass(frozen=True, eq=False, kw_only=True)
class PolynomialFieldSystem(CoilSystem):
    """Actuation matrix (and background field) as polynomials in position.

    Parameters
    ----------
    degree : int
        Total degree of the polynomials.
    centre : array_like (3,)
        Centre of the scaled coordinates, m.
    scale : float
        Length scale of the scaled coordinates, m.
    coeff : array_like (3, N, F)
        Coefficients of ``G`` in T/A (F monomials in :func:`monomials` order).
    offset_coeff : array_like (3, F), optional
        Coefficients of the background field in T.
    name : str, optional
        System name.
    max_current, ..., workspace_box
        The limits, as in :class:`~helixopt.hardware.system.CoilSystem`.
    """

    kind: ClassVar[str] = "polynomial"
    degree: int = 1
    centre: Any = field(default=(0.0, 0.0, 0.0), repr=False)
    scale: float = 0.01
    coeff: Any = field(default=None, repr=False)
    offset_coeff: Any = field(default=None, repr=False)
    name: str = "fitted actuation-matrix polynomial"
    workspace_radius: float | None = None
    _exps: np.ndarray = field(init=False, repr=False)  # the monomials' exponents (F, 3)

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "degree", positive_int(self.degree, "degree", minimum=0))
        s(self, "scale", positive(self.scale, "scale"))
        exps = monomials(self.degree)
        centre = np.array(self.centre, dtype=float)
        C = np.array(self.coeff, dtype=float)
        if centre.shape != (3,) or not np.all(np.isfinite(centre)):
            raise ConfigError(f"centre must be a finite 3-vector in m, got {centre.shape}")
        if C.ndim != 3 or C.shape[0] != 3 or C.shape[2] != len(exps) or not np.all(np.isfinite(C)):
            raise ConfigError(
                f"coeff must be finite (3, N, {len(exps)}) for degree {self.degree}, got {C.shape}"
            )
        for arr in (centre, C):
            arr.setflags(write=False)
        s(self, "centre", centre)
        s(self, "coeff", C)
        if self.offset_coeff is not None:
            off_c = np.array(self.offset_coeff, dtype=float)
            if off_c.shape != (3, len(exps)) or not np.all(np.isfinite(off_c)):
                raise ConfigError(
                    f"offset_coeff must be finite (3, {len(exps)}), got {off_c.shape}"
                )
            off_c.setflags(write=False)
            s(self, "offset_coeff", off_c)
        s(self, "_exps", exps)
        self._init_limits()

    @property
    def n_coils(self) -> int:
        """int: number of coils N."""
        return int(self.coeff.shape[1])

    @property
    def label(self) -> str:
        """str: a one-line name of the system and its model."""
        off = ", with offset" if self.has_offset else ""
        return f"{self.name}: degree-{self.degree} polynomial G(p) ({self.n_coils} coils{off})"

    @property
    def has_offset(self) -> bool:
        """bool: whether a background field was fitted."""
        return self.offset_coeff is not None

    def _features(self, pts: np.ndarray, jac: bool) -> tuple[np.ndarray, np.ndarray | None]:
        phi, grad = features((pts - self.centre) / self.scale, self._exps, jac)
        return phi, (None if grad is None else grad / self.scale)

    def _model(self, pts: np.ndarray, jac: bool) -> tuple[np.ndarray, np.ndarray | None]:
        phi, grad = self._features(pts, jac)
        B = np.einsum("ikf,nf->nik", self.coeff, phi)
        if grad is None:
            return B, None
        return B, np.einsum("ikf,nfj->nijk", self.coeff, grad)

    def _offset_model(self, pts: np.ndarray, jac: bool) -> tuple[np.ndarray, np.ndarray | None]:
        if not self.has_offset:
            return super()._offset_model(pts, jac)
        phi, grad = self._features(pts, jac)
        B = phi @ self.offset_coeff.T
        return B, (None if grad is None else np.einsum("if,nfj->nij", self.offset_coeff, grad))

    def _model_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "degree": self.degree,
            "centre_m": self.centre.tolist(),
            "scale_m": self.scale,
            "coeff_T_per_A": self.coeff.tolist(),
            "offset_coeff_T": None if self.offset_coeff is None else self.offset_coeff.tolist(),
        }

    @classmethod
    def _from_model_dict(cls, model: Mapping[str, Any]) -> dict[str, Any]:
        keys = {
            "name": "name",
            "degree": "degree",
            "centre_m": "centre",
            "scale_m": "scale",
            "coeff_T_per_A": "coeff",
            "offset_coeff_T": "offset_coeff",
        }
        return model_keywords(model, keys, "polynomial")

    def perturbed(
        self, seed: int, *, gain_sigma: float = PERTURB_GAIN_SIGMA, **_ignored: float
    ) -> PolynomialFieldSystem:
        """A "true" system: each coil's polynomial scaled by a gain ``1 + gain_sigma ξ``.

        Axis and position errors are not modelled for a fitted polynomial; passing non-zero
        ``axis_sigma`` or ``position_sigma`` raises ``ConfigError`` rather than ignoring them.
        """
        positive(gain_sigma, "gain_sigma", allow_zero=True)
        bad = {k: v for k, v in _ignored.items() if v}
        if bad:
            raise ConfigError(
                f"PolynomialFieldSystem.perturbed models coil gains only; got {sorted(bad)} "
                "(use 0, or perturb the calibration it was fitted from)"
            )
        rng = np.random.default_rng(seed)
        gains = np.clip(1.0 + gain_sigma * rng.standard_normal(self.n_coils), 0.2, None)
        return replace(self, coeff=self.coeff * gains[None, :, None])
