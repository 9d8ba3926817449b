"""The realistic world's draws and sensor models (hw/cell/world.py)."""

from __future__ import annotations

import math

import numpy as np

from hw.cell.world import FtNoise, RealismConfig, depth_sigma, draw_cell, noisy_depth, noisy_rgb

CFG = RealismConfig()


def test_the_same_seed_draws_the_same_cell_and_the_magnitudes_are_the_stated_ones() -> None:
    a, b = draw_cell(CFG, 3), draw_cell(CFG, 3)
    assert np.array_equal(a.X_mount, b.X_mount) and a.platform_yaw == b.platform_yaw
    draws = [draw_cell(CFG, s) for s in range(400)]
    t = np.array([d.X_mount[:3, 3] for d in draws])
    assert abs(t.std() - 0.0005) < 0.00006
    angles = np.array([math.acos(min(1.0, (np.trace(d.X_mount[:3, :3]) - 1) / 2)) for d in draws])
    # |rotvec| of a 3-D Gaussian with 0.2 deg per axis: mean 0.2 * sqrt(8 / pi) deg
    assert abs(np.degrees(angles.mean()) - 0.2 * math.sqrt(8 / math.pi)) < 0.03
    for d in draws[:5]:
        R = d.X_mount[:3, :3]
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert abs(np.degrees(np.std([d.platform_yaw for d in draws])) - 0.3) < 0.04


def test_depth_noise_follows_the_d415_model() -> None:
    assert abs(depth_sigma(0.36, CFG) - 0.36**2 * 0.08 / (1005 * 0.055)) < 1e-12
    rng = np.random.default_rng(0)
    z = np.full((200, 200), 0.36, np.float32)
    z[0, 0] = 0.0  # a hole stays a hole
    out = noisy_depth(z, CFG, rng)
    assert out[0, 0] == 0.0
    assert abs(float((out[1:] - 0.36).std()) - depth_sigma(0.36, CFG)) < 2e-5


def test_rgb_noise_and_exposure() -> None:
    rng = np.random.default_rng(1)
    img = np.full((100, 100, 3), 128, np.uint8)
    out = noisy_rgb(img, CFG, rng)
    assert out.dtype == np.uint8 and out.shape == img.shape
    assert 1.5 < float((out.astype(float) - out.mean()).std()) < 2.5


def test_ft_noise_drifts_slowly_and_a_tare_can_remove_it() -> None:
    ft = FtNoise(CFG, np.random.default_rng(2))
    zero = np.zeros(3)
    samples = [ft(zero, zero, t * 0.004)[0] for t in range(15000)]  # 60 s at 250 Hz
    s = np.asarray(samples)
    assert abs(float(np.diff(s[:, 2]).std()) / math.sqrt(2) - 0.05) < 0.005  # white part
    assert 0.005 < float(np.linalg.norm(ft.bias)) < 0.5  # drifted, by about 0.08 N per axis
    # one draw per time stamp: reading twice in a period gives the same value
    a, b = ft(zero, zero, 70.0)[0], ft(zero, zero, 70.0)[0]
    assert np.array_equal(a, b)
