"""The policy's observation: the wrist RGB image shrunk to the policy's input size, and (for
policies that feel) the wrist wrench at rest under the push, scaled; a policy trained with a
step history (``env.history: true``, manifest ``obs_wrench.history: "last_step"``) also reads
its own last step (over 5 mm, the PPO's largest step and the DQN tables' largest), after the wrench.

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


#: The step history's input: the last step's (dx, dy) over this (m) and clipped to [-1, 1].
HISTORY_DIM = 2
HISTORY_SCALE = 0.005
#: The manifest's name for that input (``obs_wrench.history``).
HISTORY_LAST_STEP = "last_step"


def history_features(last_step: tuple[float, float] | NDArray[np.float64] | None) -> NDArray[np.float32]:
    """The last step the policy's offset moved the gear (m; None before its first step) as the
    policy reads it: (2,) float32, divided by :data:`HISTORY_SCALE` and clipped to [-1, 1]."""
    if last_step is None:
        return np.zeros(HISTORY_DIM, dtype=np.float32)
    v = np.asarray(last_step, dtype=np.float64).reshape(HISTORY_DIM)
    if not np.all(np.isfinite(v)):
        raise ValueError(f"the last step is not finite: {v.tolist()}")
    return np.clip(v / HISTORY_SCALE, -1.0, 1.0).astype(np.float32)


def with_history(wrench: NDArray[np.float32], last_step: tuple[float, float] | NDArray[np.float64] | None
                 ) -> NDArray[np.float32]:
    """A step-history policy's wrench input: the wrench features, then :func:`history_features`."""
    return np.concatenate([wrench, history_features(last_step)]).astype(np.float32)


def reads_history(manifest: object) -> bool:
    """Whether a policy manifest's network reads its last step after the wrench (``obs_wrench.history``)."""
    ow = manifest.get("obs_wrench") if isinstance(manifest, dict) else None
    return isinstance(ow, dict) and ow.get("history") == HISTORY_LAST_STEP
