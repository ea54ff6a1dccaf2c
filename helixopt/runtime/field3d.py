"""Fields in 3-D at the robot: a field rotating about any axis, and its currents on any coils.

:class:`RotatingField3D` gives phase-continuous samples of a field rotating about a changing
axis: each new axis starts from the last field direction projected on its rotation plane, so a
change of axis never makes the field jump. :class:`FieldAllocator3D` turns the samples into
coil currents at the robot's position, by :func:`helixopt.allocate` or, with
``zero_gradient=True``, with the five gradient components at the robot held at zero (3 field +
5 gradient rows, square on eight coils: the pulling force is removed rather than fought). One
implementation for the rig's :class:`~helixopt.runtime.runtime3d.Runtime3D` and the simulator's
3-D loop (:mod:`helixopt.sim.loop3d`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from helixopt.core.exceptions import ConfigError, OutOfReachError
from helixopt.core.jit import compiled_on_first_use
from helixopt.hardware.system import CoilSystem
from helixopt.solvers.allocator import allocate

__all__ = ["ALLOCATION_REFRESH", "FieldAllocator3D", "RotatingField3D"]

#: The zero-gradient allocation map is rebuilt once the robot has moved this far, m.
ALLOCATION_REFRESH = 100e-6


class RotatingField3D:
    """Phase-continuous samples of a field rotating about a changing axis."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Start again from a field along +z."""
        self._b = np.array([0.0, 0.0, 1.0])

    def samples(
        self, axis: ArrayLike, frequency: float, magnitude: float, n: int, dt: float
    ) -> NDArray[np.float64]:
        """``n`` samples (n, 3) T, rotating positively about ``axis`` at ``frequency`` Hz.

        The first sample is the last field direction projected on the new rotation plane and
        advanced by one sample.
        """
        out = np.empty((n, 3))
        a = np.asarray(axis, dtype=float)
        _samples()(self._b, float(a[0]), float(a[1]), float(a[2]), frequency * dt, magnitude, out)
        return out


def _samples_kernel(
    b: Any, ex: Any, ey: Any, ez: Any, cycles: Any, magnitude: Any, out: Any
) -> Any:  # pragma: no cover - numba
    """Field samples rotating about ``e`` from the last direction ``b`` (updated in place)."""
    ne = math.sqrt(ex * ex + ey * ey + ez * ez)
    ex, ey, ez = ex / ne, ey / ne, ez / ne
    d = b[0] * ex + b[1] * ey + b[2] * ez
    bx, by, bz = b[0] - d * ex, b[1] - d * ey, b[2] - d * ez
    nb = math.sqrt(bx * bx + by * by + bz * bz)
    if nb < 1e-9:
        rx, ry, rz = (0.0, 0.0, 1.0) if abs(ez) < 0.9 else (1.0, 0.0, 0.0)
        d = rx * ex + ry * ey + rz * ez
        bx, by, bz = rx - d * ex, ry - d * ey, rz - d * ez
        nb = math.sqrt(bx * bx + by * by + bz * bz)
    bx, by, bz = bx / nb, by / nb, bz / nb
    wx, wy, wz = ey * bz - ez * by, ez * bx - ex * bz, ex * by - ey * bx
    step = 2.0 * math.pi * cycles
    c = s = 0.0
    for k in range(out.shape[0]):
        c, s = math.cos(step * (k + 1)), math.sin(step * (k + 1))
        out[k, 0] = magnitude * (c * bx + s * wx)
        out[k, 1] = magnitude * (c * by + s * wy)
        out[k, 2] = magnitude * (c * bz + s * wz)
    b[0], b[1], b[2] = c * bx + s * wx, c * by + s * wy, c * bz + s * wz


_samples = compiled_on_first_use(_samples_kernel)


class FieldAllocator3D:
    """Currents for field samples at the robot's position on any coil system.

    Parameters
    ----------
    system : CoilSystem
        The lab's model of the coils.
    zero_gradient : bool, optional
        Constrain the field gradient at the robot to zero (needs ≥ 8 healthy coils).
    policy : str, optional
        :func:`helixopt.allocate`'s policy for the plain allocation.
    """

    def __init__(
        self, system: CoilSystem, *, zero_gradient: bool = False, policy: str = "raise"
    ) -> None:
        if not isinstance(system, CoilSystem):
            raise ConfigError(f"system must be a CoilSystem, got {type(system).__name__}")
        self.system = system
        self.zero_gradient = bool(zero_gradient)
        self.policy = policy
        if self.zero_gradient and int(system.healthy.sum()) < 8:
            raise ConfigError(
                f"zero_gradient needs at least 8 healthy coils (3 field + 5 gradient rows), "
                f"the system has {int(system.healthy.sum())}; use zero_gradient=False"
            )
        self._imin = float(system.max_current.min()) * (1 + 1e-9)
        #: Per coil, the largest current allowed (the coil's limit plus 1e-9 relative), A.
        self.limit = np.asarray(system.max_current, dtype=float) * (1 + 1e-9)
        self._p: NDArray[np.float64] | None = None
        self._map: NDArray[np.float64] | None = None
        #: Where the zero-gradient map was built (NaN before the first build), m.
        self.built_at = np.full(3, np.nan)

    def _build(self, p: NDArray[np.float64]) -> None:
        s = self.system
        h = s.healthy
        A = np.vstack([s.field_matrix(p), s.gradient_matrix(p)])[:, h]
        W = 1.0 / s.resistance[h]
        M = (A * W) @ A.T
        if np.linalg.matrix_rank(M) < 8:
            raise ConfigError(
                "the field and gradient rows at the robot are rank deficient: the gradient "
                "cannot be set to zero here; use zero_gradient=False"
            )
        full = np.zeros((s.n_coils, 3))
        full[h] = ((W[:, None] * A.T) @ np.linalg.inv(M))[:, :3]
        self._map = full.T.copy()
        self._p = p.copy()
        self.built_at[:] = p

    def cached_map(self) -> NDArray[np.float64]:
        """The zero-gradient map (3, N) last built, at :attr:`built_at` (zeros before any)."""
        if self._map is None:
            return np.zeros((3, self.system.n_coils))
        return self._map

    def linear_map(self, p: ArrayLike) -> NDArray[np.float64]:
        """The zero-gradient allocation at ``p``: currents ``B @ map`` (map (3, N), A/T).

        The map is rebuilt once ``p`` lies more than :data:`ALLOCATION_REFRESH` from the point
        it was built at (as :meth:`__call__` does); the array returned is the allocator's own
        (do not modify it).

        Raises
        ------
        ConfigError
            Without ``zero_gradient`` (the plain allocation is not linear in ``B``), or rank
            deficient rows at ``p``.
        """
        if not self.zero_gradient:
            raise ConfigError(
                "linear_map needs zero_gradient=True (the plain allocation is not a fixed "
                "linear map of the field); call the allocator instead"
            )
        pos = p if type(p) is np.ndarray else np.asarray(p, dtype=float)
        q = self._p
        if q is None or math.dist(pos, q) > ALLOCATION_REFRESH:
            self._build(np.asarray(pos, dtype=float))
        assert self._map is not None
        return self._map

    def __call__(self, p: ArrayLike, B: ArrayLike) -> NDArray[np.float64]:
        """Currents (k, N) A for the field samples ``B`` (k, 3) T at the point ``p`` (m).

        Raises
        ------
        OutOfReachError
            A zero-gradient current beyond the coils' limit.
        """
        pos = np.asarray(p, dtype=float)
        Bk = np.asarray(B, dtype=float)
        if not self.zero_gradient:
            return np.asarray(allocate(self.system, Bk, p=pos, policy=self.policy))
        q = self._p
        if q is None or math.dist(pos, q) > ALLOCATION_REFRESH:
            self._build(pos)
        assert self._map is not None
        cur = Bk @ self._map
        if float(np.abs(cur).max()) > self._imin:
            over = np.abs(cur) > self.system.max_current * (1 + 1e-9)
            if over.any():
                k, c = np.argwhere(over)[0]
                raise OutOfReachError(
                    f"the zero-gradient field needs {cur[k, c]:.3f} A in coil {c}, beyond its "
                    f"{self.system.max_current[c]:.3f} A limit; lower field_magnitude or use "
                    "zero_gradient=False"
                )
        return cur
