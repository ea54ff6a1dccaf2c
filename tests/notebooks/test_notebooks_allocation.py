"""Execute notebooks/allocation_limits.py (small workload) and check what it produced."""

from __future__ import annotations

import json
from pathlib import Path

import pytest


@pytest.mark.notebook
@pytest.mark.parametrize("card", ["allocation_30mT.toml", "allocation_octomag.toml"])
def test_allocation_notebook_runs(tmp_path: Path, card: str, run_notebook) -> None:
    run_notebook("allocation_limits.py", tmp_path, HELIXOPT_ALLOCATION_CARD=card)
    summary = json.loads((tmp_path / "allocation_limits_summary.json").read_text())
    assert summary["dpp"] is True
    # the hardest sample of the card binds current limits, reported with positive duals
    assert summary["active_limits"]
    assert all(lab.startswith("current_") and dual > 0 for lab, _, dual in summary["active_limits"])
    # a failed coil lowers the isotropic reach and makes the scale policy act
    assert summary["isotropic_reach_failed_T"] < summary["isotropic_reach_T"]
    assert 0 < summary["scaled_fraction_failed"] < 1 and summary["min_scale_failed"] < 1
    assert summary["card"] == card and summary["n_coils"] == 8
    assert set(summary["bundled_systems"]) == {"octomag", "navion"}
    for png in ("allocation_reach_map.png", "allocation_failed_coil.png"):
        assert (tmp_path / png).stat().st_size > 1000
