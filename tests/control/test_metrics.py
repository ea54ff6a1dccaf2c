"""Step metrics (control.metrics) against closed forms of first- and second-order responses."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from helixopt.control.metrics import step_metrics

DT = 1e-3  # s


def _record(t: np.ndarray, h: np.ndarray) -> SimpleNamespace:
    return SimpleNamespace(t=t, true_motion_heading=h, meas_heading=h)


def test_first_order_response_has_no_overshoot_and_iae_tau_times_step() -> None:
    t = np.arange(0.0, 8.0, DT)
    tau, t_step, target = 0.4, 1.0, 1.2
    h = np.where(t < t_step, 0.0, target * (1 - np.exp(-(t - t_step) / tau)))
    m = step_metrics(_record(t, h), t_step, target, transient=0.5)
    assert m.overshoot == 0.0  # approaches from one side, never past the target
    # IAE = ∫ target e^{−s/τ} ds over 7 s = target τ (1 − e^{−7/τ}); rectangle rule error ≤ DT
    assert m.iae == pytest.approx(target * tau * (1 - math.exp(-7.0 / tau)), abs=target * DT)
    assert m.to_dict()["iae_deg_s"] == pytest.approx(math.degrees(m.iae))


def test_underdamped_overshoot_is_the_classic_peak_and_counts_within_the_transient() -> None:
    t = np.arange(0.0, 10.0, DT)
    zeta, wn, t_step, target = 0.3, 6.0, 2.0, math.radians(90.0)
    s = np.maximum(t - t_step, 0.0)
    wd = wn * math.sqrt(1 - zeta**2)
    e = (
        target
        * np.exp(-zeta * wn * s)
        * (np.cos(wd * s) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * s))
    )
    h = np.where(t < t_step, 0.0, target - e)
    m = step_metrics(_record(t, h), t_step, target, transient=1.0)
    peak = target * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))  # at t_p = π/ω_d
    assert math.pi / wd < 1.0  # the peak lies inside the transient that max_error skips ...
    assert m.overshoot == pytest.approx(peak, rel=1e-4)
    assert m.max_error < 0.5 * peak  # ... so max_error does not see it


def test_overshoot_is_measured_across_the_wrap() -> None:
    """A 180° → 150° step that swings past 150° to 120°: a 30° overshoot, angles wrapped."""
    t = np.arange(0.0, 6.0, 0.01)
    path = np.interp(t, [0, 2, 2.5, 3.5, 6], [180, 180, 120, 150, 150])
    h = np.radians(path)
    h = (h + np.pi) % (2 * np.pi) - np.pi  # stored wrapped, as a tracker reports
    m = step_metrics(_record(t, h), 2.0, math.radians(150.0))
    assert math.degrees(m.overshoot) == pytest.approx(30.0, abs=1e-6)


def test_a_turn_the_long_way_round_is_not_an_overshoot_when_it_passes_pi() -> None:
    """0° → 90° turning clockwise (through −90°, ±180°) reaches 90° only at the end."""
    t = np.arange(0.0, 6.0, 0.01)
    path = np.interp(t, [0, 1, 5, 6], [0, 0, -270, -270])  # −270° is the 90° target
    h = (np.radians(path) + np.pi) % (2 * np.pi) - np.pi
    m = step_metrics(_record(t, h), 1.0, math.radians(90.0))
    assert m.overshoot == pytest.approx(0.0, abs=1e-9)
    assert m.iae > math.radians(180.0) * 2.0  # the long way costs IAE instead
