"""Experiment cards (``kind = "experiment"``, ``problems/*.toml``): a study described in TOML.

:class:`ExperimentCard` validates the card's tables into a
:class:`~helixopt.studies.config.StudyConfig` (quantities with units: ``"60 s"``, ``"300 um"``)
and runs the study; writing the report is the studio's
(:class:`helixopt.studio.demo.ExperimentReportCard`, the handler ``helixopt run`` opens).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from helixopt.core.cards import Card, CardReader, describe_settings
from helixopt.core.exceptions import ConfigError
from helixopt.runtime.heading import ESTIMATORS
from helixopt.sim.loop import LoopConfig
from helixopt.studies.config import TRANSFER_BALANCES, VRFT_MODES, StudyConfig
from helixopt.studies.study import PARTS, run_study

__all__ = ["ExperimentCard", "LOOP_UNITS", "STUDY_UNITS"]


def _config_from_reader(r: CardReader, base: StudyConfig) -> StudyConfig:
    changes: dict[str, Any] = {}
    if "robot" in r:
        changes["robot"] = r.string("robot", choices=("TS", "HS"))
    if "new_robot" in r:
        changes["new_robot"] = r.string("new_robot", choices=("TS", "HS"))
    if "disturbances" in r:
        changes["disturbances"] = r.string("disturbances", choices=("bench", "ideal", "harsh"))
    if "vrft_mode" in r:
        changes["vrft_mode"] = r.string("vrft_mode", choices=VRFT_MODES)
    if "disturbance_level" in r:
        changes["disturbance_level"] = r.number("disturbance_level", low=0.0)
    for key in ("seed", "n_sets", "points", "new_sets", "cv_folds", "vrft_order"):
        if key in r:
            changes[key] = r.integer(key, low=0 if key == "seed" else 1)
    if "kernels" in r:
        kernels = r.raw("kernels")
        if not isinstance(kernels, list) or not all(isinstance(k, str) for k in kernels):
            raise ConfigError(f"{r.where}: kernels: expected a list of kernel names")
        changes["kernels"] = tuple(kernels)
    for key in ("svr_C", "svr_gamma", "svr_epsilon"):
        if key in r:
            vals = r.raw(key)
            if not isinstance(vals, list) or not all(
                isinstance(v, int | float) and not isinstance(v, bool) and v > 0 for v in vals
            ):
                raise ConfigError(f"{r.where}: {key}: expected a list of positive numbers")
            changes[key] = tuple(float(v) for v in vals)
    if "test_fraction" in r:
        changes["test_fraction"] = r.number("test_fraction", low=0.0, high=0.5)
    for key, dim in (
        ("vrft_duration", "time"),
        ("reference_time_constant", "time"),
        ("step_duration", "time"),
        ("t_step", "time"),
        ("line_length", "length"),
        ("curve_amplitude", "length"),
        ("obstacle_margin", "length"),
        ("corner_segment", "length"),
    ):
        if key in r:
            changes[key] = r.quantity(key, dim)
    if "feedback_limit" in r:
        changes["feedback_limit"] = r.quantity("feedback_limit", "angle")
    if "vrft_max_gain" in r:
        value = r.raw("vrft_max_gain")
        changes["vrft_max_gain"] = None if value == "off" else r.number("vrft_max_gain", low=0.0)
    if "vrft_iv" in r:
        changes["vrft_iv"] = r.boolean("vrft_iv")
    if "stability" in r:
        value = r.raw("stability")
        changes["stability"] = None if value == "off" else r.number("stability", low=0.0, high=1.0)
    if "transfer_balance" in r:
        changes["transfer_balance"] = r.string("transfer_balance", choices=TRANSFER_BALANCES)
    if "transfer_ratios" in r:
        ratios = r.raw("transfer_ratios")
        if not isinstance(ratios, list) or not all(
            isinstance(p, list) and len(p) == 2 and all(isinstance(v, int) for v in p)
            for p in ratios
        ):
            raise ConfigError(f"{r.where}: transfer_ratios: expected pairs like [[4, 6], [1, 9]]")
        changes["transfer_ratios"] = tuple(tuple(p) for p in ratios)
    if "chosen_ratio" in r:
        pair = r.integers("chosen_ratio")
        if len(pair) != 2:
            raise ConfigError(f"{r.where}: chosen_ratio: expected a pair like [4, 6]")
        changes["chosen_ratio"] = tuple(pair)
    r.finish()
    return base.replace(**changes)


def _loop_from_reader(r: CardReader, base: LoopConfig) -> LoopConfig:
    changes: dict[str, Any] = {}
    for key, dim in (
        ("control_rate", "frequency"),
        ("field_rate", "frequency"),
        ("camera_fps", "frequency"),
        ("field_frequency", "frequency"),
        ("field_magnitude", "magnetic_flux_density"),
        ("position_noise", "length"),
        ("heading_window", "time"),
    ):
        if key in r:
            changes[key] = r.quantity(key, dim)
    if "vision" in r:
        changes["vision"] = r.boolean("vision")
    if "um_per_px" in r:
        changes["um_per_px"] = r.number("um_per_px", low=0.0)
    if "allocation_policy" in r:
        changes["allocation_policy"] = r.string(
            "allocation_policy", choices=("raise", "scale", "least_squares")
        )
    if "guidance_gain" in r:
        changes["guidance_gain"] = r.number("guidance_gain", low=0.0)
    if "guidance_anticipation" in r:  # "0 s": the paper's eqs. 10-17 exactly
        changes["guidance_anticipation"] = r.quantity("guidance_anticipation", "time")
    if "corner_angle" in r:
        changes["corner_angle"] = r.quantity("corner_angle", "angle")
    if "corner_tolerance" in r:
        value = r.raw("corner_tolerance")
        changes["corner_tolerance"] = (
            None if value == "off" else r.quantity("corner_tolerance", "length")
        )
    if "heading_estimator" in r:  # "kalman": its noise levels are identified by the design
        changes["heading_estimator"] = r.string("heading_estimator", choices=ESTIMATORS)
    r.finish()
    return dataclasses.replace(base, **changes)


#: Display units of the StudyConfig and LoopConfig quantities (what ``inspect`` shows a
#: default in); settings the card wrote are shown as written.
STUDY_UNITS: dict[str, tuple[str, str]] = {
    "vrft_duration": ("time", "s"),
    "vrft_hold": ("time", "s"),
    "vrft_step": ("angle", "deg"),
    "reference_time_constant": ("time", "ms"),
    "feedback_limit": ("angle", "deg"),
    "step_pairs": ("angle", "deg"),
    "step_duration": ("time", "s"),
    "t_step": ("time", "s"),
    "line_length": ("length", "um"),
    "curve_amplitude": ("length", "um"),
    "obstacle_margin": ("length", "um"),
    "corner_segment": ("length", "um"),
}
LOOP_UNITS: dict[str, tuple[str, str]] = {
    "control_rate": ("frequency", "Hz"),
    "field_rate": ("frequency", "Hz"),
    "camera_fps": ("frequency", "Hz"),
    "field_frequency": ("frequency", "Hz"),
    "field_magnitude": ("magnetic_flux_density", "mT"),
    "position_noise": ("length", "um"),
    "heading_window": ("time", "s"),
    "speed": ("speed", "um/s"),
    "finish_tolerance": ("length", "um"),
    "guidance_anticipation": ("time", "s"),
    "corner_angle": ("angle", "deg"),
    "corner_tolerance": ("length", "um"),
    "camera_width": ("", "px"),
    "camera_height": ("", "px"),
    "um_per_px": ("", "um/px"),
}


@dataclass(frozen=True)
class ExperimentCard:
    """Handler of ``kind = "experiment"`` cards (see ``problems/*.toml``).

    Card layout::

        [card]        kind = "experiment", name, description
        [experiment]  parts = ["steps", "tracking", ...], fast = false
        [study]       StudyConfig fields with units ("60 s", "300 um")
        [loop]        LoopConfig fields with units ("100 Hz", "10 mT")
        [sweep]       seeds = 8, levels = [0.5, 1.0, 1.5]   (for ``helixopt sweep``)
    """

    card: Card
    config: StudyConfig
    parts: tuple[str, ...]
    sweep_levels: tuple[float, ...] = (1.0,)
    sweep_metrics: tuple[str, ...] = ()

    @classmethod
    def from_card(cls, card: Card) -> ExperimentCard:
        """Validate the card's tables and build the study configuration."""
        r = card.reader()
        exp = r.table("experiment")
        parts = exp.raw("parts", list(PARTS))
        if not isinstance(parts, list) or not all(isinstance(p, str) for p in parts):
            raise ConfigError(f"{exp.where}: parts: expected a list of part names")
        unknown = sorted(set(parts) - set(PARTS))
        if unknown:
            raise ConfigError(f"{exp.where}: parts: unknown {unknown}; choose from {list(PARTS)}")
        fast = exp.boolean("fast", False)
        exp.finish()
        base = StudyConfig.fast() if fast else StudyConfig()
        loop = _loop_from_reader(r.table("loop", None), base.loop)
        config = _config_from_reader(r.table("study", None), base.replace(loop=loop))
        sw = r.table("sweep", None)
        levels = tuple(float(v) for v in sw.raw("levels", [1.0]))
        wanted = sw.raw("metrics", [])
        sw.finish()
        r.finish()
        return cls(card, config, tuple(parts), levels, tuple(wanted))

    def inspect(self) -> str:
        """The study settings as text, each in the units the card wrote (or its default's)."""
        lines = [f"experiment card {self.card.name!r}: parts {', '.join(self.parts)}"]
        cfg, data = self.config, self.card.data
        study = [
            (f.name, getattr(cfg, f.name)) for f in dataclasses.fields(cfg) if f.name != "loop"
        ]
        lines += describe_settings(study, written=data.get("study", {}), units=STUDY_UNITS)
        lines.append("  loop")
        loop = [(f.name, getattr(cfg.loop, f.name)) for f in dataclasses.fields(cfg.loop)]
        lines += describe_settings(
            loop, written=data.get("loop", {}), units=LOOP_UNITS, indent="    ", width=22
        )
        metrics = ", ".join(self.sweep_metrics) or "all"
        lines.append(
            f"  sweep: disturbance levels {list(self.sweep_levels)} (scale of the preset, "
            f"dimensionless), metrics {metrics}"
        )
        return "\n".join(lines)

    def study(self, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
        """Run the card's study (see :func:`helixopt.studies.study.run_study`).

        Parameters
        ----------
        progress : callable, optional
            Called with a short message at each stage.

        Returns
        -------
        dict
            ``metrics`` (JSON-safe), ``records`` and ``extras``; nothing is written.
        """
        return run_study(self.config, parts=self.parts, progress=progress)
