"""Quantities with units (core.units) and the validated card reader (helixopt.core.cards)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from helixopt.core.cards import CardReader, load_card
from helixopt.core.exceptions import ConfigError
from helixopt.core.units import format_quantity, parse_quantity


@pytest.mark.parametrize(
    ("text", "dimension", "si"),
    [
        ("30 mT", "magnetic_flux_density", 0.03),
        ("1.6 T/m", "field_gradient", 1.6),
        ("8 A", "current", 8.0),
        ("40 um", "length", 4e-05),
        ("4.9 cP", "viscosity", 4.9e-3),
        ("30 Hz", "frequency", 30.0),
        ("90 deg", "angle", math.pi / 2),
        ("1e-2 s", "time", 0.01),
    ],
)
def test_parse_quantity_to_si(text: str, dimension: str, si: float) -> None:
    assert parse_quantity(text, dimension) == pytest.approx(si, rel=1e-15)


def test_wrong_unit_names_its_dimension_and_the_key() -> None:
    with pytest.raises(ConfigError, match=r"max_field.*unit of current"):
        parse_quantity("30 mA", "magnetic_flux_density", key="max_field")
    with pytest.raises(ConfigError, match="has no unit"):
        parse_quantity(30, "magnetic_flux_density")
    with pytest.raises(ConfigError, match="cannot read"):
        parse_quantity("thirty mT", "magnetic_flux_density")
    assert parse_quantity(0.5, "dimensionless") == 0.5


def test_format_quantity_round_trip() -> None:
    assert format_quantity(0.03, "mT", "magnetic_flux_density") == "30 mT"
    assert parse_quantity(format_quantity(4e-5, "um", "length"), "length") == pytest.approx(4e-5)


def test_card_reader_validates_and_rejects_unknown_keys() -> None:
    r = CardReader(
        {"b": "30 mT", "n": 3, "xs": {"values": [1, 2], "unit": "mm"}, "typo": 1}, where="t"
    )
    assert r.quantity("b", "magnetic_flux_density") == pytest.approx(0.03)
    assert r.integer("n", low=1) == 3
    np.testing.assert_allclose(r.quantities("xs", "length"), [1e-3, 2e-3])
    assert r.string("missing", "default") == "default"
    with pytest.raises(ConfigError, match="unknown key.*typo"):
        r.finish()
    with pytest.raises(ConfigError, match="missing required key 'need'"):
        CardReader({}, where="t").quantity("need", "length")
    with pytest.raises(ConfigError, match="expected an integer"):
        CardReader({"n": 1.5}, where="t").integer("n")


def test_load_card_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_card(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("not = [toml")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_card(bad)
    nohead = tmp_path / "nohead.toml"
    nohead.write_text("[coils]\nmax_current = '8 A'\n")
    with pytest.raises(ConfigError, match=r"\[card\]"):
        load_card(nohead)
    kind = tmp_path / "kind.toml"
    kind.write_text("[card]\nkind = 'teleport'\n")
    with pytest.raises(ConfigError, match="teleport"):
        load_card(kind)
