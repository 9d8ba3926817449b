"""The detector's dataset directory: YOLO-format images and labels.

Layout (written by ``taskctl synth``, read by ``taskctl train detector``)::

    DIR/dataset.json                    format, counts, seed, image size, classes, generator
    DIR/images/{train,val}/NNNNNN.png   RGB, all the same size
    DIR/labels/{train,val}/NNNNNN.txt   one line per object: ``class cx cy w h``

Label lines follow the YOLO text format: the class id (``0`` = ``platform``, the only
class) and the box centre and size normalised by the image width / height, in the
pixel-edge convention (the image spans [0, W] x [0, H]; a box ``(x0, y0, x1, y1)`` covers
columns x0 .. x1 - 1 and rows y0 .. y1 - 1). An empty label file means "no platform in
view"; the detector expects at most one platform per image.

Boxes inside the code are ``(x0, y0, x1, y1)`` in pixels, float, pixel-edge convention.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from taskctl.core.errors import DatasetError
from taskctl.core.io import atomic_write_bytes, atomic_write_text

#: Written in ``dataset.json``; a reader refuses any other value.
FORMAT = "taskctl-yolo/1"
CLASS_NAMES: tuple[str, ...] = ("platform",)
SPLITS: tuple[str, ...] = ("train", "val")
INDEX_DIGITS = 6

Box = tuple[float, float, float, float]

_NAME = re.compile(rf"^\d{{{INDEX_DIGITS}}}$")


def box_from_mask(mask: NDArray[np.bool_]) -> Box | None:
    """Tight box of a boolean segmentation mask (H, W), pixel-edge convention.

    Returns ``(x0, y0, x1, y1)`` with ``x1 = last column + 1`` and ``y1 = last row + 1``,
    or ``None`` when the mask is empty.
    """
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 2:
        raise ValueError(f"mask must be 2-D (H, W), got shape {m.shape}")
    cols = np.flatnonzero(m.any(axis=0))
    if cols.size == 0:
        return None
    rows = np.flatnonzero(m.any(axis=1))
    return (float(cols[0]), float(rows[0]), float(cols[-1] + 1), float(rows[-1] + 1))


def _check_box(box: Sequence[float], w: int, h: int) -> Box:
    if len(box) != 4:
        raise ValueError(f"a box is (x0, y0, x1, y1), got {box!r}")
    x0, y0, x1, y1 = (float(v) for v in box)
    if not all(math.isfinite(v) for v in (x0, y0, x1, y1)):
        raise ValueError(f"box {box!r} is not finite")
    if not (0.0 <= x0 < x1 <= w and 0.0 <= y0 < y1 <= h):
        raise ValueError(f"box {box!r} is empty or outside the {w}x{h} image")
    return (x0, y0, x1, y1)


def yolo_line(box: Sequence[float], w: int, h: int, class_id: int = 0) -> str:
    """One YOLO label line ``class cx cy w h`` (normalised, 6 decimals) for a pixel box."""
    x0, y0, x1, y1 = _check_box(box, w, h)
    cx, cy = (x0 + x1) / 2.0 / w, (y0 + y1) / 2.0 / h
    bw, bh = (x1 - x0) / w, (y1 - y0) / h
    return f"{class_id} {cx:.6f} {cy:.6f} {bw:.6f} {bh:.6f}"


def parse_yolo_line(line: str, w: int, h: int, *, where: str = "label") -> Box:
    """Pixel box of one YOLO label line; a malformed line raises DatasetError naming ``where``."""
    parts = line.split()
    if len(parts) != 5:
        raise DatasetError(f"{where}: expected 'class cx cy w h' (5 fields), got {line.strip()!r}")
    try:
        cls = int(parts[0])
        cx, cy, bw, bh = (float(p) for p in parts[1:])
    except ValueError:
        raise DatasetError(f"{where}: non-numeric field in {line.strip()!r}") from None
    if cls < 0 or cls >= len(CLASS_NAMES):
        raise DatasetError(
            f"{where}: class id {cls} unknown; allowed: "
            + ", ".join(f"{i} ({n})" for i, n in enumerate(CLASS_NAMES))
        )
    vals = (cx, cy, bw, bh)
    if not all(math.isfinite(v) for v in vals) or not (bw > 0 and bh > 0):
        raise DatasetError(f"{where}: box size must be finite and > 0, got {line.strip()!r}")
    eps = 1e-4  # 6-decimal rounding
    if cx - bw / 2 < -eps or cy - bh / 2 < -eps or cx + bw / 2 > 1 + eps or cy + bh / 2 > 1 + eps:
        raise DatasetError(f"{where}: box extends outside the image: {line.strip()!r}")
    x0 = max(0.0, (cx - bw / 2) * w)
    y0 = max(0.0, (cy - bh / 2) * h)
    x1 = min(float(w), (cx + bw / 2) * w)
    y1 = min(float(h), (cy + bh / 2) * h)
    return (x0, y0, x1, y1)


def read_labels(path: str | Path, w: int, h: int) -> list[Box]:
    """All boxes in one label file (empty list for an empty file)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DatasetError(f"{p}: label file missing; every image needs one (empty = no object)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{p}: cannot read label file ({exc.__class__.__name__})") from None
    boxes = []
    for n, line in enumerate(text.splitlines(), start=1):
        if line.strip():
            boxes.append(parse_yolo_line(line, w, h, where=f"{p}:{n}"))
    return boxes


def sample_paths(dir: str | Path, split: str, index: int) -> tuple[Path, Path]:
    """(image path, label path) of sample ``index`` in ``split``."""
    if split not in SPLITS:
        raise DatasetError(f"split {split!r} unknown; allowed: {', '.join(SPLITS)}")
    if not 0 <= index < 10**INDEX_DIGITS:
        raise DatasetError(f"sample index {index} out of range 0..{10**INDEX_DIGITS - 1}")
    d = Path(dir)
    name = f"{index:0{INDEX_DIGITS}d}"
    return d / "images" / split / f"{name}.png", d / "labels" / split / f"{name}.txt"


def write_sample(
    dir: str | Path,
    split: str,
    index: int,
    rgb: NDArray[np.uint8],
    boxes: Sequence[Sequence[float]] = (),
) -> tuple[Path, Path]:
    """Write one image (PNG, RGB uint8 H x W x 3) and its label file, each atomically.

    ``boxes`` are platform boxes ``(x0, y0, x1, y1)`` in pixels (pixel-edge convention);
    none = an empty label file. The label is written after the image, so a label file
    never names a missing image.
    """
    img = np.asarray(rgb)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"rgb must be uint8 (H, W, 3), got {img.dtype} {img.shape}")
    h, w = img.shape[:2]
    lines = [yolo_line(b, w, h) for b in boxes]
    img_path, lbl_path = sample_paths(dir, split, index)
    ok, png = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    if not ok:
        raise DatasetError(f"{img_path}: PNG encoding failed")
    atomic_write_bytes(img_path, png.tobytes())
    atomic_write_bytes(lbl_path, "".join(line + "\n" for line in lines).encode("utf-8"))
    return img_path, lbl_path


def write_dataset_info(
    dir: str | Path,
    *,
    count: Mapping[str, int],
    seed: int,
    image_size: tuple[int, int],
    generator: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``DIR/dataset.json`` atomically; ``image_size`` is (width, height) in pixels."""
    for s in count:
        if s not in SPLITS:
            raise ValueError(f"count has unknown split {s!r}; allowed: {', '.join(SPLITS)}")
    info = {
        "format": FORMAT,
        "count": {s: int(count.get(s, 0)) for s in SPLITS},
        "seed": int(seed),
        "image_size": {"width": int(image_size[0]), "height": int(image_size[1])},
        "class_names": list(CLASS_NAMES),
        "generator": dict(generator or {}),
    }
    path = Path(dir) / "dataset.json"
    atomic_write_text(path, json.dumps(info, indent=2, sort_keys=True) + "\n")
    return path


def read_dataset_info(dir: str | Path) -> dict[str, Any]:
    """Read and check ``DIR/dataset.json``."""
    path = Path(dir) / "dataset.json"
    if not path.is_file():
        raise DatasetError(f"{path}: missing; create the dataset with `taskctl synth` first")
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: not valid JSON ({exc.__class__.__name__})") from None
    if not isinstance(info, dict) or info.get("format") != FORMAT:
        got = info.get("format") if isinstance(info, dict) else None
        raise DatasetError(f"{path}: format {got!r} is not {FORMAT!r}")
    try:
        size = info["image_size"]
        w, h = int(size["width"]), int(size["height"])
        counts = {s: int(info["count"][s]) for s in SPLITS}
        names = list(info["class_names"])
    except (KeyError, TypeError, ValueError) as exc:
        raise DatasetError(f"{path}: missing or malformed key {exc}") from None
    if w <= 0 or h <= 0:
        raise DatasetError(f"{path}: image_size must be positive, got {w}x{h}")
    if names != list(CLASS_NAMES):
        raise DatasetError(f"{path}: class_names {names} must be {list(CLASS_NAMES)}")
    info["image_size"] = {"width": w, "height": h}
    info["count"] = counts
    return info


def read_image(path: str | Path) -> NDArray[np.uint8]:
    """One RGB image (H, W, 3) uint8; missing or undecodable files raise DatasetError."""
    p = Path(path)
    try:
        raw = np.fromfile(p, dtype=np.uint8)
    except FileNotFoundError:
        raise DatasetError(f"{p}: image missing") from None
    except OSError as exc:
        raise DatasetError(f"{p}: cannot read image ({exc.__class__.__name__})") from None
    bgr = cv2.imdecode(raw, cv2.IMREAD_COLOR) if raw.size else None
    if bgr is None:
        raise DatasetError(f"{p}: corrupt or not an image; regenerate the dataset")
    return np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))


def load_dataset(dir: str | Path, split: str) -> tuple[NDArray[np.uint8], NDArray[np.float64]]:
    """All samples of ``split``: images (N, H, W, 3) uint8 and boxes (N, 4) pixels.

    A row of NaN in ``boxes`` means "no platform in this image". Missing, corrupt,
    mismatched or malformed files raise DatasetError naming the file (and line).
    """
    d = Path(dir)
    info = read_dataset_info(d)
    w, h = info["image_size"]["width"], info["image_size"]["height"]
    if split not in SPLITS:
        raise DatasetError(f"split {split!r} unknown; allowed: {', '.join(SPLITS)}")
    img_dir, lbl_dir = d / "images" / split, d / "labels" / split
    if not img_dir.is_dir():
        raise DatasetError(f"{img_dir}: missing image folder of split {split!r}")
    names = sorted(p.stem for p in img_dir.glob("*.png"))
    bad = [n for n in names if not _NAME.match(n)]
    if bad:
        raise DatasetError(f"{img_dir / (bad[0] + '.png')}: name must be {INDEX_DIGITS} digits")
    if lbl_dir.is_dir():
        orphans = sorted({p.stem for p in lbl_dir.glob("*.txt")} - set(names))
        if orphans:
            raise DatasetError(f"{lbl_dir / (orphans[0] + '.txt')}: label without an image")
    expected = info["count"][split]
    if len(names) != expected:
        raise DatasetError(
            f"{img_dir}: {len(names)} images, but dataset.json says {expected}; "
            "the dataset is incomplete, regenerate it"
        )
    images = np.empty((len(names), h, w, 3), dtype=np.uint8)
    boxes = np.full((len(names), 4), np.nan)
    for i, name in enumerate(names):
        ip = img_dir / f"{name}.png"
        img = read_image(ip)
        if img.shape != (h, w, 3):
            raise DatasetError(
                f"{ip}: image is {img.shape[1]}x{img.shape[0]}, dataset.json says {w}x{h}"
            )
        images[i] = img
        lp = lbl_dir / f"{name}.txt"
        found = read_labels(lp, w, h)
        if len(found) > 1:
            raise DatasetError(
                f"{lp}: {len(found)} objects; the platform detector expects at most one per image"
            )
        if found:
            boxes[i] = found[0]
    return images, boxes
