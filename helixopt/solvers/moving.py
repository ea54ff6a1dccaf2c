"""Real-time allocation at a moving point: ``G(p)`` re-evaluated at every sample.

:class:`~helixopt.solvers.allocator.Allocator` precomputes everything for one point. When the
robot moves, the field must be produced where the robot is, so ``G(p)`` (and the background
field ``B_off(p)``) change every sample. :class:`MovingPointAllocator` evaluates them per sample
and settles the sample in one compiled call (:mod:`helixopt.solvers.active_set`): the weighted
least-norm currents ``I = W Gᵀ (G W Gᵀ)⁻¹ (B - B_off)`` (``W = 1/R``, the 3×3 system in closed
form) when no limit binds, else the facets of the reachable zonotope at ``p``, the reach, the
``"scale"`` policy and the QP, exactly as the allocator built for that point does. For an MPEM
calibration ``G(p)`` itself is evaluated in that call (:mod:`helixopt.solvers.moving_kernels`,
only the orders with a non-zero coefficient). Nothing is built or kept per point: the memory is
constant however many points are asked. Samples the kernels do not settle (beyond reach under
``"raise"`` or ``"least_squares"``, a QP not settled) go to a temporary
:class:`~helixopt.solvers.allocator.Allocator` at that point, which applies the policy exactly
(DAQP, reach from the zonotope) and is dropped after the call. So the answer always equals the
cvxpy allocation at that point.
"""

from __future__ import annotations

from types import ModuleType

import numpy as np
from numpy.typing import ArrayLike

from helixopt.core.exceptions import ConfigError
from helixopt.hardware.mpem import MPEMSystem
from helixopt.hardware.system import _WORKSPACE_RTOL, CoilSystem
from helixopt.solvers.allocator import _BOX_RTOL, POLICIES, SCALE_BACKOFF, Allocator, _kernels

__all__ = ["MovingPointAllocator"]


def _mpem_kernels() -> ModuleType:
    from helixopt.solvers import moving_kernels

    return moving_kernels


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
        # an MPEM calibration with the base class's workspace and model: G(p) in the kernel
        cls = type(system)
        self._mk: ModuleType | None = None
        if (
            isinstance(system, MPEMSystem)
            and cls._inside_extra is CoilSystem._inside_extra
            and cls._model is MPEMSystem._model
            and cls._offset_model is MPEMSystem._offset_model
        ):
            self._mk = _mpem_kernels()
            self._S = self._mk.pack_sources(
                system.source_position,
                system.source_direction,
                system.b_coeff,
                system.a_coeff,
                system.source_coil,
            )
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

    def __call__(self, p: ArrayLike, B: ArrayLike) -> np.ndarray:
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
        return self.solve(np.atleast_2d(p), np.atleast_2d(b))[0]

    def at(self, p: ArrayLike, B: ArrayLike) -> np.ndarray:
        """Currents for requests ``B`` ((3,) or (n, 3), T) all at one point ``p`` ((3,), m)."""
        b = np.asarray(B, dtype=float)
        if b.ndim != 2:
            return self(p, b)  # one request
        pt = np.asarray(p, dtype=float)
        if pt.shape != (3,):
            raise ConfigError(f"p must be a single point of shape (3,) in m, got {pt.shape}")
        return self.solve(np.tile(pt, (len(b), 1)), b)

    def solve(self, P: ArrayLike, B: ArrayLike) -> np.ndarray:
        """Currents (A, (n, N)) for requests ``B`` (T, (n, 3)) at points ``P`` (m, (n, 3)).

        Raises
        ------
        ConfigError
            Shapes, NaN/Inf, points outside the workspace.
        OutOfReachError
            ``policy="raise"`` and a request is beyond reach at its point.
        """
        P = np.ascontiguousarray(P, dtype=float)
        B = np.ascontiguousarray(B, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3 or B.shape != P.shape:
            raise ConfigError(
                f"P and B must both have shape (n, 3) (m and T), got {P.shape} and {B.shape}"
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
