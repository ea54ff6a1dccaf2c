"""Execute notebooks/lab_workflow.py (small workload) and check the files it produced."""

from __future__ import annotations

import json
from pathlib import Path

import pytest


@pytest.mark.notebook
def test_lab_workflow_notebook(tmp_path: Path, run_notebook) -> None:
    run_notebook("lab_workflow.py", tmp_path)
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
