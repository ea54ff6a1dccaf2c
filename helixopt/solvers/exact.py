"""The exact NumPy/DAQP parts of the real-time allocator: reach, errors, least squares.

:class:`ExactPaths` is a mixin of :class:`helixopt.solvers.allocator.Allocator`: the reach along a
direction from the facets of the reachable zonotope (background field, field limit and power cap
included), the :class:`~helixopt.core.exceptions.OutOfReachError` naming the binding limit, the
min-power QP by DAQP (the compiled QP's fallback) and the ``"least_squares"`` policy's closest
reachable field. The compiled kernels (:mod:`helixopt.solvers.active_set`) reproduce the reach
and the ``"scale"`` policy of this module; these methods are the reference they are tested
against and the path for what the kernels leave to Python.
"""

from __future__ import annotations

from typing import Any

import daqp
import numpy as np
from numpy.typing import ArrayLike

from helixopt.core.exceptions import ConfigError, OutOfReachError, SolverError

__all__ = ["ExactPaths", "POLICIES", "SCALE_BACKOFF"]

POLICIES = ("raise", "scale", "least_squares")

#: Relative margin taken off the largest feasible scale factor, so that the min-power QP at the
#: scaled target stays strictly feasible (at 30 mT the implied field error is below 3 nT).
SCALE_BACKOFF = 1e-7

#: Relative tolerance on the current box and on reach decisions.
_BOX_RTOL = 1e-12

_MT = 1e3  # rows of the QP are scaled to mT so that DAQP's absolute tolerances are meaningful


class ExactPaths:
    """Reach, out-of-reach errors, DAQP and least squares (a mixin of ``Allocator``).

    Uses the allocator's attributes: ``system``, ``_normals``/``_offsets`` (facets), ``_off``
    (background field), ``_P`` (least-norm map), ``_imax``, ``_R``, ``_pmax`` and the DAQP data.
    """

    system: Any
    _normals: np.ndarray
    _offsets: np.ndarray
    _scaled_normals: np.ndarray
    _off: np.ndarray
    _off_dots: np.ndarray
    _has_off: bool
    _P: np.ndarray
    _imax: np.ndarray
    _R: np.ndarray
    _pmax: float | None
    _H: np.ndarray
    _f: np.ndarray
    _A: np.ndarray
    _bu: np.ndarray
    _bl: np.ndarray
    _sense: np.ndarray

    def _qp(self, b: np.ndarray) -> np.ndarray:  # pragma: no cover - provided by Allocator
        raise NotImplementedError

    def reach(self, directions: ArrayLike) -> np.ndarray:
        """Largest reachable magnitude along each direction, field limit included (T).

        Parameters
        ----------
        directions : array_like (3,) or (n, 3)
            Directions (normalised internally; zero rows give ``inf``).

        Returns
        -------
        numpy.ndarray
            Scalar or (n,) in T.
        """
        d = np.asarray(directions, dtype=float)
        single = d.ndim == 1
        d = np.atleast_2d(d)
        rho = self._reach_box(d)
        rho = np.minimum(rho, self.system.max_field)
        if self._pmax is not None:
            rho = np.array([self._reach_power(u, r) for u, r in zip(d, rho, strict=True)])
        return rho[0] if single else rho

    def _reach_box(self, d: np.ndarray) -> np.ndarray:
        """Reach (T) along each row of ``d`` under the current box alone (offset included)."""
        nrm = np.sqrt(np.einsum("ij,ij->i", d, d))
        if not self._has_off:
            # the zonotope's gauge max_f |n_f · d| / h_f; the reach along d is |d| / gauge
            gauge = np.max(np.abs(d @ self._scaled_normals.T), axis=1)
            with np.errstate(divide="ignore", invalid="ignore"):
                rho = np.where(gauge > 0, nrm / gauge, np.inf)
            return np.where(nrm > 0, rho, np.inf)
        # s u - B_off in the zonotope: |s a_f - c_f| <= h_f with a_f = n_f·u, c_f = n_f·B_off,
        # so s <= (h_f + sign(a_f) c_f) / |a_f| for every facet (0 if B = 0 is not reachable)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = d / nrm[:, None]
            a = u @ self._normals.T
            lim = (self._offsets + np.sign(a) * self._off_dots) / np.abs(a)
            rho = np.min(np.where(np.abs(a) > 1e-15, lim, np.inf), axis=1)
        inside0 = np.all(np.abs(self._off_dots) <= self._offsets * (1 + _BOX_RTOL))
        rho = np.maximum(rho, 0.0) if inside0 else np.zeros_like(rho)
        return np.where(nrm > 0, rho, np.inf)

    def _power_of(self, target: np.ndarray) -> float:
        """Least power (W) that makes ``target`` = G I (the box must allow it)."""
        x = self._min_power(target)
        return float(self._R @ (x * x))

    def _reach_power(self, d: np.ndarray, s_hi: float) -> float:
        """Reach (T) along ``d`` under the box, the field limit ``s_hi`` and the power cap.

        The least power ``P(s)`` needed for ``s u - B_off`` is convex in ``s``, so the feasible
        ``s`` form an interval; its end is found by bisection to 1e-13 relative.
        """
        nrm = float(np.linalg.norm(d))
        if not np.isfinite(s_hi) or nrm == 0:
            return s_hi
        u = d / nrm
        pmax = float(self._pmax)
        if self._power_of(s_hi * (1 - 1e-13) * u - self._off) <= pmax:
            return s_hi
        # where no current limit binds, P(s) = (s a - b)ᵀ R (s a - b) with a = P u, b = P B_off:
        # its larger root of P(s) = P_max is the reach if the least-norm currents there fit
        a, b = self._P @ u, self._P @ self._off
        qa, qb, qc = a @ (self._R * a), a @ (self._R * b), b @ (self._R * b) - pmax
        disc = qb * qb - qa * qc
        if qa > 0 and disc >= 0:
            root = (qb + np.sqrt(disc)) / qa
            if 0 <= root <= s_hi and np.all(np.abs(root * a - b) <= self._imax):
                return float(root)
        lo, hi = 0.0, s_hi
        if self._power_of(-self._off) > pmax:
            return 0.0
        while hi - lo > 1e-13 * s_hi:
            mid = 0.5 * (lo + hi)
            if self._power_of(mid * u - self._off) <= pmax:
                lo = mid
            else:
                hi = mid
        return lo

    def _qp_daqp(self, b: np.ndarray) -> np.ndarray:
        bu, bl = self._bu, self._bl  # reused buffers: an Allocator is not thread-safe
        bu[-3:] = b * _MT
        bl[-3:] = bu[-3:]
        x, _, flag, _ = daqp.solve(
            self._H, self._f, self._A, bu, bl, self._sense, primal_tol=1e-11, dual_tol=1e-12
        )
        if flag != 1:
            raise SolverError(
                f"DAQP failed (exit flag {flag}) on the saturated request B = {b.tolist()} T"
            )
        return np.asarray(x, dtype=float)

    def _out_of_reach(
        self, b: np.ndarray, k: int, count: int, n: int, reach: float
    ) -> OutOfReachError:
        nb = float(np.linalg.norm(b))
        cur = self.reach_current_only(b)
        if self.system.max_field <= cur and reach >= self.system.max_field * (1 - 1e-9):
            limit = f"the field limit max_field = {self.system.max_field * 1e3:g} mT"
        elif reach < min(cur, self.system.max_field) * (1 - 1e-9):
            limit = f"the power cap max_power = {self._pmax:g} W (Σ R_k I_k²)"
        else:
            imax = np.array2string(self.system.max_current, precision=3)
            limit = (
                f"the current limits (|I_k| <= {imax} A"
                + (f", failed coils {list(self.system.failed)}" if self.system.failed else "")
                + ")"
            )
        where = f"request {k} of {n} ({count} beyond reach)" if n > 1 else "the request"
        return OutOfReachError(
            f"{where} |B| = {nb * 1e3:.4g} mT is beyond reach: at most {reach * 1e3:.4g} mT is "
            f"reachable in this direction, bound by {limit}. Lower the magnitude, or use "
            "policy='scale' or 'least_squares'.",
            reachable=reach,
            requested=nb,
        )

    def reach_current_only(self, direction: ArrayLike) -> float:
        """Reach along ``direction`` under the current limits only (no field cap), in T."""
        u = np.asarray(direction, dtype=float)
        u = u / np.linalg.norm(u)
        if self._has_off:
            return float(self._reach_box(u[None])[0])
        dots = np.abs(self._normals @ u)
        with np.errstate(divide="ignore"):
            return float(np.min(np.where(dots > 1e-15, self._offsets / dots, np.inf)))

    def _min_power(self, b: np.ndarray) -> np.ndarray:
        """Min-power healthy currents for a reachable ``b`` (least norm, or the dense QP)."""
        x = self._P @ b
        if np.all(np.abs(x) <= self._imax * (1.0 + _BOX_RTOL)):
            return x
        return self._qp(b)

    def _project_zonotope(self, y: np.ndarray) -> np.ndarray:
        """The point of the reachable zonotope closest to ``y`` (T), by DAQP in 3 variables."""
        bu = np.ascontiguousarray(self._offsets * _MT)
        x, _, flag, _ = daqp.solve(
            np.eye(3),
            -y * _MT,
            np.ascontiguousarray(self._normals),
            bu,
            -bu,
            np.zeros(len(bu), dtype=np.intc),
            primal_tol=1e-12,
            dual_tol=1e-12,
        )
        if flag != 1:
            raise SolverError(f"DAQP failed (exit flag {flag}) projecting {y.tolist()} T")
        return np.asarray(x, dtype=float) / _MT

    def closest_field(self, B: ArrayLike) -> np.ndarray:
        """The reachable field closest to ``B`` (T): current limits and field limit.

        The projection onto ``(B_off + Z) ∩ {|f| <= max_field}`` (``Z`` the reachable zonotope,
        ``B_off`` the background field) is ``f(μ) = Proj(B / (1 + μ))`` at the multiplier
        ``μ >= 0`` of the ball; ``|f(μ)|`` does not increase with ``μ`` (the dual function is
        concave), so ``μ`` is found by bisection to ``|f| = max_field`` whenever the projection
        onto ``B_off + Z`` alone lies outside the ball.

        Parameters
        ----------
        B : array_like (3,)
            Requested field in T.

        Returns
        -------
        numpy.ndarray (3,)
            The closest reachable field in T.
        """
        b = _check_fields(B)[0]
        bmax = self.system.max_field
        off = self._off
        f = off + self._project_zonotope(b - off)
        if f @ f <= bmax**2:
            return f
        lo, hi = 0.0, max(float(np.linalg.norm(b)) / bmax - 1.0, 0.0)
        f_hi = off + self._project_zonotope(b / (1.0 + hi) - off)
        if f_hi @ f_hi > bmax**2 * (1 + 1e-9):
            raise SolverError(
                "no field within the field limit is reachable (the background field alone is "
                "beyond the current limits)"
            )
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            f = off + self._project_zonotope(b / (1.0 + mid) - off)
            if f @ f > bmax**2:
                lo = mid
            else:
                hi, f_hi = mid, f
            if hi - lo <= 1e-15 * (1.0 + hi):
                break
        return f_hi


def _check_fields(B: ArrayLike) -> np.ndarray:
    try:
        arr = np.asarray(B, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"B must be numbers in T of shape (3,) or (n, 3): {exc}") from exc
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ConfigError(f"B must have shape (3,) or (n, 3) in T, got {np.shape(B)}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
        raise ConfigError(f"B contains NaN or Inf (first at row {bad}); give finite fields in T")
    return arr
