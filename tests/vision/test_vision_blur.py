"""The renderer's blurs equal OpenCV's Gaussian blur to the bit: the region-of-interest blur and
the separable float32 blur (vision.blur) that replaces cv2.GaussianBlur on uint8 images."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from helixopt.sim.microscope import _blur_drawn
from helixopt.vision import blur
from helixopt.vision.blur import gaussian_blur_u8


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


@pytest.mark.parametrize("sigma", [0.3, 0.5, 0.8, 1.0, 1.3, 1.5, 2.3, 4.0])
def test_separable_blur_is_bit_identical_to_opencvs_gaussian_blur(sigma: float) -> None:
    # this OpenCV's fixed-point kernel is reproduced: the separable path runs, not the fallback
    assert blur._kernel(sigma) is not None
    rng = np.random.default_rng(int(sigma * 10))
    for k in range(30):
        h, w = int(rng.integers(8, 160)), int(rng.integers(8, 200))
        if k % 3 == 0:  # noise, all levels
            img = (rng.random((h, w)) * 256).astype(np.uint8)
        elif k % 3 == 1:  # hard edges at the extremes
            img = np.where(rng.random((h, w)) < 0.5, 255, 0).astype(np.uint8)
        else:  # anti-aliased drawing, as the renderer's masks
            img = np.zeros((h, w), np.uint8)
            cv2.circle(img, (w // 2, h // 2), int(rng.integers(1, 60)), 191, -1, cv2.LINE_AA)
        expected = cv2.GaussianBlur(img, (0, 0), sigma)
        np.testing.assert_array_equal(gaussian_blur_u8(img, sigma), expected)
        # a view in, a view of a larger buffer out (the renderer's use)
        big = np.full((h + 9, w + 11), 77, np.uint8)
        big[4 : 4 + h, 5 : 5 + w] = img
        out = np.zeros((200, 250), np.uint8)
        got = gaussian_blur_u8(big[4 : 4 + h, 5 : 5 + w], sigma, dst=out[:h, :w])
        np.testing.assert_array_equal(got, expected)
        np.testing.assert_array_equal(out[:h, :w], expected)
