"""The 3-D card (``kind = "three_d"``): validation, inspect = run settings, a small run, and the
Monte Carlo statistics over benches (helixopt.studies.sweep.monte_carlo3d)."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from helixopt.core.cards import load_card
from helixopt.core.exceptions import ConfigError
from helixopt.core.jsonio import jsonable
from helixopt.studies.experiment_cards import ThreeDCard
from helixopt.studies.sweep import monte_carlo3d, rows_from_runs, sweep
from helixopt.studies.three_d import paths
from helixopt.studio.cards import open_card
from helixopt.studio.cli import main

ROOT = Path(__file__).resolve().parents[2]
CARD = ROOT / "problems" / "three_d.toml"
MC_CARD = ROOT / "problems" / "three_d_monte_carlo.toml"


def _card(tmp_path: Path, table: str, key: str, value: Any, **more: dict[str, Any]) -> Path:
    """problems/three_d.toml with ``[table] key = value`` (and ``more``'s tables) set."""
    data = tomllib.loads(CARD.read_text(encoding="utf-8"))
    data.setdefault(table, {})[key] = value
    for name, tab in more.items():
        data.setdefault(name, {}).update(tab)
    lines = []
    for name, tab in data.items():
        lines.append(f"[{name}]")
        lines += [f"{k} = {json.dumps(v, ensure_ascii=False)}" for k, v in tab.items()]
    path = tmp_path / "card.toml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


@pytest.mark.parametrize(
    ("table", "key", "value", "match"),
    [
        ("experiment", "fastt", True, r"\[experiment\]: unknown key\(s\) fastt"),
        ("study", "n_axis", 40, r"\[study\]: unknown key\(s\) n_axis"),
        ("study", "seed", 3, r"\[study\]: unknown key\(s\) seed"),  # the benches set the seeds
        ("loop", "speeed", "120 um/s", r"\[loop\]: unknown key\(s\) speeed"),
        ("monte_carlo", "runs", 6, r"\[monte_carlo\]: unknown key\(s\) runs"),
        ("studdy", "n_axes", 40, r"unknown key\(s\) studdy"),
        ("study", "hold", "0.6 m", r"hold.*time"),
        ("study", "hold", 0.6, r"hold"),  # a bare number where a unit is needed
        ("study", "frequencies", ["9 Hz", "13 mT"], r"frequencies"),
        ("loop", "speed", "120 um", r"speed.*speed"),
        ("loop", "field_magnitude", "10 mA", r"field_magnitude"),
        ("monte_carlo", "success_end_gap", "5 s", r"success_end_gap"),
        ("monte_carlo", "benches", 0, r"benches: must be >= 1"),
        ("monte_carlo", "benches", 2.5, r"benches: expected an integer"),
        ("monte_carlo", "jobs", 0, r"jobs"),
        ("study", "n_axes", 3, r"n_axes: must be >= 8"),
        ("study", "cv_folds", 1, r"cv_folds: must be >= 2"),
        ("study", "vrft_hold", ["1 s"], r"vrft_hold"),
        ("study", "vrft_hold", ["1 s", "0.5 s"], r"vrft_hold"),
        ("study", "settle", "0.7 s", r"settle: must be shorter than hold"),
        ("study", "stability", 1.5, r"stability"),
        ("study", "svr_C", [], r"svr_C"),
        ("loop", "field_rate", "150 Hz", r"\[loop\].*field_rate.*multiple of control_rate"),
        ("loop", "camera_fps", "200 Hz", r"\[loop\].*camera_fps"),
        ("experiment", "paths", ["level", "spiral"], r"paths: unknown \['spiral'\]"),
        ("experiment", "paths", [], r"paths"),
        ("experiment", "systems", ["navion"], r"systems: unknown \['navion'\]"),
        ("experiment", "controllers", ["PID", "PID"], r"controllers: a name given twice"),
        ("bench", "disturbances", "harsh", r"disturbances"),
    ],
)
def test_bad_card_is_a_typed_error_naming_the_key(
    tmp_path: Path, table: str, key: str, value: Any, match: str
) -> None:
    path = _card(tmp_path, table, key, value)
    with pytest.raises(ConfigError, match=match) as info:
        open_card(path)
    assert str(path) in str(info.value)  # the file too


def test_sweep_refuses_a_bad_bench_count() -> None:
    with pytest.raises(ConfigError, match="runs must be a positive integer"):
        sweep(CARD, runs=0)


def test_card_settings_reach_the_study_and_inspect_shows_them(tmp_path: Path) -> None:
    path = _card(tmp_path, "study", "hold", "800 ms",
                 loop={"speed": "100 um/s", "zero_gradient": False})  # fmt: skip
    handler = open_card(path)
    assert isinstance(handler, ThreeDCard)
    assert handler.study.hold == pytest.approx(0.8)
    assert handler.study.n_axes == 40  # fast = true: Study3D.fast()
    assert handler.study.loop.speed == pytest.approx(100e-6)
    assert handler.study.loop.zero_gradient is False
    text = handler.inspect()
    assert "hold                     800 ms  (card)" in text
    assert "n_axes                   40  (default)" in text
    assert "speed                    100 um/s  (card)" in text
    assert "zero_gradient            False  (card)" in text
    for table, values in handler.settings().items():
        assert f"[{table}]" in text
        for key in values:
            assert f"    {key} " in text, (table, key)


def test_off_switches_and_the_robust_flag_reach_the_study(tmp_path: Path) -> None:
    study = {"vrft_max_gain": "off", "vrft_zero_radius": "off", "robust": False}
    handler = open_card(_card(tmp_path, "study", "stability", 0.7, study=study))
    st = handler.study
    assert st.vrft_max_gain is None and st.vrft_zero_radius is None
    assert st.stability.delta_n == pytest.approx(0.7) and st.stability.robust is False
    assert open_card(_card(tmp_path, "study", "stability", "off")).study.stability is None
    with pytest.raises(ConfigError, match="robust: needs stability"):
        open_card(_card(tmp_path, "study", "stability", "off", study={"robust": True}))


def test_both_problem_cards_load_and_cover_every_path() -> None:
    small, mc = open_card(CARD), open_card(MC_CARD)
    assert small.benches == 1 and small.systems == ("eight coils",)
    assert mc.paths == tuple(paths()) and mc.systems == ("octomag", "eight coils")
    assert mc.controllers == ("open loop", "oracle", "PID", "D2-OIC-3D")


def _row(system: str, seed: int, path: str, ctrl: str, mean: float, end: float) -> dict:
    return {"system": system, "seed": seed, "path": path, "controller": ctrl, "mean_um": mean,
            "end_gap_um": end, "altitude_mean_um": mean / 2, "max_um": 3 * mean,
            "mean_bl": mean / 75.0}  # fmt: skip


def test_monte_carlo_statistics_over_benches() -> None:
    rng = np.random.default_rng(4)
    rows, d2, pid, oracle = [], {}, {}, {}
    for seed in range(5):
        d2[seed], pid[seed], oracle[seed] = rng.uniform(0.2, 3.0, 3)
        end = rng.uniform(0.0, 9.0)
        rows += [
            _row("eight coils", seed, "level", "D2-OIC-3D", d2[seed], end),
            _row("eight coils", seed, "level", "PID", pid[seed], 1.0),
            _row("eight coils", seed, "level", "oracle", oracle[seed], 1.0),
        ]
    mc = monte_carlo3d(rows, 5e-6)
    m = mc["by_path"]["level"]["D2-OIC-3D"]
    x = np.array(list(d2.values()))
    assert m["mean_um"]["mean"] == pytest.approx(x.mean(), rel=1e-12)
    assert m["mean_um"]["std"] == pytest.approx(x.std(ddof=1), rel=1e-12)
    assert m["mean_um"]["worst"] == pytest.approx(x.max(), rel=1e-12)
    assert m["mean_um"]["ci_low"] < x.mean() < m["mean_um"]["ci_high"]
    ends = np.array([r["end_gap_um"] for r in rows if r["controller"] == "D2-OIC-3D"])
    assert m["success_rate"] == pytest.approx(np.mean(ends <= 5.0)) and m["n"] == 5
    w = mc["wins"]["level"]
    assert w["benches"] == 5
    assert w["beats_pid"] == sum(d2[s] < pid[s] for s in d2)
    assert w["beats_oracle"] == sum(d2[s] < oracle[s] for s in d2)
    assert w["beats_both"] == sum(d2[s] < min(pid[s], oracle[s]) for s in d2)
    # without PID in the runs there is no count against it, not a zero
    no_pid = monte_carlo3d([r for r in rows if r["controller"] != "PID"], 5e-6)["wins"]["level"]
    assert "beats_pid" not in no_pid and "beats_both" not in no_pid and "beats_oracle" in no_pid


@pytest.fixture(scope="module")
def small_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, dict]:
    """``helixopt run`` on problems/three_d.toml with the smallest design (24 axes × 2
    frequencies, a 20 s VRFT experiment): one bench, the level line and the helix (~6 s)."""
    tmp = tmp_path_factory.mktemp("three_d")
    study = {"frequencies": ["10 Hz", "16 Hz"], "vrft_duration": "20 s"}
    card = _card(tmp, "study", "n_axes", 24, study=study)
    out = tmp / "out"
    assert main(["-q", "run", str(card), "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    return card, out, metrics


def test_run_writes_what_inspect_showed(small_run: tuple[Path, Path, dict]) -> None:
    card, out, metrics = small_run
    for name in ("metrics.json", "table.txt", "report.md", "mean_error.png", "end_gap.png"):
        assert (out / name).stat().st_size > 0, name
    handler = open_card(card)
    # the one source of inspect and of the run
    assert metrics["settings"] == json.loads(json.dumps(jsonable(handler.settings())))
    assert "n_axes                   24  (card)" in handler.inspect()
    rows = metrics["rows"]
    seen = {(r["system"], r["seed"], r["path"], r["controller"]) for r in rows}
    want = {("eight coils", 0, p, c) for p in ("level", "helix")
            for c in ("open loop", "oracle", "PID", "D2-OIC-3D")}  # fmt: skip
    assert seen == want and len(rows) == len(want)
    # the card's acquisition ran: at most 24 axes × 2 frequencies sets, at least half valid
    design = metrics["designs"]["eight coils|0"]
    assert 24 <= design["n_sets"] <= 48
    assert 0 < design["cv_elevation_deg"] < 5.0
    # the kept runs give back the same rows
    runs = [json.loads(line) for line in (out / "sweep_runs.jsonl").read_text().splitlines()]
    back, _ = rows_from_runs(runs)
    assert sorted(map(json.dumps, jsonable(back))) == sorted(map(json.dumps, rows))


def test_small_run_d2oic_holds_the_level_line_open_loop_sinks(
    small_run: tuple[Path, Path, dict],
) -> None:
    _, _, metrics = small_run
    level = metrics["monte_carlo"]["by_path"]["level"]
    d2, ol = level["D2-OIC-3D"], level["open loop"]
    assert d2["mean_um"]["mean"] < 3.0 < ol["mean_um"]["mean"]
    assert d2["mean_um"]["mean"] < level["PID"]["mean_um"]["mean"]
    assert d2["success_rate"] == 1.0
    row = next(r for r in metrics["rows"] if (r["path"], r["controller"]) == ("level", "open loop"))
    assert row["altitude_max_um"] > 20.0  # it sinks off the level line
    assert metrics["monte_carlo"]["wins"]["level"]["benches"] == 1


def test_sweep_resumes_the_kept_bench_without_running_it(
    small_run: tuple[Path, Path, dict],
) -> None:
    card, out, metrics = small_run
    again = sweep(load_card(card), runs=1, out_dir=out, resume=True, progress=False)
    assert again["backend"] == "none (all runs done)"
    assert json.loads(json.dumps(again["monte_carlo"])) == metrics["monte_carlo"]
