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
check it, it never calls them. While the kernels load in a background thread
(:func:`load_kernels` with ``background=True``, which ``Runtime.load`` starts in a fresh process)
an allocator uses the exact NumPy / DAQP path (:meth:`Allocator.solve`'s) and switches to the
compiled one on the first call after they are ready.

Examples
--------
>>> from helixopt.hardware.coils import EightCoilSystem
>>> alloc = Allocator(EightCoilSystem())
>>> I = alloc([0.0, 0.0, 10e-3])
>>> I.shape
(8,)
"""

from __future__ import annotations

import threading
import weakref
from dataclasses import dataclass
from types import ModuleType

import numpy as np
from numpy.typing import ArrayLike

from helixopt.core import jit
from helixopt.core.exceptions import ConfigError
from helixopt.hardware.coils import EightCoilSystem
from helixopt.hardware.mpem import MPEMSystem, pack_sources
from helixopt.hardware.system import _WORKSPACE_RTOL, CoilSystem
from helixopt.solvers.exact import (
    _BOX_RTOL,
    _MT,
    POLICIES,
    SCALE_BACKOFF,
    ExactPaths,
    _check_fields,
)

__all__ = [
    "Allocator",
    "AllocationResult",
    "MovingPointAllocator",
    "allocate",
    "compile_kernels",
    "load_kernels",
    "KERNEL_GROUPS",
    "POLICIES",
    "SCALE_BACKOFF",
]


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


class Allocator(ExactPaths):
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
    (n, N) in A, equal (to ≤ 1e-6 A) to ``CoilAllocation(system, p=p).solve(B)``. Not
    thread-safe (the compiled calls share one scratch array): one allocator per thread.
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
        #: whether the compiled kernels are still to be attached (loading in the background)
        self._pending = False
        if batch_method == "active_set":
            self._attach(_kernels_or_none())

    def _attach(self, k: ModuleType | None) -> None:
        """Use the compiled kernels ``k`` (None: still loading, the NumPy / DAQP path)."""
        self._pending = k is None
        if k is None:
            return
        system = self.system
        self._W = k.pack(
            n_coils=system.n_coils,
            healthy=self._healthy,
            resistance=self._R,
            max_current=self._imax,
            max_field=system.max_field,
            max_power=self._pmax,
            policy=self.policy,
            rtol=_BOX_RTOL,
            backoff=SCALE_BACKOFF,
            Gh_mT=self._Gh * _MT,
            offset=self._off,
            normals=self._normals,
            offsets=self._offsets,
            has_offset=self._has_off,
        )
        self._k = k

    def _check_policy(self, policy: str) -> str:
        if policy not in POLICIES:
            raise ConfigError(f"policy must be one of {', '.join(POLICIES)}, got {policy!r}")
        if policy == "least_squares" and self._pmax is not None:
            raise ConfigError(
                "policy 'least_squares' with a power cap (max_power) has no real-time path; use "
                "helixopt.CoilAllocation(..., policy='least_squares'), or 'raise'/'scale'"
            )
        return policy

    # -- solving -------------------------------------------------------------------------------
    def _qp(self, b: np.ndarray) -> np.ndarray:
        """The min-power healthy currents for ``G I = b`` (background removed) in the box."""
        if self._k is not None:
            x = np.empty(len(self._healthy))
            if self._k.solve_qp(np.ascontiguousarray(b, dtype=float), self._W, x):
                return x
        return self._qp_daqp(b)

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
            if check.any():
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
        if k is None and self._pending and _KERNELS:  # the background load has finished
            self._attach(_KERNELS[0])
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


def _mpem_kernels() -> ModuleType:
    from helixopt.solvers import moving_kernels

    return moving_kernels


def _packed_sources(system: CoilSystem) -> np.ndarray | None:
    """The system's field model as packed sources for the compiled ``G(p)``, or None."""
    cls = type(system)
    if cls._inside_extra is not CoilSystem._inside_extra:
        return None
    if (
        isinstance(system, MPEMSystem)
        and cls._model is MPEMSystem._model
        and cls._offset_model is MPEMSystem._offset_model
    ):
        return pack_sources(
            system.source_position,
            system.source_direction,
            system.b_coeff,
            system.a_coeff,
            system.source_coil,
        )
    if (
        isinstance(system, EightCoilSystem)
        and cls._model is EightCoilSystem._model
        and cls._offset_model is CoilSystem._offset_model
    ):
        # two charges per coil, +q at the pole plane and -q a core length behind (coils.py)
        poles = np.asarray(system._poles, dtype=float)  # (2, N, 3)
        n = system.n_coils
        q = np.concatenate([system.charges, -np.asarray(system.charges)])
        K = 2 * n
        return pack_sources(
            poles.reshape(K, 3),
            np.tile([0.0, 0.0, 1.0], (K, 1)),
            np.zeros((K, 1)),
            np.zeros((K, 1)),
            np.tile(np.arange(n), 2),
            charge=q,
        )
    return None


class MovingPointAllocator:
    """Minimum-power currents for a field requested at a point that changes every sample.

    Parameters
    ----------
    system : CoilSystem
        The coils (model) and their limits.
    policy : {"raise", "scale", "least_squares"}, optional
        Behaviour beyond reach, as in :class:`~helixopt.solvers.allocator.Allocator`.

    Notes
    -----
    Not thread-safe (the compiled calls share one scratch array).

    Examples
    --------
    >>> from helixopt.hardware.coils import EightCoilSystem
    >>> alloc = MovingPointAllocator(EightCoilSystem())
    >>> alloc([0.0, 0.0, 10e-3], p=[1e-3, 0.0, 0.0]).shape
    (8,)
    """

    def __init__(self, system: CoilSystem, *, policy: str = "raise") -> None:
        if not isinstance(system, CoilSystem):
            raise ConfigError(f"system must be a CoilSystem, got {type(system).__name__}")
        if policy not in POLICIES:
            raise ConfigError(f"policy must be one of {', '.join(POLICIES)}, got {policy!r}")
        self.system = system
        self.policy = policy
        self._k = _kernels()
        h = np.flatnonzero(system.healthy)
        rad = system.workspace_radius
        box = system.workspace_box
        if box is not None:  # the slack of CoilSystem.contains
            slack = _WORKSPACE_RTOL * float(np.max(np.abs(box)))
            box = np.column_stack([box[:, 0] - slack, box[:, 1] + slack])
        self._W = self._k.pack(
            n_coils=system.n_coils,
            healthy=h,
            resistance=system.resistance[h],
            max_current=system.max_current[h],
            max_field=system.max_field,
            max_power=system.max_power,
            policy=policy,
            rtol=_BOX_RTOL,
            backoff=SCALE_BACKOFF,
            has_offset=system.has_offset,
            workspace=(np.inf if rad is None else (rad * (1 + _WORKSPACE_RTOL)) ** 2, box),
        )
        self._n = system.n_coils
        self._zero = np.zeros(3)
        # a field model the kernel evaluates itself (an MPEM calibration, the eight-coil model's
        # magnetic charges), with the base class's workspace: G(p) in the same compiled call
        self._S = _packed_sources(system)
        self._mk: ModuleType | None = None if self._S is None else _mpem_kernels()
        self._warm()

    def _warm(self) -> None:
        """Call each kernel once, so that the first real sample does not load compiled code."""
        z = np.zeros((1, 3))
        out, st = np.empty((1, self._n)), np.empty(1, dtype=np.int64)
        if self._mk is not None:
            self._mk.alloc_mpem(z[0], z[0], self._S, self._W, out[0])
            self._mk.alloc_mpem_batch(z, z, self._S, self._W, out, st)
        else:
            G = np.ascontiguousarray(self.system.field_matrix())
            self._k.alloc_moving(z[0], G, z[0], self._W, out[0])
            self._k.alloc_moving_batch(z, G[None], z, self._W, out, st)

    def __call__(self, B: ArrayLike, *, p: ArrayLike) -> np.ndarray:
        """Currents (A, (N,)) for one request ``B`` (T, (3,)) at ``p`` (m, (3,))."""
        p = np.asarray(p, dtype=float)
        b = np.asarray(B, dtype=float)
        if p.shape == (3,) and b.shape == (3,):
            if not (p.flags.c_contiguous and b.flags.c_contiguous):
                p, b = np.ascontiguousarray(p), np.ascontiguousarray(b)
            out = np.empty(self._n)
            if self._mk is not None:
                st = self._mk.alloc_mpem(p, b, self._S, self._W, out)
            else:
                G = np.ascontiguousarray(self.system.field_matrix(p))
                off = self.system.offset_field(p) if self.system.has_offset else self._zero
                st = self._k.alloc_moving(b, G, off, self._W, out)
            if st <= self._k.SCALED:
                return out
        return self.solve(np.atleast_2d(b), p=np.atleast_2d(p))[0]

    def at(self, B: ArrayLike, *, p: ArrayLike) -> np.ndarray:
        """Currents for requests ``B`` ((3,) or (n, 3), T) all at one point ``p`` ((3,), m)."""
        b = np.asarray(B, dtype=float)
        if b.ndim != 2:
            return self(b, p=p)  # one request
        pt = np.asarray(p, dtype=float)
        if pt.shape != (3,):
            raise ConfigError(f"p must be a single point of shape (3,) in m, got {pt.shape}")
        return self.solve(b, p=np.tile(pt, (len(b), 1)))

    def solve(self, B: ArrayLike, *, p: ArrayLike) -> np.ndarray:
        """Currents (A, (n, N)) for requests ``B`` (T, (n, 3)) at points ``p`` (m, (n, 3)).

        Raises
        ------
        ConfigError
            Shapes, NaN/Inf, points outside the workspace.
        OutOfReachError
            ``policy="raise"`` and a request is beyond reach at its point.
        """
        P = np.ascontiguousarray(p, dtype=float)
        B = np.ascontiguousarray(B, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3 or B.shape != P.shape:
            raise ConfigError(
                f"p and B must both have shape (n, 3) (m and T), got {P.shape} and {B.shape}"
            )
        if not np.all(np.isfinite(B)):
            raise ConfigError("B contains NaN or Inf; give finite fields in T")
        out = np.empty((len(P), self._n))
        status = np.empty(len(P), dtype=np.int64)
        if self._mk is not None:
            self._mk.alloc_mpem_batch(P, B, self._S, self._W, out, status)
            outside = np.flatnonzero(status == self._k.OUTSIDE)
            if len(outside):  # the system's own check: the named error, or inside after all
                self.system.field_matrix(P[outside])
        else:
            G = np.ascontiguousarray(self.system.field_matrix(P))
            off = self.system.offset_field(P) if self.system.has_offset else np.zeros_like(P)
            self._k.alloc_moving_batch(B, G, np.ascontiguousarray(off), self._W, out, status)
        for k in np.flatnonzero(status > self._k.SCALED):
            # beyond reach under raise/least_squares, or a QP not settled: the exact allocator at
            # that point, dropped after the call
            alloc = Allocator(self.system, p=P[k], policy=self.policy)
            out[k] = alloc.solve(B[k]).currents[0]
        return out


#: Per system, keyed by (at the centre, policy): the centre's allocator, and one moving-point
#: allocator for every other point (nothing is kept per point: constant memory however many
#: points are asked).
_CACHE: weakref.WeakKeyDictionary[CoilSystem, dict[tuple, object]] = weakref.WeakKeyDictionary()


#: The compiled kernels once loaded (:func:`_kernels`), and the lock of their loading.
_KERNELS: list[ModuleType] = []
_KERNELS_LOCK = threading.Lock()


def _kernels() -> ModuleType:
    """The compiled kernels (imports numba and loads them, once per process; thread-safe)."""
    if _KERNELS:
        return _KERNELS[0]
    with _KERNELS_LOCK:
        if not _KERNELS:
            _KERNELS.append(_warm_kernels())
    return _KERNELS[0]


def _kernels_or_none() -> ModuleType | None:
    """The compiled kernels, or None while they load in the background (never waits then)."""
    if _KERNELS:
        return _KERNELS[0]
    if jit.warming():
        return None
    return _kernels()


#: The groups of compiled entry points (:func:`compile_kernels`): ``"fixed"`` the real-time
#: fixed-point calls (single and batched: ``hx.allocate``, the runtime's period), ``"exact"``
#: the box QP that :meth:`Allocator.solve` settles with.
KERNEL_GROUPS = ("fixed", "exact")


def _warm_kernels() -> ModuleType:
    return compile_kernels(KERNEL_GROUPS)


def compile_kernels(groups: tuple[str, ...] = KERNEL_GROUPS) -> ModuleType:
    """Compile, or load from numba's disk cache, the allocation kernels of ``groups``.

    Each group is called once on a tiny three-coil problem, which compiles it (a first run:
    seconds, then cached on disk) or loads it from the cache (milliseconds). Processes that
    share the disk cache can compile the groups side by side (the demo does).

    Parameters
    ----------
    groups : tuple of str, optional
        Any of :data:`KERNEL_GROUPS` (default all).

    Returns
    -------
    types.ModuleType
        :mod:`helixopt.solvers.active_set`, its kernels of ``groups`` compiled.

    Raises
    ------
    ConfigError
        An unknown group.
    """
    from helixopt.solvers import active_set

    unknown = sorted(set(groups) - set(KERNEL_GROUPS))
    if unknown:
        raise ConfigError(f"groups: unknown kernel group(s) {unknown}; choose from {KERNEL_GROUPS}")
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
    if "fixed" in groups:  # the batch first: the single call then reuses its whole call tree
        active_set.alloc_fixed_batch(b, W, out, np.empty(1, dtype=np.int64))
        active_set.alloc_fixed(b[0], W, out[0])
    if "exact" in groups:
        active_set.solve_qp(b[0], W, out[0])
        active_set.solve_qp_batch(b, W, out, np.empty(1, dtype=bool))
    return active_set


def load_kernels(*, background: bool = False) -> bool:
    """Load the compiled allocation kernels now, or in a background thread.

    Parameters
    ----------
    background : bool, optional
        Start loading them in a thread (:func:`helixopt.core.jit.load_in_background`, only when
        numba is not imported yet) and return at once; allocators built or called meanwhile
        use the exact NumPy / DAQP path and switch to the compiled one when it is ready.
        Default: load now (and wait for a background load).

    Returns
    -------
    bool
        Whether the compiled kernels are loaded.
    """
    if background:
        jit.load_in_background([_kernels])
        return bool(_KERNELS)
    try:
        jit.wait()
    except RuntimeError:  # the background load failed (and warned): try here, raising its error
        pass
    _kernels()
    return True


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
    return alloc.at(B, p=p)  # type: ignore[attr-defined]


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
            alloc = MovingPointAllocator(system, policy=policy)
        per[key] = alloc
    _LAST[0], _LAST[1] = weakref.ref(system), per
    return alloc
