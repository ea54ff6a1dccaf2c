"""The paper's workflow on the simulated bench (studies.experiments), in its fast configuration.

The design runs once per session (module fixture, ~2 s); each test then checks one claim of
the issue against numbers measured from plant data only.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from helixopt.core.cards import load_card, open_card
from helixopt.core.exceptions import ConfigError
from helixopt.studies.experiments import (
    SCALED_DISTURBANCES,
    Design,
    ExperimentCard,
    StudyConfig,
    design,
    run_obstacle_avoidance,
    run_step_tests,
    run_tracking,
    scale_disturbances,
)

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def fast_design() -> Design:
    return design(StudyConfig.fast(seed=0))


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


def test_design_never_reads_hidden_plant_attributes(monkeypatch: pytest.MonkeyPatch) -> None:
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
    dsg = design(StudyConfig.fast(seed=1, n_sets=16, points=1600, vrft_duration=25.0))
    assert dsg.vrft.certificate.small_gain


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


def test_cli_demo_fast_writes_metrics_report_and_trajectories(tmp_path: Path) -> None:
    from helixopt.studio.cli import main

    out = tmp_path / "demo"
    assert main(["-q", "demo", "--fast", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert {"design", "steps", "tracking", "vision", "obstacles", "impurities", "transfer"} <= set(
        metrics
    )
    assert metrics["vision"]["frames"] > 50 and metrics["vision"]["mean_abs_distance_um"] < 3.0
    assert set(metrics["transfer"]["ratios"]) == {"1:1", "4:6", "3:7", "1:9"}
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
        "vision",
        "obstacles",
        "impurities",
        "transfer",
    }


def test_sweep_flattening_keeps_non_finite_metrics() -> None:
    from helixopt.studies.experiments import _flatten, _jsonable

    flat = _flatten(_jsonable({"steps": {"SVR": {"settling_time_s": math.inf, "x": math.nan}}}))
    assert flat["steps.SVR.settling_time_s"] == math.inf
    assert math.isnan(flat["steps.SVR.x"])
