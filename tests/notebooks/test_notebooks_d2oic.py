"""Execute the D²-OIC design and TS→HS transfer notebooks (small workload) and check them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest


@pytest.mark.notebook
def test_d2oic_design_notebook(tmp_path: Path, run_notebook) -> None:
    run_notebook("d2oic_design.py", tmp_path)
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
def test_transfer_notebook(tmp_path: Path, run_notebook) -> None:
    run_notebook("transfer_ts_hs.py", tmp_path)
    out = tmp_path / "transfer_ts_hs"
    assert (out / "transfer_rmse.png").stat().st_size > 5_000
    s = json.loads((out / "summary.json").read_text())
    assert set(s["ratios"]) == {"1:1", "4:6", "3:7", "1:9"}
    # the TS map misses on HS; an HS-heavy weighting recovers most of it
    ts_map = s["baselines"]["old robot map"]["test_rmse_deg"]
    assert s["ratios"]["1:9"]["test_rmse_deg"] < ts_map
    assert s["tracking"]["line"]["mean_abs_distance_um"] < 3.0
