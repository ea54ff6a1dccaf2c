"""The 3-D lab workflow through files: the lab3d card, the protocols, the rig's two modes, the
design from files, ``evaluate``; and the seven steps on the simulated 3-D bench (the issue's
target on the level line, from the run log)."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from helixopt.core.exceptions import ConfigError
from helixopt.lab.bench3d import bench_workflow3d, lab_card3d_text
from helixopt.lab.card3d import LabCard3D
from helixopt.lab.design3d import design_from_card3d
from helixopt.lab.evaluate3d import evaluate_log3d
from helixopt.lab.protocols3d import (
    acquisition_sets3d,
    protocol_acquisition3d,
    protocol_vrft3d,
    vrft_rows3d,
)
from helixopt.runtime.bundle3d import TableMap3D, load_bundle3d
from helixopt.runtime.log import write_log
from helixopt.runtime.log3d import read_run_log3d
from helixopt.runtime.modes3d import (
    HOME_TOLERANCE,
    AcquisitionSchedule3D,
    DirectionSchedule3D,
    read_acquisition3d,
)
from helixopt.runtime.runtime3d import Runtime3D
from helixopt.sim.plant3d import Plant3D
from helixopt.studies.three_d import collect_vrft3d, vrft_signals3d
from helixopt.studio.cli import main

SMALL = """
[acquisition]
axes = 4
frequencies = ["10 Hz", "15 Hz"]
hold = "0.3 s"
settle = "0.1 s"
home_time = "0.2 s"
home = ["10 um", "0 um", "-5 um"]
"""


def _card(tmp_path: Path, text: str, name: str = "lab3d.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _small(tmp_path: Path) -> Path:
    base = lab_card3d_text().split("[acquisition]")[0]
    rest = "[design]" + lab_card3d_text().split("[design]")[1]
    return _card(tmp_path, base + SMALL + "\n" + rest)


# -- the card ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        ('density = "1253 kg/m^3"', 'density = "0 kg/m^3"', r"\[robot\]: density: must be"),
        ('density = "997.05 kg/m^3"', 'density = "-1 kg/m^3"', r"\[fluid\]: density: must be"),
        ('viscosity = "0.89 mPa s"', 'viscosity = "0 mPa s"', r"\[fluid\]: viscosity: must be"),
        ('viscosity = "0.89 mPa s"', 'viscosity = "0.89 mT"', r"\[fluid\]: viscosity"),
        ('hold = "0.6 s"', 'holdd = "0.6 s"', r"\[acquisition\]: unknown key\(s\) holdd"),
        ('settle = "0.2 s"', 'settle = "0.7 s"', r"\[acquisition\]: settle: must be"),
        ("guidance_gain = 2.0", 'guidance_gain = 2.0\nspead = "1 um/s"', r"\[runtime\].*spead"),
        ('field = "10 mT"\n\n[data]', 'field = "-1 mT"\n\n[data]', r"\[runtime\]: .*field_magn"),
    ],
)
def test_card_errors_name_the_file_the_table_and_the_key(tmp_path, old, new, match) -> None:
    text = lab_card3d_text()
    assert old in text
    path = _card(tmp_path, text.replace(old, new, 1), "bad.toml")
    with pytest.raises(ConfigError, match=match) as info:
        LabCard3D.load(path)
    assert "bad.toml" in str(info.value)


def test_card_reads_units_and_a_2d_card_is_sent_to_the_2d_workflow(tmp_path) -> None:
    lab = LabCard3D.load(_small(tmp_path))
    assert lab.robot_density == pytest.approx(1253.0)
    assert lab.fluid.viscosity == pytest.approx(0.89e-3)
    assert lab.acquisition.home == pytest.approx((10e-6, 0.0, -5e-6))
    assert lab.study.frequencies == pytest.approx((10.0, 15.0))
    assert lab.study.loop.speed == pytest.approx(lab.runtime.speed)
    assert lab.cameras is not None and lab.cameras.view("side").um_per_px == 1.0
    # the VRFT settings of a bundle's card need none of the files the card names
    text = lab_card3d_text().replace('file = "octomag"', 'file = "my_cal.yaml"')
    study = LabCard3D.study_from_text(text.replace("seed = 0", "seed = 4"))
    assert study.seed == 4 and study.vrft_duration == lab.study.vrft_duration
    two_d = _card(tmp_path, '[card]\nkind = "lab"\n[robot]\npreset = "TS"\n', "lab2d.toml")
    with pytest.raises(ConfigError, match=r"lab2d\.toml: a 3-D lab card has kind = 'lab3d'"):
        LabCard3D.load(two_d)


# -- protocols and the rig's acquisition mode ----------------------------------------------------
def test_acquisition_schedule_round_trips_and_an_edit_is_refused(tmp_path) -> None:
    card = _small(tmp_path)
    out = protocol_acquisition3d(card, tmp_path / "acq")
    sched, doc = read_acquisition3d(out)
    want = acquisition_sets3d(LabCard3D.load(card))
    for key, value in want.columns.items():
        np.testing.assert_array_equal(sched.columns[key], value, err_msg=key)
    assert doc["dimension"] == 3 and doc["sets"] == 8 and doc["kind"] == "acquisition3d"
    assert sched.duration == pytest.approx(8 * 0.5)
    text = (out / "schedule.csv").read_text()
    (out / "schedule.csv").write_text(text.replace("15.0", "16.0", 1))
    with pytest.raises(ConfigError, match=r"manifest\.json: schedule_sha256 .* edited"):
        read_acquisition3d(out)


def test_cli_dispatches_a_3d_card_to_the_3d_protocol(tmp_path, capsys) -> None:
    card = _small(tmp_path)
    assert main(["protocol", "acquisition", str(card), "--out", str(tmp_path / "acq")]) == 0
    assert "schedule.csv" in capsys.readouterr().out
    sched, doc = read_acquisition3d(tmp_path / "acq")
    assert sched.n_sets == doc["sets"] == 8 and doc["format"].startswith("helixopt 3-D")
    assert main(["inspect", str(card)]) == 0
    assert "4 axes x 10, 15 Hz" in capsys.readouterr().out


def test_rig_homes_then_holds_each_set_and_flags_the_homing(tmp_path) -> None:
    out = protocol_acquisition3d(_small(tmp_path), tmp_path / "acq")
    rt = Runtime3D.for_acquisition(out)
    sched = rt.schedule
    assert isinstance(sched, AcquisitionSchedule3D)
    c = sched.columns
    base = np.array([60e-6, 0.0, -5e-6])  # 50 µm from the home along +x
    k = 0
    p = base
    while not rt.finished:
        t = k / rt.config.control_rate
        if k % 2 == 0:  # a frame every other tick, the robot creeping along y (no repeats)
            p = base + np.array([0.0, 1e-8 * k, 0.0])
        o = rt.step(t, p if k % 2 == 0 else None)
        assert o.status in ("ok", "no_frame")
        phase = sched.phase(t)
        if phase is not None:
            s, homing = phase
            d = c["home"][s] - p
            np.testing.assert_allclose(
                o.axis, d / np.linalg.norm(d) if homing else c["axis"][s], atol=1e-12
            )
            f = c["home_frequency_Hz"][s] if homing else c["frequency_Hz"][s]
            assert o.frequency == f and o.currents.shape == (10, 8)
        k += 1
    assert np.all(o.currents == 0.0) and "ended" in o.reason
    rt.write_log(tmp_path / "acq_log.csv")
    log = read_run_log3d(tmp_path / "acq_log.csv", n_coils=8)
    homing, sets = log.columns["homing"], log.columns["set"]
    assert homing[:20].all() and not homing[20:50].any() and sets[25] == 0 and sets[55] == 1
    assert int(homing.sum()) == 8 * 20 and log.meta["mode"] == "acquisition"
    assert HOME_TOLERANCE == pytest.approx(15e-6)


def test_acquisition_keeps_the_fault_policy(tmp_path) -> None:
    """A frozen tracker and a NaN during the acquisition: stale (zero currents), rejected."""
    rt = Runtime3D.for_acquisition(protocol_acquisition3d(_small(tmp_path), tmp_path / "acq"))
    p = np.array([10e-6, 0.0, -5e-6])
    outs = []
    for k in range(70):  # moving, then frozen (20-34), then NaN (35-44), then moving again
        q = p + np.array([0.0, 1e-8 * k, 0.0]) if k < 20 or k >= 45 else p
        outs.append(rt.step(k * 0.01, q if k < 35 or k >= 45 else (math.nan, 0.0, 0.0)))
    status = [o.status for o in outs]
    assert status[:20] == ["ok"] * 20 and set(status[21:27]) == {"rejected"}
    assert status[27:45] == ["stale"] * 18 and status[-1] == "ok"
    for o in outs[27:45]:
        assert np.all(o.currents == 0.0) and math.isnan(o.frequency)
    assert all(np.all(np.isfinite(o.currents)) for o in outs)


def test_direction_schedule_is_held_and_bad_rows_are_refused() -> None:
    sch = DirectionSchedule3D([[0.0, 0.0, 0.0], [1.0, math.pi / 2, 0.5], [2.0, 0.0, 0.0]])
    np.testing.assert_allclose(sch(0.99), [1.0, 0.0, 0.0])
    np.testing.assert_allclose(sch(1.0), [0.0, math.cos(0.5), math.sin(0.5)], atol=1e-15)
    assert sch.duration == 2.0
    with pytest.raises(ConfigError, match="must start at 0 and increase"):
        DirectionSchedule3D([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    with pytest.raises(ConfigError, match="elevation_rad"):
        DirectionSchedule3D([[0.0, 0.0, 2.0], [1.0, 1.0, 0.0]])


# -- 2-D files given to the 3-D workflow and the reverse -----------------------------------------
def _log_2d(tmp_path: Path) -> Path:
    n = 5
    cols = {k: np.zeros(n) for k in ("t_s", "x_m", "y_m", "heading_rad", "desired_heading_rad",
                                     "command_angle_rad", "u_nl_rad", "u_lin_rad",
                                     "distance_m")}  # fmt: skip
    cols["t_s"] = np.arange(n) * 0.01
    cols["frame"] = np.ones(n, dtype=np.int64)
    for k in range(8):
        cols[f"i{k}_A"] = np.zeros(n)
    cols["current_peak_A"] = np.zeros(n)
    return write_log(tmp_path / "log2d.csv", cols, {"control_rate_Hz": 100.0, "n_coils": 8})


def test_2d_logs_and_paths_are_refused_by_3d_evaluate(tmp_path) -> None:
    log = _log_2d(tmp_path)
    path2d = tmp_path / "line.csv"
    path2d.write_text("x_um,y_um\n0,0\n100,0\n")
    with pytest.raises(ConfigError, match=r"log2d\.json: dimension: a 2-D run log"):
        evaluate_log3d(log, path=path2d)
    with pytest.raises(ConfigError, match=r"line\.csv: a 3-D path needs .* column z_\*"):
        from helixopt.runtime.log3d import read_path3d

        read_path3d(path2d)


# -- the seven steps on the simulated 3-D bench --------------------------------------------------
@pytest.fixture(scope="module")
def workflow(tmp_path_factory):
    out = tmp_path_factory.mktemp("lab3d")
    return out, bench_workflow3d(out, coils="octomag", preset="fast", seed=0)


@pytest.mark.slow  # the integration test: the seven steps, about 30 s on 2 cores
def test_workflow_through_files_meets_the_target_on_the_level_line(workflow, capsys) -> None:
    """Issue 26: through files, mean 3-D distance < 3 µm and the end reached within 5 µm."""
    out, res = workflow
    level = res["paths"]["level"]
    for m in (level["from_log"], level["true"]):
        assert m["finished"] == 1.0
        assert m["mean_um"] < 3.0
        assert m["end_gap_um"] < 5.0
    assert level["from_log"]["mean_um"] == pytest.approx(level["true"]["mean_um"], abs=0.5)
    assert res["stage1"]["valid_sets"] == res["stage1"]["sets"] == 120
    s2 = json.loads((out / "d2/design.json").read_text())
    assert s2["stage"] == "d2oic" and set(s2["loops"]) == {"azimuth", "elevation"}
    # stage 2 ran the table the VRFT experiment ran with (reused, bit for bit)
    d1, d2 = load_bundle3d(out / "d1/bundle"), load_bundle3d(out / "d2/bundle")
    np.testing.assert_array_equal(d1.arrays["ff_values"], d2.arrays["ff_values"])
    # learned from the files, the feedforward tilts the axis upward for level motion (gravity)
    assert d1.table().lookup(np.array([1.0, 0.0, 0.0]))[1] > math.radians(10.0)
    # the rig's direction mode on the bench gives the simulator's VRFT signals (1e-9 rad)
    lab = LabCard3D.load(out / "lab3d.toml")
    plant = Plant3D(coils=lab.coils, seed=0, fluid=lab.fluid, robot_density=lab.robot_density)
    mem = collect_vrft3d(plant, TableMap3D(d1.table()), lab.study)
    logs = [read_run_log3d(out / f"runs/{n}.csv") for n in ("vrft_log", "vrft_iv_log")]
    n = int(round(lab.study.vrft_duration * lab.runtime.control_rate))
    got = vrft_signals3d(logs[0].vector("desired")[:n], [g.vector("motion")[:n] for g in logs])
    for key, value in mem.items():
        np.testing.assert_allclose(got[key], value, rtol=0.0, atol=1e-9, err_msg=key)
    rows = DirectionSchedule3D.read(out / "runs/vrft_iv.csv").rows
    np.testing.assert_array_equal(rows, vrft_rows3d(lab.study))
    assert main(["evaluate", str(out / "runs/level_log.csv"), "--path",
                 str(out / "runs/level.csv")]) == 0  # fmt: skip
    assert main(["inspect", str(out / "d2/bundle")]) == 0
    text = capsys.readouterr().out
    assert '"mean_um"' in text and "certificate  elevation" in text and "(d2oic)" in text


@pytest.mark.slow  # shares the workflow's files
def test_design_refuses_edited_files_and_2d_designs(workflow, tmp_path) -> None:
    out, _ = workflow
    shutil.copytree(out / "acq", tmp_path / "acq")
    shutil.copytree(out / "d1", tmp_path / "d1")
    text = (out / "lab3d_stage2.toml").read_text()
    card = _card(tmp_path, text)
    traj = tmp_path / "acq/trajectory.csv"
    lines = traj.read_text().splitlines()
    lines[5] = lines[5].replace(",ok", ",gap")
    traj.write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError, match=r"trajectory\.json: trajectory\.sha256 .* edited"):
        design_from_card3d(card, tmp_path / "d2")
    shutil.copy(out / "acq/trajectory.csv", traj)
    with pytest.raises(ConfigError, match=r"\[data\] vrft_log = .*no such file"):
        design_from_card3d(card, tmp_path / "d2")
    assert not (tmp_path / "d2").exists()
    # a 2-D design given as stage 1 of a 3-D card, and a 2-D bundle given to protocol vrft
    d1_2d = tmp_path / "d1_2d"
    shutil.copytree(out / "d1", d1_2d)
    man = d1_2d / "bundle/manifest.json"
    doc = json.loads(man.read_text())
    del doc["dimension"]
    man.write_text(json.dumps(doc))
    card2 = _card(tmp_path, text.replace('feedforward = "d1"', 'feedforward = "d1_2d"'), "c2.toml")
    for src in ("vrft_log.csv", "vrft_iv_log.csv", "vrft_log.json", "vrft_iv_log.json"):
        (tmp_path / "runs").mkdir(exist_ok=True)
        shutil.copy(out / "runs" / src, tmp_path / "runs" / src)
    with pytest.raises(ConfigError, match=r"c2\.toml \[data\] feedforward = .*: a 2-D design"):
        design_from_card3d(card2, tmp_path / "d2")
    with pytest.raises(ConfigError, match=r"manifest\.json: a 2-D controller bundle"):
        protocol_vrft3d(d1_2d / "bundle", tmp_path / "v.csv")
    # a VRFT log that is not the one its manifest describes
    vlog = tmp_path / "runs/vrft_log.csv"
    rows = vlog.read_text().splitlines()
    rows[-1] = rows[-1].replace("ok", "no_frame", 1)
    vlog.write_text("\n".join(rows) + "\n")
    with pytest.raises(ConfigError, match=r"vrft_log\.json: log_sha256 is not the SHA-256"):
        design_from_card3d(card, tmp_path / "d2")
    from helixopt.lab.protocols import protocol_vrft

    with pytest.raises(ConfigError, match="3-D"):
        protocol_vrft(out / "d1/bundle", tmp_path / "v2.csv")
