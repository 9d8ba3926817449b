"""The top-face estimator: plate height robust to the mounted gear, depth-refined outline,
ray-plane intersection; checked on synthetic depth and on real renders of the cell."""

from __future__ import annotations

import numpy as np
import pytest

from hw.pybullet import BackendConfig, PybulletSystem
from hw.pybullet.scene import SceneConfig
from hw.readings import CameraIntrinsics, RGBDFrame
from taskctl.motion.robot import RobotMotion, tool_down
from taskctl.perception.detector import Detection
from taskctl.perception.localize import (
    LocalizationError,
    localize_platform,
    localize_platform_top,
    top_height,
)
from taskctl.training.dataset import box_from_mask

K = CameraIntrinsics(640, 480, 615.0, 615.0, 320.0, 240.0).scaled(320, 240)


def _down_camera(x: float, y: float, z: float) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3] = np.diag([1.0, -1.0, -1.0])  # optical axis down, image x = world x
    X[:3, 3] = (x, y, z)
    return X


def test_top_height_ignores_a_raised_disc_and_the_bench() -> None:
    X_WC = _down_camera(0.0, 0.0, 0.45)
    depth = np.full((K.height, K.width), 0.45, np.float32)  # bench at z = 0
    depth[60:180, 80:240] = 0.45 - 0.02  # plate top
    yy, xx = np.mgrid[0:K.height, 0:K.width]
    depth[(xx - 170) ** 2 + (yy - 120) ** 2 < 28**2] = 0.45 - 0.032  # a gear on it
    assert top_height(depth, (70.0, 50.0, 250.0, 190.0), X_WC, K) == pytest.approx(0.02, abs=1e-6)
    with pytest.raises(LocalizationError, match="no valid depth"):
        top_height(np.zeros_like(depth), (70.0, 50.0, 250.0, 190.0), X_WC, K)


def test_flat_plate_centre_is_recovered_from_a_loose_box() -> None:
    X_WC = _down_camera(0.03, -0.02, 0.45)
    depth = np.full((K.height, K.width), 0.45, np.float32)
    depth[60:180, 80:240] = 0.43  # plate top (z = 0.02), pixels 80..239 x 60..179
    frame = RGBDFrame(rgb=np.zeros((K.height, K.width, 3), np.uint8), depth=depth, intrinsics=K, stamp=0.0,
                      X_WC=X_WC)
    est = localize_platform_top(Detection((74.0, 57.0, 243.0, 186.0), 0.9), frame)  # a sloppy box
    assert est.top_box == (80.0, 60.0, 240.0, 180.0)
    u, v = 159.5, 119.5  # the outline's centre pixel (OpenCV convention)
    expect = np.array([0.03 + (u - K.cx) / K.fx * 0.43, -0.02 - (v - K.cy) / K.fy * 0.43, 0.02])
    assert np.allclose(est.position_W, expect, atol=1e-9)
    assert est.top_height == pytest.approx(0.02)


def test_on_the_rendered_cell_the_top_face_beats_the_box_centre_recipe() -> None:
    errs_top, errs_box = [], []
    for seed in (5, 6, 7):
        system = PybulletSystem(BackendConfig(scene=SceneConfig(seed=5000 + seed)))
        system.configure()
        system.activate()
        try:
            robot = RobotMotion(system)
            rng = np.random.default_rng(seed)
            q = robot.solve(tool_down((0.55 + rng.uniform(-0.05, 0.05), 0.10 + rng.uniform(-0.05, 0.05), 0.36), 0.0))
            system.set_arm(q)
            frame = system.camera.capture()
            assert frame is not None and frame.X_WC is not None
            _, _, seg = system.render(frame.X_WC, frame.intrinsics, segmentation=True)
            assert seg is not None
            box = box_from_mask(np.isin(seg, system.cell.platform_bodies))
            assert box is not None
            det = Detection(box, 1.0)  # a perfect box: what remains is the estimator's error
            off = frame.intrinsics.pixel_offset
            truth = system.cell.platform_centre
            top = localize_platform_top(det, frame, pixel_center_offset=off)
            old = localize_platform(det, frame, pixel_center_offset=off)
            errs_top.append(np.linalg.norm(top.position_W[:2] - truth[:2]))
            errs_box.append(np.linalg.norm(old.position_W[:2] - truth[:2]))
            assert top.top_height == pytest.approx(truth[2], abs=2e-4)
        finally:
            system.shutdown()
    assert max(errs_top) < 1.0e-3
    assert np.mean(errs_box) > 2 * np.mean(errs_top)
