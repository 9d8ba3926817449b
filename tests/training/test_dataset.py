"""Label geometry and the dataset directory format."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from taskctl.core.errors import DatasetError
from taskctl.training.dataset import (
    box_from_mask,
    load_dataset,
    parse_yolo_line,
    read_dataset_info,
    write_dataset_info,
    write_sample,
    yolo_line,
)


def test_box_from_mask_pixel_edges() -> None:
    m = np.zeros((240, 320), bool)
    m[10:21, 30:51] = True  # rows 10..20, columns 30..50
    assert box_from_mask(m) == (30.0, 10.0, 51.0, 21.0)
    m[:] = False
    m[239, 319] = True  # one corner pixel
    assert box_from_mask(m) == (319.0, 239.0, 320.0, 240.0)
    assert box_from_mask(np.zeros((5, 7), bool)) is None


def test_box_from_mask_drawn_rotated_rectangle() -> None:
    m = np.zeros((240, 320), np.uint8)
    pts = np.round(cv2.boxPoints(((160.0, 120.0), (80.0, 40.0), 20.0))).astype(np.int32)
    cv2.fillPoly(m, [pts], 1)
    x0, y0, x1, y1 = box_from_mask(m.astype(bool))  # type: ignore[misc]
    ys, xs = np.nonzero(m)
    assert (x0, y0, x1, y1) == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
    assert x0 == pts[:, 0].min() and x1 == pts[:, 0].max() + 1


@pytest.mark.parametrize("box", [(0.0, 0.0, 320.0, 240.0), (30.0, 10.0, 51.0, 21.0), (12.3, 45.6, 78.9, 100.1)])
def test_yolo_line_round_trip(box: tuple[float, float, float, float]) -> None:
    line = yolo_line(box, 320, 240)
    assert line.split()[0] == "0" and len(line.split()) == 5
    back = parse_yolo_line(line, 320, 240)
    assert np.allclose(back, box, atol=320 * 1e-6)


def test_yolo_line_rejects_bad_boxes() -> None:
    with pytest.raises(ValueError):
        yolo_line((10, 10, 5, 20), 320, 240)
    with pytest.raises(ValueError):
        yolo_line((10, 10, 330, 20), 320, 240)


def test_write_and_load(tmp_path) -> None:  # type: ignore[no-untyped-def]
    rgb = np.random.default_rng(0).integers(0, 255, (24, 32, 3), dtype=np.uint8)
    write_sample(tmp_path, "train", 0, rgb, [(3.0, 4.0, 20.0, 18.0)])
    write_sample(tmp_path, "train", 1, rgb[::-1].copy(), [])
    write_dataset_info(tmp_path, count={"train": 2}, seed=7, image_size=(32, 24))
    assert (tmp_path / "labels/train/000001.txt").read_text() == ""
    assert (tmp_path / "images/train/000000.png").is_file()
    info = read_dataset_info(tmp_path)
    assert info["seed"] == 7 and info["class_names"] == ["platform"] and info["count"] == {"train": 2, "val": 0}
    images, boxes = load_dataset(tmp_path, "train")
    assert images.shape == (2, 24, 32, 3) and images.dtype == np.uint8
    assert np.array_equal(images[0], rgb)  # PNG is lossless and RGB order is kept
    assert np.allclose(boxes[0], (3, 4, 20, 18), atol=1e-3) and np.all(np.isnan(boxes[1]))
    assert not list(tmp_path.rglob("*.tmp"))  # atomic writes leave no temp files


def _ds(tmp_path):  # type: ignore[no-untyped-def]
    rgb = np.zeros((24, 32, 3), np.uint8)
    for i in range(2):
        write_sample(tmp_path, "val", i, rgb, [(3.0, 4.0, 20.0, 18.0)])
    write_dataset_info(tmp_path, count={"val": 2}, seed=0, image_size=(32, 24))
    return tmp_path


@pytest.mark.parametrize(
    "line, words",
    [
        ("0 0.5 0.5 0.2", ["000001.txt:2", "5 fields"]),
        ("0 0.5 x 0.2 0.2", ["000001.txt:2", "non-numeric"]),
        ("3 0.5 0.5 0.2 0.2", ["000001.txt:2", "class id 3"]),
        ("0 0.95 0.5 0.2 0.2", ["000001.txt:2", "outside"]),
        ("0 0.5 0.5 0 0.2", ["000001.txt:2", "> 0"]),
    ],
)
def test_malformed_label_names_file_and_line(tmp_path, line: str, words: list[str]) -> None:  # type: ignore[no-untyped-def]
    d = _ds(tmp_path)
    (d / "labels/val/000001.txt").write_text("0 0.3 0.4 0.2 0.2\n" + line + "\n")
    with pytest.raises(DatasetError) as e:
        load_dataset(d, "val")
    msg = str(e.value)
    assert "\n" not in msg and all(w in msg for w in words), msg


def test_missing_and_corrupt_files(tmp_path) -> None:  # type: ignore[no-untyped-def]
    d = _ds(tmp_path)
    (d / "images/val/000001.png").write_bytes(b"not a png")
    with pytest.raises(DatasetError, match="000001.png: corrupt"):
        load_dataset(d, "val")
    d = _ds(tmp_path / "b")
    (d / "labels/val/000000.txt").unlink()
    with pytest.raises(DatasetError, match="000000.txt: label file missing"):
        load_dataset(d, "val")
    d = _ds(tmp_path / "c")
    (d / "images/val/000001.png").unlink()
    with pytest.raises(DatasetError, match="000001.txt: label without an image"):
        load_dataset(d, "val")
    d = _ds(tmp_path / "d")
    (d / "dataset.json").unlink()
    with pytest.raises(DatasetError, match="dataset.json: missing"):
        load_dataset(d, "val")
    d = _ds(tmp_path / "e")
    info = json.loads((d / "dataset.json").read_text())
    info["count"]["val"] = 5
    (d / "dataset.json").write_text(json.dumps(info))
    with pytest.raises(DatasetError, match="dataset.json says 5"):
        load_dataset(d, "val")
    d = _ds(tmp_path / "f")
    write_sample(d, "val", 1, np.zeros((10, 10, 3), np.uint8), [])
    with pytest.raises(DatasetError, match="000001.png: image is 10x10"):
        load_dataset(d, "val")
    d = _ds(tmp_path / "g")
    (d / "labels/val/000001.txt").write_text("0 0.3 0.4 0.2 0.2\n0 0.6 0.4 0.2 0.2\n")
    with pytest.raises(DatasetError, match="2 objects"):
        load_dataset(d, "val")
    with pytest.raises(DatasetError, match="split 'test' unknown"):
        load_dataset(d, "test")
