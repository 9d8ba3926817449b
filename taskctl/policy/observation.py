"""The policy's observation: the wrist RGB image shrunk to the policy's input size, and (for
policies that feel) the wrist wrench at rest under the push, scaled.

One function each, used both when the grid is sampled and when a policy runs live, so the two
see the same pixels and the same numbers. Area interpolation averages whole pixels (a 1 mm step moves the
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


#: The policy's wrench input: force (N) then torque (N m), each divided by its scale.
WRENCH_DIM = 6
WRENCH_SCALE = np.array([10.0, 10.0, 10.0, 0.1, 0.1, 0.1])
#: ... and clipped to +- this (a spike must not dominate the network's input)
WRENCH_CLIP = 10.0


def wrench_features(force: NDArray[np.float64], torque: NDArray[np.float64]) -> NDArray[np.float32]:
    """The bias-removed wrench (world-aligned axes) as the policy reads it: (6,) float32."""
    w = np.concatenate([np.asarray(force, dtype=np.float64).reshape(3), np.asarray(torque, dtype=np.float64).reshape(3)])
    if not np.all(np.isfinite(w)):
        raise ValueError(f"the wrench is not finite: {w.tolist()}")
    return np.clip(w / WRENCH_SCALE, -WRENCH_CLIP, WRENCH_CLIP).astype(np.float32)
