"""Tests of ``helixopt track VIDEO --um-per-px X [--fps F] --out FILE``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from helixopt.sim.microscope import MicroscopeRenderer, synthetic_video
from helixopt.studio.cli import main
from helixopt.vision.video import TRACK_COLUMNS, read_track, write_video

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    cam = MicroscopeRenderer(seed=4, noise=4.0)
    v = synthetic_video(45, renderer=cam, heading=-0.8, start=(20e-6, 30e-6), n_impurities=6)
    path = write_video(v.frames, tmp_path_factory.mktemp("clip") / "clip.avi", fps=30.0)
    return v, path


def test_track_command_writes_the_trajectory_and_prints_the_summary(clip, tmp_path, capsys):
    v, path = clip
    out = tmp_path / "traj.csv"
    rc = main(["-q", "track", str(path), "--um-per-px", "0.5", "--out", str(out)])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == 45 and summary["complete"] is True
    assert summary["out"] == [str(out)]
    d = read_track(out)
    assert list(d) == list(TRACK_COLUMNS) and len(d["x_um"]) == 45
    # positions in µm, within the silhouette's false displacement (1.62 µm) + MJPG noise
    e = np.hypot(d["x_um"] - v.x * 1e6, d["y_um"] - v.y * 1e6)
    assert np.max(e[d["status"] == "ok"]) < 2.0


def test_track_command_fps_option_sets_the_time_base(clip, tmp_path, capsys):
    _, path = clip
    out = tmp_path / "traj.npz"
    rc = main(["-q", "track", str(path), "--um-per-px", "0.5", "--fps", "15", "--out", str(out)])
    assert rc == 0
    assert json.loads(capsys.readouterr().out)["fps"] == 15.0
    d = read_track(out)
    np.testing.assert_allclose(d["t_s"], np.arange(45) / 15.0)


def test_track_command_reports_an_unreadable_video_as_an_error(tmp_path, capsys):
    bad = tmp_path / "bad.avi"
    bad.write_bytes(os.urandom(2048))
    rc = main(["-q", "track", str(bad), "--um-per-px", "0.5", "--out", str(tmp_path / "t.csv")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "VisionError" in err and "cannot open" in err
    assert not (tmp_path / "t.csv").exists()


def test_track_command_rejects_a_bad_output_suffix(clip, tmp_path, capsys):
    _, path = clip
    rc = main(["-q", "track", str(path), "--um-per-px", "0.5", "--out", str(tmp_path / "t.json")])
    assert rc == 2
    assert "ConfigError" in capsys.readouterr().err


def test_python_m_helixopt_track_with_progress_bar(clip, tmp_path):
    _, path = clip
    out = tmp_path / "t.csv"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "helixopt",
            "track",
            str(path),
            "--um-per-px",
            "0.5",
            "--out",
            str(out),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["frames"] == 45
    assert "45/45" in proc.stderr  # the tqdm progress bar
    assert out.is_file()
