"""The runtime's settings: rates, field, heading estimate and guidance (SI units)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

from helixopt.core.checks import positive
from helixopt.core.exceptions import ConfigError
from helixopt.runtime.heading import ESTIMATORS
from helixopt.solvers.allocator import POLICIES

__all__ = ["RuntimeConfig", "SEARCH_HORIZON_S", "SEARCH_BODY_LENGTHS"]


#: Time horizon of the guidance's nearest-segment search, s: around the last projection the
#: follower searches two body lengths plus the arclength the robot covers in this time, so a
#: position a frame (or a lost stretch of frames) later is never matched to a far segment of a
#: path that crosses itself.
SEARCH_HORIZON_S = 1.0

#: Body lengths of the search window either side of the last projection (see above).
SEARCH_BODY_LENGTHS = 2.0


@dataclass(frozen=True)
class RuntimeConfig:
    """Rates, field and guidance settings of the runtime (SI units).

    Attributes
    ----------
    control_rate : float
        Controller and guidance rate, Hz (paper: 100 Hz).
    field_rate : float
        Field-sample and allocation rate, Hz; an integer multiple of ``control_rate``.
    field_frequency : float
        Rotation frequency of the field, Hz.
    field_magnitude : float
        Field magnitude, T.
    allocation_policy : str
        Fields beyond reach: ``"raise"``, ``"scale"`` or ``"least_squares"``.
    heading_window : float
        Window of measured positions for the motion direction, s.
    heading_estimator : str
        ``"ls"``, ``"two_point"`` or ``"kalman"`` (:mod:`helixopt.runtime.heading`).
    heading_position_noise : float or None
        Position noise of the ``"kalman"`` estimator, m (identified from logged positions).
    heading_accel_psd : float or None
        Acceleration PSD of the ``"kalman"`` estimator, m²/s³ (identified likewise).
    guidance_gain : float
        ``k`` of the guiding direction (1/s for the arctan form).
    guidance_form : str
        ``"arctan"`` (eq. 13) or ``"unit"`` (eq. 17 as printed).
    speed : float
        ``v_f`` of the arctan form, m/s (the robot's speed at ``field_frequency``).
    finish_tolerance : float
        The path is finished once the projection is this close (m of arclength) to its end.
    search_window : float or None
        Half-width of the guidance's nearest-segment search, m (``None``: the whole path).
    """

    control_rate: float = 100.0
    field_rate: float = 1000.0
    field_frequency: float = 4.25
    field_magnitude: float = 10e-3
    allocation_policy: str = "raise"
    heading_window: float = 0.2
    heading_estimator: str = "ls"
    heading_position_noise: float | None = None
    heading_accel_psd: float | None = None
    guidance_gain: float = 1.0
    guidance_form: str = "arctan"
    speed: float = 38.5e-6
    finish_tolerance: float = 1e-6
    search_window: float | None = None

    def __post_init__(self) -> None:
        for name in ("control_rate", "field_rate", "field_frequency", "field_magnitude"):
            positive(getattr(self, name), name)
        positive(self.heading_window, "heading_window")
        positive(self.guidance_gain, "guidance_gain", allow_zero=True)
        positive(self.speed, "speed")
        positive(self.finish_tolerance, "finish_tolerance", allow_zero=True)
        if self.search_window is not None:
            positive(self.search_window, "search_window")
        ratio = self.field_rate / self.control_rate
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(
                f"field_rate ({self.field_rate} Hz) must be an integer multiple of control_rate "
                f"({self.control_rate} Hz)"
            )
        if self.allocation_policy not in POLICIES:
            raise ConfigError(
                f"allocation_policy must be one of {', '.join(POLICIES)}, "
                f"got {self.allocation_policy!r}"
            )
        if self.heading_estimator not in ESTIMATORS:
            raise ConfigError(
                f"heading_estimator must be one of {ESTIMATORS}, got {self.heading_estimator!r}"
            )
        for name in ("heading_position_noise", "heading_accel_psd"):
            if getattr(self, name) is not None:
                positive(getattr(self, name), name)
            elif self.heading_estimator == "kalman":
                raise ConfigError(
                    f"heading_estimator 'kalman' needs {name}; identify it from logged "
                    "positions (helixopt.runtime.heading.identify_position_noise)"
                )
        if self.guidance_form not in ("arctan", "unit"):
            raise ConfigError(
                f"guidance_form must be 'arctan' or 'unit', got {self.guidance_form!r}"
            )

    @property
    def samples_per_period(self) -> int:
        """int: Field samples per control period."""
        return int(round(self.field_rate / self.control_rate))

    def to_dict(self) -> dict[str, Any]:
        """The settings as a JSON-safe dict (the bundle's ``runtime`` table)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], *, where: str = "runtime") -> RuntimeConfig:
        """Build from a mapping; unknown or missing keys raise :class:`ConfigError`."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(f"{where}: unknown keys {unknown}; known: {sorted(known)}")
        return cls(**dict(values))
