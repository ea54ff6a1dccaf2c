"""The renderer's region-of-interest blur equals OpenCV's full-frame blur to the bit."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from helixopt.sim.microscope import _blur_drawn


@pytest.mark.parametrize("seed", range(5))
def test_roi_blur_is_bit_identical_to_full_frame_blur(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(40):
        mask = np.zeros((480, 640), np.uint8)
        for _ in range(int(rng.integers(0, 4))):
            centre = (int(rng.integers(-50, 690)), int(rng.integers(-50, 530)))
            radius, level = int(rng.integers(1, 40)), int(rng.integers(50, 255))
            cv2.circle(mask, centre, radius, level, -1, cv2.LINE_AA)
        sigma = float(rng.uniform(0.5, 2.5))
        expected = cv2.GaussianBlur(mask, (0, 0), sigma)
        np.testing.assert_array_equal(_blur_drawn(mask.copy(), sigma), expected)
