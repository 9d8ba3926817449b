"""Detector benchmark on procedural images: training time, held-out accuracy, latency.

``python -m taskctl.evaluation.detector_bench --work DIR [--train 2000 --val 300]`` writes a
procedural dataset (320 x 240) under DIR, trains the detector with
``configs/train/detector.yaml`` (dataset and output redirected into DIR), measures the
per-frame latency of :class:`YoloDetector.predict` (batch 1, CPU, median over 100 frames)
and prints one JSON object. Timings depend on the machine's load: the CPU time is printed
beside the wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from taskctl import config
from taskctl.perception.detector import Detector, YoloDetector
from taskctl.training.dataset import load_dataset
from taskctl.training.detector import DetectorTrainConfig, train_detector
from taskctl.training.procedural import make_dataset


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


def main(argv: Sequence[str] | None = None) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

    ap = argparse.ArgumentParser(prog="python -m taskctl.evaluation.detector_bench", description=__doc__)
    ap.add_argument("--work", type=Path, required=True, help="folder for the dataset and the model")
    ap.add_argument("--train", type=int, default=2000)
    ap.add_argument("--val", type=int, default=300)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--config", type=Path, default=Path("configs/train/detector.yaml"))
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    data, model = args.work / "data", args.work / "model"
    out: dict[str, Any] = {}
    if not (data / "dataset.json").is_file():
        t = time.perf_counter()
        make_dataset(data, args.train, args.val, seed=args.seed)
        out["generate_s"] = time.perf_counter() - t
    cfg = config.load(DetectorTrainConfig, args.config,
                      [*args.set, f"dataset={data}", f"out={model}"])
    metrics = train_detector(cfg, progress=sys.stderr.isatty())
    out["metrics"] = metrics
    images, _ = load_dataset(data, "val")
    out["latency_ms"] = latency_ms(YoloDetector(model), images)
    out["image_size"] = [int(images.shape[2]), int(images.shape[1])]
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
