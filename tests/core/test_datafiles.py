"""The data-file layer (helixopt.core.datafiles): CSV/NPZ, units in column names, validation."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from helixopt.core.cards import CardReader, load_card
from helixopt.core.datafiles import (
    column_unit,
    read_table,
    resolve_data_path,
    sha256_file,
    split_unit,
    write_table,
)
from helixopt.core.exceptions import ConfigError


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("t_s", ("t", "s", "time")),
        ("t_ms", ("t", "ms", "time")),
        ("x_um", ("x", "um", "length")),
        ("i7_A", ("i7", "A", "current")),
        ("axis_angle_rad", ("axis_angle", "rad", "angle")),
        ("heading_deg", ("heading", "deg", "angle")),
        ("frequency_Hz", ("frequency", "Hz", "frequency")),
        ("field_T", ("field", "T", "magnetic_flux_density")),
        ("omega_rad_per_s", ("omega", "rad/s", "frequency")),
        ("gradient_T_per_m", ("gradient", "T/m", "field_gradient")),
        ("u_V", ("u", "V", "voltage")),
        # no unit: the whole name, taken as written; "min" is never read as minutes
        ("u", ("u", None, None)),
        ("current_min", ("current_min", None, None)),
        ("status", ("status", None, None)),
        ("s", ("s", None, None)),
    ],
)
def test_split_unit(name: str, expected: tuple) -> None:
    assert split_unit(name) == expected


def test_column_unit_label() -> None:
    assert column_unit("x_um") == "um"
    assert column_unit("y") == "as written"


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_round_trip_exact_and_si(tmp_path: Path, suffix: str, rng: np.random.Generator) -> None:
    t = np.arange(50) * 0.01
    x = rng.normal(size=50) * 1e3
    path = write_table(tmp_path / f"log{suffix}", {"t_s": t, "x_um": x, "u": -x})
    tab = read_table(path)
    assert tab.names == ("t_s", "x_um", "u") and len(tab) == 50
    np.testing.assert_array_equal(tab.column("x_um"), x)  # repr round-trips exactly
    np.testing.assert_allclose(tab.column("x_um", dimension="length"), x * 1e-6, rtol=1e-15)
    np.testing.assert_array_equal(tab.column("u"), -x)
    assert tab.sampling_step("t_s") == 0.01
    assert tab.sha256 == hashlib.sha256(path.read_bytes()).hexdigest() == sha256_file(path)


def test_csv_comments_text_columns_and_lines(tmp_path: Path) -> None:
    p = tmp_path / "track.csv"
    p.write_text("# made by hand\nframe,t_ms,status\n0,0,ok\n\n# gap\n1,33.3,lost\n")
    tab = read_table(p)
    assert tab.strings("status").tolist() == ["ok", "lost"]
    np.testing.assert_allclose(tab.column("t_ms", dimension="time"), [0.0, 0.0333])
    with pytest.raises(ConfigError, match=r"column 'status'.*non-numeric cell 'ok' at line 3"):
        tab.column("status")


def test_missing_column_names_file_key_and_columns(tmp_path: Path) -> None:
    p = write_table(tmp_path / "d.csv", {"t_s": [0.0, 1.0], "u": [1.0, 2.0]})
    tab = read_table(p, where="card.toml [data]")
    with pytest.raises(ConfigError) as err:
        tab.column("y", key="output")
    msg = str(err.value)
    assert "card.toml [data]" in msg and "output" in msg and "'y'" in msg and str(p) in msg
    assert "t_s, u" in msg
    with pytest.raises(ConfigError, match=r"lacks the column\(s\) y, w"):
        read_table(p, required=["u", "y", "w"])


def test_nan_rows_raise_with_line_or_drop_across_columns(tmp_path: Path) -> None:
    p = tmp_path / "d.csv"
    p.write_text("t_s,u,y\n0,1,2\n1,,3\n2,4,nan\n3,5,6\n")
    tab = read_table(p)
    with pytest.raises(ConfigError, match=r"column 'u'.*1 NaN or empty cell\(s\).*line 3"):
        tab.column("u", key="input")
    cols, dropped = tab.columns({"u": "input", "y": "output"}, nan="drop")
    assert dropped == 2
    np.testing.assert_array_equal(cols["u"], [1.0, 5.0])
    np.testing.assert_array_equal(cols["y"], [2.0, 6.0])
    assert np.isnan(tab.column("u", nan="keep")[1])
    p.write_text("t_s,u\n0,1\n1,inf\n")
    with pytest.raises(ConfigError, match="infinite value at line 3"):
        read_table(p).column("u")


def test_units_in_names_are_checked(tmp_path: Path) -> None:
    tab = read_table(write_table(tmp_path / "d.csv", {"t": [0.0, 1.0], "x_mT": [1.0, 2.0]}))
    with pytest.raises(ConfigError, match=r"column 't'.*must say its unit in its name"):
        tab.sampling_step("t", key="time")
    with pytest.raises(ConfigError, match=r"'x_mT'.*in mT \(magnetic flux density\).*length"):
        tab.column("x_mT", dimension="length")


def test_sampling_step_rejects_gaps(tmp_path: Path) -> None:
    t = np.r_[np.arange(10) * 0.01, 0.2]
    tab = read_table(write_table(tmp_path / "d.csv", {"t_s": t}))
    with pytest.raises(ConfigError, match="not uniformly sampled.*line 12"):
        tab.sampling_step("t_s")
    tab = read_table(write_table(tmp_path / "e.csv", {"t_s": [0.0, 0.0, 0.0]}))
    with pytest.raises(ConfigError, match="must increase"):
        tab.sampling_step("t_s")


def test_bad_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such data file"):
        read_table(tmp_path / "none.csv")
    with pytest.raises(ConfigError, match=r"\.csv or \.npz"):
        read_table(tmp_path / "x.txt")
    p = tmp_path / "d.csv"
    for text, match in (
        ("", "empty"),
        ("a,b\n", "no data rows"),
        ("a,b\n1,2,3\n", "line 2 has 3 cells"),
        ("a,a\n1,2\n", "appears twice"),
        ("a,\n1,2\n", "column 2 of the header has no name"),
    ):
        p.write_text(text)
        with pytest.raises(ConfigError, match=match):
            read_table(p)
    # an NPZ with an object array is refused, never unpickled
    q = tmp_path / "obj.npz"
    np.savez(q, a=np.array([{"x": 1}], dtype=object))
    with pytest.raises(ConfigError, match="no pickled objects"):
        read_table(q)
    np.savez(q, a=np.zeros(3), b=np.zeros(4))
    with pytest.raises(ConfigError, match="different lengths"):
        read_table(q)
    np.savez(q, a=np.zeros((3, 2)))
    with pytest.raises(ConfigError, match="columns are 1-D"):
        read_table(q)
    with pytest.raises(ConfigError, match="one length"):
        write_table(tmp_path / "w.csv", {"a": [1, 2], "b": [1]})


def test_card_reader_data_file_relative_to_the_card(tmp_path: Path) -> None:
    (tmp_path / "data").mkdir()
    write_table(tmp_path / "data" / "exp.csv", {"t_s": [0.0, 0.5], "u": [0.0, 1.0]})
    card_path = tmp_path / "c.toml"
    card_path.write_text(
        '[card]\nkind = "allocation"\n[data]\nfile = "data/exp.csv"\nother = "data/no.csv"\n'
    )
    r = load_card(card_path).reader().table("data")
    tab = r.data_file("file")
    assert tab.path == tmp_path / "data" / "exp.csv" and tab.sampling_step("t_s") == 0.5
    with pytest.raises(ConfigError, match=r"\[data\]: other = 'data/no.csv': no such file"):
        r.data_file("other")
    assert r.data_file("absent", None) is None
    with pytest.raises(ConfigError, match="expected a file path"):
        resolve_data_path(3, tmp_path, where="w", key="file")
    with pytest.raises(ConfigError, match="missing required key 'file'"):
        CardReader({}, where="t").data_file("file")


def test_jittered_time_stamps_name_the_dt_option(tmp_path: Path, rng: np.random.Generator) -> None:
    # a 100 Hz log whose camera stamps jitter by ~0.1 ms: the message says how to give dt instead
    t = np.arange(200) * 0.01 + rng.uniform(-1e-4, 1e-4, 200)
    tab = read_table(write_table(tmp_path / "j.csv", {"t_s": t}))
    with pytest.raises(ConfigError, match=r'jitter.*dt = "10 ms" in the card, in place of time'):
        tab.sampling_step("t_s", key="time")


@pytest.mark.parametrize(("sep", "name"), [(";", "semicolon"), ("\t", "tab"), (",", "comma")])
def test_semicolon_and_tab_delimited_files_are_read(tmp_path: Path, sep: str, name: str) -> None:
    p = tmp_path / f"{name}.csv"
    p.write_text(
        f"# exported by a lab tool\nt_s{sep}u{sep}y\n0{sep}1.5{sep}2\n0.1{sep}-3{sep}4e-3\n"
    )
    tab = read_table(p)
    assert tab.names == ("t_s", "u", "y")
    np.testing.assert_allclose(tab.column("u"), [1.5, -3.0])
    np.testing.assert_allclose(tab.column("y"), [2.0, 4e-3])
    assert tab.sampling_step("t_s") == pytest.approx(0.1)


def test_a_header_with_two_delimiters_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "mixed.csv"
    p.write_text("t_s;u,y\n0;1,2\n")
    with pytest.raises(
        ConfigError, match=r"mixed.csv: the header line .* holds both comma and semicolon"
    ):
        read_table(p)


def test_numeric_csv_fast_path_equals_the_cell_by_cell_reader(tmp_path):
    """A file of numbers only is parsed by numpy's reader; every float comes back as float()
    reads it (bit for bit: a helixopt write -> read round trip), -0.0 and subnormals too."""
    from helixopt.core import datafiles

    rng = np.random.default_rng(3)
    values = np.concatenate(
        [rng.standard_normal(500) * 10.0 ** rng.integers(-300, 300, 500),
         [0.0, -0.0, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, 0.1, 1 / 3]]
    )  # fmt: skip
    path = write_table(tmp_path / "t.csv", {"a_s": values, "b": np.arange(values.size)})
    text = path.read_text()
    fast = datafiles._numeric_csv(text, path, "")
    assert fast is not None
    _, cells, _ = datafiles._csv_cells(text, path, "")
    for name in ("a_s", "b"):
        slow = np.array([float(c) for c in cells[name]])
        assert fast[1][name].tobytes() == slow.tobytes()
    assert read_table(path).column("a_s").tobytes() == values.tobytes()


def test_numeric_csv_falls_back_to_the_cell_by_cell_rules(tmp_path):
    """Comments, blank lines and empty cells take the cell-by-cell reader (same rules)."""
    from helixopt.core import datafiles

    p = tmp_path / "c.csv"
    for text in ("x,y\n1,2\n# note\n3,4\n", "x,y\n1,2\n\n3,4\n", "x,y\n1,\n3,4\n", "x,y\n1,a\n"):
        p.write_text(text)
        assert datafiles._numeric_csv(text, p, "") is None
    p.write_text("x,y\n1,2\n\n3,4\n")
    assert read_table(p).column("y").tolist() == [2.0, 4.0]
    p.write_text("x,y\n1,\n3,4\n")
    with pytest.raises(ConfigError, match="line 2"):
        read_table(p).column("y")


def test_a_numeric_text_column_keeps_its_text(tmp_path):
    """strings() of a file parsed as numbers gives the cells as written ("1", not "1.0")."""
    p = tmp_path / "s.csv"
    p.write_text("t_s,status\n0.0,1\n0.5,007\n")
    tab = read_table(p)
    assert tab.strings("status").tolist() == ["1", "007"]
    assert tab.column("status").tolist() == [1.0, 7.0]


def test_numeric_rows_are_written_as_csv_writer_writes_them(tmp_path):
    """The joined rows of a numeric table are the bytes csv.writer gives (nan, inf, bools)."""
    import csv
    import io

    cols = {
        "a": np.array([0.1, -0.0, np.nan, np.inf, -np.inf, 1e-300]),
        "b": np.arange(6),
        "c": np.array([True, False] * 3),
    }
    path = write_table(tmp_path / "n.csv", cols)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(cols))
    w.writerows(zip(*[[repr(v) if isinstance(v, float) else str(v) for v in a.tolist()]
                      for a in cols.values()], strict=True))  # fmt: skip
    assert path.read_text() == buf.getvalue()


def test_a_large_numeric_csv_is_parsed_once_per_content(tmp_path, monkeypatch):
    """The last large numeric CSV is kept parsed by its SHA-256: the same bytes (at any path)
    are not parsed again, new bytes are, and a caller's edit of a column reaches no one."""
    from helixopt.core import datafiles

    monkeypatch.setattr(datafiles, "PARSED_CSV_MIN_BYTES", 10)
    monkeypatch.setattr(datafiles, "_PARSED", {})
    a = write_table(tmp_path / "a.csv", {"t_s": np.arange(5.0), "x_m": np.linspace(0, 1, 5)})
    b = tmp_path / "b.csv"
    b.write_bytes(a.read_bytes())
    calls = []
    parse = datafiles._numeric_csv
    monkeypatch.setattr(datafiles, "_numeric_csv", lambda *args: calls.append(1) or parse(*args))
    x = read_table(a).column("x_m")
    x[:] = -1.0  # the caller's copy
    assert read_table(b).column("x_m").tolist() == np.linspace(0, 1, 5).tolist()
    assert len(calls) == 1
    a.write_text("t_s,x_m\n0.0,2.0\n")
    assert read_table(a).column("x_m").tolist() == [2.0]
    assert len(calls) == 2
