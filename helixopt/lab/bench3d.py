"""The 3-D lab workflow's seven steps through files on the simulated 3-D bench.

:func:`bench_workflow3d` writes a 3-D lab card, then

1. ``helixopt protocol acquisition lab3d.toml --out acq``: the acquisition schedule;
2. the bench plays it through the rig's runtime (``Runtime3D.for_acquisition``) and writes
   ``acq/trajectory.csv`` as ``helixopt track --top --side`` would (:mod:`helixopt.sim.bench3d`);
3. ``helixopt design lab3d.toml --out d1``: the feedforward over the sphere, from the files;
4. ``helixopt protocol vrft d1/bundle --out runs/vrft.csv``: the direction schedule and its
   repeat;
5. the bench runs ``d1/bundle`` (loaded from its folder) on both and writes the run logs;
6. ``helixopt design lab3d_stage2.toml --out d2``: the two VRFT loops, the D²-OIC-3D bundle;
7. the bench tracks the paths (the level line first) with ``d2/bundle``, and ``helixopt
   evaluate runs/level_log.csv --path runs/level.csv`` scores each from its log.

The designs read only the files the bench wrote, never the bench's hidden parameters.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from helixopt.core.atomic import write_text_atomic
from helixopt.core.datafiles import write_table_atomic
from helixopt.lab.card3d import LabCard3D
from helixopt.lab.design3d import design_from_card3d
from helixopt.lab.evaluate3d import evaluate_log3d
from helixopt.lab.protocols3d import protocol_acquisition3d, protocol_vrft3d
from helixopt.sim.bench3d import film_acquisition3d, run_directions3d, run_path3d
from helixopt.sim.plant3d import Plant3D
from helixopt.studies.three_d import path_metrics, paths

__all__ = ["bench_workflow3d", "lab_card3d_text"]

#: The camera table the card carries (what ``helixopt track --top --side --cameras`` reads for
#: two 320 × 240 views at 1 µm/px; the simulated bench films without rendering).
CAMERAS = """[cameras]
clock = "top"
shared_tolerance_um = 6.0

[cameras.top]
um_per_px = 1.0
u = "+x"
v = "-y"
fps = 50.0

[cameras.side]
um_per_px = 1.0
u = "+x"
v = "-z"
fps = 50.0
"""


def lab_card3d_text(*, coils: str = "octomag", preset: str = "fast", seed: int = 0) -> str:
    """The 3-D lab card of the simulated bench (TS robot in water, ``[coils] file``)."""
    coil_line = 'preset = "eight"' if coils == "eight" else f'file = "{coils}"'
    return (
        f'[card]\nkind = "lab3d"\nname = "TS on the {coils} coils, 3-D, simulated bench"\n\n'
        '[robot]\npreset = "TS"\ndensity = "1253 kg/m^3"\n\n'
        '[fluid]\ndensity = "997.05 kg/m^3"\nviscosity = "0.89 mPa s"\n\n'
        f"[coils]\n{coil_line}\n\n{CAMERAS}\n"
        '[acquisition]\nhold = "0.6 s"\nsettle = "0.2 s"\nhome_time = "1.5 s"\n'
        'home_frequency = "14 Hz"\nfield = "10 mT"\n\n'
        f'[design]\npreset = "{preset}"\nseed = {seed}\n\n'
        '[runtime]\nspeed = "120 um/s"\nguidance_gain = 2.0\nfield = "10 mT"\n\n'
        '[data]\nschedule = "acq/schedule.csv"\ntrajectory = "acq/trajectory.csv"\n'
    )


def _write_path(path: Any, file: Path) -> Path:
    um = path.points * 1e6
    return write_table_atomic(file, {"x_um": um[:, 0], "y_um": um[:, 1], "z_um": um[:, 2]})


def bench_workflow3d(
    out_dir: str | Path,
    *,
    coils: str = "octomag",
    preset: str = "fast",
    seed: int = 0,
    path_names: Sequence[str] = ("level",),
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run the 3-D lab workflow's seven steps through files on the simulated bench.

    Parameters
    ----------
    out_dir : path
        Where the card, ``acq/``, ``d1/``, ``d2/`` and ``runs/`` go.
    coils : str, optional
        ``[coils] file`` (a bundled calibration, default the OctoMag) or ``"eight"``.
    preset : str, optional
        ``[design] preset`` (``"fast"`` or ``"default"``).
    seed : int, optional
        The bench and the design's seed.
    path_names : sequence of str, optional
        The 3-D study's paths to track in step 7 (:func:`helixopt.studies.three_d.paths`).
    progress : callable, optional
        Called with a line per step.

    Returns
    -------
    dict
        ``stage1``/``stage2`` design summaries; per path, ``from_log`` (``helixopt
        evaluate``) and ``true`` (the bench's true positions) metrics; ``seconds`` per step.
    """
    say = progress or (lambda _m: None)
    out = Path(out_dir)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    text = lab_card3d_text(coils=coils, preset=preset, seed=seed)
    card1 = write_text_atomic(out / "lab3d.toml", text)
    card2 = write_text_atomic(
        out / "lab3d_stage2.toml",
        text + 'feedforward = "d1"\nvrft_log = "runs/vrft_log.csv"\n'
        'vrft_iv_log = "runs/vrft_iv_log.csv"\n',
    )
    lab = LabCard3D.load(card1)
    home = np.asarray(lab.acquisition.home, dtype=float)
    loop = lab.study.loop
    plant = Plant3D(coils=lab.coils, seed=seed, fluid=lab.fluid, robot_density=lab.robot_density,
                    start=home)  # fmt: skip
    clock = {"t": time.perf_counter()}
    seconds: dict[str, float] = {}

    def lap(name: str) -> None:
        now = time.perf_counter()
        seconds[name] = now - clock["t"]
        clock["t"] = now

    say("3-D lab workflow 1-2: acquisition schedule out, played through the runtime, filmed")
    protocol_acquisition3d(card1, out / "acq")
    film_acquisition3d(plant, out / "acq", out / "acq/trajectory.csv", config=loop,
                       log=out / "runs/acquisition_log.csv")  # fmt: skip
    lap("acquisition")
    say("3-D lab workflow 3: design stage 1 (feedforward over the sphere) from the files")
    stage1 = design_from_card3d(card1, out / "d1")
    lap("stage1")
    say("3-D lab workflow 4-5: VRFT direction schedules out, run by the loaded bundle")
    files = protocol_vrft3d(out / "d1/bundle", out / "runs/vrft.csv")
    for trial, (f, log) in enumerate(zip(files, ("vrft_log.csv", "vrft_iv_log.csv"),
                                         strict=True), start=1):  # fmt: skip
        plant.reset(home, trial=trial)
        run_directions3d(plant, out / "d1/bundle", f, out / "runs" / log, config=loop,
                         trial=trial)  # fmt: skip
    lap("vrft_runs")
    say("3-D lab workflow 6: design stage 2 (VRFT of both loops, D2-OIC-3D) from the logs")
    stage2 = design_from_card3d(card2, out / "d2")
    lap("stage2")
    say("3-D lab workflow 7: paths tracked by the loaded bundle, evaluated from the logs")
    results: dict[str, Any] = {}
    for name in path_names:
        path = paths()[name]
        slug = name.split()[0].replace("°", "")
        pfile = _write_path(path, out / "runs" / f"{slug}.csv")
        run_log = out / "runs" / f"{slug}_log.csv"
        rec = run_path3d(plant, out / "d2/bundle", pfile, run_log, config=loop, trial=3)
        results[name] = {
            "from_log": evaluate_log3d(run_log, path=pfile),
            "true": path_metrics(rec, path, plant.robot.length),
        }
    lap("paths")
    return {"folder": str(out), "stage1": stage1, "stage2": stage2, "paths": results,
            "seconds": seconds}  # fmt: skip
