"""Detector training wiring, learning on procedural images, and safe weight loading."""

from __future__ import annotations

import json
import os
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from taskctl import config
from taskctl.errors import ModelError
from taskctl.io import sha256_file
from taskctl.perception.detector import (
    ArchSpec,
    Detection,
    Detector,
    TinyYolo,
    YoloDetector,
)
from taskctl.perception.metrics import detection_summary
from taskctl.training.dataset import load_dataset
from taskctl.training.detector import AugmentConfig, DetectorTrainConfig, augment, train_detector
from taskctl.training.procedural import make_dataset

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 2-epoch model on 40 procedural images (wiring only, not quality)."""
    root = tmp_path_factory.mktemp("det")
    make_dataset(root / "data", 32, 8, seed=5)
    cfg = DetectorTrainConfig(dataset=root / "data", out=root / "model", epochs=2, batch_size=8, threads=1)
    train_detector(cfg, progress=False)
    return root / "model"


def test_training_writes_weights_and_manifest(trained: Path) -> None:
    m = json.loads((trained / "manifest.json").read_text())
    assert m["format"] == "taskctl-detector/1"
    assert m["sha256"] == sha256_file(trained / "weights.safetensors")
    assert m["data"]["train_images"] == 32 and m["data"]["val_images"] == 8
    assert m["data"]["image_size"] == [320, 240]
    assert m["input_size"] == [160, 128] and m["architecture"]["input_size"] == [160, 128]
    assert m["seed"] == 0 and m["config"]["epochs"] == 2
    assert m["train_wall_time_s"] > 0
    for key in ("detection_rate", "mean_iou", "center_error_px", "false_positive_rate"):
        assert key in m["metrics"]
    assert not list(trained.glob("*.tmp")) and not list(trained.glob(".*"))


def test_weights_reload_and_predict(trained: Path) -> None:
    det = YoloDetector(trained, threshold=0.0)
    assert isinstance(det, Detector)
    rgb = np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    d = det.predict(rgb)
    assert isinstance(d, Detection) and 0.0 <= d.confidence <= 1.0
    x0, y0, x1, y1 = d.box
    assert 0 <= x0 <= x1 <= 320 and 0 <= y0 <= y1 <= 240
    # The fused inference path agrees with the training module in eval mode.
    conf, box = det.model.best(torch.from_numpy(
        __import__("cv2").resize(rgb, (160, 128), interpolation=__import__("cv2").INTER_AREA)
    ).permute(2, 0, 1)[None].float() / 255)
    assert float(conf[0]) == pytest.approx(d.confidence, abs=1e-4)
    # Boxes come back in the pixels of the frame given, whatever its size.
    d2 = det.predict(np.ascontiguousarray(np.repeat(np.repeat(rgb, 2, 0), 2, 1)))
    assert d2 is not None and d2.box[2] <= 640 and d2.box[3] <= 480
    assert YoloDetector(trained, threshold=1.0).predict(rgb) is None  # below threshold -> None


def test_training_is_deterministic(trained: Path, tmp_path: Path) -> None:
    m = json.loads((trained / "manifest.json").read_text())
    cfg = config.build(DetectorTrainConfig, {**m["config"], "out": str(tmp_path / "again")})
    train_detector(cfg, progress=False)
    assert sha256_file(tmp_path / "again" / "weights.safetensors") == m["sha256"]


def _copy(trained: Path, tmp_path: Path) -> Path:
    d = tmp_path / "m"
    shutil.copytree(trained, d)
    return d


def _one_line(exc: pytest.ExceptionInfo[ModelError], *words: str) -> None:
    msg = str(exc.value)
    assert "\n" not in msg and all(w in msg for w in words), msg


def test_missing_files(trained: Path, tmp_path: Path) -> None:
    d = _copy(trained, tmp_path)
    (d / "weights.safetensors").unlink()
    with pytest.raises(ModelError) as e:
        YoloDetector(d)
    _one_line(e, "weights.safetensors", "missing")
    (d / "manifest.json").unlink()
    with pytest.raises(ModelError) as e:
        YoloDetector(d)
    _one_line(e, "manifest.json", "missing")


def test_corrupt_weights_and_manifest(trained: Path, tmp_path: Path) -> None:
    d = _copy(trained, tmp_path)
    w = d / "weights.safetensors"
    data = bytearray(w.read_bytes())
    data[-5] ^= 0xFF
    w.write_bytes(bytes(data))
    with pytest.raises(ModelError) as e:
        YoloDetector(d)
    _one_line(e, "weights.safetensors", "sha256")
    (d / "manifest.json").write_text("{not json")
    with pytest.raises(ModelError) as e:
        YoloDetector(d)
    _one_line(e, "manifest.json", "not valid JSON")


def _rewrite(d: Path, **changes: object) -> None:
    m = json.loads((d / "manifest.json").read_text())
    m.update(changes)
    (d / "manifest.json").write_text(json.dumps(m))


def test_mismatched_architecture(trained: Path, tmp_path: Path) -> None:
    d = _copy(trained, tmp_path)
    arch = json.loads((d / "manifest.json").read_text())["architecture"]
    _rewrite(d, architecture={**arch, "widths": [8, 16, 32, 48]})
    with pytest.raises(ModelError) as e:
        YoloDetector(d)
    _one_line(e, "weights.safetensors", "architecture")
    _rewrite(d, architecture={**arch, "input_size": [150, 128]})
    with pytest.raises(ModelError) as e:
        YoloDetector(d)
    _one_line(e, "manifest.json", "invalid architecture")
    _rewrite(d, format="something-else/9")
    with pytest.raises(ModelError) as e:
        YoloDetector(d)
    _one_line(e, "manifest.json", "format")


class _Payload:
    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[object, tuple[str]]:
        return (os.mkdir, (self.marker,))


def test_crafted_pickle_is_refused_not_executed(trained: Path, tmp_path: Path) -> None:
    d = _copy(trained, tmp_path)
    marker = tmp_path / "pwned"
    blob = pickle.dumps({"backbone.0.0.weight": _Payload(str(marker))})
    (d / "weights.safetensors").write_bytes(blob)
    _rewrite(d, sha256=sha256_file(d / "weights.safetensors"))  # get past the checksum
    with pytest.raises(ModelError) as e:
        YoloDetector(d)
    _one_line(e, "weights.safetensors", "not a valid safetensors file")
    assert not marker.exists()
    # The same payload saved the torch way is refused too.
    torch.save({"x": _Payload(str(marker))}, d / "weights.safetensors")
    _rewrite(d, sha256=sha256_file(d / "weights.safetensors"))
    with pytest.raises(ModelError):
        YoloDetector(d)
    assert not marker.exists()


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


def test_arch_spec_checks() -> None:
    with pytest.raises(ValueError, match="multiples of the stride"):
        TinyYolo(ArchSpec(input_size=(100, 128)))
    spec = ArchSpec(input_size=(192, 144), widths=(8, 16, 32, 64), extra=(0, 0, 1, 1))
    out = TinyYolo(spec)(torch.zeros(1, 3, 144, 192))
    assert out.shape == (1, 5, 9, 12) and spec.grid == (12, 9)
    assert ArchSpec.from_dict(spec.to_dict()) == spec


def test_config_file_loads() -> None:
    cfg = config.load(DetectorTrainConfig, REPO / "configs/train/detector.yaml")
    assert cfg.dataset == Path("data/synth") and cfg.out == Path("taskctl/models/detector")
    assert cfg.arch().stride == 16
