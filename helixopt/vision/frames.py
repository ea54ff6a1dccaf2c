"""Frame handling before detection: grayscale conversion, the illumination field, darkness.

A bright-field microscope shows the robot dark on a bright, unevenly lit background. The
tracker divides each frame by an estimate of the illumination, so that "dark" means "absorbs a
fraction of the local light", whatever the lamp does across the frame.
"""

from __future__ import annotations

import math
from typing import Any, cast

import cv2
import numpy as np
from numpy.typing import NDArray

from helixopt.core.exceptions import HelixoptError

__all__ = ["VisionError", "MIN_FRAME_SIDE", "darkness", "illumination", "to_gray"]

#: Smallest frame side accepted, px: a smaller image cannot hold a robot and its surroundings.
MIN_FRAME_SIDE = 8
#: The illumination is estimated on a frame reduced by this factor (≥ 64 px sides) ...
_REDUCE = 8
#: ... or by this one on small frames.
_REDUCE_SMALL = 2
#: Frames whose shorter side is below this many px use ``_REDUCE_SMALL``.
_SMALL_FRAME_SIDE = 64
#: Margin added to the robot's diameter in the closing that removes dark objects, m: objects up
#: to about two body widths across vanish from the illumination estimate.
_CLOSING_MARGIN = 20e-6


class VisionError(HelixoptError, ValueError):
    """A frame or video cannot be used: unreadable, corrupt, or of an unsupported format.

    The message names the file or argument at fault and what to try instead.
    """


def to_gray(frame: Any) -> NDArray[np.uint8]:
    """Convert a frame to a contiguous grayscale uint8 image.

    Parameters
    ----------
    frame : array_like
        ``(H, W)`` uint8, uint16 or float in [0, 1], or ``(H, W, 3|4)`` BGR(A) uint8.

    Returns
    -------
    ndarray of uint8, shape (H, W)

    Raises
    ------
    VisionError
        If the frame is not an image of a supported type, or smaller than 8 × 8 pixels.
    """
    arr = np.asarray(frame)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim == 3 and arr.shape[2] in (3, 4):
        if arr.dtype != np.uint8:
            raise VisionError(f"colour frames must be uint8, got {arr.dtype}")
        code = cv2.COLOR_BGR2GRAY if arr.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        # cv2 types its results MatLike; from a uint8 frame the grey frame is uint8
        return cast("NDArray[np.uint8]", cv2.cvtColor(arr, code))
    if arr.ndim != 2:
        raise VisionError(
            f"frame must be a 2-D grayscale or (H, W, 3) BGR image, got shape {arr.shape}"
        )
    if arr.shape[0] < MIN_FRAME_SIDE or arr.shape[1] < MIN_FRAME_SIDE:
        raise VisionError(f"frame is too small ({arr.shape}); need at least 8 × 8 pixels")
    if arr.dtype == np.uint8:
        return np.ascontiguousarray(arr)
    if arr.dtype == np.uint16:
        return (arr >> 8).astype(np.uint8)
    if np.issubdtype(arr.dtype, np.floating):
        if not np.all(np.isfinite(arr)) or arr.min() < 0 or arr.max() > 1:
            raise VisionError(
                "float frames must be finite with values in [0, 1]; convert to uint8 first"
            )
        return np.rint(arr * 255).astype(np.uint8)
    raise VisionError(f"frame dtype must be uint8, uint16 or float in [0, 1], got {arr.dtype}")


def illumination(gray: NDArray[np.uint8], radius: float, m_per_px: float) -> NDArray[np.uint8]:
    """Illumination field: a grey closing of a reduced frame removes the dark objects.

    Parameters
    ----------
    gray : ndarray of uint8
        The frame.
    radius : float
        The robot's helix radius, m (sets the size of the objects removed).
    m_per_px : float
        Image scale, m per pixel.

    Returns
    -------
    ndarray of uint8
        The estimated background brightness, ≥ 1 everywhere (it divides the frame).
    """
    h, w = gray.shape
    f = _REDUCE if min(h, w) >= _SMALL_FRAME_SIDE else _REDUCE_SMALL
    small = cv2.resize(gray, (max(1, w // f), max(1, h // f)), interpolation=cv2.INTER_AREA)
    k = 2 * int(math.ceil((radius * 2 + _CLOSING_MARGIN) / m_per_px / f / 2)) + 1
    # grey closing (dilation, then erosion): removes dark objects narrower than the kernel
    # and, unlike a dilation alone, leaves a smooth illumination gradient in place
    ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    small = cv2.morphologyEx(small, cv2.MORPH_CLOSE, ker, borderType=cv2.BORDER_REPLICATE)
    small = cv2.blur(small, (3, 3))
    bg = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    return np.maximum(bg, 1)


def darkness(
    gray: NDArray[np.uint8], bg: NDArray[np.uint8], roi: tuple[int, int, int, int]
) -> NDArray[np.uint8]:
    """``255 − 255 · I / background`` in the window ``roi = (u0, v0, u1, v1)``, saturated at 0."""
    u0, v0, u1, v1 = roi
    ratio = cv2.divide(gray[v0:v1, u0:u1], bg[v0:v1, u0:u1], scale=255)
    return cast("NDArray[np.uint8]", cv2.bitwise_not(ratio, dst=ratio))  # uint8 in, uint8 out
