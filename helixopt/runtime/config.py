"""The runtime's settings: rates, field, heading estimate and guidance (SI units)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

from helixopt.core.checks import positive
from helixopt.core.exceptions import ConfigError
from helixopt.datadriven.data_checks import FROZEN_FRAMES
from helixopt.runtime.heading import ESTIMATORS
from helixopt.solvers.allocator import POLICIES

__all__ = [
    "CARD_KEYS",
    "PARTIAL_DEFAULTS",
    "RuntimeConfig",
    "SEARCH_BODY_LENGTHS",
    "SEARCH_HORIZON_S",
    "check_fault_and_rate_settings",
    "settings_from_card",
]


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
    guidance_anticipation : float
        Lead time of the guidance before a corner, s (default 0.3 s; ``0``: the paper's eqs.
        10–17 exactly). Over the last ``speed × guidance_anticipation`` of arclength before a
        vertex that turns by at least ``corner_angle``, the desired heading ramps through the
        turn (:class:`~helixopt.control.guidance.PathFollower`), so the lagging heading loop
        turns at the corner instead of overshooting it; smooth paths are not changed.
    corner_angle : float
        Smallest turn of a path vertex that counts as a corner, rad (default 20°; in (0, π]).
    corner_tolerance : float or None
        Round each corner with a tangent arc that stays within this distance of the vertex, m,
        and follow the rounded path (default ``None``: follow the polyline as given).
    stale_after_s : float
        The run is *stale* (currents zero) once no position was accepted for longer than this,
        s (default 0.5 s; see the fault policy of :class:`helixopt.runtime.runtime.Runtime`).
    frozen_frames : int
        A tracker that reports the exact same position on this many frames in a row is frozen:
        stale until a new position comes (default 8, ≈ 0.27 s at 30 fps; ≥ 2).
    gate_speed_factor : float
        The outlier gate's speed bound, a multiple of ``speed`` (default 2: the robot moves at
        most ``2 v_f`` between two frames).
    gate_position_noise : float
        ``σ`` of a camera position per axis, m, for the outlier gate (default 1.5 µm, the
        tracker's barycentre error at 1 µm/px).
    gate_sigma : float
        ``k`` of the gate: a frame farther than ``gate_speed_factor · speed · Δt + k σ`` from
        the last accepted position (``Δt`` since it) is rejected (default 6).
    reacquire_frames : int
        After this many gate-rejected frames in a row that agree with each other (each within
        the gate of the one before), the last of them is accepted and the estimate restarts
        there (default 5; ≥ 2), so a wrong fix is never held forever.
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
    guidance_anticipation: float = 0.3
    corner_angle: float = math.radians(20.0)
    corner_tolerance: float | None = None
    stale_after_s: float = 0.5
    frozen_frames: int = FROZEN_FRAMES
    gate_speed_factor: float = 2.0
    gate_position_noise: float = 1.5e-6
    gate_sigma: float = 6.0
    reacquire_frames: int = 5

    def __post_init__(self) -> None:
        self._check_settings(resolved=True)

    def _check_settings(self, *, resolved: bool) -> None:
        """Check every runtime setting. ``resolved=False`` (a simulator's
        :class:`~helixopt.sim.loop.LoopConfig`, before the design) lets ``speed`` be ``None``
        (the robot's nominal speed) and the Kalman filter's noise levels wait to be identified."""
        for name in ("control_rate", "field_rate", "field_frequency", "field_magnitude"):
            positive(getattr(self, name), name)
        positive(self.heading_window, "heading_window")
        positive(self.guidance_gain, "guidance_gain", allow_zero=True)
        if resolved or self.speed is not None:
            positive(self.speed, "speed")
        positive(self.finish_tolerance, "finish_tolerance", allow_zero=True)
        if self.search_window is not None:
            positive(self.search_window, "search_window")
        positive(self.guidance_anticipation, "guidance_anticipation", allow_zero=True)
        positive(self.corner_angle, "corner_angle")
        if self.corner_angle > math.pi:
            raise ConfigError(
                f"corner_angle must lie in (0, pi] rad (a vertex turns by at most pi), "
                f"got {self.corner_angle!r}"
            )
        if self.corner_tolerance is not None:
            positive(self.corner_tolerance, "corner_tolerance")
        check_fault_and_rate_settings(self)
        if self.heading_estimator not in ESTIMATORS:
            raise ConfigError(
                f"heading_estimator must be one of {ESTIMATORS}, got {self.heading_estimator!r}"
            )
        for name in ("heading_position_noise", "heading_accel_psd"):
            if getattr(self, name) is not None:
                positive(getattr(self, name), name)
            elif self.heading_estimator == "kalman" and resolved:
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
        """Build from a complete mapping (a bundle's ``runtime`` table, :meth:`to_dict`).

        Every field is required: a missing key raises :class:`ConfigError` naming it (a
        deleted key must not silently take a default, e.g. a designed ``speed``), and so does
        an unknown key.
        """
        known = [f.name for f in fields(cls)]
        _check_keys(values, where)
        missing = [k for k in known if k not in values]
        if missing:
            raise ConfigError(
                f"{where}: missing keys {missing}; every runtime setting must be given "
                "(write it with RuntimeConfig.to_dict, or read a user card with from_partial)"
            )
        return cls(**dict(values))

    @classmethod
    def from_partial(cls, values: Mapping[str, Any], *, where: str = "runtime") -> RuntimeConfig:
        """Build from a partial mapping (a user's card): missing keys take the documented
        defaults (:data:`PARTIAL_DEFAULTS`, the class defaults); unknown keys raise."""
        _check_keys(values, where)
        return cls(**dict(values))


#: How a card's ``[runtime]`` table writes each setting: ``field -> (card key, kind)``, the kind
#: a dimension for a quantity with its unit (``control_rate = "100 Hz"``), or ``"number"``,
#: ``"integer"`` or ``"string"``. One table for every setting, so a card can set each of them.
CARD_KEYS: dict[str, tuple[str, str]] = {
    "control_rate": ("control_rate", "frequency"),
    "field_rate": ("field_rate", "frequency"),
    "field_frequency": ("field_frequency", "frequency"),
    "field_magnitude": ("field", "magnetic_flux_density"),
    "allocation_policy": ("allocation_policy", "string"),
    "heading_window": ("heading_window", "time"),
    "heading_estimator": ("heading_estimator", "string"),
    "heading_position_noise": ("heading_position_noise", "length"),
    "heading_accel_psd": ("heading_accel_psd_m2_per_s3", "number"),
    "guidance_gain": ("guidance_gain", "number"),
    "guidance_form": ("guidance_form", "string"),
    "speed": ("speed", "speed"),
    "finish_tolerance": ("finish_tolerance", "length"),
    "search_window": ("search_window", "length"),
    "guidance_anticipation": ("guidance_anticipation", "time"),
    "corner_angle": ("corner_angle", "angle"),
    "corner_tolerance": ("corner_tolerance", "length"),
    "stale_after_s": ("stale_after", "time"),
    "frozen_frames": ("frozen_frames", "integer"),
    "gate_speed_factor": ("gate_speed_factor", "number"),
    "gate_position_noise": ("gate_position_noise", "length"),
    "gate_sigma": ("gate_sigma", "number"),
    "reacquire_frames": ("reacquire_frames", "integer"),
}


def check_fault_and_rate_settings(cfg: Any) -> None:
    """The settings the 2-D and the 3-D runtime share: the fault policy's (``stale_after_s``,
    the position gate's, ``frozen_frames``, ``reacquire_frames``, ``allocation_policy``) and
    the field rate, an integer multiple of the control rate.

    Raises
    ------
    ConfigError
        A setting out of range, naming it.
    """
    for name in ("stale_after_s", "gate_speed_factor", "gate_position_noise", "gate_sigma"):
        positive(getattr(cfg, name), name)
    if cfg.gate_speed_factor < 1.0:
        raise ConfigError(
            f"gate_speed_factor must be >= 1 (a multiple of speed), got {cfg.gate_speed_factor}"
        )
    for name in ("frozen_frames", "reacquire_frames"):
        v = getattr(cfg, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < 2:
            raise ConfigError(f"{name} must be an integer >= 2 (frames), got {v!r}")
    ratio = cfg.field_rate / cfg.control_rate
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ConfigError(
            f"field_rate ({cfg.field_rate} Hz) must be an integer multiple of control_rate "
            f"({cfg.control_rate} Hz)"
        )
    if cfg.allocation_policy not in POLICIES:
        raise ConfigError(
            f"allocation_policy must be one of {', '.join(POLICIES)}, got {cfg.allocation_policy!r}"
        )


def settings_from_card(
    table: Any,
    *,
    skip: tuple[str, ...] = (),
    keys: Mapping[str, tuple[str, str]] | None = None,
) -> dict[str, Any]:
    """The runtime settings a card's ``[runtime]`` table gives (:data:`CARD_KEYS`), in SI.

    Parameters
    ----------
    table : helixopt.core.cards.CardReader
        The ``[runtime]`` table; its unknown keys are left for the caller's ``finish()``.
    skip : tuple of str
        Settings the card may not give (set elsewhere, e.g. the acquisition's field rate).
    keys : mapping, optional
        ``field -> (card key, kind)`` (kind ``"number"``, ``"integer"``, ``"string"``,
        ``"boolean"`` or a unit dimension); default :data:`CARD_KEYS` (the 3-D lab card passes
        its runtime's).

    Returns
    -------
    dict
        ``field -> value`` of the keys present; RuntimeConfig (or the simulator's LoopConfig)
        checks them and fills in the rest with the defaults.
    """
    out: dict[str, Any] = {}
    for name, (key, kind) in (CARD_KEYS if keys is None else keys).items():
        if name in skip or key not in table:
            continue
        if kind == "number":
            out[name] = table.number(key)
        elif kind == "integer":
            out[name] = table.integer(key)
        elif kind == "string":
            out[name] = table.string(key)
        elif kind == "boolean":
            out[name] = table.boolean(key)
        else:
            out[name] = table.quantity(key, kind)
    return out


def _check_keys(values: Mapping[str, Any], where: str) -> None:
    if not isinstance(values, Mapping):
        raise ConfigError(f"{where}: expected a table of settings, got {type(values).__name__}")
    known = {f.name for f in fields(RuntimeConfig)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ConfigError(f"{where}: unknown keys {unknown}; known: {sorted(known)}")


#: The defaults :meth:`RuntimeConfig.from_partial` fills in (the class defaults).
PARTIAL_DEFAULTS: dict[str, Any] = RuntimeConfig().to_dict()
