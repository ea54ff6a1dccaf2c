"""Calibration sanity: strict YAML, duplicate names, non-text files, required limits, provenance.

Each test here is a case that loaded silently before (issue 21): a coil named twice in
``Coil_List``, a duplicated YAML key, a "billion laughs" file (40 s and 2.2 GB), a binary file,
and a calibration file without limits that took the paper's 8 A / 30 mT.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from helixopt.core.exceptions import ConfigError
from helixopt.hardware.calibration import DATA_DIR, read_limits, read_mpem
from helixopt.hardware.coils import EightCoilSystem
from helixopt.hardware.mpem import MPEMSystem
from helixopt.hardware.system import CoilSystem

NAVION = DATA_DIR / "Navion_2-1_Calibration_25-05-2022.yaml"
OCTOMAG = DATA_DIR / "OctoMag_Calibration.yaml"
LIMITS = {"max_current": "8 A", "max_field": "30 mT"}


def _navion_copy(tmp_path: Path, old: str = "", new: str = "", name: str = "nav.yaml") -> Path:
    text = NAVION.read_text()
    if old:
        assert old in text
        text = text.replace(old, new, 1)
    path = tmp_path / name
    path.write_text(text)
    return path


# ---------------------------------------------------------------- names and keys
def test_a_coil_listed_twice_is_refused(tmp_path: Path) -> None:
    # Coil_2 listed as Coil_0 again: it would have been driven with coil 0's model
    path = _navion_copy(tmp_path, "  - Coil_2\n", "  - Coil_0\n")
    with pytest.raises(ConfigError, match=r"Coil_List: coil 'Coil_0' is listed twice") as err:
        CoilSystem.from_file(path, **LIMITS)
    assert "nav.yaml" in str(err.value)


def test_a_source_listed_twice_is_refused(tmp_path: Path) -> None:
    path = _navion_copy(tmp_path, "    - Src_1\n", "    - Src_0\n")
    with pytest.raises(ConfigError, match=r"Coil_0.Source_List: source 'Src_0' is listed twice"):
        read_mpem(path)


def test_mpem_system_refuses_duplicate_coil_names() -> None:
    kw = read_mpem(NAVION)
    kw["coil_names"] = ("a", "b", "a")
    with pytest.raises(ConfigError, match="coil_names: a named twice"):
        MPEMSystem(**kw, **{"max_current": 8.0, "max_field": 0.03})


def test_a_duplicate_yaml_key_is_refused(tmp_path: Path) -> None:
    # a second System_Name: safe_load kept the last one silently
    path = _navion_copy(tmp_path, "System_Name: Navion_2\n", "System_Name: A\nSystem_Name: B\n")
    with pytest.raises(ConfigError, match=r"nav.yaml: line 3: duplicate key 'System_Name'"):
        CoilSystem.from_file(path, **LIMITS)


def test_a_duplicate_key_in_a_flow_mapping_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "lim.yaml"
    path.write_text("{max_current: 6, max_current: 7}\n")
    with pytest.raises(ConfigError, match="duplicate key 'max_current'"):
        read_limits(path)


BILLION_LAUGHS = """\
a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]
b: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]
c: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b]
d: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c]
e: &e [*d,*d,*d,*d,*d,*d,*d,*d,*d]
f: &f [*e,*e,*e,*e,*e,*e,*e,*e,*e]
g: &g [*f,*f,*f,*f,*f,*f,*f,*f,*f]
h: &h [*g,*g,*g,*g,*g,*g,*g,*g,*g]
i: &i [*h,*h,*h,*h,*h,*h,*h,*h,*h]
Coil_List: *i
"""


def test_billion_laughs_is_refused_fast(tmp_path: Path) -> None:
    path = tmp_path / "laughs.yaml"
    path.write_text(BILLION_LAUGHS)
    start = time.perf_counter()
    with pytest.raises(ConfigError, match=r"laughs.yaml: line 1: an anchor &a.*not accepted"):
        CoilSystem.from_file(path, **LIMITS)
    assert time.perf_counter() - start < 1.0


def test_an_alias_without_anchor_text_is_refused(tmp_path: Path) -> None:
    # a calibration that reuses one source's position by an alias
    path = _navion_copy(tmp_path, "    Source_Position:\n", "    Source_Position: &p\n")
    with pytest.raises(ConfigError, match="anchors and aliases are not accepted"):
        read_mpem(path)


# ---------------------------------------------------------------- files that are not text
@pytest.mark.parametrize("payload", [bytes(range(256)) * 4, b"Coil_List: [a]\n\x00\x01\x02"])
def test_a_binary_calibration_is_a_config_error_naming_the_file(
    tmp_path: Path, payload: bytes
) -> None:
    path = tmp_path / "calib.yaml"
    path.write_bytes(payload)
    with pytest.raises(ConfigError, match=r"calib.yaml: not a text file"):
        CoilSystem.from_file(path, **LIMITS)


def test_a_binary_or_missing_limits_file_is_a_config_error(tmp_path: Path) -> None:
    bad = tmp_path / "lim.toml"
    bad.write_bytes(b"\xff\xfe\x00max_current")
    with pytest.raises(ConfigError, match=r"lim.toml: not a text file"):
        CoilSystem.from_file("navion", limits=bad)
    with pytest.raises(ConfigError, match=r"limits file .*nope.toml not found"):
        CoilSystem.from_file("navion", limits=tmp_path / "nope.toml")


def test_a_source_at_the_workspace_centre_is_refused(tmp_path: Path) -> None:
    # the field matrix at the centre was NaN; describe() died in an SVD that did not converge
    path = _navion_copy(
        tmp_path,
        "    Source_Position:\n      - 0.003489882091325934\n      - 0.3699598707503513\n"
        "      - 0.09869825479639914\n",
        "    Source_Position:\n      - 0.0\n      - 0.0\n      - 0.0\n",
    )
    with pytest.raises(
        ConfigError, match=r"nav.yaml: the calibration's field matrix .* not finite"
    ):
        CoilSystem.from_file(path, **LIMITS)


# ---------------------------------------------------------------- limits
def test_a_calibration_file_without_limits_is_refused(tmp_path: Path) -> None:
    path = _navion_copy(tmp_path)
    with pytest.raises(ConfigError) as err:
        CoilSystem.from_file(path)
    msg = str(err.value)
    assert "nav.yaml" in msg and "no max_current and no max_field" in msg
    assert 'max_current="6 A"' in msg and 'limits="limits.toml"' in msg
    # one of the two is not enough
    with pytest.raises(ConfigError, match="no max_field given"):
        CoilSystem.from_file(path, max_current="6 A")
    with pytest.raises(ConfigError, match="no max_current given"):
        CoilSystem.from_file(path, max_field="20 mT")


def test_limits_from_keywords_or_a_file_are_accepted_and_recorded(tmp_path: Path) -> None:
    path = _navion_copy(tmp_path)
    lim = tmp_path / "lab_limits.toml"
    lim.write_text('max_current = "6 A"\nmax_field = "25 mT"\nresistance = "0.8 Ohm"\n')
    s = CoilSystem.from_file(path, limits=lim, max_field="20 mT")
    np.testing.assert_allclose(s.max_current, 6.0)
    assert s.max_field == pytest.approx(20e-3)
    src = s.limit_sources
    assert src["max_current"] == "limits file lab_limits.toml"
    assert src["resistance"] == "limits file lab_limits.toml"
    assert src["max_field"] == "keyword"
    assert src["inductance"] == "paper preset"
    assert src["workspace_box"] == "calibration file nav.yaml"
    text = s.describe()
    assert "A (limits file lab_limits.toml)" in text
    assert "20 mT (keyword)" in text and "mH (paper preset)" in text


def test_bundled_presets_keep_their_limits_files() -> None:
    octo = CoilSystem.from_file("octomag")
    assert octo.limit_sources["max_current"] == "limits file octomag_limits.toml"
    assert "[8. 8. 8. 8. 8. 8. 8. 8.] A (limits file octomag_limits.toml)" in octo.describe()
    nav = CoilSystem.from_file("navion", max_current="20 A")
    assert nav.limit_sources["max_current"] == "keyword"
    assert nav.limit_sources["max_field"] == "limits file navion_limits.toml"
    # the paper's own system: its limits are the paper's preset
    eight = EightCoilSystem()
    assert set(eight.limit_sources.values()) == {"paper preset"}
    assert EightCoilSystem(max_current=6.0).limit_sources["max_current"] == "keyword"


def test_provenance_survives_to_dict_and_replace() -> None:
    octo = CoilSystem.from_file("octomag", max_power="300 W")
    back = CoilSystem.from_dict(json.loads(json.dumps(octo.to_dict())))
    assert dict(back.limit_sources) == dict(octo.limit_sources)
    assert back.limit_sources["max_power"] == "keyword"
    changed = octo.replace(max_current=5.0)
    assert changed.limit_sources["max_current"] == "keyword"
    assert changed.limit_sources["max_field"] == "limits file octomag_limits.toml"
    assert octo.with_failed(2).limit_sources["max_current"] == "limits file octomag_limits.toml"


def test_a_description_without_provenance_still_loads() -> None:
    # a bundle written before provenance was recorded: its limits are "not recorded"
    d = CoilSystem.from_file("octomag").to_dict()
    del d["limit_sources"]
    old = CoilSystem.from_dict(d)
    assert all("not recorded" in v for v in old.limit_sources.values())
    np.testing.assert_allclose(old.max_current, 8.0)
    back = old.to_dict()  # it round-trips as it was (a bundle compares the two)
    assert set(back) == set(d) and back["limits"] == d["limits"]


def test_malformed_provenance_is_refused() -> None:
    d = CoilSystem.from_file("octomag").to_dict()
    d["limit_sources"] = {"max_curent": "keyword"}
    with pytest.raises(ConfigError, match="limit_sources: unknown limit"):
        CoilSystem.from_dict(d)
    d["limit_sources"] = ["keyword"]
    with pytest.raises(ConfigError, match="limit_sources must be a mapping"):
        CoilSystem.from_dict(d)
