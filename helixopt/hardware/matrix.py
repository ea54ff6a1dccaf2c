"""A coil system given by measured actuation matrices at points, interpolated smoothly.

The table holds, at each of ``n`` measurement points ``p_j`` (m), the 3×N field per ampere and
optionally the 5×N gradient entries per ampere. Between the points each entry is interpolated by
a cubic radial-basis function with a linear polynomial tail,

    g(p) = Σ_j w_j |p - p_j|³ + c_0 + c · p,

whose weights solve the usual saddle-point system (exact at the points, C² between them, and
exact for fields linear in ``p``). Its gradient is analytic, ``∇g = Σ_j 3 w_j |p - p_j| (p - p_j)
+ c``; where the table gives gradient entries they are interpolated the same way instead. Points
outside the convex hull of the measurement points are refused (no extrapolation).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np
from scipy.spatial import ConvexHull, Delaunay, QhullError

from helixopt.core.checks import positive
from helixopt.core.exceptions import ConfigError
from helixopt.hardware.system import (
    GRADIENT_INDEX,
    PERTURB_AXIS_SIGMA,
    PERTURB_GAIN_SIGMA,
    PERTURB_POSITION_SIGMA,
    CoilSystem,
    model_keywords,
)

__all__ = ["MeasuredMatrixSystem", "CubicRBF"]

#: Smallest number of measurement points: the linear tail needs 4 non-coplanar points.
MIN_POINTS = 4


class CubicRBF:
    """Cubic RBF interpolant with a linear tail of several value columns at 3-D points.

    Parameters
    ----------
    points : numpy.ndarray (n, 3)
        Nodes in m (distinct, not coplanar).
    values : numpy.ndarray (n, q)
        Values at the nodes.
    """

    def __init__(self, points: np.ndarray, values: np.ndarray) -> None:
        n = len(points)
        d = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
        P = np.hstack([np.ones((n, 1)), points])
        A = np.block([[d**3, P], [P.T, np.zeros((4, 4))]])
        rhs = np.vstack([values, np.zeros((4, values.shape[1]))])
        try:
            sol = np.linalg.solve(A, rhs)
        except np.linalg.LinAlgError as exc:
            raise ConfigError(
                "the measurement points do not define an interpolant (repeated or coplanar points)"
            ) from exc
        self.points = points
        self.weights = sol[:n]
        self.const = sol[n]
        self.linear = sol[n + 1 :]  # (3, q)

    def __call__(self, x: np.ndarray, jac: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """Values (m, q) at points (m, 3) and, if ``jac``, their gradients (m, q, 3)."""
        diff = x[:, None, :] - self.points[None, :, :]
        r = np.sqrt(np.einsum("mni,mni->mn", diff, diff))
        val = (r**3) @ self.weights + self.const + x @ self.linear
        if not jac:
            return val, None
        grad = 3.0 * np.einsum("mn,mni,nq->mqi", r, diff, self.weights) + self.linear.T[None]
        return val, grad


@dataclass(frozen=True, eq=False, kw_only=True)
class MeasuredMatrixSystem(CoilSystem):
    """A coil system whose actuation matrix was measured at points (usually from a CSV/NPZ).

    Parameters
    ----------
    points : array_like (n, 3)
        Measurement points in m (at least 4, not coplanar).
    field_matrices : array_like (n, 3, N)
        Field per ampere at each point, T/A.
    gradient_matrices : array_like (n, 5, N), optional
        Gradient entries per ampere at each point, T/m/A (default: the interpolant's gradient).
    offset_fields : array_like (n, 3), optional
        Background field at zero current at each point, T.
    name : str, optional
        System name.
    max_current, max_field, ..., workspace_box
        The limits, as in :class:`~helixopt.hardware.system.CoilSystem`; the workspace is
        always also limited to the hull of the points.
    """

    kind: ClassVar[str] = "matrix"
    points: Any = field(default=None, repr=False)
    field_matrices: Any = field(default=None, repr=False)
    gradient_matrices: Any = field(default=None, repr=False)
    offset_fields: Any = field(default=None, repr=False)
    column_shift: Any = field(default=None, repr=False)
    name: str = "measured actuation matrices"
    workspace_radius: float | None = None
    _hull: Delaunay = field(init=False, repr=False)  # triangulation of the points
    _rbf: CubicRBF = field(init=False, repr=False)  # interpolant of the stacked columns

    def __post_init__(self) -> None:
        s = object.__setattr__
        pts = np.array(self.points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < MIN_POINTS:
            raise ConfigError(
                f"points must be (n, 3) in m with n >= {MIN_POINTS}, got shape {pts.shape}"
            )
        G = np.array(self.field_matrices, dtype=float)
        if G.ndim != 3 or G.shape[:2] != (len(pts), 3):
            raise ConfigError(f"field_matrices must be (n, 3, N), got shape {G.shape}")
        for name, arr in (("points", pts), ("field_matrices", G)):
            if not np.all(np.isfinite(arr)):
                raise ConfigError(f"{name} contains NaN or Inf")
            arr.setflags(write=False)
        s(self, "points", pts)
        s(self, "field_matrices", G)
        N = G.shape[2]
        cols = [G.reshape(len(pts), 3 * N)]
        if self.gradient_matrices is not None:
            Gg = np.array(self.gradient_matrices, dtype=float)
            if Gg.shape != (len(pts), 5, N) or not np.all(np.isfinite(Gg)):
                raise ConfigError(
                    f"gradient_matrices must be finite (n, 5, {N}), got shape {Gg.shape}"
                )
            Gg.setflags(write=False)
            s(self, "gradient_matrices", Gg)
            cols.append(Gg.reshape(len(pts), 5 * N))
        if self.offset_fields is not None:
            off = np.array(self.offset_fields, dtype=float)
            if off.shape != (len(pts), 3) or not np.all(np.isfinite(off)):
                raise ConfigError(f"offset_fields must be finite (n, 3), got shape {off.shape}")
            off.setflags(write=False)
            s(self, "offset_fields", off)
            cols.append(off)
        try:
            s(self, "_hull", Delaunay(pts))
            ConvexHull(pts)
        except QhullError as exc:
            raise ConfigError(
                "the measurement points span no volume (they are coplanar or repeated); "
                "measure at points that surround the workspace"
            ) from exc
        s(self, "_rbf", CubicRBF(pts, np.hstack(cols)))
        if self.column_shift is not None:
            shift = np.array(self.column_shift, dtype=float)
            if shift.shape != (N, 3) or not np.all(np.isfinite(shift)):
                raise ConfigError(f"column_shift must be finite ({N}, 3) in m, got {shift.shape}")
            shift.setflags(write=False)
            s(self, "column_shift", shift)
        self._init_limits()

    @property
    def n_coils(self) -> int:
        """int: number of coils N."""
        return int(self.field_matrices.shape[2])

    @property
    def label(self) -> str:
        """str: a one-line name of the system and its model."""
        grad = "measured" if self.gradient_matrices is not None else "from the interpolant"
        return (
            f"{self.name}: measured actuation matrices ({self.n_coils} coils, "
            f"{len(self.points)} points, gradients {grad})"
        )

    @property
    def has_offset(self) -> bool:
        """bool: whether the table gives a background field."""
        return self.offset_fields is not None

    def contains(self, p: Any) -> Any:
        """Whether each point lies in the workspace and inside the hull of the measurements."""
        ok = super().contains(p)
        arr = np.atleast_2d(np.asarray(p, dtype=float))
        inside = np.asarray(ok) & (self._hull.find_simplex(np.nan_to_num(arr)) >= 0)
        return inside[0] if np.ndim(p) == 1 else inside

    def _inside_extra(self, p: np.ndarray) -> bool:
        return bool(self._hull.find_simplex(p[None, :])[0] >= 0)

    def workspace_text(self) -> str:
        """The workspace, including the hull of the measurement points."""
        lo, hi = self.points.min(axis=0) * 1e3, self.points.max(axis=0) * 1e3
        extent = " × ".join(f"[{a:g}, {b:g}]" for a, b in zip(lo, hi, strict=True))
        base = super().workspace_text()
        hull = f"the hull of {len(self.points)} measurement points within {extent} mm"
        return hull if base == "unbounded" else f"{base} and {hull}"

    def _eval(self, pts: np.ndarray, jac: bool) -> tuple[np.ndarray, np.ndarray | None]:
        return self._rbf(pts, jac)

    def _model(self, pts: np.ndarray, jac: bool) -> tuple[np.ndarray, np.ndarray | None]:
        if self.column_shift is not None:
            return self._shifted_model(pts, jac)
        return self._table_model(pts, jac)

    def _shifted_model(self, pts: np.ndarray, jac: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Coil ``k``'s columns evaluated at ``p + column_shift[k]`` (a displaced coil)."""
        N = self.n_coils
        B = np.zeros((len(pts), 3, N))
        J = np.zeros((len(pts), 3, 3, N)) if jac else None
        for k in range(N):
            Bk, Jk = self._table_model(pts + self.column_shift[k], jac)
            B[..., k] = Bk[..., k]
            if J is not None:
                assert Jk is not None  # jac=True: the table model returns its Jacobian
                J[..., k] = Jk[..., k]
        return B, J

    def _table_model(self, pts: np.ndarray, jac: bool) -> tuple[np.ndarray, np.ndarray | None]:
        N = self.n_coils
        val, grad = self._eval(pts, jac and self.gradient_matrices is None)
        B = val[:, : 3 * N].reshape(-1, 3, N)
        if not jac:
            return B, None
        if self.gradient_matrices is None:
            assert grad is not None  # asked for with jac and no measured gradients
            J = np.moveaxis(grad[:, : 3 * N].reshape(-1, 3, N, 3), 3, 2)
            return B, J
        g5 = val[:, 3 * N : 8 * N].reshape(-1, 5, N)
        return B, _full_gradient(g5)

    def _offset_model(self, pts: np.ndarray, jac: bool) -> tuple[np.ndarray, np.ndarray | None]:
        if not self.has_offset:
            return super()._offset_model(pts, jac)
        val, grad = self._eval(pts, jac)
        B = val[:, -3:]
        return B, (None if grad is None else grad[:, -3:, :])

    def _model_dict(self) -> dict[str, Any]:
        opt = {
            "gradient_matrices_T_per_m_per_A": self.gradient_matrices,
            "offset_fields_T": self.offset_fields,
            "column_shift_m": self.column_shift,
        }
        return {
            "name": self.name,
            "points_m": self.points.tolist(),
            "field_matrices_T_per_A": self.field_matrices.tolist(),
            **{k: (None if v is None else np.asarray(v).tolist()) for k, v in opt.items()},
        }

    @classmethod
    def _from_model_dict(cls, model: Mapping[str, Any]) -> dict[str, Any]:
        keys = {
            "name": "name",
            "points_m": "points",
            "field_matrices_T_per_A": "field_matrices",
            "gradient_matrices_T_per_m_per_A": "gradient_matrices",
            "offset_fields_T": "offset_fields",
            "column_shift_m": "column_shift",
        }
        return model_keywords(
            model,
            keys,
            "matrix",
            optional=(
                "name",
                "gradient_matrices_T_per_m_per_A",
                "offset_fields_T",
                "column_shift_m",
            ),
        )

    def perturbed(
        self,
        seed: int,
        *,
        gain_sigma: float = PERTURB_GAIN_SIGMA,
        axis_sigma: float = PERTURB_AXIS_SIGMA,
        position_sigma: float = PERTURB_POSITION_SIGMA,
    ) -> MeasuredMatrixSystem:
        """A "true" system: each coil's columns scaled by a gain, turned by a small rotation and
        evaluated at a displaced point (the coil moved by ``-shift``).

        Parameters
        ----------
        seed : int
            Seed of the draw.
        gain_sigma : float, optional
            Relative s.d. of each coil's gain (default 5 %).
        axis_sigma : float, optional
            S.d. of each coil's rotation angle per axis, in rad (default 3°).
        position_sigma : float, optional
            S.d. of each coil's displacement per axis, in m (default 0.5 mm). Near the hull's
            boundary the displaced point may lie up to that far outside it, where the smooth
            interpolant is continued.
        """
        positive(gain_sigma, "gain_sigma", allow_zero=True)
        positive(axis_sigma, "axis_sigma", allow_zero=True)
        positive(position_sigma, "position_sigma", allow_zero=True)
        rng = np.random.default_rng(seed)
        N = self.n_coils
        gains = np.clip(1.0 + gain_sigma * rng.standard_normal(N), 0.2, None)
        rots = [_rotation(axis_sigma * rng.standard_normal(3)) for _ in range(N)]
        G = np.stack(
            [
                gains[k] * np.einsum("ij,nj->ni", rots[k], self.field_matrices[:, :, k])
                for k in range(N)
            ],
            axis=-1,
        )
        shift = position_sigma * rng.standard_normal((N, 3))
        if self.column_shift is not None:
            shift = shift + self.column_shift
        return replace(self, field_matrices=G, gradient_matrices=None, column_shift=shift)


def _rotation(v: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(v))
    if th == 0:
        return np.eye(3)
    e = v / th
    K = np.array([[0.0, -e[2], e[1]], [e[2], 0.0, -e[0]], [-e[1], e[0], 0.0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def _full_gradient(g5: np.ndarray) -> np.ndarray:
    """(m, 5, N) independent entries -> (m, 3, 3, N) symmetric traceless gradient."""
    m, _, N = g5.shape
    J = np.zeros((m, 3, 3, N))
    for row, (i, j) in enumerate(GRADIENT_INDEX):
        J[:, i, j] = g5[:, row]
        J[:, j, i] = g5[:, row]
    J[:, 2, 2] = -(J[:, 0, 0] + J[:, 1, 1])
    return J
