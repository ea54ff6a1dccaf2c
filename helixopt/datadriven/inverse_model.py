"""The direction inverse map θ_motion → θ_command (eq. 18) through direction cosines.

:class:`DirectionInverseMap` regresses the command direction on the motion direction through
(cos, sin) pairs with a two-output :class:`~helixopt.datadriven.svr.WeightedSVR` and returns
angles with ``atan2``, so the (−π, π] wrap causes no jump. Angles are in rad.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from helixopt.core.checks import wrap_angle
from helixopt.core.exceptions import ConfigError, NotFittedError
from helixopt.datadriven.svr import WeightedSVR

__all__ = ["DirectionInverseMap"]


class DirectionInverseMap:
    """Inverse motion model θ_motion → θ_command (eq. 18) through direction cosines.

    Fits a two-output :class:`WeightedSVR` from (cos θ_m, sin θ_m) to (cos θ_c, sin θ_c) and
    returns ``atan2`` of the prediction, so the (−π, π] wrap causes no jump.

    Parameters
    ----------
    **svr_params
        Hyper-parameters of :class:`WeightedSVR` (kernel, C, epsilon, gamma, ...).

    Raises
    ------
    ConfigError
        On an unknown hyper-parameter name.
    """

    def __init__(self, **svr_params: Any) -> None:
        known = set(WeightedSVR().get_params())
        unknown = set(svr_params) - known
        if unknown:
            raise ConfigError(
                f"unknown WeightedSVR parameter(s) {sorted(unknown)}; known: {sorted(known)}"
            )
        self.svr_params = dict(svr_params)

    @staticmethod
    def _angles(a: Any, name: str) -> np.ndarray:
        a = np.asarray(a, dtype=float)
        if a.ndim == 2 and a.shape[1] == 1:
            a = a[:, 0]
        if a.ndim != 1 or a.size == 0:
            raise ConfigError(f"{name} must be a non-empty 1-D array of angles in rad")
        if not np.all(np.isfinite(a)):
            raise ConfigError(f"{name} contains NaN or inf")
        return a

    @staticmethod
    def features(angle: Any) -> np.ndarray:
        """(cos, sin) of angles, shape (n, 2)."""
        a = np.asarray(angle, dtype=float).reshape(-1)
        return np.column_stack([np.cos(a), np.sin(a)])

    def fit(
        self, motion_angle: Any, command_angle: Any, sample_weight: Any = None
    ) -> DirectionInverseMap:
        """Fit the inverse map.

        Parameters
        ----------
        motion_angle : array-like of shape (n,)
            Observed motion directions (rad).
        command_angle : array-like of shape (n,)
            Field rotation-axis (command) angles that produced them (rad).
        sample_weight : array-like of shape (n,), optional
            Per-sample weights (e.g. from :func:`transfer_weights`).

        Returns
        -------
        DirectionInverseMap
            ``self``.
        """
        m = self._angles(motion_angle, "motion_angle")
        c = self._angles(command_angle, "command_angle")
        if m.size != c.size:
            raise ConfigError(f"motion_angle has {m.size} samples but command_angle has {c.size}")
        self.model_ = WeightedSVR(**self.svr_params).fit(
            self.features(m), self.features(c), sample_weight=sample_weight
        )
        return self

    def predict_vector(self, desired_motion_angle: Any) -> np.ndarray:
        """The raw (cos, sin) prediction, shape (n, 2) (its norm shows the model's confidence)."""
        if not hasattr(self, "model_"):
            raise NotFittedError("DirectionInverseMap is not fitted; call fit() first")
        a = self._angles(np.atleast_1d(desired_motion_angle), "desired_motion_angle")
        return self.model_.predict(self.features(a))

    def predict(self, desired_motion_angle: Any) -> np.ndarray | float:
        """Command angle (rad, in (−π, π]) for each desired motion angle.

        Parameters
        ----------
        desired_motion_angle : float or array-like of shape (n,)
            Desired motion directions (rad).

        Returns
        -------
        float or numpy.ndarray
            Command angles, same shape as the input.
        """
        scalar = np.ndim(desired_motion_angle) == 0
        v = self.predict_vector(desired_motion_angle)
        out = wrap_angle(np.arctan2(v[:, 1], v[:, 0]))
        return float(out[0]) if scalar else out
