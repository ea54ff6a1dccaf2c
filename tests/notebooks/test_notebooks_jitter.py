"""Execute the heading-jitter notebook (small workload) and check the physics it reports."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest


@pytest.mark.notebook
def test_heading_jitter_notebook(tmp_path: Path, run_notebook) -> None:
    run_notebook("heading_jitter.py", tmp_path)
    s = json.loads((tmp_path / "heading_jitter" / "summary.json").read_text())
    b = s["budget_deg"]
    # the SVR feedforward never reads the camera: its motion is the same with and without noise
    assert b["SVR true heading"] == b["SVR true heading (no camera noise)"]
    # a heading from differenced positions is noisy where the heading moves fast, quiet below
    err = b["measurement error"]
    assert max(err[:2]) < 0.3 * max(err[3:5])
    # the feedback passes the camera's noise on: D2-OIC moves more with it, in 0.3–2 Hz
    for band in (2, 3):
        assert b["D2-OIC true heading"][band] > b["D2-OIC true heading (no camera noise)"][band]
    assert set(s["means"]) >= {"PID", "SVR", "D2-OIC", "D2-OIC, Kalman heading"}
    assert set(s["camera_means"]) == {"PID", "SVR", "D2-OIC", "D2-OIC, feedback VRFT"}
    assert all(math.isfinite(v["jitter_deg"]) for v in s["means"].values())
    # the gain scan starts from the feedforward alone: g = 0 is the SVR controller, to the bit
    assert s["gain_scan"]["g = 0"] == s["means"]["SVR"]
    # a small proportional gain lowers the jitter below the feedforward's (Re L > 0 in the band)
    assert s["small_gain"]["P, kp = 0.2"]["jitter_deg"] < s["means"]["SVR"]["jitter_deg"]
    # the VRFT controller's integral gain is the certificate's: it falls as delta_N grows, and
    # without the certificate the fit returns almost no controller
    cert = s["certificate"][0]
    ki = [cert[f"delta_N = {d}"]["ki_per_s"] for d in (0.8, 0.9, 0.95)]
    assert ki[0] > ki[1] > ki[2] > 0
    assert "stability" in cert["delta_N = 0.8"]["active"]
    assert abs(cert["delta_N = None"]["ki_per_s"]) < 0.1 * ki[0]
    assert set(s["shaped_means"]) == {"design", "holdout"}
    assert "D2-OIC, gated PI" in s["shaped_means"]["holdout"]
    # VRFT of the feedback loop is not flat: the data set a proportional gain as well, and the
    # integral gain follows the reference model (ki ~ 1/T for a unit-gain loop)
    gains = s["feedback_gains"]["0"]
    assert gains["T = 0.5 s"]["kp"] > 0.1
    ki = [gains[f"T = {t} s"]["ki_per_s"] for t in ("0.3", "0.5", "0.8")]
    assert ki[0] > ki[1] > ki[2] > 0
    assert 0.5 < ki[1] * 0.5 < 1.5
    assert set(s["feedback_means"]) == {"design", "holdout"}
    further = s["further_means"]
    assert set(further) == {"PID", "SVR", "D2-OIC", "D2-OIC, feedback VRFT"}
    assert len(s["further_jitter_diff"]) >= 1
