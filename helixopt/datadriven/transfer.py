"""Transfer of an inverse model from an old robot to a new one: the weighted TS+HS data set.

:func:`transfer_weights` implements the paper's rule (Section IV-D, eqs. 26-27, Fig. 6): a new
sample weighs α, an old sample in the vicinity of a new sample weighs 1 − α, and the SVR uses
``C_i = α(i)·C0``. Angles are in rad.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from numbers import Real
from typing import Any

import numpy as np

from helixopt.core.checks import wrap_angle
from helixopt.core.exceptions import ConfigError

__all__ = ["TRANSFER_RATIOS", "TransferSet", "transfer_alpha", "transfer_weights"]

#: The TS:HS weight ratios of the paper's Fig. 14 (a)-(d).
TRANSFER_RATIOS: tuple[tuple[int, int], ...] = ((1, 1), (4, 6), (3, 7), (1, 9))


@dataclass(frozen=True, eq=False)
class TransferSet:
    """A weighted old+new data set for adaptive transfer (eqs. 26-27, Fig. 6).

    Unpacks as ``X, y, weights = transfer_weights(...)``.

    Attributes
    ----------
    X : numpy.ndarray
        Old samples (those kept) followed by all new samples.
    y : numpy.ndarray or None
        Targets in the same order (None if none were given).
    weights : numpy.ndarray
        α for new samples, 1 − α for old samples in a new sample's vicinity (``balance=
        "literal"``; scaled by the set counts with ``"count"``), and the ``outside`` rule's
        weight for the other old samples.
    is_new : numpy.ndarray of bool
        True for the new-robot rows.
    in_vicinity : numpy.ndarray of bool
        True for old rows within ``radius`` of some new sample (False for new rows).
    alpha : float
        Weight of the new samples.
    radius : float
        Vicinity radius used (units of X; rad for ``metric="angle"``).
    n_dropped : int
        Old samples removed (``outside="drop"``).
    """

    X: np.ndarray
    y: np.ndarray | None
    weights: np.ndarray
    is_new: np.ndarray
    in_vicinity: np.ndarray
    alpha: float
    radius: float
    n_dropped: int

    def __iter__(self) -> Iterator[Any]:
        return iter((self.X, self.y, self.weights))


def transfer_alpha(ratio: tuple[float, float] | float) -> float:
    """α of a TS:HS ratio: ``(old, new) -> new / (old + new)``; a float in (0, 1) is α itself."""
    if isinstance(ratio, Real) and not isinstance(ratio, bool):
        a = float(ratio)
    else:
        pair: Any = ratio  # (old, new); anything else is refused below
        try:
            old, new = (float(v) for v in pair)
        except (TypeError, ValueError) as exc:
            raise ConfigError(
                f"ratio must be (old, new) or alpha in (0, 1), got {ratio!r}"
            ) from exc
        if old < 0 or new <= 0 or not (np.isfinite(old) and np.isfinite(new)):
            raise ConfigError(f"ratio (old, new) needs old >= 0 and new > 0, got {ratio!r}")
        a = new / (old + new)
    if not (0 < a <= 1):
        raise ConfigError(f"alpha must be in (0, 1], got {a}")
    return a


def _as_points(X: Any, name: str, metric: str) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    if metric == "angle":
        if X.ndim == 2 and X.shape[1] == 1:
            X = X[:, 0]
        if X.ndim != 1:
            raise ConfigError(f"{name} must be 1-D angles (rad) for metric='angle'")
    else:
        if X.ndim == 1:
            X = X[:, None]
        if X.ndim != 2:
            raise ConfigError(f"{name} must be a 2-D array (n_samples, n_features)")
    if X.shape[0] == 0:
        raise ConfigError(f"{name} is empty")
    if not np.all(np.isfinite(X)):
        raise ConfigError(f"{name} contains NaN or inf")
    return X


def _distances(A: np.ndarray, B: np.ndarray, metric: str) -> np.ndarray:
    if metric == "angle":
        return np.abs(wrap_angle(A[:, None] - B[None, :]))
    sq = (A**2).sum(1)[:, None] + (B**2).sum(1)[None, :] - 2 * A @ B.T
    return np.sqrt(np.maximum(sq, 0.0))


def transfer_weights(
    old_X: Any,
    new_X: Any,
    ratio: tuple[float, float] | float = (4, 6),
    radius: float | None = None,
    *,
    old_y: Any = None,
    new_y: Any = None,
    metric: str = "euclidean",
    outside: str = "keep",
    balance: str = "literal",
) -> TransferSet:
    """Weighted data set for transferring an inverse model from an old robot to a new one.

    Implements the paper's rule (Section IV-D, eqs. 26-27, Fig. 6): a new sample weighs α, an
    old sample in the vicinity of a new sample weighs 1 − α; ``C_i = α(i)·C0``. The ratio is
    given as TS:HS = old:new, so (4, 6) → α = 0.6; the paper tries (1, 1), (4, 6), (3, 7),
    (1, 9) and picks (4, 6).

    Parameters
    ----------
    old_X : array-like of shape (n_old, d) or (n_old,)
        Old-robot (TS) inputs.
    new_X : array-like of shape (n_new, d) or (n_new,)
        New-robot (HS) inputs.
    ratio : (old, new) or float, default=(4, 6)
        The TS:HS weight ratio, or α directly.
    radius : float or None, default=None
        Vicinity radius (units of X; rad for ``metric="angle"``). Default: the median
        nearest-neighbour distance among the new samples (for evenly spaced new data, one
        spacing, so the vicinity covers the range the new data spans without gaps); with a
        single new sample, π/4 rad for angles or 1.0 otherwise.
    old_y, new_y : array-like, optional
        Targets, stacked in the same order.
    metric : {"euclidean", "angle"}, default="euclidean"
        ``"angle"`` treats 1-D inputs as angles and measures the wrapped difference.
    outside : {"keep", "scale", "drop"}, default="keep"
        What happens to old samples outside every new sample's vicinity. The paper only fixes
        the weights near new data. Default ``"keep"``: they keep the weight 1 they had when the
        old model was trained -- where the new robot has given no evidence, the old model's
        knowledge is the best available, and down-weighting it there would only let the
        regulariser flatten the map. ``"scale"``: weight 1 − α like the vicinity;
        ``"drop"``: removed (counted in ``n_dropped``).
    balance : {"literal", "count"}, default="literal"
        ``"literal"``: eqs. 26-27 as printed, α per new sample and 1 − α per old sample in the
        vicinity, so the *total* shares are α·n_new : (1 − α)·n_near and the robot with more
        sets dominates (62 TS sets against 20 HS sets at 4:6 give the TS data 2:1).
        ``"count"``: α is the share of the total weight in the vicinity, whatever the set
        counts: new samples weigh ``α·S/n_new`` and old samples in the vicinity
        ``(1 − α)·S/n_near``, with ``S = (n_new + n_near)/2`` (so with equal counts both forms
        give the same weights, and C0 keeps its scale). At 4:6 the new data then carry 60 % of
        the weight where they exist, as the paper describes.

    Returns
    -------
    TransferSet
        ``X``, ``y``, ``weights`` (unpackable as a tuple) plus bookkeeping.

    Raises
    ------
    ConfigError
        Bad shapes, NaN, a bad ratio or radius, or an unknown ``outside``/``metric``.
    """
    if metric not in ("euclidean", "angle"):
        raise ConfigError(f"metric must be 'euclidean' or 'angle', got {metric!r}")
    if outside not in ("keep", "scale", "drop"):
        raise ConfigError(f"outside must be 'keep', 'scale' or 'drop', got {outside!r}")
    if balance not in ("literal", "count"):
        raise ConfigError(f"balance must be 'literal' or 'count', got {balance!r}")
    Xo = _as_points(old_X, "old_X", metric)
    Xn = _as_points(new_X, "new_X", metric)
    if metric == "euclidean" and Xo.shape[1] != Xn.shape[1]:
        raise ConfigError(f"old_X has {Xo.shape[1]} features but new_X has {Xn.shape[1]}")
    alpha = transfer_alpha(ratio)
    if radius is None:
        if len(Xn) > 1:
            D = _distances(Xn, Xn, metric)
            np.fill_diagonal(D, np.inf)
            radius = float(np.median(D.min(axis=1)))
        else:
            radius = math.pi / 4 if metric == "angle" else 1.0
    radius = float(radius)
    if not (np.isfinite(radius) and radius >= 0):
        raise ConfigError(f"radius must be a finite number >= 0, got {radius!r}")
    near: np.ndarray = np.any(_distances(Xo, Xn, metric) <= radius, axis=1)
    w_new, w_near = alpha, 1.0 - alpha
    if balance == "count" and near.any():
        total = 0.5 * (len(Xn) + int(near.sum()))
        w_new, w_near = alpha * total / len(Xn), (1.0 - alpha) * total / int(near.sum())
    w_old = np.where(near, w_near, 1.0 if outside == "keep" else w_near)
    keep_old = near | (outside != "drop")
    yo = yn = None
    if (old_y is None) != (new_y is None):
        raise ConfigError("give both old_y and new_y, or neither")
    if old_y is not None:
        yo = np.asarray(old_y, dtype=float)
        yn = np.asarray(new_y, dtype=float)
        if yo.shape[0] != len(Xo) or yn.shape[0] != len(Xn):
            raise ConfigError(
                f"old_y has {yo.shape[0]} rows for {len(Xo)} old samples and new_y has "
                f"{yn.shape[0]} rows for {len(Xn)} new samples"
            )
        if not (np.all(np.isfinite(yo)) and np.all(np.isfinite(yn))):
            raise ConfigError("old_y or new_y contains NaN or inf")
    X = np.concatenate([Xo[keep_old], Xn], axis=0)
    y = None if yo is None else np.concatenate([yo[keep_old], yn], axis=0)
    weights = np.concatenate([w_old[keep_old], np.full(len(Xn), w_new)])
    is_new = np.concatenate([np.zeros(int(keep_old.sum()), bool), np.ones(len(Xn), bool)])
    in_vic = np.concatenate([near[keep_old], np.zeros(len(Xn), bool)])
    return TransferSet(
        X=X,
        y=y,
        weights=weights,
        is_new=is_new,
        in_vicinity=in_vic,
        alpha=alpha,
        radius=radius,
        n_dropped=int((~keep_old).sum()),
    )
