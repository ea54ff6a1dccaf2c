"""``helixopt compare``: two study runs agree key by key, wall times aside."""

from __future__ import annotations

import json

import pytest

from helixopt.core.exceptions import ConfigError
from helixopt.studio.cli import main
from helixopt.studio.compare import compare_metrics


def _write(path, obj):
    path.write_text(json.dumps(obj))
    return path


def test_identical_apart_from_wall_time(tmp_path):
    a = _write(tmp_path / "a.json", {"steps": {"PID": [1.0, 2.0]}, "wall_time_s": 3.0})
    b = _write(tmp_path / "b.json", {"steps": {"PID": [1.0, 2.0]}, "wall_time_s": 9.0})
    assert compare_metrics(a, b) == []
    assert main(["compare", str(a), str(b)]) == 0


def test_differences_are_listed_with_both_values(tmp_path, capsys):
    a = _write(tmp_path / "a.json", {"x": 1.0, "only_a": True, "s": "ok"})
    b = _write(tmp_path / "b.json", {"x": 1.0 + 1e-9, "s": "ok", "only_b": None})
    diffs = compare_metrics(a, b)
    assert [d[0] for d in diffs] == ["/only_a", "/only_b", "/x"]
    assert compare_metrics(a, b, rtol=1e-6) == [d for d in diffs if d[0] != "/x"]
    assert main(["compare", str(a), str(b)]) == 1
    assert "3 metric(s) differ" in capsys.readouterr().out


def test_nan_equals_nan_and_bool_is_not_a_number(tmp_path):
    a = _write(tmp_path / "a.json", {"x": float("nan"), "met": True})
    b = _write(tmp_path / "b.json", {"x": float("nan"), "met": 1})
    assert [d[0] for d in compare_metrics(a, b)] == ["/met"]


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="no such metrics file"):
        compare_metrics(tmp_path / "nope.json", tmp_path / "nope.json")


def test_paths_inside_each_run_folder_compare_relative(tmp_path):
    """Two runs in two folders record their own file paths; those are not differences."""
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = _write(tmp_path / "a" / "metrics.json", {"log": str(tmp_path / "a" / "runs/x.csv")})
    _write(tmp_path / "b" / "metrics.json", {"log": str(tmp_path / "b" / "runs/x.csv")})
    assert compare_metrics(tmp_path / "a", tmp_path / "b") == []
    c = _write(tmp_path / "b" / "metrics.json", {"log": str(tmp_path / "b" / "runs/y.csv")})
    assert [d[0] for d in compare_metrics(a, c)] == ["/log"]
    # a path outside the run's folder is compared as written
    d = _write(tmp_path / "b" / "metrics.json", {"log": "/elsewhere/runs/x.csv"})
    assert [d[0] for d in compare_metrics(a, d)] == ["/log"]


def test_a_run_with_a_relative_out_folder_compares_relative(tmp_path):
    """A run given a relative --out (the demo's default ``helixopt-demo``) records its paths
    relative to the folder that holds it; they are not differences either."""
    (tmp_path / "helixopt-demo").mkdir()
    (tmp_path / "b").mkdir()
    rel = _write(tmp_path / "helixopt-demo" / "metrics.json", {"log": "helixopt-demo/runs/x.csv"})
    _write(tmp_path / "b" / "metrics.json", {"log": str(tmp_path / "b" / "runs/x.csv")})
    assert compare_metrics(rel, tmp_path / "b") == []
    _write(tmp_path / "b" / "metrics.json", {"log": "other/runs/x.csv"})
    assert [d[0] for d in compare_metrics(rel, tmp_path / "b")] == ["/log"]
