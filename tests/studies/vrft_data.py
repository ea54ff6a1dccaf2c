"""The recipes of the VRFT cards' data files in problems/data (the tests check the files match).

- ``pyvrft_example.csv``: the published PythonVRFT/pyvrft example, P = 0.5/(z − 0.9) driven by
  1000 white-noise samples (seed 0), noise free, dt = 1 s.
- ``resonant_arm.npz``: a lightly damped resonance (4 Hz, ζ = 0.05) with a one-sample delay,
  sampled at 100 Hz, 3000 samples around the operating point (u, y) = (0.5 V, 0.5 rad), 5 %
  output noise, and a repeat of the experiment with the same input for instruments.
"""

from __future__ import annotations

import control as ct
import numpy as np

PYVRFT_PLANT = ct.tf([0.5], [1, -0.9], 1.0)
RESONANT_DT = 0.01  # s
RESONANT_OPERATING_POINT = (0.5, 0.5)  # (V, rad)


def resonant_plant() -> ct.TransferFunction:
    wn = 2 * np.pi * 4.0
    G = ct.c2d(ct.tf([wn**2], [1, 2 * 0.05 * wn, wn**2]), RESONANT_DT)
    return G * ct.tf([1], [1, 0], RESONANT_DT)


def pyvrft_example() -> dict[str, np.ndarray]:
    u = np.random.default_rng(0).normal(size=1000)
    y = ct.forced_response(PYVRFT_PLANT, U=u).outputs
    return {"t_s": np.arange(1000, dtype=float), "u": u, "y": y}


def resonant_arm() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(3)
    n = 3000
    u = rng.normal(size=n)
    y0 = ct.forced_response(resonant_plant(), U=u).outputs
    s = np.std(y0)
    y = y0 + 0.05 * s * rng.normal(size=n)
    y2 = y0 + 0.05 * s * rng.normal(size=n)
    u_eq, y_eq = RESONANT_OPERATING_POINT
    return {
        "t_s": np.round(np.arange(n) * RESONANT_DT, 12),
        "u_V": u + u_eq,
        "y_rad": y + y_eq,
        "y_repeat_rad": y2 + y_eq,
    }
