"""A robot tilted out of a view's image plane, seen by the two views (top x–y, side x–z).

A helix seen obliquely projects its wire bunched on one side of its axis and stretched on the
other: its grey-level barycentre lies 2–3 µm to one side (measured −2.6 µm in ``y`` at +0.3 rad
of elevation, +2.6 µm at −0.3 rad, 0 when level; along the axis it is not moved). The stereo
path places each view's robot at the midpoint of its silhouette's extent across the axis
instead, and scales each view's expected silhouette to the tilt it estimates from both views.
Nothing of the 2-D tracker's default changes (``tests/vision`` and the 2-D demo check that).
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

import helixopt.vision.tracker as tracker_module
from helixopt.core.exceptions import ConfigError
from helixopt.sim.microscope3d import (
    StereoCamera,
    StereoMicroscope,
    default_cameras,
    line_trajectory,
    synthetic_stereo,
)
from helixopt.vision.helix import DEFAULT_GEOMETRY
from helixopt.vision.stereo import fuse_views, track_view
from helixopt.vision.stereo_tracker import StereoTracker, axis_from_views, silhouette_factors
from helixopt.vision.tracker import RobotTracker

#: Bound on the fused position's mean error (over rotation phases) of a robot held at one
#: tilted pose, m. The barycentre's sideways offset was 2.6 µm at ±0.3 rad; measured now
#: ≤ 0.15 µm at elevations −0.5…+0.5 rad and azimuths 0, 0.5, 1 rad.
TILT_BOUND = 0.5e-6


def _axis(elevation: float, azimuth: float) -> np.ndarray:
    c = math.cos(elevation)
    return np.array([c * math.cos(azimuth), c * math.sin(azimuth), math.sin(elevation)])


def _hold(elevation, azimuth, n=15, seed=0, **tracker):
    """Fused measurements of a robot held at the origin with one axis, its phase turning."""
    cam = StereoCamera(default_cameras(), seed=seed, tracker=tracker, follow_tilt=True)
    a = _axis(elevation, azimuth)
    return [cam.capture(k / 30, np.zeros(3), a, 0.83 * k) for k in range(n)]


@pytest.mark.parametrize("azimuth", [0.0, 0.5])
@pytest.mark.parametrize("elevation", [-0.3, 0.3])
def test_a_tilted_robot_is_fused_at_its_position(elevation, azimuth):
    ms = _hold(elevation, azimuth)
    assert all(m.ok for m in ms)
    err = np.mean([m.position for m in ms], axis=0)  # the truth is the origin
    assert np.linalg.norm(err) < TILT_BOUND, err * 1e6


def test_the_barycentre_reads_the_tilted_robot_to_one_side():
    """The cause: the 2-D tracker's barycentre, sideways (y), odd in the elevation."""
    off = {}
    for el in (-0.3, 0.3):
        ms = _hold(el, 0.0, lateral="barycentre")
        off[el] = np.mean([m.position for m in ms], axis=0)
    assert off[0.3][1] < -1.5e-6 and off[-0.3][1] > 1.5e-6
    for el in off:  # along the axis (x) and in the side view (z) nothing moves
        assert abs(off[el][0]) < 0.3e-6 and abs(off[el][2]) < 0.3e-6


def test_a_robot_turned_far_out_of_the_side_view_is_found_in_every_frame():
    # 1 rad of azimuth: the side view sees the helix 57° out of its plane, a shorter, fuller
    # silhouette (area × 1.3, elongation × 0.7) than the level robot the tracker expects
    ms = _hold(0.0, 1.0, n=30)
    assert Counter(m.side.status for m in ms)["ok"] == 30
    assert all(m.ok for m in ms)


def test_a_tracker_that_learned_a_tilted_robot_is_not_fooled_when_it_levels(monkeypatch):
    """Learned at 0.3 rad (area × 0.91), then level: not an impurity, no split."""
    splits = []
    real = tracker_module.split_merged
    monkeypatch.setattr(
        tracker_module, "split_merged", lambda *a, **k: splits.append(1) or real(*a, **k)
    )
    cam = StereoCamera(default_cameras(), seed=3, follow_tilt=True)
    status = Counter()
    for k in range(40):
        el = 0.3 if k < 10 else 0.0
        m = cam.capture(k / 30, np.zeros(3), _axis(el, 0.0), 0.37 * k)
        if k >= 10:
            status[m.top.status] += 1
            assert np.linalg.norm(m.position) < 1.0e-6
    assert status["ok"] == 30 and not splits  # before: "occluded" and a split every frame


def test_offline_fusion_of_a_tilted_robot_is_not_biased():
    mic = StereoMicroscope()
    a = _axis(0.3, 0.0)
    video = synthetic_stereo(
        line_trajectory(20e-6 * a, start=(-10e-6, 0.0, 0.0)),
        20,
        microscope=mic,
        axis=lambda t: np.tile(a, (len(t), 1)),
    )
    top = track_view(video.top, mic.cameras.top, times=video.t_top)
    side = track_view(video.side, mic.cameras.side, times=video.t_side)
    fused = fuse_views(top, side, mic.cameras)
    ok = fused.status == "ok"
    assert ok.all()
    err = np.mean(fused.position[ok] - video.truth_top[ok], axis=0)
    assert np.linalg.norm(err) < TILT_BOUND, err * 1e6


def test_the_3d_axis_from_the_two_projected_axes():
    cams = default_cameras()
    for el, az in ((0.3, 1.0), (-0.5, 0.2), (0.0, 0.0), (0.1, -2.5)):
        a = _axis(el, az)
        # each tracker's heading: its image axes u = +x and "up" = -v = +y (top), +z (side)
        h_top, h_side = math.atan2(a[1], a[0]), math.atan2(a[2], a[0])
        est = axis_from_views(cams, h_top, h_side)
        assert est is not None
        assert abs(float(est @ a)) == pytest.approx(1.0, abs=1e-12)
        est = axis_from_views(cams, h_top + math.pi, h_side)  # head/tail unknown: same line
        assert abs(float(est @ a)) == pytest.approx(1.0, abs=1e-12)
    # perpendicular to the shared axis x: both planes are the y–z plane, no axis
    assert axis_from_views(cams, 0.5 * math.pi, 0.5 * math.pi) is None
    assert axis_from_views(cams, math.nan, 0.0) is None


def test_the_tilted_silhouette_against_the_level_one():
    g = DEFAULT_GEOMETRY
    assert silhouette_factors(g, 1e-6, 0.0) == (1.0, 1.0, 1.0)
    f3 = silhouette_factors(g, 1e-6, 0.3)
    assert f3 == silhouette_factors(g, 1e-6, -0.3)
    assert 0.85 < f3[0] < 0.95  # foreshortened, and its loops overlap
    f10 = silhouette_factors(g, 1e-6, 1.0)
    assert f10[0] > 1.2 and f10[1] < 0.8 and f10[2] > 1.4  # nearly end-on: fuller, rounder


def test_bad_options_are_refused():
    with pytest.raises(ConfigError, match="lateral"):
        RobotTracker(1.0, lateral="centroid")
    with pytest.raises(ConfigError, match="rescale_shape"):
        RobotTracker(1.0).rescale_shape(0.0, 1.0, 1.0)
    with pytest.raises(ConfigError, match="follow_tilt"):
        StereoTracker(default_cameras(), follow_tilt="yes")
    with pytest.raises(ConfigError, match="tilt"):
        silhouette_factors(DEFAULT_GEOMETRY, 1e-6, math.nan)
