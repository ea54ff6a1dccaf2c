"""The renderer composes only the regions around the drawn objects; the frames stay honest.

* Without noise, a frame composed region by region equals the whole-frame composition
  (``fresh_noise=True`` takes that path) to the bit: the regions hold every drawn pixel and
  the blur's reach.
* With the banked noise, every pixel of every frame carries noise of the configured s.d.,
  and on and around the robot it is re-drawn for every frame (no correlation between frames).
* The tracker is as accurate on banked-noise frames as on frames with fresh noise everywhere.
"""

from __future__ import annotations

import numpy as np
import pytest

from helixopt.core.exceptions import ConfigError
from helixopt.sim.microscope import MicroscopeRenderer, synthetic_video
from helixopt.vision.tracker import RobotTracker


@pytest.mark.parametrize("blur", [0.0, 1.0, 2.3])
def test_region_composition_equals_the_whole_frame(blur: float) -> None:
    rng = np.random.default_rng(int(blur * 10))
    regions = MicroscopeRenderer(noise=0.0, blur=blur)
    whole = MicroscopeRenderer(noise=0.0, blur=blur, fresh_noise=True)
    for _ in range(25):
        x, y = rng.uniform(-170e-6, 170e-6, 2)  # partly outside the 320 x 240 µm view too
        imp = np.column_stack([rng.uniform(-170e-6, 170e-6, (6, 2)), rng.uniform(2e-6, 9e-6, 6)])
        kw = {"impurities": imp, "attached": [[20e-6, 12e-6, 3e-6]], "wobble": 0.05}
        heading, phase = rng.uniform(-3, 3), rng.uniform(0, 6)
        a = regions.render(x, y, heading, phase, **kw)
        b = whole.render(x, y, heading, phase, **kw)
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(regions.empty(), whole.empty())


def test_banked_noise_has_the_configured_statistics_everywhere() -> None:
    sigma = 4.0
    cam = MicroscopeRenderer(seed=7, noise=sigma)
    clean = MicroscopeRenderer(seed=7, noise=0.0)
    res = []
    for k in range(24):
        x = (k % 3) * 1e-6
        res.append(
            cam.render(x, 0.0, 0.4, 0.3 * k).astype(float) - clean.render(x, 0.0, 0.4, 0.3 * k)
        )
    res = np.array(res)
    # bright pixels only (noise is not clipped there): the whole frame and the robot's region
    ok = clean.render(0.0, 0.0, 0.4, 0.0) > 3 * sigma
    assert np.std(res[:, ok]) == pytest.approx(sigma, rel=0.03)
    assert abs(np.mean(res[:, ok])) < 0.05
    box = np.s_[200:280, 240:400]  # on and around the robot at the image centre
    for r in res:
        assert np.std(r[box]) == pytest.approx(sigma, rel=0.08)
        assert np.std(r[:100, :200]) == pytest.approx(sigma, rel=0.08)  # far from it
    # on and around the robot, consecutive frames carry independent noise
    a = res[:-1, 200:280, 240:400].reshape(23, -1)
    b = res[1:, 200:280, 240:400].reshape(23, -1)
    corr = [np.corrcoef(p, q)[0, 1] for p, q in zip(a, b, strict=True)]
    assert max(abs(c) for c in corr) < 0.05


def test_tracker_accuracy_equals_that_on_fresh_noise_frames() -> None:
    errs = {}
    for fresh in (False, True):
        e = []
        for seed in range(3):
            cam = MicroscopeRenderer(seed=seed, noise=6.0, fresh_noise=fresh)
            v = synthetic_video(60, renderer=cam, heading=0.4, seed=seed, n_impurities=8)
            tr = RobotTracker(v.um_per_px, fps=v.fps)
            for k, m in enumerate(tr.track(v.frames, v.t)):
                if m.status == "ok":
                    e.append(np.hypot(m.raw_x - v.x[k], m.raw_y - v.y[k]))
        errs[fresh] = np.array(e)
    banked, fresh_ = errs[False], errs[True]
    assert len(banked) > 120 and len(fresh_) > 120
    # same accuracy within sampling error (the rotation-phase false displacement dominates)
    assert np.sqrt(np.mean(banked**2)) == pytest.approx(np.sqrt(np.mean(fresh_**2)), rel=0.05)
    assert np.percentile(banked, 95) == pytest.approx(np.percentile(fresh_, 95), rel=0.05)


@pytest.mark.parametrize("fresh", [False, True])
def test_render_into_a_buffer_equals_a_new_frame(fresh: bool) -> None:
    a = MicroscopeRenderer(seed=3, fresh_noise=fresh)
    b = MicroscopeRenderer(seed=3, fresh_noise=fresh)
    buf = np.zeros((480, 640), np.uint8)
    imp = [[60e-6, 30e-6, 5e-6]]
    for k in range(4):
        frame = a.render(k * 2e-6, 0.0, 0.3, 0.9 * k, impurities=imp)
        got = b.render(k * 2e-6, 0.0, 0.3, 0.9 * k, impurities=imp, out=buf)
        assert got is buf
        np.testing.assert_array_equal(got, frame)
    with pytest.raises(ConfigError, match="out"):
        b.render(0.0, 0.0, 0.0, 0.0, out=np.zeros((480, 640), np.float64))
    with pytest.raises(ConfigError, match="out"):
        b.render(0.0, 0.0, 0.0, 0.0, out=np.zeros((240, 320), np.uint8))


class _OneByOne(MicroscopeRenderer):
    """The renderer composing every region on its own (the reference for packing)."""

    def _compose_packed(self, frame, mask, boxes, crop) -> None:
        for box in boxes:
            self._compose_region(frame, mask, box, crop)


class _CountPacks(MicroscopeRenderer):
    packs = 0

    def _compose_packed(self, frame, mask, boxes, crop) -> None:
        self.packs += 1
        super()._compose_packed(frame, mask, boxes, crop)


@pytest.mark.parametrize("blur", [0.0, 1.0, 2.3])
def test_packed_regions_equal_regions_composed_one_by_one(blur: float) -> None:
    rng = np.random.default_rng(11)
    packed, single = _CountPacks(seed=2, blur=blur), _OneByOne(seed=2, blur=blur)
    for _ in range(30):
        x, y = rng.uniform(-170e-6, 170e-6, 2)
        n = int(rng.integers(1, 12))
        imp = np.column_stack([rng.uniform(-175e-6, 175e-6, (n, 2)), rng.uniform(2e-6, 9e-6, n)])
        heading, phase = rng.uniform(-3, 3), rng.uniform(0, 6)
        a = packed.render(x, y, heading, phase, impurities=imp)
        b = single.render(x, y, heading, phase, impurities=imp)
        np.testing.assert_array_equal(a, b)
    assert packed.packs >= 5  # the packed path ran
