"""Fault injection on the simulated rig, the fault scenarios, and their results table.

:func:`helixopt.sim.loop.simulate` (and :func:`~helixopt.sim.loop.track_path`) take
``faults=``, a :class:`Faults`: on every control tick ``tick`` (0, 1, …) at ``t`` s since the
run started, the rig asks it

* ``failed_coils(t)``: the coils open on the plant now (their current is zero, whatever the
  runtime commands);
* ``reported_coils(t)``: the coils the runtime has been told about (the rig calls
  :meth:`~helixopt.runtime.Runtime.set_failed_coils` when this changes);
* ``clock(tick, t_abs)``: the time the rig's clock reports to the runtime (``t_abs`` is the
  plant's time);
* ``frame(tick, t, position)``: what the runtime gets for the camera's position (``None`` when
  no frame came);

and shows it every :class:`~helixopt.runtime.runtime.StepOutput` (``observe``). :class:`Faults`
is the healthy rig (every method the identity); :class:`FaultPlan` is a seeded plan of
dropouts, NaN detections, outliers, a frozen tracker, a coil trip and bad clock ticks, which
also keeps the per-tick checks (:class:`FaultStats`): the currents finite, within every limit,
exactly zero on tripped coils and while stale.

:data:`SCENARIOS` are the README's scenarios; :func:`run_scenario` runs one on a plant and a
runtime, :func:`fault_table` runs them on a line and a sine path and formats the table. From the
command line, ``python -m helixopt.sim.faults BUNDLE [--vision]`` prints it for a controller
bundle on the TS bench (seed 0, the validation trial).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from helixopt.control.paths import ReferencePath
from helixopt.core.checks import positive
from helixopt.core.exceptions import ConfigError
from helixopt.runtime.heading import STATUSES
from helixopt.runtime.runtime import Runtime, StepOutput
from helixopt.sim.loop import LoopConfig, track_path

__all__ = [
    "Faults",
    "FaultPlan",
    "FaultStats",
    "SCENARIOS",
    "scenario",
    "fault_paths",
    "run_scenario",
    "fault_table",
    "format_table",
]

#: Relative slack on the current limit in the checks (the allocator's own box tolerance).
_LIMIT_RTOL = 1e-9


class Faults:
    """The healthy rig: the fault hook of :func:`helixopt.sim.loop.simulate` that changes
    nothing. Subclass it and override what should go wrong (see the module notes)."""

    def reset(self, runtime: Runtime) -> None:
        """Called once before the first tick with the runtime the rig drives."""

    def failed_coils(self, t: float) -> Sequence[int]:
        """Coils open on the plant at ``t`` s since the start (default none)."""
        return ()

    def reported_coils(self, t: float) -> Sequence[int]:
        """Coils the runtime has been told are open at ``t`` (default: ``failed_coils(t)``)."""
        return self.failed_coils(t)

    def clock(self, tick: int, t: float) -> float:
        """The time (s) the rig's clock reports on ``tick`` whose true time is ``t``."""
        return t

    def frame(self, tick: int, t: float, position: tuple[float, float] | None) -> Any:
        """What the runtime gets for the camera's ``position`` (m, or ``None``) at ``t``."""
        return position

    def observe(self, tick: int, t: float, out: StepOutput) -> None:
        """Sees what the runtime commanded on ``tick`` (or the rig's zeros if it refused)."""

    def describe(self) -> dict[str, Any]:
        """JSON-safe description, written into the record's metadata."""
        return {"kind": type(self).__name__}


@dataclass
class FaultStats:
    """The per-tick checks of a faulted run.

    Attributes
    ----------
    ticks : dict
        Ticks per runtime status (:data:`~helixopt.runtime.heading.STATUSES`) plus
        ``"refused"`` (ticks whose faulted clock the runtime refused).
    finite : bool
        Every current of every tick was finite.
    peak_ratio : float
        Largest ``|I_k| / I_max,k`` over all ticks, samples and coils.
    tripped_current : float
        Largest ``|I|`` on a reported-tripped coil, A (0 if no trip).
    stale_current : float
        Largest ``|I|`` on a stale tick, A.
    first_stale_after_freeze : float or None
        Time from the freeze's start to the first stale tick after it, s.
    """

    ticks: dict[str, int] = field(default_factory=lambda: dict.fromkeys((*STATUSES, "refused"), 0))
    finite: bool = True
    peak_ratio: float = 0.0
    tripped_current: float = 0.0
    stale_current: float = 0.0
    first_stale_after_freeze: float | None = None


class FaultPlan(Faults):
    """A seeded plan of faults between the camera, the clock, the runtime and the coils.

    The frame faults apply, in this order, to each frame that came (a ``None`` stays
    ``None``): the frozen tracker (inside ``freeze`` every frame repeats the last position the
    runtime got), dropouts (inside a burst, or with probability ``dropout_rate``: ``None``),
    NaN detections (``nan_rate``: ``(nan, nan)``) and outliers (``outlier_rate``: the position
    moved ``outlier_distance`` in a uniformly random direction). Each frame draws the same four
    random numbers, so one plan's faults do not depend on each other's rates.

    Parameters
    ----------
    name : str, optional
        The scenario's name.
    dropout_bursts : sequence of (start_s, length_s), optional
        Stretches without frames, s since the start.
    dropout_rate, nan_rate, outlier_rate : float, optional
        Per-frame probabilities, in [0, 1].
    outlier_distance : float, optional
        m (default 30 µm).
    freeze : (start_s, length_s), optional
        The tracker repeats its last output over this stretch.
    trip : (time_s, coils), optional
        The coils open on the plant from ``time_s`` on.
    trip_notice : float, optional
        How long after the trip the runtime is told, s (default 0.05 s: five ticks of a
        current monitor).
    nan_clock_ticks : sequence of int, optional
        Ticks whose clock reads NaN (the runtime refuses them; the rig plays zero currents).
    seed : int, optional
        Seed of the random faults.
    """

    def __init__(
        self,
        name: str = "faults",
        *,
        dropout_bursts: Iterable[tuple[float, float]] = (),
        dropout_rate: float = 0.0,
        nan_rate: float = 0.0,
        outlier_rate: float = 0.0,
        outlier_distance: float = 30e-6,
        freeze: tuple[float, float] | None = None,
        trip: tuple[float, Sequence[int]] | None = None,
        trip_notice: float = 0.05,
        nan_clock_ticks: Iterable[int] = (),
        seed: int = 0,
    ) -> None:
        self.name = str(name)
        self.dropout_bursts = tuple(
            (float(a), positive(b, "burst length")) for a, b in dropout_bursts
        )
        for label, p in (("dropout_rate", dropout_rate), ("nan_rate", nan_rate),
                         ("outlier_rate", outlier_rate)):  # fmt: skip
            if not (isinstance(p, int | float) and 0.0 <= p <= 1.0):
                raise ConfigError(f"{label} must be a probability in [0, 1], got {p!r}")
        self.dropout_rate, self.nan_rate = float(dropout_rate), float(nan_rate)
        self.outlier_rate = float(outlier_rate)
        self.outlier_distance = positive(outlier_distance, "outlier_distance")
        self.freeze = None if freeze is None else (float(freeze[0]), positive(freeze[1], "freeze"))
        if trip is None:
            self.trip: tuple[float, tuple[int, ...]] | None = None
        else:
            self.trip = (float(trip[0]), tuple(int(k) for k in trip[1]))
        self.trip_notice = positive(trip_notice, "trip_notice", allow_zero=True)
        self.nan_clock_ticks = frozenset(int(k) for k in nan_clock_ticks)
        self.seed = int(seed)
        self.reset(None)

    def reset(self, runtime: Runtime | None) -> None:
        """Re-seed and clear the checks (called by the rig before its first tick)."""
        self._rng = np.random.default_rng(self.seed)
        self._last: Any = None
        self._frozen: Any = None
        self.stats = FaultStats()
        self._imax = None if runtime is None else np.asarray(runtime.coils.max_current, float)
        self._runtime = runtime

    def failed_coils(self, t: float) -> Sequence[int]:
        """The trip's coils from its time on."""
        trip = self.trip
        return trip[1] if trip is not None and t + 1e-9 >= trip[0] else ()

    def reported_coils(self, t: float) -> Sequence[int]:
        """The trip's coils from ``trip_notice`` after it."""
        return self.failed_coils(t - self.trip_notice)

    def clock(self, tick: int, t: float) -> float:
        """NaN on the ``nan_clock_ticks``."""
        return math.nan if tick in self.nan_clock_ticks else t

    def frame(self, tick: int, t: float, position: tuple[float, float] | None) -> Any:
        """The position after the plan's frame faults (see the class notes)."""
        if position is None:
            return None
        u_drop, u_nan, u_out, u_dir = self._rng.random(4)
        fr = self.freeze
        if fr is not None and fr[0] <= t < fr[0] + fr[1]:
            if self._frozen is None:
                self._frozen = self._last if self._last is not None else position
            return self._frozen
        if u_drop < self.dropout_rate or any(a <= t < a + b for a, b in self.dropout_bursts):
            return None
        if u_nan < self.nan_rate:
            out: Any = (math.nan, math.nan)
        elif u_out < self.outlier_rate:
            a = 2.0 * math.pi * u_dir
            d = self.outlier_distance
            out = (position[0] + d * math.cos(a), position[1] + d * math.sin(a))
        else:
            out = position
        self._last = out
        return out

    def observe(self, tick: int, t: float, out: StepOutput) -> None:
        """Check the tick's currents (finite, within limits, zero where they must be)."""
        st = self.stats
        refused = out.reason.startswith("refused:")
        st.ticks["refused" if refused else out.status] += 1
        cur = np.asarray(out.currents)
        if not np.all(np.isfinite(cur)):
            st.finite = False
            return
        if self._imax is not None:
            st.peak_ratio = max(st.peak_ratio, float(np.max(np.abs(cur) / self._imax)))
        told = self.reported_coils(t)
        if told and self._runtime is not None and self._runtime.failed_coils:
            st.tripped_current = max(st.tripped_current, float(np.max(np.abs(cur[:, list(told)]))))
        if out.status == "stale":
            st.stale_current = max(st.stale_current, float(np.max(np.abs(cur))))
            fr = self.freeze
            if fr is not None and st.first_stale_after_freeze is None and t >= fr[0]:
                st.first_stale_after_freeze = t - fr[0]

    def describe(self) -> dict[str, Any]:
        """The plan's settings (JSON-safe)."""
        return {
            "kind": "FaultPlan",
            "name": self.name,
            "dropout_bursts": [list(b) for b in self.dropout_bursts],
            "dropout_rate": self.dropout_rate,
            "nan_rate": self.nan_rate,
            "outlier_rate": self.outlier_rate,
            "outlier_distance_m": self.outlier_distance,
            "freeze": None if self.freeze is None else list(self.freeze),
            "trip": None if self.trip is None else [self.trip[0], list(self.trip[1])],
            "trip_notice_s": self.trip_notice,
            "nan_clock_ticks": sorted(self.nan_clock_ticks),
            "seed": self.seed,
        }


#: The README's fault scenarios: name → keyword arguments of :class:`FaultPlan` (times in s
#: since the start; every path of :func:`fault_paths` takes 3 s or more at the design speed).
SCENARIOS: dict[str, dict[str, Any]] = {
    "none": {},
    "dropouts": {"dropout_bursts": ((1.0, 0.5), (3.0, 0.5)), "dropout_rate": 0.05},
    "nan": {"nan_rate": 0.03},
    "outliers": {"outlier_rate": 0.02, "outlier_distance": 30e-6},
    "freeze": {"freeze": (0.8, 2.0)},
    "coil_trip": {"trip": (1.2, (0,)), "trip_notice": 0.05},
    "nan_clock": {"nan_clock_ticks": (37, 120, 121, 200)},
}


def scenario(name: str, *, seed: int = 0) -> FaultPlan:
    """The :class:`FaultPlan` of one of :data:`SCENARIOS`."""
    if name not in SCENARIOS:
        raise ConfigError(f"unknown fault scenario {name!r}; known: {', '.join(SCENARIOS)}")
    return FaultPlan(name, seed=seed, **SCENARIOS[name])


def fault_paths(length: float = 200e-6, amplitude: float = 40e-6) -> dict[str, ReferencePath]:
    """A line and a one-period sine of ``length`` (m) centred on the dish."""
    half = 0.5 * positive(length, "length")
    return {
        "line": ReferencePath.line((-half, 0.0), (half, 0.0), n=25),
        "sine": ReferencePath.sine((-half, 0.0), (half, 0.0), amplitude, periods=1.0, n=120),
    }


def run_scenario(
    plan: FaultPlan,
    path: ReferencePath,
    make_plant: Callable[[tuple[float, float, float]], Any],
    make_runtime: Callable[[], Runtime],
    *,
    vision: bool = False,
    seed: int = 0,
) -> dict[str, Any]:
    """Track ``path`` under ``plan`` and measure it.

    Parameters
    ----------
    plan : FaultPlan
        The faults.
    path : ReferencePath
        The path (the robot starts on its start, along its tangent).
    make_plant : callable
        ``make_plant((x, y, heading))`` → a fresh plant.
    make_runtime : callable
        ``make_runtime()`` → a fresh :class:`Runtime` for the plant's coils.
    vision : bool, optional
        Measure through the rendered microscope and the OpenCV tracker.
    seed : int, optional
        The camera's seed.

    Returns
    -------
    dict
        ``mean_abs_distance_um`` (true ``|E_d|`` over the run), ``end_distance_um`` (true final
        position to the path's end), ``finished``, ``termination``, ``ticks`` (per status),
        ``finite``, ``peak_ratio``, ``tripped_current_A``, ``stale_current_A``,
        ``first_stale_after_freeze_s``, and ``record`` (the :class:`TrajectoryRecord`).
    """
    start = (float(path.start[0]), float(path.start[1]), float(path.tangent_angles[0]))
    plant = make_plant(start)
    rt = make_runtime()
    cfg = LoopConfig(
        control_rate=rt.config.control_rate,
        field_rate=rt.config.field_rate,
        field_frequency=rt.config.field_frequency,
        field_magnitude=rt.config.field_magnitude,
        vision=vision,
        seed=seed,
    )
    rec = track_path(plant, rt, path, config=cfg, faults=plan)
    st = plan.stats
    end = np.asarray(path.points[-1])
    d = np.abs(rec.distance_error)
    return {
        "scenario": plan.name,
        "mean_abs_distance_um": float(np.nanmean(d) * 1e6),
        "end_distance_um": float(math.hypot(rec.x[-1] - end[0], rec.y[-1] - end[1]) * 1e6),
        "finished": rec.info["termination"] == "finished",
        "termination": rec.info["termination"],
        "duration_s": float(rec.duration),
        "ticks": dict(st.ticks),
        "finite": st.finite,
        "peak_ratio": st.peak_ratio,
        "tripped_current_A": st.tripped_current,
        "stale_current_A": st.stale_current,
        "first_stale_after_freeze_s": st.first_stale_after_freeze,
        "record": rec,
    }


def fault_table(
    make_plant: Callable[[tuple[float, float, float]], Any],
    make_runtime: Callable[[], Runtime],
    *,
    scenarios: Sequence[str] = tuple(SCENARIOS),
    paths: Sequence[str] = ("line", "sine"),
    visions: Sequence[bool] = (False,),
    seed: int = 0,
) -> list[dict[str, Any]]:
    """Run every scenario × path × vision; the rows of the README's table (without records)."""
    shapes = fault_paths()
    rows = []
    for vision in visions:
        for shape in paths:
            for name in scenarios:
                res = run_scenario(
                    scenario(name, seed=seed),
                    shapes[shape],
                    make_plant,
                    make_runtime,
                    vision=vision,
                    seed=seed,
                )
                res.pop("record")
                rows.append({"path": shape, "vision": vision, **res})
    return rows


def format_table(rows: Sequence[dict[str, Any]]) -> str:
    """The rows of :func:`fault_table` as a Markdown table."""
    head = (
        "| scenario | path | vision | mean \\|E_d\\| (µm) | end (µm) | finished "
        "| ok | no_frame | rejected | stale | refused | max \\|I\\|/I_max |"
    )
    lines = [head, "|" + "---|" * 12]
    for r in rows:
        t = r["ticks"]
        lines.append(
            f"| {r['scenario']} | {r['path']} | {'on' if r['vision'] else 'off'} "
            f"| {r['mean_abs_distance_um']:.2f} | {r['end_distance_um']:.2f} "
            f"| {'yes' if r['finished'] else 'no'} | {t['ok']} | {t['no_frame']} "
            f"| {t['rejected']} | {t['stale']} | {t['refused']} | {r['peak_ratio']:.2f} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m helixopt.sim.faults BUNDLE [--vision] [--scenarios a,b]``: print the table."""
    ap = argparse.ArgumentParser(prog="python -m helixopt.sim.faults", description=__doc__)
    ap.add_argument("bundle", help="a controller bundle folder (Runtime.load)")
    ap.add_argument("--vision", action="store_true", help="also through the camera")
    ap.add_argument("--disturbances", default="bench", help="the plant's preset (bench)")
    ap.add_argument("--seed", type=int, default=0, help="bench and fault seed")
    ap.add_argument(
        "--scenarios", default=",".join(SCENARIOS), help="comma-separated (default: all)"
    )
    args = ap.parse_args(argv)
    names = [n for n in args.scenarios.split(",") if n]
    for n in names:
        scenario(n)  # an unknown name is a ConfigError naming the known ones
    from helixopt.runtime.bundle import load_bundle
    from helixopt.sim.plant import Plant

    robot = load_bundle(args.bundle).manifest["robot"]["name"]

    def make_plant(start: tuple[float, float, float]) -> Any:
        return Plant(robot, args.disturbances, seed=args.seed, start=start, trial=100)

    def make_runtime() -> Runtime:
        return Runtime.load(args.bundle)

    visions = (False, True) if args.vision else (False,)
    rows = fault_table(make_plant, make_runtime, scenarios=names, visions=visions, seed=args.seed)
    print(format_table(rows))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
