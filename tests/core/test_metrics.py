"""The paper's metrics on hand-made trajectories."""

from __future__ import annotations

import numpy as np
import pytest

from taskctl.core.metrics import (
    Trial,
    ats,
    path_length,
    success_rate,
    time_stats,
    traveling_score,
)


def test_traveling_score() -> None:
    assert traveling_score([(0.003, 0.004), (0.0, 0.0)]) == pytest.approx(1.0)
    # Manhattan 3-4-5: L = 7 mm, straight 5 mm.
    assert traveling_score([(0.003, 0.004), (0.0, 0.004), (0.0, 0.0)]) == pytest.approx(1.4)
    # Overshoot and back: 2 + 1 + 1 along x from 2 mm.
    assert traveling_score([(0.002, 0.0), (-0.001, 0.0), (0.0, 0.0)], (0.0, 0.0)) == pytest.approx(2.0)
    # A non-origin target.
    assert traveling_score([(1.0, 1.0), (1.0, 3.0), (4.0, 3.0)], (4.0, 3.0)) == pytest.approx(5 / np.hypot(3, 2))
    with pytest.raises(ValueError):
        traveling_score([(0.0, 0.0), (0.001, 0.0)])
    assert path_length([(0, 0)]) == 0.0


def test_ats_and_success_rate() -> None:
    trials = [
        Trial(success=True, path_xy=[(0.003, 0.004), (0.0, 0.0)]),
        Trial(success=True, path_xy=[(0.003, 0.004), (0.0, 0.004), (0.0, 0.0)]),
        Trial(success=False, path_xy=[(0.003, 0.004), (0.1, 0.1)]),
        {"success": True, "path_xy": [(0.0, 0.002), (0.001, 0.001), (0.0, 0.0)]},
    ]
    assert ats(trials) == pytest.approx((1.0 + 1.4 + np.sqrt(2)) / 3)
    assert success_rate(trials) == pytest.approx(0.75)
    assert success_rate([True, False, False, False]) == 0.25
    assert ats([Trial(success=False, path_xy=[(1.0, 0.0)])]) is None
    with pytest.raises(ValueError):
        success_rate([])


def test_time_stats() -> None:
    times = np.arange(1.0, 101.0)
    s = time_stats(times, seed=1)
    assert s["n"] == 100 and s["mean"] == pytest.approx(50.5) and s["median"] == pytest.approx(50.5)
    assert s["p95"] == pytest.approx(95.05)
    # Bootstrap CI of the mean: about mean +- 1.96 * sd / sqrt(n) = 50.5 +- 5.66.
    assert s["ci95_low"] < 50.5 < s["ci95_high"]
    assert s["ci95_low"] == pytest.approx(50.5 - 5.66, abs=0.8)
    assert s["ci95_high"] == pytest.approx(50.5 + 5.66, abs=0.8)
    assert time_stats(times, seed=1) == s  # seeded
    assert time_stats(times, seed=2) != s
    one = time_stats([6.0])
    assert one["ci95_low"] == one["ci95_high"] == one["mean"] == 6.0
    with pytest.raises(ValueError):
        time_stats([])
    with pytest.raises(ValueError):
        time_stats([1.0, float("nan")])


def test_wilson_interval_matches_the_textbook_values() -> None:
    from taskctl.core.metrics import wilson_interval

    lo, hi = wilson_interval(10, 25)
    assert abs(lo - 0.2340) < 1e-3 and abs(hi - 0.5926) < 1e-3
    lo, hi = wilson_interval(20, 20)
    assert abs(lo - 0.8389) < 1e-3 and hi == 1.0  # 20/20 cannot show more than ~84 %
    assert wilson_interval(0, 10)[0] == 0.0
    with pytest.raises(ValueError):
        wilson_interval(3, 2)
