"""The policy's observation: the wrist RGB image shrunk to the policy's input size.

One function, used both when the grid is sampled and when a policy runs live, so the two
see the same pixels. Area interpolation averages whole pixels (a 1 mm step moves the
platform by less than one pixel at 64 x 64, so plain subsampling would alias).
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray


def preprocess(rgb: NDArray[np.uint8], size: tuple[int, int]) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 -> (size[0], size[1], 3) uint8; ``size`` is (height, width)."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 image, got {rgb.shape} {rgb.dtype}")
    h, w = size
    if rgb.shape[:2] == (h, w):
        return rgb.copy()
    return np.ascontiguousarray(cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA))
