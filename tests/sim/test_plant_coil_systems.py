"""The simulated plant on calibrated coil systems: model coils of any N, true coils perturbed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from helixopt.core.exceptions import ConfigError
from helixopt.hardware.mpem import MPEMSystem
from helixopt.hardware.system import CoilSystem
from helixopt.sim.plant import Plant
from helixopt.solvers.allocator import allocate

SYNTHETIC = (
    Path(__file__).resolve().parents[1] / "hardware" / "data" / "synthetic_order3_offset.yaml"
)


def _rotating(n: int, magnitude: float) -> np.ndarray:
    t = np.arange(n) / 1000.0
    return magnitude * np.column_stack(
        [np.zeros_like(t), -np.sin(2 * np.pi * 5 * t), np.cos(2 * np.pi * 5 * t)]
    )


@pytest.mark.parametrize("source", ["octomag", "navion", "synthetic"])
def test_plant_runs_on_a_calibrated_system(source: str) -> None:
    if source == "synthetic":  # a calibration file carries no limits: give them
        model = CoilSystem.from_file(SYNTHETIC, max_current="8 A", max_field="30 mT")
    else:
        model = CoilSystem.from_file(source)
    plant = Plant("TS", "bench", seed=3, coils=model)
    assert plant.coils is model
    true = plant._true_coils  # bench check only: the hidden true coils are a perturbed copy
    assert isinstance(true, MPEMSystem) and true.n_coils == model.n_coils
    assert not np.allclose(true.field_matrix(), model.field_matrix())
    cur = allocate(model, _rotating(300, 8e-3))
    assert cur.shape == (300, model.n_coils)
    trace = plant.simulate(cur, 1e-3, sample_every=10)
    track = np.column_stack([trace.x, trace.y])
    assert np.all(np.isfinite(track)) and np.linalg.norm(track[-1] - track[0]) > 0
    with pytest.raises(ConfigError, match=f"shape \\(k, {model.n_coils}\\)"):
        plant.simulate(np.zeros((3, model.n_coils + 1)), 1e-3)


@pytest.mark.parametrize("source", ["octomag", "navion"])
def test_closed_loop_runs_on_a_calibrated_system(source: str) -> None:
    from helixopt.control.controllers import OpenLoop
    from helixopt.sim.loop import simulate

    coils = CoilSystem.from_file(source)
    rec = simulate(Plant("TS", "bench", seed=1, coils=coils), OpenLoop(), 1.0, heading=0.3)
    cur = np.asarray(rec.currents)
    assert cur.shape[1] == coils.n_coils and np.all(np.isfinite(cur))
    assert np.all(np.abs(cur) <= coils.max_current * (1 + 1e-9)) and np.abs(cur).max() > 0
