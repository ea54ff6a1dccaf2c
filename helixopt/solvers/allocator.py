"""The real-time coil allocation path: the same currents as the cvxpy problem, fast.

For a request ``B`` (T) at a fixed point ``p`` the allocation problem is the small QP

    minimise  Σ R_k I_k²   subject to  G I = B,  |I_k| <= I_max,k,  I_k = 0 for failed coils.

Without binding limits its solution is the weighted least-norm current
``I = W Gᵀ (G W Gᵀ)⁻¹ B`` with ``W = diag(1/R)`` (eq. 2 written for the 3×8, under-determined G;
eq. 2 as printed is the over-determined form), precomputed once as an 8×3 matrix. When a current
limit binds, the dense QP over the healthy coils is solved

* for a single sample, by DAQP (a dual active-set solver, exact to round-off at this size);
* for a batch, by a vectorised primal-dual active-set method (:meth:`Allocator._active_set`)
  whose answers are accepted only when they pass a KKT check — the QP is strictly convex, so a
  KKT point is *the* solution — and DAQP takes any sample it does not settle.

The choice was made by measurement on the saturated samples of ``benchmarks/allocation.py``
(a loaded 2-core machine, µs per saturated sample): DAQP 7–20, quadprog 14–39, OSQP called
directly 36–111; all three agree to 1e-14 A. DAQP is a runtime dependency of helixopt and
quadprog is not. In batch, the vectorised active set serves 10 000 samples with 12 % saturated
at 0.2–0.3 µs per sample, against 1.1–1.6 µs for a per-sample DAQP loop.

Requests beyond reach follow the same named policies as :class:`helixopt.convex.allocation.
CoilAllocation`: ``"raise"`` (:class:`~helixopt.core.exceptions.OutOfReachError` naming the binding
limit and the reachable magnitude), ``"scale"`` (the largest ``s <= 1`` with ``G I = s B``; the
reach along a direction is computed exactly from the facets of the reachable zonotope) and
``"least_squares"`` (the reachable field closest to ``B``: the projection of ``B`` onto the
zonotope intersected with the field-limit ball, by DAQP in the three field coordinates and a
bisection on the ball's multiplier, then the min-power currents for it). This module imports only
numpy and daqp: the cvxpy problems check it, it never calls them.

Examples
--------
>>> from helixopt.hardware.coils import EightCoilSystem
>>> alloc = Allocator(EightCoilSystem())
>>> I = alloc([0.0, 0.0, 10e-3])
>>> I.shape
(8,)
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import daqp
import numpy as np
from numpy.typing import ArrayLike

from helixopt.core.exceptions import ConfigError, OutOfReachError, SolverError
from helixopt.hardware.system import CoilSystem

__all__ = ["Allocator", "AllocationResult", "allocate", "POLICIES", "SCALE_BACKOFF"]

POLICIES = ("raise", "scale", "least_squares")

#: Relative margin taken off the largest feasible scale factor, so that the min-power QP at the
#: scaled target stays strictly feasible (at 30 mT the implied field error is below 3 nT).
SCALE_BACKOFF = 1e-7

#: Relative tolerance on the current box and on reach decisions.
_BOX_RTOL = 1e-12

_MT = 1e3  # rows of the QP are scaled to mT so that DAQP's absolute tolerances are meaningful


@dataclass(frozen=True)
class AllocationResult:
    """Currents for a batch of requests and what the policy did.

    Attributes
    ----------
    currents : numpy.ndarray (n, N)
        Coil currents in A.
    scale : numpy.ndarray (n,)
        Applied scale ``s`` (1 where the request was within reach).
    saturated : numpy.ndarray of bool (n,)
        True where a current limit bound (the QP path was used).
    reach : numpy.ndarray (n,)
        Largest reachable magnitude along each request's direction, in T (field limit included).
    """

    currents: np.ndarray
    scale: np.ndarray
    saturated: np.ndarray
    reach: np.ndarray


class Allocator:
    """Precomputed real-time allocator for one coil system at one point.

    Parameters
    ----------
    system : CoilSystem
        The coils and their limits.
    p : array_like (3,), optional
        The point in m where the field is requested (default the centre).
    policy : {"raise", "scale", "least_squares"}, optional
        What to do with requests beyond reach (default ``"raise"``).
    batch_method : {"active_set", "daqp"}, optional
        How a batch's saturated samples are solved: a vectorised primal-dual active-set method
        whose answers are KKT-verified (DAQP takes any sample it does not settle), or DAQP one
        sample at a time. Single samples always use DAQP.

    Notes
    -----
    ``__call__`` takes ``B`` of shape (3,) or (n, 3) in T and returns currents of shape (N,) or
    (n, N) in A, equal (to ≤ 1e-6 A) to ``CoilAllocation(system, p=p).solve(B)``.
    """

    def __init__(
        self,
        system: CoilSystem,
        p: ArrayLike | None = None,
        *,
        policy: str = "raise",
        batch_method: str = "active_set",
    ) -> None:
        if batch_method not in ("active_set", "daqp"):
            raise ConfigError(f"batch_method must be 'active_set' or 'daqp', got {batch_method!r}")
        self.batch_method = batch_method
        if not isinstance(system, CoilSystem):
            raise ConfigError(f"system must be a CoilSystem, got {type(system).__name__}")
        if policy not in POLICIES:
            raise ConfigError(f"policy must be one of {', '.join(POLICIES)}, got {policy!r}")
        self.system = system
        self.policy = policy
        self.p = None if p is None else np.asarray(p, dtype=float)
        if self.p is not None and self.p.shape != (3,):
            raise ConfigError(f"p must be a single point of shape (3,) in m, got {self.p.shape}")
        G = system.field_matrix(self.p)
        self.G = G
        h = system.healthy
        self._healthy = np.flatnonzero(h)
        Gh = G[:, h]
        self._Gh = Gh
        self._imax = system.max_current[h].copy()
        R = system.resistance[h]
        Winv = 1.0 / R
        M = (Gh * Winv) @ Gh.T
        if np.linalg.matrix_rank(M) < 3:
            raise ConfigError(
                f"the healthy coils {self._healthy.tolist()} span fewer than 3 field directions; "
                "this allocator needs full rank"
            )
        P = (Winv[:, None] * Gh.T) @ np.linalg.inv(M)
        self._P = P  # healthy least-norm map (m, 3)
        full = np.zeros((system.n_coils, 3))
        full[h] = P
        self.pinv = full
        self._normals, self._offsets = system.reach_facets(self.p)
        self._scaled_normals = self._normals / self._offsets[:, None]
        # DAQP data (scaled to mT): simple bounds first, then 3 equality rows.
        m = len(self._healthy)
        self._H = np.diag(R).astype(float)
        self._f = np.zeros(m)
        self._A = np.ascontiguousarray(Gh * _MT)
        self._bu = np.concatenate([self._imax, np.zeros(3)])
        self._bl = np.concatenate([-self._imax, np.zeros(3)])
        self._sense = np.concatenate([np.zeros(m), 5 * np.ones(3)]).astype(np.intc)
        self._imax_full = system.max_current.copy()
        self._bmax2 = system.max_field**2
        self._b_entry = _entry_bound(self._bmax2)
        # background field at p (zero for most systems): G I + B_off = B
        self._off = system.offset_field(self.p) if system.has_offset else np.zeros(3)
        self._has_off = bool(system.has_offset)
        self._off_dots = self._normals @ self._off
        self._pmax = system.max_power
        self._R = R
        self._R_full = system.resistance.copy()
        self._check_policy(policy)

    def _check_policy(self, policy: str) -> str:
        if policy not in POLICIES:
            raise ConfigError(f"policy must be one of {', '.join(POLICIES)}, got {policy!r}")
        if policy == "least_squares" and self._pmax is not None:
            raise ConfigError(
                "policy 'least_squares' with a power cap (max_power) has no real-time path; use "
                "helixopt.CoilAllocation(..., policy='least_squares'), or 'raise'/'scale'"
            )
        return policy

    # -- reach ---------------------------------------------------------------------------------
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

    # -- solving -------------------------------------------------------------------------------
    def _qp(self, b: np.ndarray) -> np.ndarray:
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

    def _active_set(
        self, b: np.ndarray, start: np.ndarray, max_iter: int = 20
    ) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised primal-dual active-set method for a batch of saturated requests.

        For a guess of the clamped coils (``I_k = ±I_max,k``) the free currents follow in closed
        form, ``I_F = W_F G_Fᵀ (G_F W_F G_Fᵀ)⁻¹ (B - G_A I_A)`` with ``W = diag(1/(2R))``, and the
        clamped coils' multipliers are ``μ_k = -(2 R_k I_k + g_kᵀ ν)``. The clamped set is then
        updated by the primal-dual rule ``I_k + μ_k / (2 R_k) ≷ ±I_max,k`` (Hintermüller, Ito &
        Kunisch 2002) until it repeats. A sample is accepted only when its final point satisfies
        the KKT conditions (box within 1e-12 relative, multiplier signs) — then it is *the*
        unique solution of the strictly convex QP; the rest are returned as not converged and
        go to DAQP.

        Returns
        -------
        currents : numpy.ndarray (n, m)
        converged : numpy.ndarray of bool (n,)
        """
        G = self._A  # rows in mT/A, so M is O(1) and its determinant test is relative
        b = b * _MT
        imax = self._imax
        two_r = 2.0 * np.diag(self._H)
        n = b.shape[0]
        upper = start > imax
        lower = start < -imax
        cur = start.copy()
        done = np.zeros(n, dtype=bool)
        ok = np.zeros(n, dtype=bool)
        active = np.arange(n)
        for _ in range(max_iter):
            up, lo = upper[active], lower[active]
            clamped = up | lo
            free = ~clamped
            fixed = np.where(up, imax, 0.0) - np.where(lo, imax, 0.0)
            r = b[active] - fixed @ G.T
            w = free / two_r
            M = np.einsum("ik,nk,jk->nij", G, w, G)
            det = np.linalg.det(M)
            good = np.abs(det) > 1e-12
            nu = np.zeros((len(active), 3))
            if np.any(good):
                nu[good] = -np.linalg.solve(M[good], r[good][..., None])[..., 0]
            x = np.where(free, -w * (nu @ G), fixed)
            mu = -(two_r * x + nu @ G)
            mu = np.where(clamped, mu, 0.0)
            trial = x + mu / two_r
            new_up = trial > imax
            new_lo = trial < -imax
            same = np.all(new_up == up, axis=1) & np.all(new_lo == lo, axis=1) & good
            tol = 1e-12 * imax
            kkt = (
                np.all(np.abs(x) <= imax + tol, axis=1)
                & np.all(np.where(up, mu, 0.0) >= -1e-12, axis=1)
                & np.all(np.where(lo, -mu, 0.0) >= -1e-12, axis=1)
                & good
            )
            finished = same | ~good
            cur[active] = x
            ok[active[finished]] = kkt[finished]
            done[active[finished]] = True
            upper[active], lower[active] = new_up, new_lo
            active = active[~finished]
            if len(active) == 0:
                break
        return cur, ok & done

    def solve(self, B: ArrayLike, *, policy: str | None = None) -> AllocationResult:
        """Allocate a batch and report scale, saturation and reach.

        Parameters
        ----------
        B : array_like (3,) or (n, 3)
            Requested fields in T.
        policy : str, optional
            Override the allocator's policy for this call.

        Returns
        -------
        AllocationResult
            Always batch-shaped ((n, N) currents).

        Raises
        ------
        ConfigError
            ``B`` has the wrong shape or contains NaN/Inf, or the policy is unknown.
        OutOfReachError
            With ``policy="raise"``, for the first request beyond reach.
        """
        policy = self._check_policy(self.policy if policy is None else policy)
        return self._run(_check_fields(B), policy, full_reach=True)

    def _run(self, Bb: np.ndarray, policy: str, *, full_reach: bool) -> AllocationResult:
        n = Bb.shape[0]
        nb = np.sqrt(np.einsum("ij,ij->i", Bb, Bb))
        Ih = (Bb - self._off) @ self._P.T
        over = np.any(np.abs(Ih) > self._imax * (1.0 + _BOX_RTOL), axis=1)
        # least-norm within the box and |B| within the field limit (and the least-norm power
        # within the cap): within reach, no limit binds
        check = over | (nb > self.system.max_field)
        if self._pmax is not None:
            check |= (Ih * Ih) @ self._R > self._pmax
        if full_reach:
            reach = self.reach(Bb)
        else:
            reach = np.full(n, np.nan)
            reach[check] = self.reach(Bb[check])
        out_of_reach = check & (nb > reach * (1.0 + _BOX_RTOL))
        scale = np.ones(n)
        target = Bb
        sat = over
        if np.any(out_of_reach):
            k = int(np.flatnonzero(out_of_reach)[0])
            if policy == "raise":
                raise self._out_of_reach(Bb[k], k, int(out_of_reach.sum()), n, float(reach[k]))
            if policy == "scale":
                scale[out_of_reach] = reach[out_of_reach] / nb[out_of_reach] * (1 - SCALE_BACKOFF)
                target = Bb * scale[:, None]
                Ih[out_of_reach] = (target[out_of_reach] - self._off) @ self._P.T
                sat = np.any(np.abs(Ih) > self._imax * (1.0 + _BOX_RTOL), axis=1)
            else:  # least squares: those samples are projected below
                sat = over & ~out_of_reach
        idx = np.flatnonzero(sat)
        if len(idx):
            eff = target[idx] - self._off
            if self.batch_method == "active_set" and len(idx) > 1:
                sol, ok = self._active_set(eff, Ih[idx])
                Ih[idx[ok]] = sol[ok]
                idx, eff = idx[~ok], eff[~ok]
            for k, e in zip(idx, eff, strict=True):
                Ih[k] = self._qp(e)
        currents = np.zeros((n, self.system.n_coils))
        currents[:, self._healthy] = Ih
        if policy == "least_squares" and np.any(out_of_reach):
            for k in np.flatnonzero(out_of_reach):
                f_star = self.closest_field(Bb[k]) * (1 - SCALE_BACKOFF)
                currents[k, self._healthy] = self._min_power(f_star - self._off)
                scale[k] = float("nan")
        return AllocationResult(currents=currents, scale=scale, saturated=sat, reach=reach)

    def __call__(self, B: ArrayLike) -> np.ndarray:
        """Currents (A) for ``B`` (T): (3,) -> (N,), (n, 3) -> (n, N)."""
        arr = np.asarray(B, dtype=float)
        capped = self._pmax is not None
        if arr.shape == (3,):
            # fast single-sample path; NaN/Inf fail these comparisons and reach solve()'s checks
            eff = arr - self._off
            out = self.pinv @ eff
            nb2 = arr @ arr
            if (np.abs(out) <= self._imax_full).all() and nb2 <= self._bmax2:
                if not capped or self._R_full @ (out * out) <= self._pmax:
                    return out
            if nb2 <= self._bmax2 and np.isfinite(nb2) and not capped:
                # inside the reachable zonotope iff |n_f · B| <= h_f for every facet
                if (np.abs(self._normals @ eff) <= self._offsets * (1.0 + _BOX_RTOL)).all():
                    out = np.zeros(self.system.n_coils)  # within reach, a limit binds: the QP
                    out[self._healthy] = self._qp(eff)
                    return out
            return self.solve(arr).currents[0]
        if arr.ndim == 2 and arr.shape[1:] == (3,) and arr.shape[0] > 0:
            # fast batch path: when no sample needs a limit, the least-norm currents are the
            # allocation (NaN/Inf fail these comparisons and reach _check_fields)
            # (no background field: arr - 0 is arr, and a C-contiguous arr meets the same BLAS
            # call as the difference would; count_nonzero is the cheapest all())
            eff = arr if not self._has_off and arr.flags.carray else arr - self._off
            out = eff @ self.pinv.T
            fits = np.abs(out) <= self._imax_full
            if np.count_nonzero(fits) == fits.size:
                # no entry above _b_entry: every |B|² is within the field limit, no need to form it
                within = np.abs(arr).max() <= self._b_entry
                if not within:
                    norms_ok = np.einsum("ij,ij->i", arr, arr) <= self._bmax2
                    within = np.count_nonzero(norms_ok) == norms_ok.size
                if within and (not capped or ((out * out) @ self._R_full <= self._pmax).all()):
                    return out
        return self._run(_check_fields(arr), self.policy, full_reach=False).currents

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


def _entry_bound(bmax2: float) -> float:
    """The largest ``m`` with ``0 + m² + m² + m² <= bmax2`` in floating point (as ``einsum`` sums).

    Rounding is monotone, so a field whose three entries are all within ``±m`` has
    ``einsum("ij,ij->i")`` of its squares within ``bmax2`` (T²): the batch fast path need not
    form it.
    """
    m = math.sqrt(bmax2 / 3.0)
    while 0.0 + m * m + m * m + m * m > bmax2:
        m = math.nextafter(m, 0.0)
    return m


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


_CACHE: weakref.WeakKeyDictionary[CoilSystem, dict[tuple, Allocator]] = weakref.WeakKeyDictionary()


def allocate(
    system: CoilSystem, B: ArrayLike, *, p: ArrayLike | None = None, policy: str = "raise"
) -> np.ndarray:
    """Currents for requested fields, equal to the cvxpy allocation (≤ 1e-6 A).

    Parameters
    ----------
    system : CoilSystem
        The coils (model) and their limits.
    B : array_like (3,) or (n, 3)
        Requested fields in T.
    p : array_like (3,), optional
        Point in m (default the centre).
    policy : {"raise", "scale", "least_squares"}, optional
        Behaviour beyond reach.

    Returns
    -------
    numpy.ndarray
        (N,) or (n, N) currents in A.

    Raises
    ------
    ConfigError
        Bad shapes, NaN/Inf, unknown policy.
    OutOfReachError
        ``policy="raise"`` and a request is beyond reach.
    """
    key = (None if p is None else tuple(np.asarray(p, dtype=float).ravel().tolist()), policy)
    try:
        per = _CACHE.setdefault(system, {})
    except TypeError as exc:  # not weak-referenceable
        raise ConfigError(f"system must be a CoilSystem, got {type(system).__name__}") from exc
    alloc = per.get(key)
    if alloc is None:
        alloc = Allocator(system, p=p, policy=policy)
        per[key] = alloc
    return alloc(B)
