"""The paper's workflow on the simulated bench (helixopt.studies), in its fast configuration.

The design runs once per session (module fixture, ~2 s); each test then checks one claim of
the issue against numbers measured from plant data only.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from helixopt.core.exceptions import ConfigError
from helixopt.core.jsonio import jsonable
from helixopt.studies.config import SCALED_DISTURBANCES, StudyConfig, scale_disturbances
from helixopt.studies.design_workflow import Design, design_study
from helixopt.studies.experiment_cards import ExperimentCard
from helixopt.studies.protocols import run_obstacle_avoidance, run_step_tests, run_tracking
from helixopt.studies.results import flatten_metrics
from helixopt.studies.study import run_study
from helixopt.studio.cards import load_card, open_card

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def fast_design() -> Design:
    return design_study(StudyConfig.fast(seed=0))


def test_config_validation_names_the_field() -> None:
    with pytest.raises(ConfigError, match="chosen_ratio"):
        StudyConfig(chosen_ratio=(2, 8))
    with pytest.raises(ConfigError, match="no field"):
        StudyConfig().replace(not_a_field=1)
    with pytest.raises(ConfigError, match="disturbance_level"):
        StudyConfig(disturbance_level=-1.0)


def test_scale_disturbances_scales_only_the_random_parts() -> None:
    base = scale_disturbances("bench", 1.0)
    half = scale_disturbances("bench", 0.5)
    for name in SCALED_DISTURBANCES:
        assert getattr(half, name) == pytest.approx(0.5 * getattr(base, name))
    assert half.wall_rolling == base.wall_rolling  # robot physics is not a disturbance level


def test_inverse_model_beats_open_loop_and_rbf_beats_sigmoid(fast_design: Design) -> None:
    """Fig. 8: the learned inverse map explains the open-loop miss; RBF fits better."""
    scores = fast_design.kernel_scores
    miss = np.degrees(np.abs(fast_design.dataset.miss[fast_design.dataset.valid_sets]))
    assert miss.max() > 20.0  # the bench makes open loop miss by tens of degrees
    assert scores["rbf"]["test_rmse_deg"] < 0.25 * float(np.sqrt(np.mean(miss**2)))
    assert scores["rbf"]["test_rmse_deg"] < scores["sigmoid"]["test_rmse_deg"]
    assert scores["selected"] == "rbf"


def test_vrft_design_is_certified_and_integrating(fast_design: Design) -> None:
    cert = fast_design.vrft.certificate
    assert cert.small_gain and cert.delta_hinf <= fast_design.config.stability + 0.02
    assert cert.instrument == "second experiment"
    theta = np.asarray(fast_design.vrft.theta)
    assert theta.sum() > 0  # positive integral gain: the feedback removes the residual bias
    # the controller returned is the ext-PID of eq. 23 at the loop's sampling time
    assert fast_design.vrft.controller.dt == pytest.approx(0.01)


def test_step_tests_order_the_controllers(fast_design: Design) -> None:
    """Fig. 9: open loop misses, the SVR removes most of it, D²-OIC removes the rest."""
    m = run_step_tests(fast_design)["metrics"]
    ol, svr, d2 = m["open loop"], m["SVR"], m["D2-OIC"]
    assert ol["steady_state_error_deg"] > 15.0
    assert svr["steady_state_error_deg"] < ol["steady_state_error_deg"]
    assert d2["steady_state_error_deg"] < 0.5 * svr["steady_state_error_deg"]
    assert d2["steady_state_error_deg"] < m["PID"]["steady_state_error_deg"]
    assert math.isfinite(d2["settling_time_s"])


def test_tracking_meets_the_four_percent_target(fast_design: Design) -> None:
    """Figs. 11-12: mean distance error below 4 % of the 75 µm body (3 µm) on both paths."""
    res = run_tracking(fast_design)
    for shape in ("line", "curve"):
        m = res["metrics"][shape]
        assert m["final_progress"] > 0.95, shape
        assert m["mean_abs_distance_um"] < 3.0, (shape, m["mean_abs_distance_um"])
        assert m["stepped_out_fraction"] == 0.0


def test_obstacle_avoidance_keeps_clear(fast_design: Design) -> None:
    m = run_obstacle_avoidance(fast_design)["metrics"]
    assert m["plan_status"] == "optimal"
    assert m["planned_clearance_um"] >= m["margin_um"] - 1e-6
    assert not m["collision"] and m["trajectory_clearance_um"] > 0.5 * m["margin_um"]


@pytest.mark.parametrize("estimator", ["ls", "kalman"])
def test_design_never_reads_hidden_plant_attributes(
    monkeypatch: pytest.MonkeyPatch, estimator: str
) -> None:
    """Controllers learn only from data: forbid every underscore attribute of the plant."""
    from helixopt.sim import plant as plant_module

    original = plant_module.Plant.__getattribute__
    allowed_internal = {"__class__", "__dict__"}
    plant_file = plant_module.__file__

    def guarded(self: object, name: str) -> object:
        caller = sys._getframe(1).f_code.co_filename
        if name.startswith("_") and name not in allowed_internal and caller != plant_file:
            raise AssertionError(f"{caller} read the hidden plant attribute {name}")
        return original(self, name)

    monkeypatch.setattr(plant_module.Plant, "__getattribute__", guarded)
    with pytest.raises(AssertionError, match="hidden plant attribute _seed"):
        plant_module.Plant("TS")._seed  # noqa: B018 - the guard itself works
    cfg = StudyConfig.fast(seed=1, n_sets=16, points=1600, vrft_duration=25.0)
    cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, heading_estimator=estimator))
    dsg = design_study(cfg)
    assert dsg.vrft.certificate.small_gain
    if estimator == "kalman":  # identified from the frames: the camera's 0.5 µm per axis
        sigma = dsg.summary()["heading_position_noise_m"]
        assert sigma == pytest.approx(cfg.loop.position_noise, rel=0.1)
        assert dsg.config.loop.heading_accel_psd > 0.0


def test_experiment_cards_load_and_reject_bad_input(tmp_path: Path) -> None:
    for card in sorted((REPO / "problems").glob("*.toml")):
        if load_card(card).kind == "experiment":
            handler = open_card(card)
            assert isinstance(handler, ExperimentCard) and handler.parts
            assert "parts" in handler.inspect()
    bad_unit = tmp_path / "bad_unit.toml"
    bad_unit.write_text(
        '[card]\nkind = "experiment"\n[experiment]\nparts = ["tracking"]\n'
        '[study]\nline_length = "300 mT"\n'
    )
    with pytest.raises(ConfigError, match="line_length"):
        open_card(bad_unit)
    typo = tmp_path / "typo.toml"
    typo.write_text('[card]\nkind = "experiment"\n[experiment]\n[study]\nrobbot = "TS"\n')
    with pytest.raises(ConfigError, match="robbot"):
        open_card(typo)
    bad_part = tmp_path / "bad_part.toml"
    bad_part.write_text('[card]\nkind = "experiment"\n[experiment]\nparts = ["flying"]\n')
    with pytest.raises(ConfigError, match="flying"):
        open_card(bad_part)


def test_cli_demo_fast_writes_metrics_report_and_trajectories(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from helixopt.studio.cli import main

    out = tmp_path / "demo"
    assert main(["-q", "demo", "--fast", "--out", str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    # a compact table of the headline figures and where the report is, not the JSON dump
    assert len(printed) < 20 and printed[-1] == f"report: {out / 'report.md'}"
    assert printed[0].split() == ["metric", "D²-OIC", "PID", "SVR", "target", "met"]
    jitter = next(line for line in printed if line.startswith("jitter_deg")).split()
    step = json.loads((out / "metrics.json").read_text())["targets"]
    expected = step["steps_D2OIC_better_than_PID_and_SVR"]["jitter_deg"]
    assert float(jitter[1]) == pytest.approx(expected["D2-OIC"], rel=1e-2)
    assert float(jitter[2]) == pytest.approx(expected["PID"], rel=1e-2)
    assert jitter[-1] == ("yes" if expected["met"] else "NO")
    metrics = json.loads((out / "metrics.json").read_text())
    parts = {"design", "steps", "tracking", "corners", "vision", "obstacles", "impurities"}
    assert parts | {"transfer"} <= set(metrics)
    corner_rows = [line for line in printed if line.startswith("TS_corners")]
    assert [r.split(" (um)")[0] for r in corner_rows] == [
        "TS_corners worst mean |E_d|",
        "TS_corners worst end error",
    ]
    assert metrics["vision"]["frames"] > 50 and metrics["vision"]["mean_abs_distance_um"] < 3.0
    assert set(metrics["transfer"]["ratios"]) == {"1:1", "4:6", "3:7", "1:9"}
    # the lab workflow crossed the file boundary: bundles written, loaded back, logs evaluated
    lab = metrics["lab_workflow"]
    assert lab["stage2"]["stage"] == "d2oic" and lab["line_from_log"]["mean_abs_distance_um"] < 3.0
    assert (out / "lab_workflow" / "d2" / "bundle" / "manifest.json").is_file()
    report = (out / "report.md").read_text()
    assert "Step tests" in report and "fig11_tracking.png" in report
    assert (out / "fig11_tracking.png").stat().st_size > 1000
    assert (out / "camera_frame.png").stat().st_size > 10_000
    from helixopt.sim.loop import TrajectoryRecord

    rec = TrajectoryRecord.from_npz(out / "trajectories" / "TS_line.npz")
    assert rec.n > 100 and np.isfinite(rec.distance_error).all()


def test_cli_sweep_aggregates_over_seeds(tmp_path: Path) -> None:
    from helixopt.studio.cli import main

    card = tmp_path / "sweep.toml"
    card.write_text(
        '[card]\nkind = "experiment"\n[experiment]\nparts = ["tracking"]\nfast = true\n'
        '[study]\nn_sets = 16\npoints = 1600\nvrft_duration = "25 s"\n'
        '[sweep]\nlevels = [1.0]\nmetrics = ["tracking.line.mean_abs_distance_um"]\n'
    )
    assert (
        main(["-q", "sweep", str(card), "--runs", "2", "--jobs", "2", "--out", str(tmp_path)]) == 0
    )
    result = json.loads((tmp_path / "sweep.json").read_text())
    agg = result["by_level"]["1"]["tracking.line.mean_abs_distance_um"]
    assert agg["n"] == 2 and agg["ci_low"] <= agg["mean"] <= agg["ci_high"]


def test_design_study_card_is_what_the_demo_runs() -> None:
    """``helixopt demo`` runs StudyConfig(); the card that documents it must say the same."""
    handler = open_card(REPO / "problems" / "ts_design_study.toml")
    assert handler.config == StudyConfig()
    assert set(handler.parts) == {
        "steps",
        "tracking",
        "corners",
        "vision",
        "obstacles",
        "impurities",
        "transfer",
    }


def test_corners_part_meets_issue_25_targets_and_is_reported(tmp_path: Path) -> None:
    """The ``corners`` part on a fast bench: every corner and smooth path under 3 µm, the end
    within 5 µm, for D²-OIC; all four controllers measured; the report has its section."""
    from helixopt.studio.report import study_report

    res = run_study(StudyConfig.fast(seed=1), parts=("corners",))
    metrics = res["metrics"]
    targets = metrics["targets"]
    for fam in ("corners", "smooth"):
        assert targets[f"TS_{fam}_mean_distance_below_4pct"]["met"], targets
        assert targets[f"TS_{fam}_end_within_5um"]["met"], targets
    c = metrics["corners"]
    assert set(c["metrics"]) == {"D2-OIC", "PID", "SVR", "open loop"}
    assert set(c["families"]["corners"]) == {
        "turns_45", "turns_90", "turns_135", "square", "star", "zigzag"
    }  # fmt: skip
    assert {"line", "curve"} <= set(c["families"]["smooth"])
    worst = c["summary"]["D2-OIC"]["corners"]["worst_mean_um"]
    assert worst == pytest.approx(
        max(c["metrics"]["D2-OIC"][p]["mean_abs_distance_um"] for p in c["families"]["corners"])
    )
    text = study_report(res, title="corners").write(tmp_path).read_text()
    assert "paths with corners" in text and "open loop mean abs E_d" in text
    assert (tmp_path / "corners_tracking.png").stat().st_size > 1000
    card = open_card(REPO / "problems" / "corners.toml")
    assert "corners" in card.parts and card.config.loop.corner_tolerance is None


def test_sweep_flattening_keeps_non_finite_metrics() -> None:
    steps = {"steps": {"SVR": {"settling_time_s": math.inf, "x": math.nan}}}
    flat = flatten_metrics(jsonable(steps))
    assert flat["steps.SVR.settling_time_s"] == math.inf
    assert math.isnan(flat["steps.SVR.x"])


def test_cli_demo_json_prints_the_metrics(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """``--json`` prints every metric as JSON (the demo itself is replaced by a stand-in)."""
    import helixopt.studio.demo as demo_module
    from helixopt.studio.cli import main

    metrics = {"design": {"robot": "TS"}, "steps": {"PID": {"jitter_deg": 2.0}}, "targets": {}}
    monkeypatch.setattr(demo_module, "demo", lambda out, fast, progress, three_d: metrics)
    assert main(["-q", "demo", "--json", "--out", str(tmp_path)]) == 0
    assert json.loads(capsys.readouterr().out) == metrics


def test_cli_demo_3d_prints_the_3d_section(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """``--3d`` asks the demo for its 3-D section and prints its table and the learned tilt
    (the demo itself is replaced by a stand-in; the 3-D runs are tested in tests/three_d)."""
    import helixopt.studio.demo as demo_module
    from helixopt.studio.cli import main

    asked = {}
    tilt = {"learned": 31.9, "oracle": 23.4, "cv_error_deg": {"azimuth": 2.5, "elevation": 1.9}}
    metrics = {"targets": {}, "three_d": {"table": "THE 3-D TABLE", "level_tilt_deg": tilt}}

    def stand_in(out, fast, progress, three_d):
        asked["three_d"] = three_d
        return metrics

    monkeypatch.setattr(demo_module, "demo", stand_in)
    assert main(["-q", "demo", "--3d", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert asked == {"three_d": True} and "THE 3-D TABLE" in out
    assert "tilts the axis 31.9 deg up (elevation CV error 1.9 deg)" in out


def test_package_sweep_stays_the_function_after_a_sweep(tmp_path: Path) -> None:
    """``helixopt.sweep`` is the sweep function, also once a sweep has imported its modules."""
    import helixopt

    card = tmp_path / "sweep.toml"
    card.write_text(
        '[card]\nkind = "experiment"\n[experiment]\nparts = ["design"]\nfast = true\n'
        '[study]\nn_sets = 12\npoints = 1200\nvrft_duration = "20 s"\n'
        '[sweep]\nmetrics = ["nothing"]\n'
    )
    assert callable(helixopt.sweep)
    out = helixopt.sweep(card, runs=1, n_jobs=1, progress=False)
    assert out["runs"] == 1
    import helixopt.studies.sweep  # noqa: F401 - importing the module must not rebind it

    assert callable(helixopt.sweep) and helixopt.sweep.__module__ == "helixopt.studies.sweep"


@pytest.mark.slow
def test_demo_parts_side_by_side_equal_one_after_the_other(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The demo runs the study and the lab workflow in two processes; its metrics are those of
    the two parts run one after the other in one process (bit for bit, wall times aside)."""
    import helixopt.studio.demo as demo_module
    from helixopt.studio.compare import compare_metrics

    monkeypatch.setattr(demo_module, "available_cpus", lambda: 2)
    demo_module.demo(tmp_path / "side_by_side", fast=True, progress=False)
    monkeypatch.setattr(demo_module, "available_cpus", lambda: 1)
    demo_module.demo(tmp_path / "one_after_the_other", fast=True, progress=False)
    assert compare_metrics(tmp_path / "side_by_side", tmp_path / "one_after_the_other") == []
    lab = json.loads((tmp_path / "side_by_side" / "metrics.json").read_text())["lab_workflow"]
    assert lab["stage2"]["stage"] == "d2oic"  # the second process's part is in the metrics
