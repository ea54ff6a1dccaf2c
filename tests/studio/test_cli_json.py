"""What the command line prints as JSON is strict JSON: no bare NaN or Infinity."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from helixopt.studio.cli import main

ROOT = Path(__file__).resolve().parents[2]


def _strict(text: str) -> object:
    def refuse(name: str) -> None:
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


def test_run_prints_strict_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    card = ROOT / "problems" / "vrft_pyvrft_example.toml"
    assert main(["-q", "run", str(card), "--out", str(tmp_path / "out")]) == 0
    metrics = _strict(capsys.readouterr().out)
    assert isinstance(metrics, dict) and metrics
    # and every JSON file the card wrote is strict too
    for f in (tmp_path / "out").glob("*.json"):
        _strict(f.read_text(encoding="utf-8"))
