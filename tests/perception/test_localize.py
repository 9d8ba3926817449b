"""Pixel + depth -> camera -> world, robust depth, peg from platform."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hw.readings import CameraIntrinsics, RGBDFrame
from taskctl.perception.detector import Detection
from taskctl.perception.localize import (
    OPENCV_PIXEL_OFFSET,
    PYBULLET_PIXEL_OFFSET,
    LocalizationError,
    box_image_point,
    camera_to_pixel,
    camera_to_world,
    localize_platform,
    peg_from_platform,
    pixel_to_camera,
    robust_depth,
    world_to_camera,
)

K = CameraIntrinsics(640, 480, 615.0, 615.0, 320.0, 240.0).scaled(320, 240)


def random_pose(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    R = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, rng.uniform(-1, 1, 3)
    return T


def test_pixel_to_camera_known_points() -> None:
    assert np.allclose(pixel_to_camera(K.cx, K.cy, 0.4, K), [0, 0, 0.4])
    # One focal length right and down at depth z -> x = y = z.
    assert np.allclose(pixel_to_camera(K.cx + K.fx, K.cy + K.fy, 0.3, K), [0.3, 0.3, 0.3])
    assert np.allclose(pixel_to_camera(K.cx - K.fx / 2, K.cy, 0.2, K), [-0.1, 0, 0.2])


def test_round_trip_world_pixel_world() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        X_WC = random_pose(rng)
        p_C = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.15, 0.15), rng.uniform(0.2, 1.0)])
        p_W = camera_to_world(p_C, X_WC)
        assert np.allclose(world_to_camera(p_W, X_WC), p_C)
        u, v, z = camera_to_pixel(world_to_camera(p_W, X_WC), K)
        assert np.allclose(camera_to_world(pixel_to_camera(u, v, z, K), X_WC), p_W, atol=1e-12)


def test_camera_frame_is_z_forward_x_right_y_down() -> None:
    # A camera at height 1 m looking straight down (z_C = -z_W), image right = world +x.
    X_WC = np.eye(4)
    X_WC[:3, :3] = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1]], float)
    X_WC[:3, 3] = [0.5, 0.0, 1.0]
    p = camera_to_world(pixel_to_camera(K.cx + 10, K.cy, 1.0, K), X_WC)
    assert p[0] > 0.5 and abs(p[1]) < 1e-12 and abs(p[2]) < 1e-12  # right in image = +x, on the table
    p = camera_to_world(pixel_to_camera(K.cx, K.cy + 10, 1.0, K), X_WC)
    assert p[1] < 0  # down in the image = -y in this pose


def test_box_image_point_conventions() -> None:
    box = (100.0, 50.0, 102.0, 52.0)  # a 2x2 box: centre on the corner of pixels 100/101
    assert box_image_point(box, OPENCV_PIXEL_OFFSET) == (100.5, 50.5)
    assert box_image_point(box, PYBULLET_PIXEL_OFFSET) == (100.5, 51.5)
    # A one-pixel box at column i, row r sees exactly (i + du, r + dv).
    assert box_image_point((7.0, 9.0, 8.0, 10.0), (0.0, 1.0)) == (7.0, 10.0)


def test_robust_depth_holes_and_range() -> None:
    rng = np.random.default_rng(0)
    d = np.full((240, 320), 0.45, np.float32) + rng.normal(0, 1e-3, (240, 320)).astype(np.float32)
    box = (100.0, 80.0, 200.0, 160.0)  # window 30 x 24 px about (150, 120)
    d[110:125, 140:160] = 0.0  # a hole
    d[112:114, 135:145] = np.nan
    d[118, 130:170] = np.inf
    d[121, 130:170] = 5.0  # beyond far
    d[122, 130:170] = 0.01  # nearer than near
    assert abs(robust_depth(d, box, 0.3, 0.05, 2.0) - 0.45) < 2e-3
    # Mostly outliers but some valid: the median of the valid ones.
    d2 = np.zeros((240, 320), np.float32)
    d2[120, 150] = 0.3
    assert robust_depth(d2, box) == pytest.approx(0.3)
    with pytest.raises(LocalizationError, match="no valid depth"):
        robust_depth(np.zeros((240, 320), np.float32), box)
    d3 = np.full((240, 320), 3.0, np.float32)
    with pytest.raises(LocalizationError, match="no valid depth"):
        robust_depth(d3, box, near=0.05, far=2.0)
    # The window is centred on the box: depth outside it does not matter.
    d4 = np.full((240, 320), 0.7, np.float32)
    d4[100:140, 130:170] = 0.4
    assert robust_depth(d4, box, 0.3) == pytest.approx(0.4)


def _frame(depth: np.ndarray, X_WC: np.ndarray | None) -> RGBDFrame:
    return RGBDFrame(np.zeros((*depth.shape, 3), np.uint8), depth, K, 0.0, X_WC)


def test_localize_platform_recovers_a_known_point() -> None:
    rng = np.random.default_rng(1)
    X_WC = random_pose(rng)
    for offset in (OPENCV_PIXEL_OFFSET, PYBULLET_PIXEL_OFFSET):
        # A fronto-parallel plane at 0.42 m; the box centred at pixel (i, r) = (180, 100).
        depth = np.full((240, 320), 0.42, np.float32)
        det = Detection((160.0, 80.0, 201.0, 121.0), 0.9)
        est = localize_platform(det, _frame(depth, X_WC), min_confidence=0.5, pixel_center_offset=offset)
        u, v = 180 + offset[0], 100 + offset[1]
        expect = camera_to_world(pixel_to_camera(u, v, 0.42, K), X_WC)
        assert np.allclose(est.position_W, expect, atol=1e-9)
        assert est.depth == pytest.approx(0.42) and est.confidence == 0.9
        u2, v2, _ = camera_to_pixel(world_to_camera(est.position_W, X_WC), K)
        assert (u2, v2) == pytest.approx((u, v))
    # X_WC given explicitly overrides the frame's.
    est = localize_platform(det, _frame(depth, None), np.eye(4), 0.5)
    assert est.position_W[2] == pytest.approx(0.42)


def test_localize_platform_refuses_to_guess() -> None:
    depth = np.full((240, 320), 0.42, np.float32)
    det = Detection((160.0, 80.0, 201.0, 121.0), 0.3)
    with pytest.raises(LocalizationError, match="confidence 0.300 is below"):
        localize_platform(det, _frame(depth, np.eye(4)), min_confidence=0.5)
    with pytest.raises(LocalizationError, match="no platform detected"):
        localize_platform(None, _frame(depth, np.eye(4)))
    with pytest.raises(LocalizationError, match="no camera pose"):
        localize_platform(Detection(det.box, 0.9), _frame(depth, None))
    with pytest.raises(LocalizationError, match="no valid depth"):
        localize_platform(Detection(det.box, 0.9), _frame(np.zeros_like(depth), np.eye(4)))
    assert LocalizationError.exit_code == 1


def test_peg_from_platform() -> None:
    p = np.array([0.5, 0.1, 0.02])
    off = np.array([0.03, 0.0, 0.015])
    assert np.allclose(peg_from_platform(p, 0.0, off), [0.53, 0.1, 0.035])
    assert np.allclose(peg_from_platform(p, math.pi / 2, off), [0.5, 0.13, 0.035])
    rng = np.random.default_rng(2)
    for _ in range(20):
        yaw = rng.uniform(-math.pi, math.pi)
        q = peg_from_platform(p, yaw, off)
        assert np.linalg.norm(q[:2] - p[:2]) == pytest.approx(0.03)  # rotation keeps the distance
        assert q[2] == pytest.approx(0.035)
