"""Execute notebooks/corner_tracking.py (small workload) and check what it produced."""

from __future__ import annotations

import json
from pathlib import Path

import pytest


@pytest.mark.notebook
def test_corner_tracking_notebook_runs(tmp_path: Path, run_notebook) -> None:
    run_notebook("corner_tracking.py", tmp_path)
    out = json.loads((tmp_path / "corner_tracking" / "corner_tracking.json").read_text())
    plain = out["guidance"]["D2-OIC, eqs. 10-17 (anticipation 0)"]
    led = out["guidance"]["D2-OIC, default guidance"]
    corners = ["turns_45", "turns_90", "turns_135", "square", "star", "zigzag"]
    # the corner lead lowers the worst corner path; the smooth paths have no corner to lead
    assert max(led[p]["mean_um"] for p in corners) < max(plain[p]["mean_um"] for p in corners)
    for shape in ("line", "curve", "arc", "spline"):
        assert led[shape]["mean_um"] == pytest.approx(plain[shape]["mean_um"], rel=1e-9)
    assert set(out["guidance"]) >= {f"{c}, default guidance" for c in ("PID", "SVR", "open loop")}
    assert out["chosen"] in out["design"] and out["chosen"] in out["holdout_variants"]
    for row in out["design"].values():
        assert 0 <= row["step_wins"] <= 6 and row["worst_corners_um"] > 0
