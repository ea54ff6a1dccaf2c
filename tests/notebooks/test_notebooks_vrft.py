"""Execute notebooks/vrft_constrained.py (small workload) and check what it produced."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
NOTEBOOK = ROOT / "notebooks" / "vrft_constrained.py"


@pytest.mark.notebook
def test_vrft_constrained_notebook_runs(tmp_path: Path) -> None:
    env = dict(os.environ, HELIXOPT_FAST="1", MPLBACKEND="Agg", HELIXOPT_OUTPUT_DIR=str(tmp_path))
    proc = subprocess.run(
        [sys.executable, "-c", f"import runpy; runpy.run_path({str(NOTEBOOK)!r})"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = tmp_path / "vrft_constrained"
    for name in ("step_responses.png", "bode.png"):
        assert (out / name).stat().st_size > 10_000
    summary = json.loads((out / "summary.json").read_text())
    assert summary["N"] == 2000  # the small workload was honoured
    plain = summary["designs"]["unconstrained"]
    safe = summary["designs"]["stability-constrained"]
    # the example's point: plain VRFT destabilises the hidden plant, its certificate says so,
    # and the constrained design is stable on the true plant with ‖δ̂‖∞ at the bound
    assert not plain["stable"] and plain["delta_hinf_estimate"] > 1.0
    assert safe["stable"] and safe["closed_loop_spectral_radius_true_plant"] < 1.0
    assert safe["delta_hinf_estimate"] <= summary["delta_n"] + 0.01
    assert "stability" in safe["binding"]
    assert safe["cost"] >= plain["cost"]
    assert "small gain holds True" in proc.stdout
