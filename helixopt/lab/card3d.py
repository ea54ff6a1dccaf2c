"""The 3-D lab card (``kind = "lab3d"``): robot, fluid, coils, cameras, acquisition, design.

A 3-D lab card has the tables

``[robot]``
    ``preset = "TS"`` or ``"HS"`` (the preset re-calibrated in the card's fluid), or ``name``
    and ``length``; and ``density`` (``"1253 kg/m^3"``), the robot's effective density.
``[fluid]``
    ``density`` and ``viscosity`` (``"997.05 kg/m^3"``, ``"0.89 mPa s"``).
``[coils]``
    As the 2-D card's (:mod:`helixopt.lab.card`): ``file = "octomag"``, a calibration file
    with ``limits``, or ``preset = "eight"``.
``[cameras]``
    The two views' calibration that ``helixopt track --top --side --cameras CARD`` reads
    (:mod:`helixopt.vision.camera_calibration`; optional: a lab may keep it in its own file).
``[acquisition]``
    ``axes`` (Fibonacci lattice size), ``frequencies``, ``hold``, ``settle``, ``home`` (the
    position the rig returns to before each set, three lengths), ``home_time`` (the homing
    phase of each set), ``home_frequency``, ``field``.
``[design]``
    ``preset = "default"`` or ``"fast"`` (:class:`~helixopt.studies.three_d.Study3D` or its
    ``fast()``) and overrides: ``C``, ``gamma``, ``epsilon`` (the SVR CV grid), ``cv_folds``,
    ``seed``, ``vrft_duration``, ``vrft_hold``, ``vrft_step``, ``reference_time_constant``,
    ``vrft_order``, ``stability`` (a number or ``"off"``), ``vrft_max_gain``,
    ``vrft_zero_radius``, ``feedback_limit``, ``reference_delay``.
``[runtime]``
    Any :class:`~helixopt.runtime.bundle3d.RuntimeConfig3D` setting in units
    (:data:`CARD_KEYS_3D`), checked at load as the rig's runtime checks it.
``[data]``
    ``schedule``, ``schedule_manifest``, ``trajectory``, ``feedforward`` (a stage-1 design
    folder), ``vrft_log``, ``vrft_iv_log``: paths relative to the card.

Every key is checked at load: an unknown key, a wrong unit, a non-positive density or
viscosity is a :class:`~helixopt.core.exceptions.ConfigError` naming the file, the table and
the key.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from helixopt.core.cards import Card, CardReader, load_card
from helixopt.core.exceptions import ConfigError
from helixopt.datadriven.vrft import Stability
from helixopt.hardware.robot import Robot
from helixopt.hardware.system import CoilSystem
from helixopt.lab.card import _coils
from helixopt.runtime.bundle3d import RuntimeConfig3D
from helixopt.runtime.config import CARD_KEYS, settings_from_card
from helixopt.sim.loop3d import LoopConfig3D
from helixopt.sim.plant3d import Fluid, robot_in
from helixopt.studies.three_d import Study3D
from helixopt.vision.camera_calibration import StereoCalibration, cameras_from_table

__all__ = ["CARD_KEYS_3D", "DATA_KEYS_3D", "Acquisition3D", "LabCard3D", "as_lab_card3d"]

#: How a 3-D card's ``[runtime]`` table writes each :class:`RuntimeConfig3D` setting:
#: ``field -> (card key, kind)``. The settings the 2-D runtime has too are written as its
#: card writes them (:data:`~helixopt.runtime.config.CARD_KEYS`); the rest are the 3-D
#: runtime's own.
_OWN_KEYS_3D = {
    "direction_window": ("direction_window", "time"),
    "zero_gradient": ("zero_gradient", "boolean"),
    "lookahead": ("lookahead", "time"),
}
CARD_KEYS_3D: dict[str, tuple[str, str]] = {
    f.name: CARD_KEYS.get(f.name) or _OWN_KEYS_3D[f.name]
    for f in dataclasses.fields(RuntimeConfig3D)
}

#: The ``[data]`` keys of a 3-D lab card.
DATA_KEYS_3D = (
    "schedule",
    "schedule_manifest",
    "trajectory",
    "feedforward",
    "vrft_log",
    "vrft_iv_log",
)

_PRESETS = ("TS", "HS")


@dataclass(frozen=True)
class Acquisition3D:
    """The acquisition over the sphere: what ``helixopt protocol acquisition`` schedules.

    Attributes
    ----------
    n_axes : int
        Rotation axes on a Fibonacci lattice.
    frequencies : tuple of float
        Hz.
    hold, settle, home_time : float
        Each set's hold, the settling time at its start not used for the motion, and the
        homing phase before it, s.
    home : numpy.ndarray (3,)
        Where the rig steers the robot before each set, m.
    home_frequency : float
        Hz of the homing.
    field : float
        Field magnitude of the sets and the homing, T.
    seed : int
        The sets' random order.
    """

    n_axes: int
    frequencies: tuple[float, ...]
    hold: float
    settle: float
    home_time: float
    home: tuple[float, float, float]
    home_frequency: float
    field: float
    seed: int


@dataclass(frozen=True)
class LabCard3D:
    """A 3-D lab card, read and validated (see the module docstring for its tables)."""

    card: Card
    robot: Robot
    robot_density: float
    fluid: Fluid
    coils: CoilSystem
    cameras: StereoCalibration | None
    acquisition: Acquisition3D
    study: Study3D
    runtime: RuntimeConfig3D
    data: dict[str, Path]
    text: str

    @classmethod
    def from_card(cls, card: Card, *, text: str | None = None) -> LabCard3D:
        """Read the card's tables (unknown keys, wrong units and bad values raise)."""
        r = card.reader()
        fluid = _fluid(r.table("fluid", None))
        robot, density = _robot(r.table("robot", None), fluid)
        coils = _coils(r.table("coils", None))
        cam = r.raw("cameras", None)
        where = str(card.path) if card.path is not None else "<card>"
        base = card.path.parent if card.path is not None else None
        cameras = None if cam is None else cameras_from_table(cam, where=where, base=base)
        runtime = _runtime(r.table("runtime", None))
        study, acq = _design(r.table("acquisition", None), r.table("design", None), runtime)
        data = _data(r.table("data", None), card)
        r.finish()
        if text is None:
            text = card.path.read_text(encoding="utf-8") if card.path is not None else ""
        return cls(card, robot, density, fluid, coils, cameras, acq, study, runtime, data, text)

    @classmethod
    def load(cls, path: str | Path) -> LabCard3D:
        """Load a 3-D lab card file (``kind = "lab3d"``)."""
        card = load_card(path)
        if card.kind != "lab3d":
            raise ConfigError(
                f"{path}: a 3-D lab card has kind = 'lab3d', this one {card.kind!r}"
                + ("; a 2-D lab card goes to the 2-D workflow" if card.kind == "lab" else "")
            )
        return cls.from_card(card)

    @staticmethod
    def study_from_text(text: str, *, where: str = "<card>") -> Study3D:
        """The design settings of a card's text (a bundle's provenance): its ``[design]``,
        ``[acquisition]`` and ``[runtime]`` tables only, so that no file the card names (a
        calibration, camera timestamps) is needed where the text is read."""
        import tomllib

        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{where}: the card is not valid TOML: {exc}") from exc
        kind = (data.get("card") or {}).get("kind") if isinstance(data, Mapping) else None
        if kind != "lab3d":
            raise ConfigError(f"{where}: a 3-D lab card has kind = 'lab3d', got {kind!r}")
        r = CardReader(data, where=where)
        runtime = _runtime(r.table("runtime", None))
        study, _ = _design(r.table("acquisition", None), r.table("design", None), runtime)
        return study

    def need(self, key: str) -> Path:
        """The ``[data]`` file ``key`` (it must be named and exist)."""
        if key not in self.data:
            raise ConfigError(f"{self.card.path}: [data] lacks {key} (a file path)")
        p = self.data[key]
        if not p.exists():
            raise ConfigError(f"{self.card.path}: [data] {key} = {str(p)!r}: no such file")
        return p

    def inspect(self) -> str:
        """What the card sets up."""
        a, s, rt = self.acquisition, self.study, self.runtime
        freqs = ", ".join(f"{f:g}" for f in a.frequencies)
        lines = [
            f"3-D lab card {self.card.name}: robot {self.robot.name} "
            f"({self.robot_density:g} kg/m3) in {self.fluid.density:g} kg/m3, "
            f"{self.fluid.viscosity * 1e3:g} mPa s; {self.coils.n_coils} coils",
            f"acquisition  {a.n_axes} axes x {freqs} Hz, hold {a.hold:g} s (settle "
            f"{a.settle:g} s), homing {a.home_time:g} s at {a.home_frequency:g} Hz, "
            f"{a.field * 1e3:g} mT: {a.n_axes * len(a.frequencies)} sets, "
            f"{a.n_axes * len(a.frequencies) * (a.hold + a.home_time):g} s",
            f"design       SVR grid C {list(s.grid.C)}, gamma {list(s.grid.gamma)}, "
            f"{s.grid.folds}-fold CV; VRFT {s.vrft_duration:g} s x 2, order {s.vrft_order}",
            f"runtime      {rt.control_rate:g} Hz control, {rt.field_rate:g} Hz field, "
            f"v_f = {rt.speed * 1e6:g} um/s, k = {rt.guidance_gain:g} 1/s",
            "cameras      " + ("none in this card" if self.cameras is None else "top + side"),
            "data         " + (", ".join(f"{k} = {v}" for k, v in self.data.items()) or "none"),
        ]
        return "\n".join(lines)


def _positive(r: CardReader, key: str, dimension: str, default: Any = None) -> float:
    """A quantity that must be finite and > 0 (the error names the table and key)."""
    if default is None:
        v = r.quantity(key, dimension)
    else:
        v = r.quantity(key, dimension, default)
    if not (math.isfinite(v) and v > 0):
        raise ConfigError(f"{r.where}: {key}: must be finite and > 0, got {r.raw(key)!r}")
    return float(v)


def _fluid(r: CardReader) -> Fluid:
    density = _positive(r, "density", "density")
    viscosity = _positive(r, "viscosity", "viscosity")
    name = r.string("name", "fluid of the card")
    r.finish()
    return Fluid(density=density, viscosity=viscosity, name=name)


def _robot(r: CardReader, fluid: Fluid) -> tuple[Robot, float]:
    density = _positive(r, "density", "density")
    preset = r.string("preset", None, choices=list(_PRESETS))
    if preset is not None:
        r.finish()
        return robot_in(fluid, preset), density
    name = r.string("name", "custom")
    length = _positive(r, "length", "length")
    r.finish()
    return Robot(name=name, length=length), density


def _runtime(r: CardReader) -> RuntimeConfig3D:
    values = settings_from_card(r, keys=CARD_KEYS_3D)
    r.finish()
    try:
        return RuntimeConfig3D(**values)
    except ConfigError as exc:
        raise ConfigError(f"{r.where}: {exc}") from None


def _acquisition(a: CardReader, base: Study3D, runtime: RuntimeConfig3D) -> Acquisition3D:
    freqs = base.frequencies
    if "frequencies" in a:
        freqs = tuple(float(f) for f in a.quantities("frequencies", "frequency"))
        if not freqs or not all(math.isfinite(f) and f > 0 for f in freqs):
            raise ConfigError(f"{a.where}: frequencies: each must be > 0 Hz, got {freqs}")
    home = (0.0, 0.0, 0.0)
    if "home" in a:
        home = tuple(float(v) for v in a.quantities("home", "length", length=3))  # type: ignore[assignment]
    acq = Acquisition3D(
        n_axes=a.integer("axes", base.n_axes, low=4),
        frequencies=freqs,
        hold=_positive(a, "hold", "time", base.hold),
        settle=a.quantity("settle", "time", base.settle),
        home_time=_positive(a, "home_time", "time", 1.5),
        home=home,
        home_frequency=_positive(a, "home_frequency", "frequency", base.home_frequency),
        field=_positive(a, "field", "magnetic_flux_density", runtime.field_magnitude),
        seed=base.seed,
    )
    a.finish()
    if not (0.0 <= acq.settle < acq.hold):
        raise ConfigError(
            f"{a.where}: settle: must be >= 0 s and shorter than hold ({acq.hold:g} s), got "
            f"{acq.settle:g} s"
        )
    return acq


def _design(
    a: CardReader, d: CardReader, runtime: RuntimeConfig3D
) -> tuple[Study3D, Acquisition3D]:
    preset = d.string("preset", "default", choices=["default", "fast"])
    base = Study3D.fast() if preset == "fast" else Study3D()
    changes: dict[str, Any] = {}
    grid: dict[str, Any] = {}
    for key in ("C", "gamma", "epsilon"):
        if key in d:
            v = d.raw(key)
            vals = v if isinstance(v, list) else [v]
            if not vals or not all(
                isinstance(x, int | float) and not isinstance(x, bool) and x > 0 for x in vals
            ):
                raise ConfigError(f"{d.where}: {key}: must be positive numbers, got {v!r}")
            grid[key] = tuple(float(x) for x in vals)
    if "cv_folds" in d:
        grid["folds"] = d.integer("cv_folds", low=2)
    if "seed" in d:
        changes["seed"] = d.integer("seed", low=0)
        grid["seed"] = changes["seed"]
    if grid:
        changes["grid"] = dataclasses.replace(base.grid, **grid)
    for key in ("vrft_duration", "reference_time_constant"):
        if key in d:
            changes[key] = _positive(d, key, "time")
    if "vrft_hold" in d:
        hold = tuple(float(v) for v in d.quantities("vrft_hold", "time", length=2))
        if not (0 < hold[0] <= hold[1]):
            raise ConfigError(f"{d.where}: vrft_hold: must be 0 < min <= max, got {hold}")
        changes["vrft_hold"] = hold
    for key in ("vrft_step", "feedback_limit"):
        if key in d:
            changes[key] = _positive(d, key, "angle")
    if "vrft_order" in d:
        changes["vrft_order"] = d.integer("vrft_order", low=0)
    if "reference_delay" in d:
        changes["reference_delay"] = d.integer("reference_delay", low=0)
    if d.raw("stability", None) == "off":
        changes["stability"] = None
    elif "stability" in d:
        changes["stability"] = Stability(d.number("stability", low=0.0, high=1.0), robust=True)
    for key in ("vrft_max_gain", "vrft_zero_radius"):
        if key in d:
            changes[key] = d.number(key, low=0.0)
    d.finish()
    study = dataclasses.replace(base, **changes)
    acq = _acquisition(a, study, runtime)
    loop = _loop(runtime)
    study = dataclasses.replace(
        study,
        n_axes=acq.n_axes,
        frequencies=acq.frequencies,
        hold=acq.hold,
        settle=acq.settle,
        home_frequency=acq.home_frequency,
        loop=loop,
    )
    return study, acq


def _loop(rt: RuntimeConfig3D) -> LoopConfig3D:
    """The design's loop settings: the runtime's (rates, field, speed, guidance, window)."""
    names = {f.name for f in dataclasses.fields(LoopConfig3D)}
    return LoopConfig3D(**{k: v for k, v in rt.to_dict().items() if k in names})


def _data(d: CardReader, card: Card) -> dict[str, Path]:
    data: dict[str, Path] = {}
    base = card.path.parent if card.path is not None else Path.cwd()
    for key in DATA_KEYS_3D:
        value = d.raw(key, None)
        if value is None:
            continue
        if not isinstance(value, str):
            raise ConfigError(f"{d.where}: {key}: must be a file path (a string), got {value!r}")
        data[key] = (base / value).resolve()
    d.finish()
    return data


def as_lab_card3d(card: LabCard3D | str | Path) -> LabCard3D:
    """The card itself, or the 3-D lab card loaded from a file."""
    return card if isinstance(card, LabCard3D) else LabCard3D.load(card)


def card_kind(path: str | Path) -> str | None:
    """The ``kind`` of a card file's ``[card]`` table (None if it is not a readable card)."""
    import tomllib

    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return None
    head = data.get("card")
    return head.get("kind") if isinstance(head, Mapping) else None
