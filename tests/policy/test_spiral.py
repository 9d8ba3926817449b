"""Spiral search geometry (the baseline's spiral and Align's local spirals)."""

from __future__ import annotations

import math

import numpy as np
import pytest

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


def test_waypoints_about_a_centre() -> None:
    """A spiral about an estimated peg position starts on it and ends max_radius from it."""
    search = SpiralSearch(pitch=0.001, max_radius=0.003, speed=0.002)
    about = SpiralSearch(pitch=0.001, max_radius=0.003, speed=0.002, centre=(-0.002, 0.001))
    w = about.waypoints(0.0005)
    assert w[0] == pytest.approx((-0.002, 0.001))
    assert np.linalg.norm(w[-1] - (-0.002, 0.001)) == pytest.approx(0.003)
    assert np.allclose(w, search.waypoints(0.0005) + (-0.002, 0.001), atol=1e-15)
    with pytest.raises(ValueError):
        about.waypoints(0.0)
