"""Execute the D²-OIC design and TS→HS transfer notebooks (small workload) and check them."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jupytext
import pytest

ROOT = Path(__file__).resolve().parents[2]


def _run(name: str, out: Path) -> subprocess.CompletedProcess[str]:
    notebook = ROOT / "notebooks" / name
    assert jupytext.read(notebook).cells, "not a jupytext notebook"
    env = dict(os.environ, HELIXOPT_FAST="1", MPLBACKEND="Agg", HELIXOPT_OUTPUT_DIR=str(out))
    return subprocess.run(
        [sys.executable, "-c", f"import runpy; runpy.run_path({str(notebook)!r})"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )


@pytest.mark.notebook
def test_d2oic_design_notebook(tmp_path: Path) -> None:
    proc = _run("d2oic_design.py", tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = tmp_path / "d2oic_design"
    for png in ("inverse_model.png", "steps.png", "tracking.png"):
        assert (out / png).stat().st_size > 5_000
    s = json.loads((out / "summary.json").read_text())
    assert s["fast"] and s["n_sets"] == 24
    assert s["kernels"]["rbf"]["test_rmse_deg"] < s["kernels"]["sigmoid"]["test_rmse_deg"]
    assert (
        s["steps"]["D2-OIC"]["steady_state_error_deg"] < s["steps"]["SVR"]["steady_state_error_deg"]
    )
    assert s["tracking"]["line"]["mean_abs_distance_um"] < 3.0


@pytest.mark.notebook
def test_transfer_notebook(tmp_path: Path) -> None:
    proc = _run("transfer_ts_hs.py", tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = tmp_path / "transfer_ts_hs"
    assert (out / "transfer_rmse.png").stat().st_size > 5_000
    s = json.loads((out / "summary.json").read_text())
    assert set(s["ratios"]) == {"1:1", "4:6", "3:7", "1:9"}
    # the TS map misses on HS; an HS-heavy weighting recovers most of it
    ts_map = s["baselines"]["old robot map"]["test_rmse_deg"]
    assert s["ratios"]["1:9"]["test_rmse_deg"] < ts_map
    assert s["tracking"]["line"]["mean_abs_distance_um"] < 3.0
