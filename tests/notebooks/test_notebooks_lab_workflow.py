"""Execute notebooks/lab_workflow.py (small workload) and check the files it produced."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jupytext
import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.notebook
def test_lab_workflow_notebook(tmp_path: Path) -> None:
    notebook = ROOT / "notebooks" / "lab_workflow.py"
    assert jupytext.read(notebook).cells, "not a jupytext notebook"
    env = dict(os.environ, HELIXOPT_FAST="1", MPLBACKEND="Agg", HELIXOPT_OUTPUT_DIR=str(tmp_path))
    proc = subprocess.run(
        [sys.executable, "-c", f"import runpy; runpy.run_path({str(notebook)!r})"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = tmp_path / "lab_workflow"
    s = json.loads((out / "summary.json").read_text())
    assert s["fast"] and s["controller"] == "D2OIC"
    assert s["line_from_log"]["mean_abs_distance_um"] < 3.0
    for f in (
        "acq/schedule.csv",
        "acq/manifest.json",
        "d1/bundle/manifest.json",
        "d1/fig08_inverse_model.png",
        "d2/bundle/arrays.npz",
        "runs/line_log.csv",
    ):
        assert (out / f).stat().st_size > 0, f  # fmt: skip
