"""The protocols a 3-D rig plays: the acquisition schedule and the VRFT direction schedule.

1. :func:`protocol_acquisition3d` — ``helixopt protocol acquisition CARD3D --out DIR``:
   ``DIR/schedule.csv`` (one row per set: homing phase, propulsion axis, frequency, hold,
   settle, home; :mod:`helixopt.runtime.modes3d`) and ``DIR/manifest.json`` (kind, version,
   the card's SHA-256, the schedule's, and what the rig needs to play it: the coil system, the
   robot's handedness, the runtime settings). In 3-D the currents depend on where the robot
   is, so the schedule is the field command: the rig (:meth:`Runtime3D.for_acquisition
   <helixopt.runtime.runtime3d.Runtime3D.for_acquisition>`) allocates at the measured
   position. The axes lie on a Fibonacci lattice, × the frequencies, in a seeded random order
   (:func:`helixopt.datadriven.inverse_map3d.acquisition_schedule`, as the 3-D study's).
4. :func:`protocol_vrft3d` — ``helixopt protocol vrft BUNDLE3D --out FILE``: the desired
   directions ``t_s, azimuth_rad, elevation_rad`` of the VRFT experiment
   (:func:`helixopt.studies.three_d.direction_schedule_rows`, the card's ``[design]``
   settings from the bundle's provenance) and ``FILE_iv.csv``, its repeat (the instrument);
   the rig runs them with the stage-1 bundle (:meth:`Runtime3D.follow_directions`).
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np

from helixopt.core.datafiles import manifest_path, sha256_file, write_table_atomic
from helixopt.core.exceptions import ConfigError
from helixopt.core.jsonio import write_json_atomic
from helixopt.datadriven.inverse_map3d import acquisition_schedule, fibonacci_axes
from helixopt.lab.card3d import LabCard3D, as_lab_card3d
from helixopt.runtime.bundle import coils_to_dict
from helixopt.runtime.bundle3d import load_bundle3d
from helixopt.runtime.modes3d import (
    ACQUISITION3D_FORMAT,
    ACQUISITION3D_VERSION,
    DIRECTIONS_FORMAT,
    AcquisitionSchedule3D,
)
from helixopt.studies.three_d import Study3D, direction_schedule_rows

__all__ = ["protocol_acquisition3d", "protocol_vrft3d", "vrft_rows3d"]


def acquisition_sets3d(lab: LabCard3D) -> AcquisitionSchedule3D:
    """The card's acquisition schedule."""
    a = lab.acquisition
    sets = acquisition_schedule(fibonacci_axes(a.n_axes), a.frequencies, a.hold, seed=a.seed)
    home = np.asarray(a.home, dtype=float)
    if not bool(lab.coils.contains(home)):
        raise ConfigError(
            f"{lab.card.path} [acquisition] home: {tuple(home * 1e6)} um is outside the coil "
            f"system's workspace ({lab.coils.workspace_text()})"
        )
    return AcquisitionSchedule3D.from_sets(
        sets, settle=a.settle, home=home, home_time=a.home_time,
        home_frequency=a.home_frequency, field=a.field,
    )  # fmt: skip


def robot_entry(lab: LabCard3D) -> dict[str, Any]:
    """The robot as the acquisition manifest records it."""
    r = lab.robot
    return {
        "name": r.name,
        "length_m": float(r.length),
        "chirality": int(getattr(r, "chirality", 1)),
        "density_kg_per_m3": lab.robot_density,
        "fluid": {"density_kg_per_m3": lab.fluid.density, "viscosity_Pa_s": lab.fluid.viscosity},
    }


def protocol_acquisition3d(card: LabCard3D | str | Path, out_dir: str | Path) -> Path:
    """Write ``schedule.csv`` and ``manifest.json`` of the 3-D acquisition; return ``out_dir``."""
    lab = as_lab_card3d(card)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sched = acquisition_sets3d(lab)
    written = write_table_atomic(out / "schedule.csv", sched.to_columns())
    a = lab.acquisition
    write_json_atomic(
        out / "manifest.json",
        {
            "format": ACQUISITION3D_FORMAT,
            "format_version": ACQUISITION3D_VERSION,
            "kind": "acquisition3d",
            "dimension": 3,
            "card": str(lab.card.path),
            "card_sha256": hashlib.sha256(lab.text.encode("utf-8")).hexdigest(),
            "schedule_sha256": sha256_file(written),
            "sets": sched.n_sets,
            "axes": a.n_axes,
            "frequencies_Hz": list(a.frequencies),
            "duration_s": sched.duration,
            "columns": list(sched.to_columns()),
            "n_coils": lab.coils.n_coils,
            "coil_system": coils_to_dict(lab.coils),
            "robot": robot_entry(lab),
            "runtime": lab.runtime.to_dict(),
            "play": "rt = Runtime3D.for_acquisition(this folder); then at the control rate "
            "rt.step(t_s, position_m) until rt.finished; rt.write_log(...)",
            "film": "film the whole run with both cameras (helixopt track --top --side "
            "--cameras) on the rig's clock: t_s, x_um, y_um, z_um, status",
        },
    )
    return out


def vrft_rows3d(study: Study3D) -> np.ndarray:
    """The VRFT experiment's rows ``(t_s, azimuth_rad, elevation_rad)``; the last at the end."""
    rows = direction_schedule_rows(study)
    T = study.vrft_duration
    keep = rows[rows[:, 0] < T]
    return np.vstack([keep, [T, keep[-1, 1], keep[-1, 2]]])


def protocol_vrft3d(bundle: str | Path, out_file: str | Path) -> list[Path]:
    """Write the VRFT experiment's direction schedule and its repeat for a 3-D stage-1 bundle.

    Returns
    -------
    list of pathlib.Path
        ``[out_file, out_file_iv]``: the same plain CSV ``t_s, azimuth_rad, elevation_rad``
        twice (the repeat, with fresh noise, is VRFT's instrument), each with its manifest.

    Raises
    ------
    ConfigError
        Not a 3-D bundle (a 2-D one is named with its command), not stage 1, or its
        provenance holds no 3-D lab card.
    """
    b = load_bundle3d(bundle)
    if b.stage != "feedforward":
        raise ConfigError(f"{bundle}: the VRFT experiment runs on a stage-1 (feedforward) bundle")
    text = b.manifest["provenance"].get("card")
    if not isinstance(text, str) or not text:
        raise ConfigError(
            f"{Path(bundle) / 'manifest.json'}: provenance.card is empty: the VRFT settings "
            "come from the 3-D lab card the bundle was designed with (helixopt design)"
        )
    s = LabCard3D.study_from_text(text, where=f"{Path(bundle) / 'manifest.json'} provenance.card")
    rows = vrft_rows3d(s)
    out = Path(out_file)
    cols = {"t_s": rows[:, 0], "azimuth_rad": rows[:, 1], "elevation_rad": rows[:, 2]}
    files = [out, out.with_name(f"{out.stem}_iv{out.suffix}")]
    for role, f in zip(("experiment", "repeat"), files, strict=True):
        written = write_table_atomic(f, cols)
        write_json_atomic(
            manifest_path(written),
            {
                "format": DIRECTIONS_FORMAT,
                "format_version": 1,
                "dimension": 3,
                "role": role,
                "hold": "each row's direction holds until the next row's t_s; the last ends it",
                "schedule": written.name,
                "schedule_sha256": sha256_file(written),
                "experiment": {
                    "duration_s": s.vrft_duration,
                    "hold_s": list(s.vrft_hold),
                    "step_rad": s.vrft_step,
                    "seed": s.seed,
                },  # fmt: skip
                "bundle": str(bundle),
                "headline": f"VRFT experiment: {len(rows) - 1} direction steps, "
                f"{s.vrft_duration:g} s x 2 runs (the repeat is the instrument); run each with "
                "Runtime3D.load(bundle).follow_directions(file)",
            },
        )
    return files
