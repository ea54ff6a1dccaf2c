"""The recipes of the SVR cards' tables in problems/data (the tests check the files match).

A helical swimmer's forward speed against the field's rotation frequency and magnitude: it
grows with the frequency up to the step-out frequency f_so = c·B and falls beyond it as
k (f − sqrt(f² − f_so²)) (the classic step-out law), with measurement noise. ``w`` down-weights
the rows a (made-up) lab flagged as noisy (three times the noise).
"""

from __future__ import annotations

import numpy as np


def speed_um_per_s(f_hz: np.ndarray, b_mt: np.ndarray, k: float, c: float) -> np.ndarray:
    f_so = c * b_mt
    beyond = f_hz > f_so
    v = k * f_hz
    v[beyond] = k * (f_hz[beyond] - np.sqrt(f_hz[beyond] ** 2 - f_so[beyond] ** 2))
    return v


def speed_table(n: int = 90, *, k: float = 2.0, c: float = 2.0, seed: int = 5) -> dict:
    rng = np.random.default_rng(seed)
    f = np.round(rng.uniform(1.0, 30.0, n), 3)
    b = np.round(rng.uniform(3.0, 10.0, n), 3)
    noisy = rng.random(n) < 0.2
    noise = rng.normal(size=n) * np.where(noisy, 3.0, 1.0)
    v = np.round(speed_um_per_s(f, b, k, c) + noise, 4)
    return {"frequency_Hz": f, "field_mT": b, "speed_um_per_s": v, "w": np.where(noisy, 0.3, 1.0)}


def transfer_tables() -> tuple[dict, dict]:
    """Old robot (k = 2, c = 2) with many rows, new robot (k = 2.6, c = 1.6) with few."""
    old = speed_table(80, k=2.0, c=2.0, seed=11)
    new = speed_table(24, k=2.6, c=1.6, seed=12)
    for t in (old, new):
        del t["w"]
    return old, new
