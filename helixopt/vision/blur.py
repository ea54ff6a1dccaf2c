"""OpenCV's Gaussian blur of 8-bit images, to the bit, in about half the time.

``cv2.GaussianBlur`` on uint8 images is exact fixed-point arithmetic: an integer kernel ``k``
(its taps sum to 256) runs along the rows and then the columns, and the sum, in units of
1/65536, is rounded half up. The same integer sums computed by ``cv2.sepFilter2D`` in float32
are exact (they stay below 2^24), so rounding them the same way gives the same image; the
separable float filter is about twice as fast as the fixed-point one on the renderer's windows
(measured: 22 000 px, σ = 1: 116 µs → 51 µs on one core).

The kernel is read from OpenCV itself (its response to a single bright pixel) and the equality
is checked once per σ on a test image; if it does not hold (another OpenCV), the blur falls
back to ``cv2.GaussianBlur``.
"""

from __future__ import annotations

import functools
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["blur_reach", "gaussian_blur_u8"]

#: The fixed-point kernel's taps sum to this (8 fractional bits) ...
_ONE = 256
#: ... and the blurred sum to this, whose half is added before truncating.
_ONE2 = _ONE * _ONE


def _kernel_size(sigma: float) -> int:
    """OpenCV's kernel size for ``ksize=(0, 0)`` on 8-bit images: ``round(6σ + 1) | 1``."""
    return int(round(sigma * 6.0 + 1.0)) | 1


def blur_reach(sigma: float) -> int:
    """Pixels the blur of ``sigma`` reads on each side of a pixel: the kernel's half-width."""
    return _kernel_size(sigma) // 2


@functools.lru_cache(maxsize=32)
def _kernel(sigma: float) -> NDArray[np.float32] | None:
    """OpenCV's integer kernel for ``sigma`` as a float32 column, or None if not reproduced."""
    n = _kernel_size(sigma)
    c = 2 * n
    row = np.zeros((1, 4 * n), np.uint8)
    row[0, c] = 255
    # a 1-tap vertical kernel is 256/256: the output is round(255 k / 256), which is k for
    # every tap below 128; the one tap that may be larger is the centre: 256 minus the others
    out = cv2.GaussianBlur(row, (n, 1), sigma, sigmaY=sigma)[0, c - n // 2 : c + n // 2 + 1]
    k = out.astype(np.int64)
    k[n // 2] = _ONE - (int(k.sum()) - int(k[n // 2]))
    kernel = k.astype(np.float32).reshape(-1, 1)
    rng = np.random.default_rng(0)
    test = (rng.random((48, 64)) * 256).astype(np.uint8)
    test[::7, ::5] = 255
    test[20:30, 10:40] = 0
    if not np.array_equal(_separable(test, kernel, None), cv2.GaussianBlur(test, (0, 0), sigma)):
        return None
    return kernel


def _separable(
    src: NDArray[np.uint8], kernel: NDArray[np.float32], dst: NDArray[np.uint8] | None
) -> NDArray[np.uint8]:
    # cv2 types its results MatLike: CV_32F makes it float32
    total = cast("NDArray[np.float32]", cv2.sepFilter2D(src, cv2.CV_32F, kernel, kernel))
    total += _ONE2 // 2  # exact: integers below 2^24
    total *= 1.0 / _ONE2  # exact: a power of two
    np.floor(total, out=total)
    if dst is None:
        return total.astype(np.uint8)
    np.copyto(dst, total, casting="unsafe")
    return dst


def gaussian_blur_u8(
    src: NDArray[np.uint8], sigma: float, dst: NDArray[np.uint8] | None = None
) -> NDArray[np.uint8]:
    """``cv2.GaussianBlur(src, (0, 0), sigma)`` of a 2-D uint8 image, to the bit.

    Parameters
    ----------
    src : ndarray of uint8, shape (h, w)
        The image (a view is fine); the border rule is OpenCV's default (reflect-101).
    sigma : float
        Standard deviation of the blur, px (> 0).
    dst : ndarray of uint8, shape (h, w), optional
        Written in place and returned; by default a new array.

    Returns
    -------
    ndarray of uint8
        The blurred image.
    """
    kernel = _kernel(float(sigma))
    if kernel is None:
        # cv2 types its results MatLike; the blur of a uint8 image is uint8
        if dst is None:
            return cast("NDArray[np.uint8]", cv2.GaussianBlur(src, (0, 0), sigma))
        return cast("NDArray[np.uint8]", cv2.GaussianBlur(src, (0, 0), sigma, dst=dst))
    return _separable(src, kernel, dst)
