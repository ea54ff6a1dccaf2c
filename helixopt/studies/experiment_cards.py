"""Study cards (``problems/*.toml``): a 2-D experiment or the 3-D study described in TOML.

:class:`ExperimentCard` (``kind = "experiment"``) validates the card's tables into a
:class:`~helixopt.studies.config.StudyConfig` (quantities with units: ``"60 s"``, ``"300 um"``)
and runs the study; writing the report is the studio's
(:class:`helixopt.studio.demo.ExperimentReportCard`, the handler ``helixopt run`` opens).

:class:`ThreeDCard` (``kind = "three_d"``) validates a 3-D card into a
:class:`~helixopt.studies.three_d.Study3D`, the benches, coil systems, paths and controllers;
running it (the Monte Carlo over benches and its report) is
:class:`helixopt.studies.sweep3d.ThreeDReportCard`'s.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from helixopt.core.cards import Card, CardReader, describe_settings
from helixopt.core.exceptions import ConfigError
from helixopt.datadriven.inverse_map3d import Grid3D
from helixopt.datadriven.vrft import Stability
from helixopt.runtime.heading import ESTIMATORS
from helixopt.sim.loop import LoopConfig
from helixopt.sim.loop3d import LoopConfig3D
from helixopt.studies.config import TRANSFER_BALANCES, VRFT_MODES, StudyConfig
from helixopt.studies.study import PARTS, run_study
from helixopt.studies.three_d import Study3D
from helixopt.studies.three_d import paths as paths3d

__all__ = [
    "CONTROLLERS_3D",
    "DISTURBANCES_3D",
    "ExperimentCard",
    "LOOP3D_UNITS",
    "LOOP_UNITS",
    "STUDY3D_UNITS",
    "STUDY_UNITS",
    "SYSTEMS_3D",
    "ThreeDCard",
]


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


#: The 3-D card's coil systems, by name (each bench is drawn on each: the Plant3D of that seed).
SYSTEMS_3D: tuple[str, ...] = ("octomag", "eight coils")
#: The 3-D card's controllers (:func:`helixopt.studies.three_d.controllers3d`).
CONTROLLERS_3D: tuple[str, ...] = ("open loop", "oracle", "PID", "D2-OIC-3D")
#: The 3-D card's bench presets (:class:`helixopt.sim.plant3d.Disturbances3D`).
DISTURBANCES_3D: tuple[str, ...] = ("bench", "ideal")

STUDY3D_UNITS: dict[str, tuple[str, str]] = {
    "frequencies": ("frequency", "Hz"),
    "hold": ("time", "s"),
    "settle": ("time", "s"),
    "home_frequency": ("frequency", "Hz"),
    "vrft_duration": ("time", "s"),
    "vrft_hold": ("time", "s"),
    "vrft_step": ("angle", "deg"),
    "reference_time_constant": ("time", "s"),
    "feedback_limit": ("angle", "deg"),
}
LOOP3D_UNITS: dict[str, tuple[str, str]] = {
    "control_rate": ("frequency", "Hz"),
    "field_rate": ("frequency", "Hz"),
    "camera_fps": ("frequency", "Hz"),
    "field_magnitude": ("magnetic_flux_density", "mT"),
    "speed": ("speed", "um/s"),
    "position_noise": ("length", "um"),
    "direction_window": ("time", "s"),
    "finish_tolerance": ("length", "um"),
    "search_window": ("length", "um"),
    "lookahead": ("time", "s"),
    "guidance_gain": ("", "1/s"),
}
_STUDY3D_TIMES = ("hold", "settle", "vrft_duration", "reference_time_constant")
_LOOP3D_QUANTITIES = tuple((k, d) for k, (d, _) in LOOP3D_UNITS.items() if d)


def _names(
    r: CardReader, key: str, choices: tuple[str, ...], default: tuple[str, ...]
) -> tuple[str, ...]:
    """A non-empty list of distinct names among ``choices``."""
    value = r.raw(key, list(default))
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{r.where}: {key}: expected a non-empty list of names from {choices}")
    bad = [v for v in value if v not in choices]
    if bad or len(set(value)) != len(value):
        what = f"unknown {bad}" if bad else "a name given twice"
        raise ConfigError(f"{r.where}: {key}: {what}; choose from {list(choices)}")
    return tuple(value)


def _positive_list(r: CardReader, key: str, default: tuple[float, ...]) -> tuple[float, ...]:
    vals = r.raw(key, list(default))
    if (
        not isinstance(vals, list)
        or not vals
        or not all(isinstance(v, int | float) and not isinstance(v, bool) and v > 0 for v in vals)
    ):
        raise ConfigError(f"{r.where}: {key}: expected a non-empty list of positive numbers")
    return tuple(float(v) for v in vals)


def _off_or_number(r: CardReader, key: str, default: float | None, **bounds: float) -> Any:
    if key in r and r.raw(key) == "off":
        return None
    return r.number(key, default, **bounds)


def _study3d_from_reader(r: CardReader, base: Study3D) -> Study3D:
    """``[study]`` of a 3-D card: the :class:`~helixopt.studies.three_d.Study3D` fields."""
    ch: dict[str, Any] = {}
    if "n_axes" in r:
        ch["n_axes"] = r.integer("n_axes", low=8)
    if "frequencies" in r:
        freqs = r.quantities("frequencies", "frequency")
        if freqs.ndim != 1 or freqs.size == 0 or not (freqs > 0).all():
            raise ConfigError(f"{r.where}: frequencies: expected a list of positive frequencies")
        ch["frequencies"] = tuple(float(f) for f in freqs)
    for key in _STUDY3D_TIMES:
        if key in r:
            ch[key] = r.quantity(key, "time")
            if ch[key] <= 0:
                raise ConfigError(f"{r.where}: {key}: must be > 0, got {r.raw(key)!r}")
    if "home_frequency" in r:
        ch["home_frequency"] = r.quantity("home_frequency", "frequency")
    if "vrft_hold" in r:
        lo, hi = (float(v) for v in r.quantities("vrft_hold", "time", length=2))
        if not 0 < lo <= hi:
            raise ConfigError(f"{r.where}: vrft_hold: expected [low, high] with 0 < low <= high")
        ch["vrft_hold"] = (lo, hi)
    for key in ("vrft_step", "feedback_limit"):
        if key in r:
            ch[key] = r.quantity(key, "angle")
    if "vrft_order" in r:
        ch["vrft_order"] = r.integer("vrft_order", low=0)
    if "reference_delay" in r:
        ch["reference_delay"] = r.integer("reference_delay", low=0)
    if "vrft_max_gain" in r:
        ch["vrft_max_gain"] = _off_or_number(r, "vrft_max_gain", None, low=0.0)
    if "vrft_zero_radius" in r:
        ch["vrft_zero_radius"] = _off_or_number(r, "vrft_zero_radius", None, low=0.0, high=1.0)
    st = base.stability
    if st is not None and not isinstance(st, Stability):
        st = Stability(float(st), robust=False)
    delta = _off_or_number(r, "stability", st.delta_n if st is not None else None)
    robust = r.boolean("robust", st.robust if st is not None else False)
    if delta is None and "robust" in r:
        raise ConfigError(f'{r.where}: robust: needs stability = δ_N, not "off"')
    if delta is not None and not 0.0 < delta < 1.0:
        raise ConfigError(f"{r.where}: stability: δ_N must lie in (0, 1), got {delta}")
    ch["stability"] = None if delta is None else Stability(delta, robust=robust)
    g = base.grid
    ch["grid"] = Grid3D(
        C=_positive_list(r, "svr_C", g.C),
        gamma=_positive_list(r, "svr_gamma", g.gamma),
        epsilon=_positive_list(r, "svr_epsilon", g.epsilon),
        folds=r.integer("cv_folds", g.folds, low=2),
        seed=g.seed,
    )
    pid = dict(base.pid)
    for key in ("kp", "ki", "kd"):
        if f"pid_{key}" in r:
            pid[key] = r.number(f"pid_{key}", low=0.0)
    ch["pid"] = pid
    if ch.get("settle", base.settle) >= ch.get("hold", base.hold):
        raise ConfigError(f"{r.where}: settle: must be shorter than hold")
    r.finish()
    return dataclasses.replace(base, **ch)


def _loop3d_from_reader(r: CardReader, base: LoopConfig3D) -> LoopConfig3D:
    """``[loop]`` of a 3-D card: the :class:`~helixopt.sim.loop3d.LoopConfig3D` fields."""
    ch: dict[str, Any] = {}
    for key, dim in _LOOP3D_QUANTITIES:
        if key in r:
            ch[key] = r.quantity(key, dim)
    if "guidance_gain" in r:
        ch["guidance_gain"] = r.number("guidance_gain", low=0.0)
    if "zero_gradient" in r:
        ch["zero_gradient"] = r.boolean("zero_gradient")
    if "seed" in r:
        ch["seed"] = r.integer("seed", low=0)
    r.finish()
    try:
        return dataclasses.replace(base, **ch)
    except ConfigError as exc:  # the cross-checks (rates, positivity) name the field
        raise ConfigError(f"{r.where}: {exc}") from None


@dataclass(frozen=True)
class ThreeDCard:
    """Handler of ``kind = "three_d"`` cards: the 3-D study over benches (Monte Carlo).

    Card layout::

        [card]         kind = "three_d", name, description
        [experiment]   fast = true, systems = ["eight coils"], paths = ["level", "helix"],
                       controllers = ["open loop", "oracle", "PID", "D2-OIC-3D"]
        [monte_carlo]  benches = 6, first_seed = 0, success_end_gap = "5 um", jobs = 1
        [bench]        disturbances = "bench"
        [study]        Study3D fields with units ("0.6 s", "20 deg"), svr_C, cv_folds, pid_kp …
        [loop]         LoopConfig3D fields with units ("100 Hz", "120 um/s")

    Every setting the run uses is an attribute here, and :meth:`settings` lists them for
    ``inspect`` and for the run's ``metrics.json`` alike.
    """

    card: Card
    study: Study3D
    systems: tuple[str, ...]
    paths: tuple[str, ...]
    controllers: tuple[str, ...]
    benches: int = 1
    first_seed: int = 0
    success_end_gap: float = 5e-6
    jobs: int = 1
    disturbances: str = "bench"
    fast: bool = False

    @classmethod
    def from_card(cls, card: Card) -> ThreeDCard:
        """Validate every table of the card (unknown keys refused) and build the settings."""
        r = card.reader()
        exp = r.table("experiment", None)
        fast = exp.boolean("fast", False)
        systems = _names(exp, "systems", SYSTEMS_3D, ("eight coils",))
        names = _names(exp, "paths", tuple(paths3d()), tuple(paths3d()))
        ctrls = _names(exp, "controllers", CONTROLLERS_3D, CONTROLLERS_3D)
        exp.finish()
        mc = r.table("monte_carlo", None)
        benches = mc.integer("benches", 1, low=1)
        first_seed = mc.integer("first_seed", 0, low=0)
        gap = mc.quantity("success_end_gap", "length", 5e-6)
        if gap <= 0:
            raise ConfigError(f"{mc.where}: success_end_gap: must be > 0")
        jobs = mc.integer("jobs", 1)
        if jobs == 0 or jobs < -1:
            raise ConfigError(f"{mc.where}: jobs: a positive count of processes, or -1 (all)")
        mc.finish()
        bench = r.table("bench", None)
        disturbances = bench.string("disturbances", "bench", choices=DISTURBANCES_3D)
        bench.finish()
        base = Study3D.fast() if fast else Study3D()
        loop = _loop3d_from_reader(r.table("loop", None), base.loop)
        study = _study3d_from_reader(r.table("study", None), dataclasses.replace(base, loop=loop))
        r.finish()
        return cls(card, study, systems, names, ctrls, benches, first_seed, gap, jobs,
                   disturbances, fast)  # fmt: skip

    @property
    def seeds(self) -> tuple[int, ...]:
        """The bench seeds: ``first_seed`` … ``first_seed + benches - 1``."""
        return tuple(range(self.first_seed, self.first_seed + self.benches))

    def settings(self) -> dict[str, dict[str, Any]]:
        """Every setting the run uses, by card table (SI values; the study's own fields)."""
        st = self.study
        stab = st.stability if isinstance(st.stability, Stability | None) else None
        study = {
            f.name: getattr(st, f.name)
            for f in dataclasses.fields(st)
            if f.name not in ("grid", "stability", "pid", "loop", "seed")
        }
        study.update(
            stability=None if stab is None else stab.delta_n,
            robust=None if stab is None else stab.robust,
            svr_C=st.grid.C,
            svr_gamma=st.grid.gamma,
            svr_epsilon=st.grid.epsilon,
            cv_folds=st.grid.folds,
            **{f"pid_{k}": v for k, v in sorted(st.pid.items())},
        )
        return {
            "experiment": {
                "fast": self.fast,
                "systems": list(self.systems),
                "paths": list(self.paths),
                "controllers": list(self.controllers),
            },
            "monte_carlo": {
                "benches": self.benches,
                "first_seed": self.first_seed,
                "success_end_gap": self.success_end_gap,
                "jobs": self.jobs,
            },
            "bench": {"disturbances": self.disturbances},
            "study": study,
            "loop": {f.name: getattr(st.loop, f.name) for f in dataclasses.fields(st.loop)},
        }

    def inspect(self) -> str:
        """What will run: the benches, systems, paths, controllers and every study setting."""
        s, data = self.settings(), self.card.data
        lines = [
            f"3-D card {self.card.name!r}: {self.benches} bench(es) (seeds {list(self.seeds)}) "
            f"× {len(self.systems)} coil system(s) × {len(self.paths)} path(s) × "
            f"{len(self.controllers)} controller(s)"
        ]
        units = {
            "experiment": {},
            "monte_carlo": {"success_end_gap": ("length", "um")},
            "bench": {},
            "study": STUDY3D_UNITS,
            "loop": LOOP3D_UNITS,
        }
        for table, values in s.items():
            lines.append(f"  [{table}]")
            lines += describe_settings(
                values.items(), written=data.get(table, {}), units=units[table], indent="    "
            )
        return "\n".join(lines)
