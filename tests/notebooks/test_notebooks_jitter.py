"""Execute the heading-jitter notebook (small workload) and check the physics it reports."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.notebook
def test_heading_jitter_notebook(tmp_path: Path) -> None:
    env = dict(os.environ, HELIXOPT_FAST="1", MPLBACKEND="Agg", HELIXOPT_OUTPUT_DIR=str(tmp_path))
    notebook = ROOT / "notebooks" / "heading_jitter.py"
    proc = subprocess.run(
        [sys.executable, "-c", f"import runpy; runpy.run_path({str(notebook)!r})"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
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
    assert all(math.isfinite(v["jitter_deg"]) for v in s["means"].values())
