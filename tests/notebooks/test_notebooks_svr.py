"""Execute notebooks/svr_inverse_model.py with the small workload and check what it produced."""

from __future__ import annotations

import json

import pytest


@pytest.mark.notebook
def test_svr_inverse_model_notebook_runs(tmp_path, run_notebook) -> None:
    run_notebook("svr_inverse_model.py", tmp_path)
    summary = json.loads((tmp_path / "svr_inverse_model.json").read_text())
    assert summary["fast"] is True and summary["data"].startswith("helixopt.sim.acquisition")
    rmse = {k: v["test_rmse_deg"] for k, v in summary["kernels"].items()}
    assert set(rmse) == {"rbf", "sigmoid"} and all(0 < v < 90 for v in rmse.values())
    transfer = summary["transfer_hs_rmse_deg"]
    assert {"TS only", "1:1", "4:6", "3:7", "1:9"} <= set(transfer)
    # retraining with HS data weighted in must beat the TS-only model on HS test data
    assert min(transfer[k] for k in ("1:1", "4:6", "3:7", "1:9")) < transfer["TS only"]
    assert (tmp_path / "svr_fig8_kernels.png").stat().st_size > 0
    assert (tmp_path / "svr_fig14_transfer.png").stat().st_size > 0
