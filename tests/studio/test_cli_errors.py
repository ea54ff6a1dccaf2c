"""A user's mistake is one typed line from the CLI, exit 2 (Ctrl-C: 130); a bug, a traceback."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

from helixopt.studio import cli
from helixopt.studio.cli import main

ROOT = Path(__file__).resolve().parents[2]
CARD = ROOT / "problems" / "allocation_octomag.toml"
NAVION = ROOT / "helixopt" / "hardware" / "data" / "Navion_2-1_Calibration_25-05-2022.yaml"
POSITION = 'position = ["0 mm", "0 mm", "0 mm"]'


def _card(tmp_path: Path, old: str, new: str) -> Path:
    text = CARD.read_text()
    assert old in text
    path = tmp_path / "card.toml"
    path.write_text(text.replace(old, new, 1))
    return path


def _one_line_error(capsys: pytest.CaptureFixture[str], kind: str = "ConfigError") -> str:
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert "Traceback" not in captured.err
    assert len(err.splitlines()) == 1, err
    assert err.startswith(f"helixopt inspect: {kind}: "), err
    return err


def test_a_binary_calibration(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "coils.yaml").write_bytes(bytes(range(256)) * 8)
    card = _card(tmp_path, 'file = "octomag"', 'file = "coils.yaml"')
    assert main(["inspect", str(card)]) == 2
    err = _one_line_error(capsys)
    assert "coils.yaml: not a text file" in err


def test_a_missing_limits_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    card = _card(tmp_path, 'file = "octomag"', 'file = "octomag"\nlimits = "lab_limits.toml"')
    assert main(["inspect", str(card)]) == 2
    err = _one_line_error(capsys)
    assert "lab_limits.toml not found" in err


def test_a_calibration_without_limits(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "navion.yaml").write_text(NAVION.read_text())
    text = CARD.read_text().replace('file = "octomag"', 'file = "navion.yaml"')
    text = text.replace('max_current = "8 A"\n', "").replace('max_field = "40 mT"\n', "")
    text = text.replace("cases = [[3], [3, 7]]", "cases = []")
    card = tmp_path / "card.toml"
    card.write_text(text)
    assert main(["inspect", str(card)]) == 2
    err = _one_line_error(capsys)
    assert "navion.yaml: no max_current and no max_field given" in err
    assert 'max_current="6 A"' in err


@pytest.mark.parametrize(
    "position", ['["0 mm", "0 mm"]', '["0 mm", "0 mm", "0 mm", "1 mm"]', "[0, 0, 0]"]
)
def test_a_malformed_position(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], position: str
) -> None:
    card = _card(tmp_path, POSITION, f"position = {position}")
    assert main(["inspect", str(card)]) == 2
    assert "position" in _one_line_error(capsys)


def test_a_degenerate_calibration(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # a source at the workspace centre: G(0) was NaN and the SVD in describe() did not converge
    text = NAVION.read_text().replace(
        "    Source_Position:\n      - 0.003489882091325934\n      - 0.3699598707503513\n"
        "      - 0.09869825479639914\n",
        "    Source_Position:\n      - 0.0\n      - 0.0\n      - 0.0\n",
    )
    (tmp_path / "degenerate.yaml").write_text(text)
    card = _card(tmp_path, 'file = "octomag"', 'file = "degenerate.yaml"')
    assert main(["inspect", str(card)]) == 2
    err = _one_line_error(capsys)
    assert "degenerate.yaml" in err and "not finite" in err


def _raising(exc: BaseException):
    def run(args: argparse.Namespace) -> int:
        raise exc

    return run


def _patched_main(monkeypatch: pytest.MonkeyPatch, exc: BaseException) -> int:
    parser = cli.build_parser()
    real = parser.parse_args

    def parse(argv):  # the inspect sub-command, its function replaced
        ns = real(argv)
        ns.func = _raising(exc)
        return ns

    monkeypatch.setattr(parser, "parse_args", parse)
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    return main(["inspect", "card.toml"])


def test_a_linalg_error_is_one_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _patched_main(monkeypatch, np.linalg.LinAlgError("SVD did not converge")) == 2
    err = _one_line_error(capsys, "LinAlgError")
    assert "SVD did not converge" in err and "degenerate" in err


def test_ctrl_c_is_one_line_and_exit_130(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _patched_main(monkeypatch, KeyboardInterrupt()) == 130
    err = capsys.readouterr().err.strip()
    assert err == "helixopt inspect: interrupted"


def test_a_multi_line_message_is_printed_on_one_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from helixopt.core.exceptions import InfeasibleError

    assert _patched_main(monkeypatch, InfeasibleError("no feasible point\n  binding: I_3")) == 2
    err = _one_line_error(capsys, "InfeasibleError")
    assert err.endswith("no feasible point; binding: I_3")


def test_a_bug_keeps_its_traceback(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(ZeroDivisionError):
        _patched_main(monkeypatch, ZeroDivisionError("a bug"))
