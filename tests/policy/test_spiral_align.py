"""Spiral search geometry and the shared AlignMethod interface."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from taskctl.policy.align import AlignMethod, PolicyAlign, SpiralAlign
from taskctl.policy.spiral import SpiralSearch, spiral_waypoints


def test_pitch_between_turns() -> None:
    s = SpiralSearch(pitch=0.0005, max_radius=0.004, speed=0.002)
    for theta in (0.3, 2.0, 7.5, 20.0):
        p0 = np.array(s.offset_at_theta(theta))
        p1 = np.array(s.offset_at_theta(theta + 2 * math.pi))
        # Same direction, one turn further out: exactly one pitch apart.
        assert np.linalg.norm(p1 - p0) == pytest.approx(0.0005, rel=1e-9)
        assert np.linalg.norm(p1) - np.linalg.norm(p0) == pytest.approx(0.0005, rel=1e-9)
    assert s.theta_max == pytest.approx(2 * math.pi * 8)  # 8 turns to 4 mm
    end = np.array(s.offset_at_length(s.total_length))
    assert np.linalg.norm(end) == pytest.approx(0.004)


def test_arc_length_and_constant_speed() -> None:
    s = SpiralSearch(pitch=0.001, max_radius=0.005, speed=0.003, centre=(0.01, -0.02), phase=0.4)
    # The closed-form arc length matches a fine polyline.
    th = np.linspace(0.0, s.theta_max, 200_001)
    pts = np.array([s.offset_at_theta(t) for t in th[::100]])
    fine = np.array([s.offset_at_theta(t) for t in th])
    assert np.linalg.norm(np.diff(fine, axis=0), axis=1).sum() == pytest.approx(s.total_length, rel=1e-6)
    assert len(pts) > 100
    for length in (1e-5, 0.001, 0.01, s.total_length * 0.9):
        assert s.length_at_theta(s.theta_at_length(length)) == pytest.approx(length, rel=1e-9)
    # Equal time steps cover equal arc lengths: chords of 0.1 ms are speed * dt long.
    dt = 1e-3
    times = np.arange(0.0, s.duration, dt)
    p = np.array([s.offset_at_time(t) for t in times])
    chords = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert chords[5:].max() == pytest.approx(s.speed * dt, rel=1e-3)
    assert chords[5:].min() == pytest.approx(s.speed * dt, rel=2e-2)
    assert s.offset_at_time(0.0) == pytest.approx((0.01, -0.02))
    assert s.done(s.duration) and not s.done(0.99 * s.duration)
    assert s.offset_at_time(2 * s.duration) == pytest.approx(s.offset_at_time(s.duration))


def test_waypoints() -> None:
    w = spiral_waypoints(0.001, 0.003, 0.0002)
    assert w[0] == pytest.approx((0.0, 0.0))
    assert np.linalg.norm(w[-1]) == pytest.approx(0.003)
    seg = np.linalg.norm(np.diff(w, axis=0), axis=1)
    assert seg[3:-1].max() <= 0.0002 + 1e-12 and seg[3:-1].min() > 0.0002 * 0.95
    with pytest.raises(ValueError):
        SpiralSearch(pitch=0.0, max_radius=0.003, speed=0.001)


def test_spiral_align_walks_the_spiral_about_the_estimated_peg() -> None:
    search = SpiralSearch(pitch=0.001, max_radius=0.003, speed=0.002)
    method = SpiralAlign(search, step=0.0005)
    assert isinstance(method, AlignMethod)
    assert method.segment_time == pytest.approx(0.25)
    method.reset(None)
    pos = np.zeros(2)
    visited = [pos.copy()]
    while (d := method.next_offset(None)) is not None:
        pos += d
        visited.append(pos.copy())
    assert np.allclose(visited, search.waypoints(0.0005))
    # With an estimate of the gear's offset from the peg, the spiral centres on the peg.
    method.reset((0.002, -0.001))
    first = method.next_offset(np.zeros((4, 4, 3), np.uint8))
    assert first == pytest.approx((-0.002, 0.001))
    pos = np.array(first)
    while (d := method.next_offset(None)) is not None:
        pos += d
    assert np.linalg.norm(pos - (-0.002, 0.001)) == pytest.approx(0.003)


class _ScriptedPolicy:
    """Returns a fixed offset per call (the AlignPolicy interface)."""

    def __init__(self) -> None:
        self.calls = 0

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        self.calls += 1
        return np.array([0.001 * self.calls, -0.002])


def test_policy_align_interface() -> None:
    pol = _ScriptedPolicy()
    method = PolicyAlign(pol, max_steps=3)
    assert isinstance(method, AlignMethod)
    method.reset((0.004, 0.0))
    obs = np.zeros((8, 8, 3), np.uint8)
    got = [method.next_offset(obs) for _ in range(4)]
    assert got[:3] == [pytest.approx((0.001, -0.002)), pytest.approx((0.002, -0.002)), pytest.approx((0.003, -0.002))]
    assert got[3] is None
    method.reset(None)
    assert method.next_offset(obs) is not None
    with pytest.raises(ValueError):
        method.next_offset(None)


def test_policy_align_with_a_loaded_policy(small_grid_file: Path, tmp_path: Path) -> None:
    """A real exported policy drives PolicyAlign (untrained weights suffice for the interface)."""
    from taskctl import config as cfg
    from taskctl.policy.weights import export_policy, load_policy
    from taskctl.training.grid import load_grid
    from taskctl.training.rl import TrainConfig, _build_model

    grid = load_grid(small_grid_file)
    conf = cfg.build(TrainConfig, {"algo": "dqn", "out": str(tmp_path), "dqn": {"buffer_size": 100}})
    export_policy(_build_model(conf, grid), tmp_path)
    policy = load_policy(tmp_path)
    method = PolicyAlign(policy, max_steps=2)
    method.reset(None)
    d = method.next_offset(grid.images[0, 0])
    assert d is not None and tuple(np.round(np.array(d) * 1000).astype(int)) in {
        (-1, 0), (1, 0), (-5, 0), (5, 0), (0, -1), (0, 1), (0, -5), (0, 5)}
