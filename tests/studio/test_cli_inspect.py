"""``helixopt inspect`` and ``helixopt run`` on every card in problems/, through studio.cli.main.

Every card is inspected as it is. Experiment cards are run on their smallest workload (the
card with ``fast = true`` in ``[experiment]``, written to a temporary copy); the allocation,
VRFT and SVR cards are run as they are. Outputs must name each constraint label and show
values with their units (units as written: the card's own strings, never a bare SI number).
"""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import pytest

from helixopt.studio.cards import open_card
from helixopt.studio.cli import main

ROOT = Path(__file__).resolve().parents[2]
CARD = ROOT / "problems" / "allocation_30mT.toml"
CARDS = sorted((ROOT / "problems").glob("*.toml"))


def _kind(path: Path) -> str:
    return tomllib.loads(path.read_text())["card"]["kind"]


def test_every_card_kind_is_covered() -> None:
    kinds = {_kind(p) for p in CARDS}
    assert kinds >= {"allocation", "experiment", "vrft", "svr"}


def test_inspect_allocation_card(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["inspect", str(CARD)]) == 0
    out = capsys.readouterr().out
    # the formulation with labelled constraints
    for label in ("field:", "current_upper:", "current_lower:"):
        assert label in out
    assert "DCP True" in out and "DPP True" in out
    # the solve report, its SI figures with units
    assert re.search(r"status\s+optimal", out)
    assert re.search(r"solver\s+CLARABEL", out)
    assert re.search(r"objective\s+[\d.]+ W", out)
    assert re.search(r"requested\s+\[[-\d.e, ]+\] mT", out) and "array(" not in out
    assert re.search(r"wall_time\s+[\d.]+ ms", out)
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


def _quantities_as_written(path: Path) -> list[tuple[str, str]]:
    """(key, value) of every quantity string ("8 s", "300 um") in [study] and [loop]."""
    data = tomllib.loads(path.read_text())
    out = []
    for table in ("study", "loop"):
        for key, value in data.get(table, {}).items():
            if isinstance(value, str) and re.match(r"^[-\d.]+\s*\S+$", value):
                out.append((key, value))
    return out


@pytest.mark.parametrize("card", CARDS, ids=[p.stem for p in CARDS])
def test_inspect_every_card(card: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["inspect", str(card)]) == 0
    out = capsys.readouterr().out
    kind = _kind(card)
    handler = open_card(card)
    if kind in ("vrft", "svr", "allocation"):
        prob = handler.problem() if kind != "svr" else handler.fit()["problem"]
        for label in prob.constraints:
            assert f"{label}:" in out, label
        assert "DCP True" in out and "DPP True" in out
        assert re.search(r"status\s+optimal", out)
    if kind == "vrft":
        assert f"[{handler.theta_unit}]" in out
        assert re.search(r"objective\s+[\d.e+-]+ \(", out)  # the criterion with its unit
    if kind == "svr":
        assert "[um/s]" in out and "kernel factor:" in out
    if kind == "experiment":
        # every quantity the card wrote is shown as written, not converted to bare SI
        for key, value in _quantities_as_written(card):
            assert re.search(rf"\b{key}\s+{re.escape(value)}\s+\(card\)", out), (key, value)
        # and the defaults carry units too
        assert re.search(r"feedback_limit\s+[\d.]+ deg", out)
        assert re.search(r"line_length\s+[\d.]+ um", out)
        assert "0.2617993877991494" not in out and "LoopConfig(" not in out


def _fast_copy(card: Path, tmp_path: Path) -> Path:
    text = card.read_text()
    if re.search(r"^fast\s*=", text, flags=re.M):
        text = re.sub(r"^fast\s*=.*$", "fast = true", text, flags=re.M)
    else:
        text = text.replace("[experiment]", "[experiment]\nfast = true", 1)
    path = tmp_path / card.name
    path.write_text(text)
    return path


@pytest.mark.slow
@pytest.mark.parametrize("card", CARDS, ids=[p.stem for p in CARDS])
def test_run_every_card(card: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    kind = _kind(card)
    src = _fast_copy(card, tmp_path) if kind == "experiment" else card
    out_dir = tmp_path / "out"
    if kind in ("lab", "lab3d"):  # a lab card designs from the lab's files: none in problems/
        assert main(["-q", "run", str(src), "--out", str(out_dir)]) == 2
        assert re.search(
            r"\[data\] schedule = .*acq/schedule\.csv.*: no such file", capsys.readouterr().err
        )
        assert not out_dir.exists()
        return
    assert main(["-q", "run", str(src), "--out", str(out_dir)]) == 0
    metrics = json.loads(capsys.readouterr().out)
    expected = {
        "allocation": ["metrics.json", "currents.csv"],
        "experiment": ["metrics.json", "report.md"],
        "vrft": ["controller.json", "report.md", "delta.png", "bode.png", "loop.png", "fit.png"],
        "svr": ["model.json", "model.npz", "report.md", "fit_0.png", "residuals_0.png"],
    }.get(kind, [])
    assert any(out_dir.iterdir()), "run wrote nothing"
    for name in expected:
        assert (out_dir / name).stat().st_size > 0, name
    if kind == "vrft":
        assert metrics["theta_unit"] and metrics["binding"] is not None
    if kind == "svr":
        assert 0 < metrics["sv_fraction"][0] <= 1


def _small_bundle(tmp_path: Path) -> Path:
    import numpy as np

    from helixopt.datadriven.inverse_model import DirectionInverseMap
    from helixopt.hardware.coils import EightCoilSystem
    from helixopt.hardware.robot import TS
    from helixopt.runtime.bundle import Bundle
    from helixopt.runtime.feedforward import KernelDirectionMap
    from helixopt.runtime.runtime import RuntimeConfig

    m = np.random.default_rng(0).uniform(-np.pi, np.pi, 40)
    imap = DirectionInverseMap(kernel="rbf", C=10.0, gamma=1.0, epsilon=0.01).fit(m, m)
    return Bundle.from_design(
        robot=TS,
        coils=EightCoilSystem(max_current=3.1),
        config=RuntimeConfig(speed=48.5e-6),
        feedforward=KernelDirectionMap.from_model(imap),
    ).write(tmp_path / "bundle")


def test_inspect_bundle_prints_what_the_runtime_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = _small_bundle(tmp_path)
    assert main(["inspect", str(folder)]) == 0
    out = capsys.readouterr().out
    assert "max current 3.1 A per coil" in out and "v_f = 48.5 um/s" in out
    # a format-1 bundle (two limit tables) is refused with the way out, not a KeyError
    m = json.loads((folder / "manifest.json").read_text())
    m["format_version"] = 1
    (folder / "manifest.json").write_text(json.dumps(m))
    assert main(["inspect", str(folder)]) != 0
    err = capsys.readouterr().err
    assert "re-run `helixopt design" in err and "KeyError" not in err
