"""Detector metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from taskctl.perception.metrics import detection_summary, error_stats, iou


def test_iou() -> None:
    assert iou((0, 0, 10, 10), (0, 0, 10, 10)) == 1.0
    assert iou((0, 0, 10, 10), (10, 0, 20, 10)) == 0.0
    assert iou((0, 0, 10, 10), (5, 0, 15, 10)) == pytest.approx(50 / 150)
    assert iou((0, 0, 10, 10), (2, 2, 4, 4)) == pytest.approx(4 / 100)
    assert iou((0, 0, 0, 10), (0, 0, 0, 10)) == 0.0


def test_error_stats() -> None:
    s = error_stats(np.arange(101.0))
    assert s == {"mean": 50.0, "p95": 95.0, "max": 100.0}
    assert all(math.isnan(v) for v in error_stats([]).values())


def test_detection_summary() -> None:
    nan = [np.nan] * 4
    true = np.array([[0, 0, 10, 10], [0, 0, 10, 10], [0, 0, 10, 10], nan, nan], float)
    pred = np.array([[0, 0, 10, 10], [3, 4, 13, 14], nan, [1, 1, 5, 5], nan], float)
    s = detection_summary(pred, true, 0.5)
    assert (s["n_images"], s["n_objects"], s["n_empty"]) == (5, 3, 2)
    assert s["detected"] == 1  # the shifted box has IoU 42/158 < 0.5
    assert s["detection_rate"] == pytest.approx(1 / 3)
    assert s["miss_rate"] == pytest.approx(1 / 3)
    assert s["false_positive_rate"] == pytest.approx(0.5)
    assert s["mean_iou"] == pytest.approx((1 + 42 / 158 + 0) / 3)
    assert s["center_error_px"]["max"] == pytest.approx(5.0)
    assert s["center_error_px"]["mean"] == pytest.approx(2.5)
    with pytest.raises(ValueError):
        detection_summary(pred[:2], true)
