"""The multipole electromagnet model (MPEM) of a calibrated coil system.

Model (Petruska, Edelmann & Nelson, "Model-based calibration for magnetic manipulation", IEEE
Trans. Magn. 53(7), 2017; the calibration format of ETH's mag_manip/mpem): each coil is a sum
of *sources*, each with a position ``s`` (m), a unit direction ``z`` and coefficients per
multipole order ``n = 1, 2, ...``. A source's scalar potential per ampere at ``x`` is, with
``r = |x - s|``, ``u = (x - s) / r`` and ``c = u · z``,

    ψ(x) = Σ_n  b_n r^-(n+1) P_n(c)   (exterior, ``B_Coeff``)
         + Σ_n  a_n r^n      P_n(c)   (interior, ``A_Coeff``)

with ``P_n`` the Legendre polynomials, and the field is ``B = -∇ψ``. Writing each term as
``k r^m P_n(c)`` (``m = -(n+1)`` or ``n``), its field is

    B = k r^(m-1) [ (-m P_n + c P_n') u - P_n' z ],

so every term is a harmonic potential: the field is divergence- and curl-free away from the
source. The gradient follows from ``∇r = u``, ``∇u = (I - u uᵀ) / r`` and ``∇c = (z - c u) / r``.
The field per ampere of coil ``k`` is the sum over its sources, so ``G(p)`` is (3, N); an
``Offset`` entry of the calibration is a set of sources that act at zero current (the
background field ``B_offset(p)``).

Everything is vectorised over points and sources (one pass over the multipole orders).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np

from helixopt.core.checks import positive
from helixopt.core.exceptions import ConfigError
from helixopt.core.jit import compiled_on_first_use
from helixopt.hardware.system import (
    PERTURB_AXIS_SIGMA,
    PERTURB_GAIN_SIGMA,
    PERTURB_POSITION_SIGMA,
    CoilSystem,
    model_keywords,
)

__all__ = ["MPEMSystem", "multipole_field", "pack_sources", "point_field"]

#: Source index used for the sources of the background field (the calibration's ``Offset``).
OFFSET_COIL = -1


def _legendre(c: np.ndarray, order: int, second: bool) -> list[tuple[Any, Any, Any]]:
    """``(P_n, P_n', P_n'')`` at ``c`` for ``n = 1..order`` (Bonnet's recurrence).

    ``(n+1) P_{n+1} = (2n+1) c P_n - n P_{n-1}``, ``P'_{n+1} = P'_{n-1} + (2n+1) P_n`` and
    ``P''_{n+1} = P''_{n-1} + (2n+1) P'_n``.
    """
    out = [(c, 1.0, 0.0)]
    p_prev, p = 1.0, c
    d_prev, d = 0.0, 1.0
    s_prev, s2 = 0.0, 0.0
    for n in range(1, order):
        p_next = ((2 * n + 1) * c * p - n * p_prev) / (n + 1)
        d_next = d_prev + (2 * n + 1) * p
        s_next = s_prev + (2 * n + 1) * d if second else 0.0
        p_prev, p, d_prev, d, s_prev, s2 = p, p_next, d, d_next, s2, s_next
        out.append((p, d, s2))
    return out


def multipole_field(
    points: np.ndarray,
    position: np.ndarray,
    direction: np.ndarray,
    b_coeff: np.ndarray,
    a_coeff: np.ndarray,
    jac: bool,
    orders: tuple[tuple[int, ...], tuple[int, ...]] | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Field of each multipole source at each point, and optionally its Jacobian.

    Parameters
    ----------
    points : numpy.ndarray (n, 3)
        Points in m.
    position, direction : numpy.ndarray (K, 3)
        Source positions (m) and unit directions.
    b_coeff, a_coeff : numpy.ndarray (K, L)
        Exterior and interior coefficients of orders ``1..L`` (zero where absent), in the
        calibration's units (T·m^(n+2)/A and T/m^(n-1)/A for a coil; without /A for an offset).
    jac : bool
        Also return the Jacobian.
    orders : (tuple of int, tuple of int), optional
        The orders with a non-zero exterior / interior coefficient (default: found here).

    Returns
    -------
    B : numpy.ndarray (n, K, 3)
        Field of each source in T (per ampere for coil sources).
    J : numpy.ndarray (n, K, 3, 3) or None
        ``∂B_i/∂x_j`` of each source, T/m.
    """
    if orders is None:
        orders = _orders(b_coeff, a_coeff)
    if not jac and orders == ((1,), ()):
        return _dipole_field(points, position, direction, b_coeff[:, 0]), None
    d = points[:, None, :] - position[None, :, :]
    r = np.sqrt(np.einsum("nki,nki->nk", d, d))
    inv_r = 1.0 / r
    u = d * inv_r[..., None]
    z = direction[None, :, :]
    c = np.clip(np.einsum("nki,nki->nk", u, z), -1.0, 1.0)
    L = max(orders[0] + orders[1], default=0)
    leg = _legendre(c, L, jac) if L else []
    alpha = np.zeros_like(r)
    beta = np.zeros_like(r)
    if jac:
        alpha_r, beta_r, alpha_c, beta_c = (np.zeros_like(r) for _ in range(4))
    for coeffs, ords, exterior in ((b_coeff, orders[0], True), (a_coeff, orders[1], False)):
        for n in ords:
            P, dP, ddP = leg[n - 1]
            m = -(n + 1) if exterior else n  # the potential's power of r
            k = coeffs[:, n - 1] * (inv_r ** (n + 2) if exterior else r ** (n - 1))
            a_term = k * (c * dP - m * P)
            b_term = -k * dP
            alpha += a_term
            beta += b_term
            if jac:
                alpha_r += (m - 1) * a_term * inv_r
                beta_r += (m - 1) * b_term * inv_r
                alpha_c += k * ((1 - m) * dP + c * ddP)
                beta_c -= k * ddP
    B = alpha[..., None] * u + beta[..., None] * z
    if not jac:
        return B, None
    w = (z - c[..., None] * u) * inv_r[..., None]  # ∇c
    grad_alpha = alpha_r[..., None] * u + alpha_c[..., None] * w
    grad_beta = beta_r[..., None] * u + beta_c[..., None] * w
    proj = (np.eye(3) - u[..., :, None] * u[..., None, :]) * inv_r[..., None, None]
    J = (
        u[..., :, None] * grad_alpha[..., None, :]
        + alpha[..., None, None] * proj
        + np.broadcast_to(z, u.shape)[..., :, None] * grad_beta[..., None, :]
    )
    return B, J


def _dipole_field(
    points: np.ndarray, position: np.ndarray, direction: np.ndarray, b1: np.ndarray
) -> np.ndarray:
    """The order-1 exterior term alone (a point dipole): ``b (3 (d·z) d / r⁵ - z / r³)``.

    The same field as the general path (``P_1 = c``), with fewer array passes: most calibrations
    are order 1, and ``G(p)`` is evaluated at every sample of a moving point.
    """
    d = points[:, None, :] - position[None, :, :]
    r2 = np.einsum("nki,nki->nk", d, d)
    inv3 = b1 * r2**-1.5
    dz = np.einsum("nki,ki->nk", d, direction)
    return (3.0 * dz * inv3 / r2)[..., None] * d - inv3[..., None] * direction


def pack_sources(
    position: np.ndarray,
    direction: np.ndarray,
    b_coeff: np.ndarray,
    a_coeff: np.ndarray,
    coil: np.ndarray,
    charge: np.ndarray | None = None,
) -> np.ndarray:
    """Sources packed for :func:`point_field` (coil ``-1``: the background field).

    Parameters
    ----------
    position, direction : numpy.ndarray (K, 3)
        Source positions (m) and unit directions.
    b_coeff, a_coeff : numpy.ndarray (K, L)
        Exterior and interior coefficients of orders 1..L.
    coil : numpy.ndarray of int (K,)
        Coil of each source, ``-1`` for the background field.
    charge : numpy.ndarray (K,), optional
        Order-0 exterior coefficient (a magnetic charge, T·m²/A: ``B = q r / |r|³``), as the
        eight-coil model's poles; zero by default.

    Returns
    -------
    numpy.ndarray
        The packed float array.
    """
    K, L = b_coeff.shape
    return np.ascontiguousarray(
        np.concatenate(
            [
                [float(K), float(L)],
                np.asarray(position, dtype=float).ravel(),
                np.asarray(direction, dtype=float).ravel(),
                np.asarray(b_coeff, dtype=float).ravel(),
                np.asarray(a_coeff, dtype=float).ravel(),
                np.asarray(coil, dtype=float),
                np.zeros(K) if charge is None else np.asarray(charge, dtype=float),
            ]
        )
    )


def point_field(p0, p1, p2, S, G, off):  # type: ignore[no-untyped-def]
    """``G(p)`` (3, N, T/A) and the background field (3, T) of packed MPEM sources ``S``.

    The same multipole sum as :func:`multipole_field` at one point, written out per source and
    evaluating only the orders whose coefficient is non-zero for that source (order 0, a
    magnetic charge ``q``, gives ``B = q r / |r|³``). Plain Python that
    numba compiles (:func:`_point_field`, and inside the moving-point allocation kernels of
    :mod:`helixopt.solvers.moving_kernels`).
    """
    K, L = int(S[0]), int(S[1])
    o = 2
    pos = S[o : o + 3 * K].reshape((K, 3))
    o += 3 * K
    dirs = S[o : o + 3 * K].reshape((K, 3))
    o += 3 * K
    bco = S[o : o + K * L].reshape((K, L))
    o += K * L
    aco = S[o : o + K * L].reshape((K, L))
    o += K * L
    coil = S[o : o + K]
    o += K
    charge = S[o : o + K]
    for i in range(3):
        off[i] = 0.0
        for j in range(G.shape[1]):
            G[i, j] = 0.0
    for k in range(K):
        d0, d1, d2 = p0 - pos[k, 0], p1 - pos[k, 1], p2 - pos[k, 2]
        r = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        ir = 1.0 / r
        u0, u1, u2 = d0 * ir, d1 * ir, d2 * ir
        z0, z1, z2 = dirs[k, 0], dirs[k, 1], dirs[k, 2]
        c = min(max(u0 * z0 + u1 * z1 + u2 * z2, -1.0), 1.0)
        alpha = charge[k] * ir * ir  # order 0: m = -1, P_0 = 1, P_0' = 0
        beta = 0.0
        p_prev, p, d_prev, dp = 1.0, c, 0.0, 1.0
        for n in range(1, L + 1):
            bc, ac = bco[k, n - 1], aco[k, n - 1]
            if bc != 0.0:
                kk = bc * ir ** (n + 2)
                alpha += kk * (c * dp + (n + 1) * p)
                beta -= kk * dp
            if ac != 0.0:
                kk = ac * r ** (n - 1)
                alpha += kk * (c * dp - n * p)
                beta -= kk * dp
            p_next = ((2 * n + 1) * c * p - n * p_prev) / (n + 1)
            d_next = d_prev + (2 * n + 1) * p
            p_prev, p, d_prev, dp = p, p_next, dp, d_next
        f0, f1, f2 = alpha * u0 + beta * z0, alpha * u1 + beta * z1, alpha * u2 + beta * z2
        ci = int(coil[k])
        if ci >= 0:
            G[0, ci] += f0
            G[1, ci] += f1
            G[2, ci] += f2
        else:
            off[0] += f0
            off[1] += f1
            off[2] += f2


_point_field = compiled_on_first_use(point_field, error_model="numpy")


def _orders(b_coeff: np.ndarray, a_coeff: np.ndarray) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """The multipole orders (1-based) with a non-zero exterior / interior coefficient."""
    return (
        tuple(int(n) + 1 for n in np.flatnonzero(np.any(b_coeff != 0, axis=0))),
        tuple(int(n) + 1 for n in np.flatnonzero(np.any(a_coeff != 0, axis=0))),
    )


def _array(value: Any, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be numbers, got {value!r}") from exc
    if arr.ndim != len(shape) or any(
        s is not None and a != s for a, s in zip(arr.shape, shape, strict=True)
    ):
        raise ConfigError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} contains NaN or Inf")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False, kw_only=True)
class MPEMSystem(CoilSystem):
    """A coil system described by a multipole electromagnet model (an MPEM calibration).

    Usually built by :meth:`CoilSystem.from_file` from an MPEM YAML file.

    Parameters
    ----------
    coil_names : sequence of str
        Names of the N coils, in current order.
    source_coil : array_like (K,) of int
        Coil index of each source (``-1`` for the sources of the background field).
    source_position : array_like (K, 3)
        Source positions in m.
    source_direction : array_like (K, 3)
        Source directions (normalised on construction).
    b_coeff, a_coeff : array_like (K, L)
        Exterior and interior coefficients of orders 1..L, zero where absent.
    name : str, optional
        System name (e.g. the calibration's ``System_Name``).
    source : str, optional
        Where the calibration came from (a file name), for ``describe``.
    max_current, max_field, ..., workspace_box
        The limits, as in :class:`~helixopt.hardware.system.CoilSystem`.
    """

    kind: ClassVar[str] = "mpem"
    coil_names: tuple[str, ...] = ()
    source_coil: Any = field(default=None, repr=False)
    source_position: Any = field(default=None, repr=False)
    source_direction: Any = field(default=None, repr=False)
    b_coeff: Any = field(default=None, repr=False)
    a_coeff: Any = field(default=None, repr=False)
    name: str = "MPEM system"
    source: str = ""

    def __post_init__(self) -> None:
        s = object.__setattr__
        names = tuple(str(c) for c in self.coil_names)
        twice = sorted({c for c in names if names.count(c) > 1})
        if twice:
            raise ConfigError(f"coil_names: {', '.join(twice)} named twice; each coil once")
        s(self, "coil_names", names)
        coil = np.asarray(self.source_coil if self.source_coil is not None else [], dtype=int)
        K = len(coil)
        if coil.ndim != 1 or K == 0:
            raise ConfigError("an MPEM system needs at least one source (source_coil)")
        if np.any((coil < OFFSET_COIL) | (coil >= len(names))):
            raise ConfigError(f"source_coil must be in -1..{len(names) - 1}, got {coil.tolist()}")
        coil.setflags(write=False)
        s(self, "source_coil", coil)
        pos = _array(self.source_position, "source_position", (K, 3))
        dirs = np.array(_array(self.source_direction, "source_direction", (K, 3)))
        norm = np.linalg.norm(dirs, axis=1)
        if np.any(norm == 0):
            raise ConfigError("source_direction rows must be non-zero")
        dirs = dirs / norm[:, None]
        dirs.setflags(write=False)
        b = _array(self.b_coeff, "b_coeff", (K, None))
        a = _array(self.a_coeff, "a_coeff", (K, b.shape[1]))
        s(self, "source_position", pos)
        s(self, "source_direction", dirs)
        s(self, "b_coeff", b)
        s(self, "a_coeff", a)
        onehot = np.zeros((K, len(names)))
        coil_rows = np.flatnonzero(coil >= 0)
        onehot[coil_rows, coil[coil_rows]] = 1.0
        missing = [names[k] for k in range(len(names)) if not onehot[:, k].any()]
        if missing:
            raise ConfigError(f"coil(s) {', '.join(missing)} have no source")
        off_rows = np.flatnonzero(coil == OFFSET_COIL)
        s(self, "_coil_rows", coil_rows)
        s(self, "_onehot", onehot[coil_rows])
        s(self, "_offset_rows", off_rows)
        # per-row-set arrays and orders, computed once (G(p) is evaluated at every sample)
        for key, rows in (("_coil_src", coil_rows), ("_offset_src", off_rows)):
            arrs = (pos[rows], dirs[rows], b[rows], a[rows])
            s(self, key, (*arrs, _orders(arrs[2], arrs[3])))
        s(self, "_packed", pack_sources(pos, dirs, b, a, coil))
        self._init_limits()

    @property
    def n_coils(self) -> int:
        """int: number of coils N."""
        return len(self.coil_names)

    @property
    def order(self) -> int:
        """int: highest multipole order with a non-zero coefficient."""
        nz = np.flatnonzero(np.any(self.b_coeff != 0, axis=0) | np.any(self.a_coeff != 0, axis=0))
        return int(nz[-1]) + 1 if len(nz) else 0

    @property
    def label(self) -> str:
        """str: a one-line name of the system and its model."""
        k = len(self._coil_rows)
        src = f" from {self.source}" if self.source else ""
        return (
            f"{self.name}: MPEM calibration{src} ({self.n_coils} coils, {k} sources, order "
            f"{self.order}{', with offset' if self.has_offset else ''})"
        )

    @property
    def has_offset(self) -> bool:
        """bool: whether the calibration has an ``Offset`` (background-field) entry."""
        return len(self._offset_rows) > 0

    def _model(self, pts: np.ndarray, jac: bool) -> tuple[np.ndarray, np.ndarray | None]:
        if len(pts) == 1 and not jac:
            # one point (G(p) is evaluated at every sample of a moving point): the compiled sum
            G, off = np.empty((3, self.n_coils)), np.empty(3)
            _point_field()(pts[0, 0], pts[0, 1], pts[0, 2], self._packed, G, off)
            return G[None], None
        *arrs, orders = self._coil_src
        F, J = multipole_field(pts, *arrs, jac, orders)
        B = np.einsum("nki,kc->nic", F, self._onehot)
        if J is None:
            return B, None
        return B, np.einsum("nkij,kc->nijc", J, self._onehot)

    def _offset_model(self, pts: np.ndarray, jac: bool) -> tuple[np.ndarray, np.ndarray | None]:
        if not self.has_offset:
            return super()._offset_model(pts, jac)
        if len(pts) == 1 and not jac:
            G, off = np.empty((3, self.n_coils)), np.empty(3)
            _point_field()(pts[0, 0], pts[0, 1], pts[0, 2], self._packed, G, off)
            return off[None], None
        *arrs, orders = self._offset_src
        F, J = multipole_field(pts, *arrs, jac, orders)
        return F.sum(axis=1), (None if J is None else J.sum(axis=1))

    def _model_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "source": self.source,
            "coil_names": list(self.coil_names),
            "source_coil": self.source_coil.tolist(),
            "source_position_m": self.source_position.tolist(),
            "source_direction": self.source_direction.tolist(),
            "b_coeff": self.b_coeff.tolist(),
            "a_coeff": self.a_coeff.tolist(),
        }

    @classmethod
    def _from_model_dict(cls, model: Mapping[str, Any]) -> dict[str, Any]:
        keys = {
            "name": "name",
            "source": "source",
            "coil_names": "coil_names",
            "source_coil": "source_coil",
            "source_position_m": "source_position",
            "source_direction": "source_direction",
            "b_coeff": "b_coeff",
            "a_coeff": "a_coeff",
        }
        return model_keywords(model, keys, "mpem")

    def perturbed(
        self,
        seed: int,
        *,
        gain_sigma: float = PERTURB_GAIN_SIGMA,
        axis_sigma: float = PERTURB_AXIS_SIGMA,
        position_sigma: float = PERTURB_POSITION_SIGMA,
    ) -> MPEMSystem:
        """A "true" system that differs from this calibration by random errors.

        Each coil is perturbed as a rigid body, so that the sources of one coil (which often
        cancel each other in part) keep their arrangement: its coefficients are scaled by one
        gain ``1 + gain_sigma ξ``, its sources are turned about the origin (the workspace centre)
        by a rotation of ``axis_sigma`` (rad, per axis) and moved by ``position_sigma`` (m, per
        axis). Calibrations with sources close to the workspace are sensitive to the last two.
        The background field is kept.

        Returns
        -------
        MPEMSystem
            Same limits and failures.
        """
        for name, v in (
            ("gain_sigma", gain_sigma),
            ("axis_sigma", axis_sigma),
            ("position_sigma", position_sigma),
        ):
            positive(v, name, allow_zero=True)
        rng = np.random.default_rng(seed)
        N = self.n_coils
        gains = np.clip(1.0 + gain_sigma * rng.standard_normal(N), 0.2, None)
        rots = [_rotation(axis_sigma * rng.standard_normal(3)) for _ in range(N)]
        shifts = position_sigma * rng.standard_normal((N, 3))
        g = np.ones(len(self.source_coil))
        pos = np.array(self.source_position)
        dirs = np.array(self.source_direction)
        for k in range(N):
            rows = self.source_coil == k
            pos[rows] = pos[rows] @ rots[k].T + shifts[k]
            dirs[rows] = dirs[rows] @ rots[k].T
            g[rows] = gains[k]
        return replace(
            self,
            b_coeff=self.b_coeff * g[:, None],
            a_coeff=self.a_coeff * g[:, None],
            source_direction=dirs,
            source_position=pos,
        )


def _rotation(v: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector ``v`` (rad)."""
    th = float(np.linalg.norm(v))
    if th == 0.0:
        return np.eye(3)
    e = v / th
    K = np.array([[0.0, -e[2], e[1]], [e[2], 0.0, -e[0]], [-e[1], e[0], 0.0]])
    return np.eye(3) + np.sin(th) * K + (1.0 - np.cos(th)) * K @ K
