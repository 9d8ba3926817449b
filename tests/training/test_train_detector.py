"""Detector training: the weights and manifest it writes, determinism, augmentation, learning
on procedural images, its config file, and ``taskctl train detector`` through the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from taskctl.cli import main
from taskctl.core import config
from taskctl.core.io import sha256_file
from taskctl.perception.detector import YoloDetector
from taskctl.perception.metrics import detection_summary
from taskctl.training.dataset import load_dataset
from taskctl.training.procedural import make_dataset
from taskctl.training.synth import SynthConfig, synthesize
from taskctl.training.train_detector import (
    AugmentConfig,
    DetectorTrainConfig,
    augment,
    train_detector,
)


def test_training_writes_weights_and_manifest(trained_detector: Path) -> None:
    m = json.loads((trained_detector / "manifest.json").read_text())
    assert m["format"] == "taskctl-detector/1"
    assert m["sha256"] == sha256_file(trained_detector / "weights.safetensors")
    assert m["data"]["train_images"] == 32 and m["data"]["val_images"] == 8
    assert m["data"]["image_size"] == [320, 240]
    assert m["input_size"] == [160, 128] and m["architecture"]["input_size"] == [160, 128]
    assert m["seed"] == 0 and m["config"]["epochs"] == 2
    assert m["train_wall_time_s"] > 0
    for key in ("detection_rate", "mean_iou", "center_error_px", "false_positive_rate"):
        assert key in m["metrics"]
    assert not list(trained_detector.glob("*.tmp")) and not list(trained_detector.glob(".*"))


def test_training_is_deterministic(trained_detector: Path, tmp_path: Path) -> None:
    m = json.loads((trained_detector / "manifest.json").read_text())
    cfg = config.build(DetectorTrainConfig, {**m["config"], "out": str(tmp_path / "again")})
    train_detector(cfg, progress=False)
    assert sha256_file(tmp_path / "again" / "weights.safetensors") == m["sha256"]


def test_augment_moves_boxes_with_the_image() -> None:
    """A white box on black stays labelled where it is after flips / shifts / zoom."""
    gen = torch.Generator().manual_seed(0)
    x = torch.zeros(16, 3, 96, 128)
    x[:, :, 30:60, 40:90] = 1.0  # box px (40, 30, 90, 60)
    boxes = torch.tensor([[65 / 128, 45 / 96, 50 / 128, 30 / 96]]).repeat(16, 1)
    cfg = AugmentConfig(hsv_h=0.0, hsv_s=0.0, hsv_v=0.0, noise=0.0, translate=0.1, scale=0.15)
    xa, ba = augment(x, boxes, cfg, gen)
    for i in range(16):
        if not torch.isfinite(ba[i]).all():
            continue
        m = xa[i, 0] > 0.5
        ys, xs = torch.nonzero(m, as_tuple=True)
        cx, cy = (xs.float().mean() + 0.5) / 128, (ys.float().mean() + 0.5) / 96
        assert abs(float(cx - ba[i, 0])) < 0.02 and abs(float(cy - ba[i, 1])) < 0.02
        assert abs(float((xs.max() - xs.min() + 1) / 128 - ba[i, 2])) < 0.03


def test_detector_learns_procedural_platforms(tmp_path: Path) -> None:
    """A short run on small procedural images reaches a useful held-out IoU."""
    make_dataset(tmp_path / "data", 320, 60, seed=11, width=160, height=120)
    cfg = DetectorTrainConfig(
        dataset=tmp_path / "data", out=tmp_path / "model", input_size=(96, 80),
        epochs=20, batch_size=16, lr=4e-3, threads=1, seed=1,
    )
    metrics = train_detector(cfg, progress=False)
    assert metrics["mean_iou"] > 0.6, metrics
    assert metrics["detection_rate"] > 0.7, metrics
    # The saved model reproduces the held-out numbers through YoloDetector.predict.
    det = YoloDetector(tmp_path / "model", threshold=0.5)
    images, boxes = load_dataset(tmp_path / "data", "val")
    pred = np.full_like(boxes, np.nan)
    for i, im in enumerate(images):
        d = det.predict(im)
        if d is not None:
            pred[i] = d.box
    again = detection_summary(pred, boxes)
    assert again["mean_iou"] == pytest.approx(metrics["mean_iou"], abs=0.02)


REPO = Path(__file__).resolve().parents[2]


def test_config_file_loads() -> None:
    cfg = config.load(DetectorTrainConfig, REPO / "configs/train/detector.yaml")
    assert cfg.dataset == Path("data/synth") and cfg.out == Path("taskctl/models/detector")
    assert cfg.arch().stride == 16


def test_train_detector_one_epoch_through_the_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = tmp_path / "data"
    synthesize(SynthConfig(count=10, seed=3, val_frac=0.3, width=160, height=120), data, progress=False)
    model = tmp_path / "model"
    rc = main(["train", "detector", "--set", "epochs=1", "--set", f"dataset={data}", "--set", f"out={model}",
               "--set", "batch_size=4", "--set", "input_size=[64, 48]", "--no-progress"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "held-out (3 images)" in printed and "detection rate" in printed
    manifest = json.loads((model / "manifest.json").read_text())
    assert manifest["data"]["train_images"] == 7 and manifest["data"]["val_images"] == 3
    assert YoloDetector(model).spec.input_size == (64, 48)
