"""The real-time coil allocation path: the same currents as the cvxpy problem, fast.

For a request ``B`` (T) at a fixed point ``p`` the allocation problem is the small QP

    minimise  Σ R_k I_k²   subject to  G I + B_off = B,  |I_k| <= I_max,k,  I_k = 0 for failed
    coils,  Σ R_k I_k² <= P_max (optional).

Without binding limits its solution is the weighted least-norm current
``I = W Gᵀ (G W Gᵀ)⁻¹ (B - B_off)`` with ``W = diag(1/R)`` (eq. 2 written for the 3×N,
under-determined G; eq. 2 as printed is the over-determined form). When a current limit binds,
the QP over the healthy coils is solved by a compiled dual active-set method
(:mod:`helixopt.solvers.active_set`, numba): its answer satisfies the box exactly and is accepted
only when the field rows are met to 1e-10 mT, which makes it *the* solution of the strictly
convex QP; DAQP (a dual active-set solver, exact to round-off at this size) takes any sample it
does not settle. The power cap never moves the minimiser (the objective is the power), it only
decides reach.

One call — a single sample or the batch of a control period — is one compiled call: the
least-norm fast path, the reach along each request (the facets of the reachable zonotope, the
field limit and the power cap), the ``"scale"`` policy and the QP. Measured side by side in
``benchmarks/allocation.py``: a saturated single call costs no more than twice a free one and
less than DAQP called directly on the same QP.

Requests beyond reach follow the same named policies as :class:`helixopt.convex.allocation.
CoilAllocation`: ``"raise"`` (:class:`~helixopt.core.exceptions.OutOfReachError` naming the binding
limit and the reachable magnitude), ``"scale"`` (the largest ``s <= 1`` with ``G I = s B``; the
reach along a direction is computed exactly from the facets of the reachable zonotope) and
``"least_squares"`` (the reachable field closest to ``B``: the projection of ``B`` onto the
zonotope intersected with the field-limit ball, by DAQP in the three field coordinates and a
bisection on the ball's multiplier, then the min-power currents for it). ``"raise"`` and
``"least_squares"`` beyond reach take the exact Python path (:meth:`Allocator.solve`). This
module imports numpy and daqp, and numba when the first allocator is built: the cvxpy problems
check it, it never calls them.

Examples
--------
>>> from helixopt.hardware.coils import EightCoilSystem
>>> alloc = Allocator(EightCoilSystem())
>>> I = alloc([0.0, 0.0, 10e-3])
>>> I.shape
(8,)
"""

from __future__ import annotations

import functools
import weakref
from dataclasses import dataclass
from types import ModuleType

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
        ``"active_set"`` (default): the compiled path (:mod:`helixopt.solvers.active_set`), with
        DAQP for any sample it does not settle. ``"daqp"``: the reference path — every call goes
        through :meth:`solve` (reach from the facets in NumPy) with DAQP on each saturated
        sample.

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
        # background field at p (zero for most systems): G I + B_off = B
        self._off = system.offset_field(self.p) if system.has_offset else np.zeros(3)
        self._has_off = bool(system.has_offset)
        self._off_dots = self._normals @ self._off
        self._pmax = system.max_power
        self._R = R
        self._check_policy(policy)
        self._k: ModuleType | None = None
        if batch_method == "active_set":
            self._k = _kernels()
            self._W = self._k.pack(
                n_coils=system.n_coils,
                healthy=self._healthy,
                resistance=R,
                max_current=self._imax,
                max_field=system.max_field,
                max_power=self._pmax,
                policy=policy,
                rtol=_BOX_RTOL,
                backoff=SCALE_BACKOFF,
                Gh_mT=Gh * _MT,
                offset=self._off,
                normals=self._normals,
                offsets=self._offsets,
                has_offset=self._has_off,
            )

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
        """The min-power healthy currents for ``G I = b`` (background removed) in the box."""
        if self._k is not None:
            x = np.empty(len(self._healthy))
            if self._k.solve_qp(np.ascontiguousarray(b, dtype=float), self._W, x):
                return x
        return self._qp_daqp(b)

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
            if self._k is not None:
                sol = np.empty((len(idx), len(self._healthy)))
                ok = np.empty(len(idx), dtype=bool)
                self._k.solve_qp_batch(np.ascontiguousarray(eff), self._W, sol, ok)
                Ih[idx[ok]] = sol[ok]
                idx, eff = idx[~ok], eff[~ok]
            for k, e in zip(idx, eff, strict=True):
                Ih[k] = self._qp_daqp(e)
        currents = np.zeros((n, self.system.n_coils))
        currents[:, self._healthy] = Ih
        if policy == "least_squares" and np.any(out_of_reach):
            for k in np.flatnonzero(out_of_reach):
                f_star = self.closest_field(Bb[k]) * (1 - SCALE_BACKOFF)
                currents[k, self._healthy] = self._min_power(f_star - self._off)
                scale[k] = float("nan")
        return AllocationResult(currents=currents, scale=scale, saturated=sat, reach=reach)

    def __call__(self, B: ArrayLike) -> np.ndarray:
        """Currents (A) for ``B`` (T): (3,) -> (N,), (n, 3) -> (n, N).

        One compiled call settles the sample(s) — the least-norm currents where no limit binds,
        else the reach, the ``"scale"`` policy and the QP; what it does not settle (beyond reach
        under ``"raise"``/``"least_squares"``, NaN/Inf, a QP not settled) takes :meth:`solve`'s
        exact path, which raises the named errors.
        """
        arr = np.asarray(B, dtype=float)
        k = self._k
        if k is not None and arr.flags.c_contiguous:
            if arr.shape == (3,):
                out = np.empty(self.system.n_coils)
                if k.alloc_fixed(arr, self._W, out) <= k.SCALED:
                    return out
                return self.solve(arr).currents[0]
            if arr.ndim == 2 and arr.shape[1:] == (3,) and arr.shape[0] > 0:
                out = np.empty((arr.shape[0], self.system.n_coils))
                status = np.empty(arr.shape[0], dtype=np.int64)
                if k.alloc_fixed_batch(arr, self._W, out, status) == 0:
                    return out
        elif k is not None and arr.ndim in (1, 2):
            return self(np.ascontiguousarray(arr))
        res = self._run(_check_fields(arr), self.policy, full_reach=False)
        return res.currents[0] if arr.shape == (3,) else res.currents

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


#: Per system, keyed by (at the centre, policy): the centre's allocator, and one moving-point
#: allocator for every other point (nothing is kept per point: constant memory however many
#: points are asked).
_CACHE: weakref.WeakKeyDictionary[CoilSystem, dict[tuple, object]] = weakref.WeakKeyDictionary()


@functools.cache
def _kernels() -> ModuleType:
    """The compiled kernels (imports numba and loads them, once per process)."""
    from helixopt.solvers import active_set

    W = active_set.pack(
        n_coils=3,
        healthy=np.arange(3),
        resistance=np.ones(3),
        max_current=np.ones(3),
        max_field=1.0,
        max_power=None,
        policy="scale",
        rtol=_BOX_RTOL,
        backoff=SCALE_BACKOFF,
        Gh_mT=np.eye(3),
        offset=np.zeros(3),
        normals=np.eye(3),
        offsets=np.ones(3),
    )
    b, out = np.zeros((1, 3)), np.empty((1, 3))
    active_set.alloc_fixed(b[0], W, out[0])  # compiled on first use (from the disk cache)
    active_set.alloc_fixed_batch(b, W, out, np.empty(1, dtype=np.int64))
    active_set.solve_qp(b[0], W, out[0])
    active_set.solve_qp_batch(b, W, out, np.empty(1, dtype=bool))
    return active_set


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
    key = (p is None, policy)
    last = _LAST[0]
    if last is not None and last() is system and key in _LAST[1]:
        alloc = _LAST[1][key]  # the same system as the last call: no weak-dictionary look-up
    else:
        alloc = _allocator_for(system, key)
    if p is None:
        return alloc(B)  # type: ignore[operator]
    return alloc.at(p, B)  # type: ignore[attr-defined]


#: The last system ``allocate`` served (a weak reference) and its allocators.
_LAST: list = [None, {}]


def _allocator_for(system: CoilSystem, key: tuple[bool, str]) -> object:
    """The cached allocator of ``system`` for ``key`` = (at the centre, policy), built once."""
    if not isinstance(system, CoilSystem):
        raise ConfigError(f"system must be a CoilSystem, got {type(system).__name__}")
    centre, policy = key
    if policy not in POLICIES:
        raise ConfigError(f"policy must be one of {', '.join(POLICIES)}, got {policy!r}")
    per = _CACHE.setdefault(system, {})
    alloc = per.get(key)
    if alloc is None:
        if centre:
            alloc = Allocator(system, policy=policy)
        else:
            from helixopt.solvers.moving import MovingPointAllocator

            alloc = MovingPointAllocator(system, policy=policy)
        per[key] = alloc
    _LAST[0], _LAST[1] = weakref.ref(system), per
    return alloc
