"""Tests of helixopt.datadriven.acquisition: the paper's protocol, direction fits, dataset files."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from sklearn.svm import SVR

from helixopt.core.exceptions import ConfigError
from helixopt.datadriven.acquisition import (
    CSV_COLUMNS,
    Dataset,
    fit_direction,
    protocol_angles,
)
from helixopt.sim.acquisition import acquire, drive
from helixopt.sim.plant import Plant


@pytest.fixture(scope="module")
def ts() -> Dataset:
    return acquire("TS", seed=0)


@pytest.fixture(scope="module")
def hs() -> Dataset:
    return acquire("HS", seed=0)


def _wrap(a):
    return np.angle(np.exp(1j * np.asarray(a)))


def test_protocol_angles_equally_spaced_clockwise_in_half_open_interval() -> None:
    a = protocol_angles(62)
    assert a.shape == (62,)
    assert np.all(a > -np.pi) and np.all(a <= np.pi)
    assert a[0] == pytest.approx(np.pi)
    np.testing.assert_allclose(np.diff(a), -2 * np.pi / 62)  # clockwise, equal steps
    with pytest.raises(ConfigError):
        protocol_angles(1)


def test_fit_direction_recovers_a_known_line() -> None:
    t = np.linspace(0, 3, 301)
    ang, v = 2.5, 40e-6
    x, y = 1e-3 + v * t * math.cos(ang), -2e-4 + v * t * math.sin(ang)
    a, s, r = fit_direction(t, x, y)
    assert a == pytest.approx(ang, abs=1e-12)
    assert s == pytest.approx(v, rel=1e-12)
    assert r < 1e-15
    rng = np.random.default_rng(1)
    a, s, r = fit_direction(t, x + 1e-6 * rng.standard_normal(301), y)
    assert a == pytest.approx(ang, abs=0.01)
    assert 0.3e-6 < r < 1.2e-6
    with pytest.raises(ConfigError):
        fit_direction([0.0], [0.0], [0.0])


def test_acquisition_follows_the_protocol(ts: Dataset) -> None:
    assert ts.n_sets == 62 and ts.n_points == 20000
    np.testing.assert_allclose(ts.command_angle, protocol_angles(62))
    counts = np.bincount(ts.set_index)
    assert counts.min() >= 322 and counts.max() <= 323
    for i in (0, 30, 61):
        t, x, y = ts.trajectory(i)
        np.testing.assert_allclose(np.diff(t), 0.01, atol=1e-9)  # the paper's 0.01 s sampling
    assert np.all(ts.valid_sets)
    assert ts.meta["robot"] == "TS" and ts.meta["dt_s"] == 0.01
    # the fitted speeds are those of a TS at 5 Hz plus its drifts (≈ 45 µm/s forward)
    assert 30e-6 < np.median(ts.speed) < 80e-6
    miss = np.degrees(np.abs(ts.miss))
    assert miss.max() > 30.0  # open loop misses by tens of degrees for some directions


def test_inverse_map_is_learnable_and_must_be_relearned_for_hs(ts: Dataset, hs: Dataset) -> None:
    """Peer: scikit-learn SVR on (cos, sin) of the motion angle, 80/20 split as in §V-B."""

    def fit(ds: Dataset, idx: np.ndarray) -> list[SVR]:
        X = np.column_stack([np.cos(ds.motion_angle[idx]), np.sin(ds.motion_angle[idx])])
        return [
            SVR(C=10.0, epsilon=0.01, gamma=2.0).fit(X, f(ds.command_angle[idx]))
            for f in (np.cos, np.sin)
        ]

    def predict(models: list[SVR], motion: np.ndarray) -> np.ndarray:
        X = np.column_stack([np.cos(motion), np.sin(motion)])
        return np.arctan2(models[1].predict(X), models[0].predict(X))

    rng = np.random.default_rng(0)
    perm = rng.permutation(ts.n_sets)
    train, test = perm[:50], perm[50:]
    m_ts = fit(ts, train)
    err_ts = np.degrees(_wrap(predict(m_ts, ts.motion_angle[test]) - ts.command_angle[test]))
    rmse_ts = float(np.sqrt(np.mean(err_ts**2)))
    open_loop = float(np.sqrt(np.mean(np.degrees(ts.miss[test]) ** 2)))
    assert rmse_ts < 6.0 < open_loop
    # the TS map applied to HS data is far worse than a map learnt on HS
    err_cross = np.degrees(_wrap(predict(m_ts, hs.motion_angle) - hs.command_angle))
    m_hs = fit(hs, train)
    err_hs = np.degrees(_wrap(predict(m_hs, hs.motion_angle[test]) - hs.command_angle[test]))
    assert np.sqrt(np.mean(err_cross**2)) > 2.0 * max(np.sqrt(np.mean(err_hs**2)), 3.0)


def test_npz_and_csv_round_trip(ts: Dataset, tmp_path: Path) -> None:
    npz = ts.to_npz(tmp_path / "ts.npz")
    back = Dataset.from_npz(npz)
    for name in ("command_angle", "motion_angle", "speed", "set_index", "t", "x", "y", "status"):
        np.testing.assert_array_equal(getattr(back, name), getattr(ts, name))
    assert back.meta == ts.meta
    csv_path = ts.to_csv(tmp_path / "ts.csv")
    header = csv_path.read_text().splitlines()[0].split(",")  # a plain CSV: the header first
    assert tuple(header) == CSV_COLUMNS
    manifest = json.loads((tmp_path / "ts.json").read_text())
    assert manifest["format"] == "helixopt acquisition dataset" and manifest["meta"] == ts.meta
    assert "x_um" in header and "command_angle_rad" in header and "t_s" in header
    back = Dataset.from_csv(csv_path)
    np.testing.assert_allclose(back.x, ts.x, rtol=1e-14, atol=1e-22)
    np.testing.assert_array_equal(back.t, ts.t)
    np.testing.assert_array_equal(back.command_angle, ts.command_angle)
    np.testing.assert_allclose(back.motion_angle, ts.motion_angle, atol=1e-12)
    np.testing.assert_array_equal(back.status, ts.status)


def test_loading_validates_files(ts: Dataset, tmp_path: Path) -> None:
    good = tmp_path / "good.csv"
    ts.to_csv(good)
    lines = good.read_text().splitlines()
    manifest = (tmp_path / "good.json").read_text()
    cases = {
        "header": ["set,t,x,y"] + lines[1:],
        "nan": lines[:1] + [lines[1].replace(lines[1].split(",")[3], "nan", 1)] + lines[2:],
        "mixed command": lines[:2]
        + [lines[2].replace(lines[2].split(",")[2], "0.5", 1)]
        + lines[3:],
    }
    # each case's own check, with a hand-written manifest (no csv_sha256 to compare)
    unhashed = json.dumps({k: v for k, v in json.loads(manifest).items() if k != "csv_sha256"})
    for name, content in cases.items():
        p = tmp_path / f"{name.replace(' ', '_')}.csv"
        p.write_text("\n".join(content) + "\n")
        (tmp_path / f"{name.replace(' ', '_')}.json").write_text(unhashed)
        with pytest.raises(ConfigError) as err:
            Dataset.from_csv(p)
        assert "csv_sha256" not in str(err.value)
    # a CSV edited after the manifest that records its SHA-256 is refused, naming the fix
    edited = tmp_path / "edited.csv"
    edited.write_text("\n".join(cases["mixed command"][:1] + lines[1:-1]) + "\n")
    (tmp_path / "edited.json").write_text(manifest)
    with pytest.raises(ConfigError, match="csv_sha256 differs.*Dataset.to_csv"):
        Dataset.from_csv(edited)
    # the manifest is required, and must be a dataset manifest with whole metadata
    (tmp_path / "lonely.csv").write_text(good.read_text())
    with pytest.raises(ConfigError, match="no dataset manifest lonely.json beside it"):
        Dataset.from_csv(tmp_path / "lonely.csv")
    (tmp_path / "meta.csv").write_text(good.read_text())
    doc = json.loads(manifest)
    (tmp_path / "meta.json").write_text(json.dumps({**doc, "meta": {}}))
    with pytest.raises(ConfigError, match="metadata lacks"):
        Dataset.from_csv(tmp_path / "meta.csv")
    (tmp_path / "meta.json").write_text(json.dumps({**doc, "format": "helixopt run log"}))
    with pytest.raises(ConfigError, match="not a 'helixopt acquisition dataset' file"):
        Dataset.from_csv(tmp_path / "meta.csv")
    # version 1 (metadata in '#' header lines) is still read, and its header still checked
    legacy = tmp_path / "legacy.csv"
    v1_meta = "# meta: " + json.dumps(ts.meta, sort_keys=True)
    legacy.write_text("\n".join(["# helixopt acquisition dataset v1", v1_meta, *lines]) + "\n")
    np.testing.assert_array_equal(Dataset.from_csv(legacy).command_angle, ts.command_angle)
    legacy.write_text("\n".join(["# helixopt acquisition dataset v1", "# meta: {not", *lines]))
    with pytest.raises(ConfigError, match="not valid JSON"):
        Dataset.from_csv(legacy)
    # NPZ: missing arrays, unexpected arrays, and a pickled object array are all rejected
    arrays = dict(np.load(ts.to_npz(tmp_path / "ok.npz")))
    bad = dict(arrays)
    del bad["x_m"]
    np.savez(tmp_path / "missing.npz", **bad)
    np.savez(tmp_path / "extra.npz", **arrays, extra=np.zeros(3))
    obj = dict(arrays)
    obj["x_m"] = np.array([{"a": 1}] * arrays["x_m"].size, dtype=object)
    np.savez(tmp_path / "pickled.npz", **obj)
    for name in ("missing", "extra", "pickled"):
        with pytest.raises(ConfigError):
            Dataset.from_npz(tmp_path / f"{name}.npz")
    with pytest.raises(ConfigError):
        Dataset.from_npz(tmp_path / "nope.npz")


def test_acquisition_is_reproducible_and_uses_the_lab_side_only() -> None:
    a = acquire("HS", n_sets=8, points=400, seed=3)
    b = acquire("HS", n_sets=8, points=400, seed=3)
    c = acquire("HS", n_sets=8, points=400, seed=4)
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.allclose(a.x, c.x)
    # driving by hand through the same path gives the same first set
    p = Plant("HS", "bench", seed=3, start=(0.0, 0.0, np.pi))
    tr = drive(p, np.pi, frequency=5.0, duration=0.5 + 0.5, sample_every=10)
    t0, x0, y0 = a.trajectory(0)
    np.testing.assert_allclose(tr.t[-50:], t0, atol=1e-9)
    # equal up to the 0.3 µm tracking noise that acquire adds
    assert np.max(np.abs(tr.x[-50:] - x0)) < 1.5e-6
    assert np.max(np.abs(tr.y[-50:] - y0)) < 1.5e-6
    assert np.std(tr.x[-50:] - x0) > 0.1e-6


def test_bad_arguments_raise_typed_errors() -> None:
    with pytest.raises(ConfigError, match="frequency"):
        acquire("TS", n_sets=4, points=40, frequency=0.0)
    with pytest.raises(ConfigError, match="frequency"):
        acquire("TS", n_sets=4, points=40, frequency=-5.0)
    with pytest.raises(ConfigError, match="multiple"):
        acquire("TS", n_sets=4, points=40, dt=0.0105)
    with pytest.raises(ConfigError, match="points"):
        acquire("TS", n_sets=62, points=100)
    with pytest.raises(ConfigError, match="unknown robot preset"):
        acquire("XS", n_sets=4, points=40)
    p = Plant("TS", "ideal")
    with pytest.raises(ConfigError, match="command_angle"):
        drive(p, float("nan"), frequency=5.0, duration=0.1)
    with pytest.raises(ConfigError, match="frequency"):
        drive(p, 0.0, frequency=0.0, duration=0.1)
    with pytest.raises(TypeError):
        acquire("TS", colour="red")  # type: ignore[call-arg]
