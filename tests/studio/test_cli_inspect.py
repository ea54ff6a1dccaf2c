"""``helixopt inspect problems/allocation_30mT.toml`` through helixopt.studio.cli.main."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from helixopt.studio.cli import main

ROOT = Path(__file__).resolve().parents[2]
CARD = ROOT / "problems" / "allocation_30mT.toml"


def test_inspect_allocation_card(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["inspect", str(CARD)]) == 0
    out = capsys.readouterr().out
    # the formulation with labelled constraints
    for label in ("field:", "current_upper:", "current_lower:"):
        assert label in out
    assert "DCP True" in out and "DPP True" in out
    # the solve report
    assert re.search(r"status\s+optimal", out)
    assert re.search(r"solver\s+CLARABEL", out)
    # active limits with their duals (the hardest sample binds coils at +8 A)
    rows = re.findall(r"current_(?:upper|lower)\s+coil (\d)\s+dual ([+-][\d.eE+-]+) W/A", out)
    assert rows and all(float(d) > 0 for _, d in rows)
    # the reach and the failed-coil cases
    assert re.search(r"isotropic 33\.6\d\d mT", out)
    assert "coils [3] failed" in out and "beyond reach" in out


def test_inspect_reports_bad_card(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(CARD.read_text().replace('max_field = "30 mT"', 'max_field = "30 mA"'))
    assert main(["inspect", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "ConfigError" in err and "max_field" in err and "magnetic flux density" in err
