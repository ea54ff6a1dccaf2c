"""Real-time allocation at a moving point: ``G(p)`` re-evaluated at every sample.

:class:`~helixopt.solvers.allocator.Allocator` precomputes everything for one point. When the
robot moves, the field must be produced where the robot is, so ``G(p)`` (and the background
field ``B_off(p)``) change every sample. :class:`MovingPointAllocator` evaluates them per sample
and takes the weighted least-norm currents ``I = W Gᵀ (G W Gᵀ)⁻¹ (B - B_off)`` (``W = 1/R``;
the 3×3 system is solved in closed form). When a limit binds (a current beyond its box, the
power above the cap, or ``|B|`` above the field limit) the sample goes to an
:class:`~helixopt.solvers.allocator.Allocator` built for that point, which applies the policy
exactly (DAQP, reach from the zonotope). So the answer always equals the cvxpy allocation at
that point; only its cost depends on how often a limit binds.
"""

from __future__ import annotations

import daqp
import numpy as np
from numpy.typing import ArrayLike

from helixopt.core.exceptions import ConfigError
from helixopt.hardware.system import CoilSystem
from helixopt.solvers.allocator import POLICIES, Allocator

__all__ = ["MovingPointAllocator"]

#: Relative tolerance on the current box for the least-norm fast path.
_BOX_RTOL = 1e-12

_MT = 1e3  # QP rows in mT so that DAQP's absolute tolerances are meaningful


def _least_norm(G: np.ndarray, winv: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``W Gᵀ (G W Gᵀ)⁻¹ b`` for (n, 3, m) ``G`` and (n, 3) ``b``, by the 3×3 adjugate."""
    GW = G * winv
    M = np.einsum("nik,njk->nij", GW, G)
    c0 = np.cross(M[:, 1], M[:, 2])
    c1 = np.cross(M[:, 2], M[:, 0])
    c2 = np.cross(M[:, 0], M[:, 1])
    det = np.einsum("ni,ni->n", M[:, 0], c0)
    y = (c0 * b[:, 0:1] + c1 * b[:, 1:2] + c2 * b[:, 2:3]) / det[:, None]
    return np.einsum("nik,ni->nk", GW, y)


class MovingPointAllocator:
    """Minimum-power currents for a field requested at a point that changes every sample.

    Parameters
    ----------
    system : CoilSystem
        The coils (model) and their limits.
    policy : {"raise", "scale", "least_squares"}, optional
        Behaviour beyond reach, as in :class:`~helixopt.solvers.allocator.Allocator`.

    Examples
    --------
    >>> from helixopt.hardware.coils import EightCoilSystem
    >>> alloc = MovingPointAllocator(EightCoilSystem())
    >>> alloc([1e-3, 0.0, 0.0], [0.0, 0.0, 10e-3]).shape
    (8,)
    """

    def __init__(self, system: CoilSystem, *, policy: str = "raise") -> None:
        if not isinstance(system, CoilSystem):
            raise ConfigError(f"system must be a CoilSystem, got {type(system).__name__}")
        if policy not in POLICIES:
            raise ConfigError(f"policy must be one of {', '.join(POLICIES)}, got {policy!r}")
        self.system = system
        self.policy = policy
        h = system.healthy
        self._healthy = np.flatnonzero(h)
        self._winv = 1.0 / system.resistance[h]
        self._imax = system.max_current[h]
        self._R = system.resistance[h]
        self._bmax2 = system.max_field**2
        self._pmax = system.max_power
        self._all_healthy = bool(np.all(h))
        self._imax_tol = self._imax * (1 + _BOX_RTOL)
        self._H = np.diag(self._R).astype(float)

    def _fast(self, P: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if len(P) == 1:  # one sample: the system's single-point path
            G = self.system.field_matrix(P[0])[None][:, :, self._healthy]
        else:
            G = self.system.field_matrix(P)[:, :, self._healthy]
        eff = B - self.system.offset_field(P) if self.system.has_offset else B
        x = _least_norm(G, self._winv, eff)
        ok = np.all(np.abs(x) <= self._imax * (1 + _BOX_RTOL), axis=1)
        ok &= np.einsum("ni,ni->n", B, B) <= self._bmax2
        if self._pmax is not None:
            ok &= (x * x) @ self._R <= self._pmax
        return x, ok

    def __call__(self, p: ArrayLike, B: ArrayLike) -> np.ndarray:
        """Currents (A, (N,)) for one request ``B`` (T, (3,)) at ``p`` (m, (3,))."""
        p = np.asarray(p, dtype=float)
        b = np.asarray(B, dtype=float)
        if p.shape == (3,) and b.shape == (3,):
            G = self.system.field_matrix(p)
            Gh = G if self._all_healthy else G[:, self._healthy]
            eff = b - self.system.offset_field(p) if self.system.has_offset else b
            GW = Gh * self._winv
            M = GW @ Gh.T
            x = GW.T @ np.linalg.solve(M, eff)
            bb = float(b @ b)  # NaN fails every comparison below and goes to solve()
            if bb <= self._bmax2 and bool(np.all(np.abs(x) <= self._imax_tol)):
                if self._pmax is None or float(self._R @ (x * x)) <= self._pmax:
                    if self._all_healthy:
                        return x
                    out = np.zeros(self.system.n_coils)
                    out[self._healthy] = x
                    return out
        return self.solve(np.reshape(p, (1, 3)), np.reshape(b, (1, 3)))[0]

    def solve(self, P: ArrayLike, B: ArrayLike) -> np.ndarray:
        """Currents (A, (n, N)) for requests ``B`` (T, (n, 3)) at points ``P`` (m, (n, 3)).

        Raises
        ------
        ConfigError
            Shapes, NaN/Inf, points outside the workspace.
        OutOfReachError
            ``policy="raise"`` and a request is beyond reach at its point.
        """
        P = np.asarray(P, dtype=float)
        B = np.asarray(B, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3 or B.shape != P.shape:
            raise ConfigError(
                f"P and B must both have shape (n, 3) (m and T), got {P.shape} and {B.shape}"
            )
        if not np.all(np.isfinite(B)):
            raise ConfigError("B contains NaN or Inf; give finite fields in T")
        x, ok = self._fast(P, B)
        out = np.zeros((len(P), self.system.n_coils))
        out[:, self._healthy] = x
        for k in np.flatnonzero(~ok):  # a limit binds
            x_k = self._qp(P[k], B[k])
            if x_k is not None:
                out[k, self._healthy] = x_k
                continue
            # beyond reach (or the power cap binds): the exact allocator at that point
            alloc = Allocator(self.system, p=P[k], policy=self.policy)
            out[k] = alloc.solve(B[k]).currents[0]
        return out

    def _qp(self, p: np.ndarray, b: np.ndarray) -> np.ndarray | None:
        """The min-power QP at ``p`` by DAQP if ``b`` is reachable there, else ``None``."""
        if float(b @ b) > self._bmax2:
            return None
        G = self.system.field_matrix(p)[:, self._healthy]
        eff = b - self.system.offset_field(p) if self.system.has_offset else b
        m = len(self._healthy)
        bu = np.concatenate([self._imax, eff * _MT])
        bl = np.concatenate([-self._imax, eff * _MT])
        sense = np.concatenate([np.zeros(m), 5 * np.ones(3)]).astype(np.intc)
        x, _, flag, _ = daqp.solve(
            self._H,
            np.zeros(m),
            np.ascontiguousarray(G * _MT),
            bu,
            bl,
            sense,
            primal_tol=1e-11,
            dual_tol=1e-12,
        )
        if flag != 1:
            return None  # infeasible: beyond reach at this point
        x = np.asarray(x, dtype=float)
        if self._pmax is not None and float(self._R @ (x * x)) > self._pmax:
            return None
        return x
