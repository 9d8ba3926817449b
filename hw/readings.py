"""The values that cross the hardware contract (:mod:`hw.interface`): joint limits and state,
the wrench, camera intrinsics and an RGB-D frame. Plain frozen dataclasses in SI units
(m, s, N, N m, rad); frames as named in :mod:`hw.interface`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits of the arm (rad, rad/s, rad/s^2, rad/s^3, N m)."""

    lower: NDArray[np.float64]
    upper: NDArray[np.float64]
    velocity: NDArray[np.float64]
    acceleration: NDArray[np.float64]
    jerk: NDArray[np.float64]
    effort: NDArray[np.float64]


@dataclass(frozen=True)
class JointState:
    position: NDArray[np.float64]  # rad
    velocity: NDArray[np.float64]  # rad/s
    stamp: float  # s, clock time of the reading


@dataclass(frozen=True)
class Wrench:
    """Force (N) and torque (N m) acting on the tool, expressed in ``frame``.

    Sign convention: the force the environment applies to the tool. Pressing the gear
    down onto the peg gives a positive ``force[2]`` in the world-aligned ``hand_z_up``
    reading, i.e. ``fz > 0`` means "pushed up by contact".
    """

    force: NDArray[np.float64]
    torque: NDArray[np.float64]
    frame: str
    stamp: float


def mean_wrench(readings: Sequence[Wrench]) -> Wrench:
    """The mean of ``readings`` (one frame), stamped as the last of them."""
    last = readings[-1]
    return Wrench(np.mean([w.force for w in readings], axis=0), np.mean([w.torque for w in readings], axis=0),
                  last.frame, last.stamp)


@dataclass(frozen=True)
class CameraIntrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    near: float = 0.05  # m, closest valid depth
    far: float = 2.0  # m, farthest valid depth
    #: (du, dv) px: the image point a pixel's index sees, relative to OpenCV's convention
    #: (pixel (i, r) sees (u, v) = (i, r)); pybullet's renderer sees (i, r + 1)
    pixel_offset: tuple[float, float] = (0.0, 0.0)

    @property
    def K(self) -> NDArray[np.float64]:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, width: int, height: int) -> CameraIntrinsics:
        sx, sy = width / self.width, height / self.height
        return CameraIntrinsics(width, height, self.fx * sx, self.fy * sy, self.cx * sx,
                                self.cy * sy, self.near, self.far, self.pixel_offset)


@dataclass(frozen=True)
class RGBDFrame:
    rgb: NDArray[np.uint8]  # (H, W, 3)
    depth: NDArray[np.float32]  # (H, W) metres along the optical axis; 0 where invalid
    intrinsics: CameraIntrinsics
    stamp: float
    X_WC: NDArray[np.float64] | None = None  # 4x4 camera pose at capture, if the backend knows it
