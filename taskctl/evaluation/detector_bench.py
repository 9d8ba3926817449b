"""Detector benchmark on procedural images: training time, held-out accuracy, latency.

``taskctl bench detector --work DIR [--train 2000 --val 300]`` writes a procedural dataset
(320 x 240) under DIR, trains the detector with ``configs/train/detector.yaml`` (dataset and
output redirected into DIR), measures the per-frame latency of :class:`YoloDetector.predict` (batch 1, CPU, median over 100 frames)
and prints one JSON object. Timings depend on the machine's load: the CPU time is printed
beside the wall time.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from taskctl.core import config
from taskctl.perception.detector import Detector, YoloDetector
from taskctl.training.dataset import load_dataset
from taskctl.training.procedural import make_dataset
from taskctl.training.train_detector import DetectorTrainConfig, train_detector

#: The detector's training config.
DEFAULT_CONFIG = Path("configs/train/detector.yaml")


def latency_ms(detector: Detector, images: NDArray[np.uint8], n: int = 100, warmup: int = 10) -> dict[str, float]:
    """Per-frame ``predict`` latency (ms): median, p95 and max over ``n`` frames after ``warmup``."""
    times = []
    for i in range(warmup + n):
        im = images[i % len(images)]
        t = time.perf_counter()
        detector.predict(im)
        if i >= warmup:
            times.append((time.perf_counter() - t) * 1e3)
    a = np.asarray(times)
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def bench_detector(work: Path, train: int = 2000, val: int = 300, seed: int = 1,
                   config_path: Path = DEFAULT_CONFIG, overrides: Sequence[str] = (),
                   progress: bool = False) -> dict[str, Any]:
    """Generate (once) the procedural dataset under ``work``, train on it, measure the latency.

    Returns the generation time (when it ran), the training metrics, the latency (ms) and the
    image size (width, height).
    """
    data, model = work / "data", work / "model"
    out: dict[str, Any] = {}
    if not (data / "dataset.json").is_file():
        t = time.perf_counter()
        make_dataset(data, train, val, seed=seed)
        out["generate_s"] = time.perf_counter() - t
    cfg = config.load(DetectorTrainConfig, config_path, [*overrides, f"dataset={data}", f"out={model}"])
    metrics = train_detector(cfg, progress=progress)
    out["metrics"] = metrics
    images, _ = load_dataset(data, "val")
    out["latency_ms"] = latency_ms(YoloDetector(model), images)
    out["image_size"] = [int(images.shape[2]), int(images.shape[1])]
    return out
