"""Real-time allocation at a moving point: ``G(p)`` re-evaluated at every sample.

:class:`MovingPointAllocator` is defined in :mod:`helixopt.solvers.allocator` (``allocate(system,
B, p=p)`` uses it, and it falls back on ``Allocator``) and importable from here.

:class:`~helixopt.solvers.allocator.Allocator` precomputes everything for one point. When the robot
moves, the field must be produced where the robot is, so ``G(p)`` (and the background field
``B_off(p)``) change every sample. :class:`MovingPointAllocator` evaluates them per sample and
settles the sample in one compiled call (:mod:`helixopt.solvers.active_set`): the weighted
least-norm currents ``I = W Gᵀ (G W Gᵀ)⁻¹ (B - B_off)`` (``W = 1/R``, the 3×3 system in closed
form) when no limit binds, else the facets of the reachable zonotope at ``p``, the reach, the
``"scale"`` policy and the QP, exactly as the allocator built for that point does. For an MPEM
calibration and the eight-coil model ``G(p)`` itself is evaluated in that call
(:mod:`helixopt.solvers.moving_kernels`: only the multipole orders with a non-zero coefficient, or
the eight-coil model's magnetic charges); other models evaluate it with ``field_matrix(p)``.
Nothing is built or kept per point: the memory is constant however many points are asked. Samples
the kernels do not settle (beyond reach under ``"raise"`` or ``"least_squares"``, a QP not settled)
go to a temporary :class:`~helixopt.solvers.allocator.Allocator` at that point, which applies the
policy exactly (DAQP, reach from the zonotope) and is dropped after the call. So the answer always
equals the cvxpy allocation at that point.
"""

from __future__ import annotations

from helixopt.solvers.allocator import MovingPointAllocator

__all__ = ["MovingPointAllocator"]
