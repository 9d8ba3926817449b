"""The wrist camera's lens and mount, shared by the physics backends that render it.

:class:`LensConfig` is the RealSense D415's colour camera at 640 x 480 (fx = fy = 615 px),
scaled to the configured ``width`` x ``height``, and where it sits on the hand; each backend's
camera config adds how it renders (pybullet's :class:`hw.pybullet.sensors.CameraConfig`,
MuJoCo's :class:`hw.mujoco.settings.MjCameraConfig`). :func:`lens_intrinsics` and
:func:`lens_mount` turn it into the pinhole intrinsics and ``X_HC`` both engines use; only the
pixel-centre convention of the renderer differs, which each backend passes in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hw.readings import CameraIntrinsics
from taskctl.core.config import nonnegative, positive

#: The lens' reference resolution: fx, fy, cx, cy are given at 640 x 480.
REFERENCE_SIZE = (640, 480)


@dataclass(frozen=True, kw_only=True)
class LensConfig:
    """RealSense D415 colour intrinsics at 640 x 480 (fx = fy = 615), scaled to ``width`` x ``height``."""

    width: int = positive(320)
    height: int = positive(240)
    fx: float = positive(615.0)  # px at 640 x 480
    fy: float = positive(615.0)
    cx: float = positive(320.0)
    cy: float = positive(240.0)
    near: float = positive(0.05)  # m
    far: float = positive(2.0)  # m
    mount_xyz: tuple[float, float, float] = (0.065, 0.0, 0.03)  # m, optical centre in the hand frame
    mount_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rad, optical frame w.r.t. the hand
    depth_noise: float = nonnegative(0.0)  # m, std of Gaussian depth noise
    rgb_noise: float = nonnegative(0.0)  # std of Gaussian pixel noise (0-255)


def rpy_matrix(rpy: tuple[float, float, float] | NDArray[np.float64]) -> NDArray[np.float64]:
    """URDF roll-pitch-yaw (fixed axes x, y, z) -> rotation matrix."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def lens_intrinsics(cfg: LensConfig, pixel_offset: tuple[float, float]) -> CameraIntrinsics:
    """The lens scaled to ``cfg.width`` x ``cfg.height``; ``pixel_offset``: where the renderer samples
    a pixel (TinyRenderer (0, 1), OpenGL's pixel centres (0.5, 0.5), as each backend measured)."""
    s, h0 = cfg.width / REFERENCE_SIZE[0], REFERENCE_SIZE[1]  # (the backends' own arithmetic, kept bit for bit)
    return CameraIntrinsics(cfg.width, cfg.height, cfg.fx * s, cfg.fy * cfg.height / h0, cfg.cx * s,
                            cfg.cy * cfg.height / h0, cfg.near, cfg.far, pixel_offset=pixel_offset)


def lens_mount(cfg: LensConfig) -> NDArray[np.float64]:
    """X_HC: the optical frame in the hand frame, from ``mount_xyz`` and ``mount_rpy``."""
    X = np.eye(4)
    X[:3, :3] = rpy_matrix(cfg.mount_rpy)
    X[:3, 3] = cfg.mount_xyz
    return X


__all__ = ["REFERENCE_SIZE", "LensConfig", "lens_intrinsics", "lens_mount", "rpy_matrix"]
