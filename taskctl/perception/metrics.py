"""Detector metrics: IoU, detection rate, centre and box errors (pixels)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray


def iou(a: Sequence[float] | NDArray[np.float64], b: Sequence[float] | NDArray[np.float64]) -> float:
    """Intersection over union of two boxes (x0, y0, x1, y1); 0 when either is empty."""
    ax0, ay0, ax1, ay1 = (float(v) for v in a)
    bx0, by0, bx1, by1 = (float(v) for v in b)
    iw = max(0.0, min(ax1, bx1) - max(ax0, bx0))
    ih = max(0.0, min(ay1, by1) - max(ay0, by0))
    inter = iw * ih
    union = max(0.0, ax1 - ax0) * max(0.0, ay1 - ay0) + max(0.0, bx1 - bx0) * max(0.0, by1 - by0) - inter
    return inter / union if union > 0 else 0.0


def error_stats(errors: ArrayLike) -> dict[str, float]:
    """``{mean, p95, max}`` of a set of errors (NaN for all three when there are none)."""
    e = np.asarray(errors, dtype=float).ravel()
    e = e[np.isfinite(e)]
    if e.size == 0:
        return {"mean": float("nan"), "p95": float("nan"), "max": float("nan")}
    return {"mean": float(e.mean()), "p95": float(np.percentile(e, 95)), "max": float(e.max())}


def detection_summary(pred_boxes: ArrayLike, true_boxes: ArrayLike, iou_thr: float = 0.5) -> dict[str, Any]:
    """Single-object detection metrics over N images.

    ``pred_boxes``, ``true_boxes``: (N, 4) pixel boxes, a NaN row = "no detection" /
    "no object". Returns counts, ``detection_rate`` (objects found with IoU >= ``iou_thr``),
    ``miss_rate`` (objects with no detection at all), ``false_positive_rate`` (detections on
    images without an object), ``mean_iou`` (over objects; a miss counts as 0),
    ``center_error_px`` and ``size_error_px`` stats (over detected objects; the size error
    is the larger of |dw| and |dh|).
    """
    p = np.asarray(pred_boxes, dtype=float).reshape(-1, 4)
    t = np.asarray(true_boxes, dtype=float).reshape(-1, 4)
    if p.shape != t.shape:
        raise ValueError(f"pred_boxes {p.shape} and true_boxes {t.shape} differ in shape")
    has_t = np.all(np.isfinite(t), axis=1)
    has_p = np.all(np.isfinite(p), axis=1)
    n_pos, n_neg = int(has_t.sum()), int((~has_t).sum())
    ious = np.zeros(len(t))
    for i in np.flatnonzero(has_t & has_p):
        ious[i] = iou(p[i], t[i])
    both = has_t & has_p
    pc = (p[both, :2] + p[both, 2:]) / 2.0
    tc = (t[both, :2] + t[both, 2:]) / 2.0
    size = np.max(np.abs((p[both, 2:] - p[both, :2]) - (t[both, 2:] - t[both, :2])), axis=1)
    hits = int(np.sum(ious[has_t] >= iou_thr))
    nan = float("nan")
    return {
        "n_images": int(len(t)),
        "n_objects": n_pos,
        "n_empty": n_neg,
        "iou_threshold": float(iou_thr),
        "detected": hits,
        "detection_rate": hits / n_pos if n_pos else nan,
        "miss_rate": float(np.sum(has_t & ~has_p)) / n_pos if n_pos else nan,
        "false_positive_rate": float(np.sum(~has_t & has_p)) / n_neg if n_neg else nan,
        "mean_iou": float(ious[has_t].mean()) if n_pos else nan,
        "center_error_px": error_stats(np.linalg.norm(pc - tc, axis=1)),
        "size_error_px": error_stats(size),
    }
