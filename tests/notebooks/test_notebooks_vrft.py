"""Execute notebooks/vrft_constrained.py (small workload) and check what it produced."""

from __future__ import annotations

import json
from pathlib import Path

import pytest


@pytest.mark.notebook
def test_vrft_constrained_notebook_runs(tmp_path: Path, run_notebook) -> None:
    proc = run_notebook("vrft_constrained.py", tmp_path)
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
    # each certificate leads with its 95 % statement; the estimate is labelled as one
    assert "not certified at 95%: ‖δ(θ)‖∞ ≤" in proc.stdout
    assert "small gain (est) True" in proc.stdout and "small gain (est) False" in proc.stdout
