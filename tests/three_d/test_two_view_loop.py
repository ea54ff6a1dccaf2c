"""The 3-D loop with vision on: two rendered views, tracked and fused, feed the controller.

On a short level line the two-view loop tracks within 0.5 µm (mean) and 1 µm (max, end gap)
of the vision-off loop with the same controller, bench and noise draw. The barycentre of a
helix seen obliquely (its axis tilted up against gravity) lay ≈ 2–3 µm to one side of its
centre (the wire's projection bunches on one side), which added + 1.4 µm mean (+ 2.0 µm max,
+ 2.1 µm end gap) here with the oracle and + 2.4 µm with a D²-OIC-3D design; the stereo
path's trackers now take the midpoint of the silhouette's extent across the axis
(``tests/three_d/test_stereo_tilt.py``). Observed: + 0.03 µm mean, + 0.09 µm max, + 0.13 µm
end gap.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from helixopt.control.baselines3d import Oracle3D
from helixopt.control.guidance3d import helix_path, level_line
from helixopt.core.exceptions import ConfigError
from helixopt.hardware.coils import EightCoilSystem
from helixopt.sim.loop3d import LoopConfig3D, StereoCamera3D, check_view, track_path3d
from helixopt.sim.plant3d import Plant3D
from helixopt.studies.three_d import path_metrics

#: Extra mean / max / end-gap distance the two views may add to the vision-off loop, m.
MEAN_BOUND, MAX_BOUND = 0.5e-6, 1.0e-6


@pytest.fixture(scope="module")
def runs():
    plant = Plant3D(coils=EightCoilSystem(), seed=1)
    path = level_line(start=(-100e-6, 0.0, 0.0), length=200e-6)
    out = {}
    for vision in (False, True):
        cfg = LoopConfig3D(vision=vision)
        ctl = Oracle3D(plant.oracle_parameters(), cfg.speed, cfg.field_magnitude)
        rec = track_path3d(plant, ctl, path, cfg, trial=2)
        out[vision] = (rec, path_metrics(rec, path, plant.robot.length))
    return out


def test_two_views_track_as_well_as_vision_off(runs):
    (off, m_off), (on, m_on) = runs[False], runs[True]
    assert off.finished and on.finished
    assert m_on["mean_um"] <= m_off["mean_um"] + MEAN_BOUND * 1e6
    assert m_on["max_um"] <= m_off["max_um"] + MAX_BOUND * 1e6
    assert m_on["end_gap_um"] <= m_off["end_gap_um"] + MAX_BOUND * 1e6
    assert m_on["mean_um"] < 0.1 * 75.0  # and it is a tracking loop (body length 75 µm)


def test_the_two_views_measure_every_frame_at_their_rate(runs):
    on, _ = runs[True]
    status = on.info["camera"]
    frames = sum(status.values())
    assert frames == pytest.approx(on.t[-1] * LoopConfig3D().vision_fps, abs=2)
    assert status["ok"] == frames  # no gap, no rejection on this path
    # the measurement is the fused camera's, not the truth: it differs, by a few µm at most
    d = np.linalg.norm(on.measured - on.position, axis=1)
    assert 0.2e-6 < np.median(d) < 6e-6


def test_a_path_leaving_the_views_is_refused_naming_it():
    plant = Plant3D(coils=EightCoilSystem(), seed=0)
    cfg = LoopConfig3D(vision=True)
    ctl = Oracle3D(plant.oracle_parameters(), cfg.speed, cfg.field_magnitude)
    with pytest.raises(ConfigError, match=r"path 'helix'.*side view.*raise um_per_px"):
        track_path3d(plant, ctl, helix_path(), cfg)  # two turns: 200 µm tall
    # a coarser scale shows it
    check_view(dataclasses.replace(cfg, um_per_px=2.0), helix_path(), (0, 0, 0), 75e-6)


def test_vision_settings_are_checked():
    for bad in (
        {"vision_fps": 0.0},
        {"vision_fps": 500.0},
        {"camera_width": 8},
        {"camera_height": 240.0},
        {"um_per_px": -1.0},
        {"camera_center": (0.0, 0.0)},
        {"camera_center": (0.0, float("nan"), 0.0)},
    ):
        with pytest.raises(ConfigError):
            LoopConfig3D(vision=True, **bad)


def test_a_bench_without_a_pose_cannot_be_filmed():
    class Blind:
        def __init__(self, plant):
            self._p = plant
            self.coils, self.robot = plant.coils, plant.robot

        def reset(self, *a, **k):
            return self._p.reset(*a, **k)

        @property
        def state(self):
            return self._p.state

        def apply_currents(self, cur, dt):
            return self._p.apply_currents(cur, dt)

    plant = Plant3D(coils=EightCoilSystem(), seed=0)
    cfg = LoopConfig3D(vision=True)
    ctl = Oracle3D(plant.oracle_parameters(), cfg.speed, cfg.field_magnitude)
    with pytest.raises(ConfigError, match="pose"):
        track_path3d(Blind(plant), ctl, level_line(start=(-100e-6, 0, 0), length=200e-6), cfg)


def test_the_stereo_camera_holds_its_last_fix_through_a_gap():
    plant = Plant3D(coils=EightCoilSystem(), seed=0)
    cam = StereoCamera3D(LoopConfig3D(vision=True), plant.robot, (0.0, 0.0, 0.0))
    p, e, ph = plant.pose
    assert cam.capture(0.0, p, e, ph)
    fix = cam.position.copy()
    assert np.linalg.norm(fix - p) < 5e-6
    # the robot leaves both views: no measurement, the last fix stands
    assert not cam.capture(1 / 30, p + np.array([0.0, 0.0, 1e-3]), e, ph + 1.0)
    np.testing.assert_array_equal(cam.position, fix)
    assert cam.status["gap"] == 1 and cam.status["ok"] == 1


def test_before_the_first_fix_the_coils_stay_off(monkeypatch):
    """No measurement yet: nothing is invented; the loop waits with the coils off (it sinks)."""
    real = StereoCamera3D.capture
    calls = []

    def blind_at_first(self, t, *pose):
        calls.append(t)
        if len(calls) <= 3:  # the first three frames find nothing
            self._next += self._period
            return False
        return real(self, t, *pose)

    monkeypatch.setattr(StereoCamera3D, "capture", blind_at_first)
    plant = Plant3D(coils=EightCoilSystem(), seed=1)
    cfg = LoopConfig3D(vision=True)
    ctl = Oracle3D(plant.oracle_parameters(), cfg.speed, cfg.field_magnitude)
    path = level_line(start=(-100e-6, 0.0, 0.0), length=200e-6)
    rec = track_path3d(plant, ctl, path, cfg, trial=2, max_time=0.5)
    first = int(np.argmax(np.isfinite(rec.measured[:, 0])))
    assert first == 10  # frames at 0, 1/30, 2/30 s blind; the fourth (0.1 s) is tick 10
    assert np.isnan(rec.frequency[:first]).all() and np.isnan(rec.axis[:first]).all()
    assert rec.position[first - 1, 2] < path.start[2] - 1e-6  # it sank while it waited
    assert np.isfinite(rec.frequency[first:]).all()
