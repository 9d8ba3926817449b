"""The detector at run time: trained_detector weights reload and predict; missing, corrupt, mismatched
or crafted weight files are one-line ModelErrors; the architecture's checks."""

from __future__ import annotations

import json
import os
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from taskctl.core.errors import ModelError
from taskctl.core.io import sha256_file
from taskctl.perception.detector import (
    ArchSpec,
    Detection,
    Detector,
    TinyYolo,
    YoloDetector,
)


def test_weights_reload_and_predict(trained_detector: Path) -> None:
    det = YoloDetector(trained_detector, threshold=0.0)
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
    assert YoloDetector(trained_detector, threshold=1.0).predict(rgb) is None  # below threshold -> None


def _copy(trained_detector: Path, tmp_path: Path) -> Path:
    d = tmp_path / "m"
    shutil.copytree(trained_detector, d)
    return d


def _one_line(exc: pytest.ExceptionInfo[ModelError], *words: str) -> None:
    msg = str(exc.value)
    assert "\n" not in msg and all(w in msg for w in words), msg


def test_missing_files(trained_detector: Path, tmp_path: Path) -> None:
    d = _copy(trained_detector, tmp_path)
    (d / "weights.safetensors").unlink()
    with pytest.raises(ModelError) as e:
        YoloDetector(d)
    _one_line(e, "weights.safetensors", "missing")
    (d / "manifest.json").unlink()
    with pytest.raises(ModelError) as e:
        YoloDetector(d)
    _one_line(e, "manifest.json", "missing")


def test_corrupt_weights_and_manifest(trained_detector: Path, tmp_path: Path) -> None:
    d = _copy(trained_detector, tmp_path)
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


def test_mismatched_architecture(trained_detector: Path, tmp_path: Path) -> None:
    d = _copy(trained_detector, tmp_path)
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


def test_crafted_pickle_is_refused_not_executed(trained_detector: Path, tmp_path: Path) -> None:
    d = _copy(trained_detector, tmp_path)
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


def test_arch_spec_checks() -> None:
    with pytest.raises(ValueError, match="multiples of the stride"):
        TinyYolo(ArchSpec(input_size=(100, 128)))
    spec = ArchSpec(input_size=(192, 144), widths=(8, 16, 32, 64), extra=(0, 0, 1, 1))
    out = TinyYolo(spec)(torch.zeros(1, 3, 144, 192))
    assert out.shape == (1, 5, 9, 12) and spec.grid == (12, 9)
    assert ArchSpec.from_dict(spec.to_dict()) == spec
