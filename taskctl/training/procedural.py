"""Procedural platform images: a fast stand-in for the rendered dataset.

Used by the tests and the detector benchmark: a textured, slightly rotated rectangle
(the "platform", with a disc and a dark peg like the real part) on a noisy table texture,
with random lighting, sensor noise and distractor shapes that are not platforms. The box is
the tight pixel-edge box of the platform's mask (:func:`box_from_mask`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from taskctl.training.dataset import Box, box_from_mask, write_dataset_info, write_sample


def _texture(rng: np.random.Generator, h: int, w: int, base: NDArray[np.float64], amp: float) -> NDArray[np.float64]:
    """Smooth coloured noise around ``base`` (RGB in [0, 255])."""
    gh, gw = max(2, h // 16), max(2, w // 16)
    low = cv2.resize(rng.normal(0.0, 1.0, (gh, gw, 3)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    fine = rng.normal(0.0, 0.5, (h, w, 3))
    return base[None, None, :] + amp * (low + fine)


def render(
    rng: np.random.Generator,
    width: int = 320,
    height: int = 240,
    p_empty: float = 0.1,
    n_distractors: tuple[int, int] = (0, 3),
) -> tuple[NDArray[np.uint8], Box | None]:
    """One RGB image (height, width, 3) and its platform box (or None when absent)."""
    h, w = height, width
    img = _texture(rng, h, w, rng.uniform(60, 200, 3), rng.uniform(5, 25))
    # Distractors: discs and rectangles of other colours, possibly overlapping the platform.
    for _ in range(int(rng.integers(n_distractors[0], n_distractors[1] + 1))):
        colour = tuple(float(c) for c in rng.uniform(0, 255, 3))
        c = (int(rng.uniform(0, w)), int(rng.uniform(0, h)))
        if rng.random() < 0.5:
            cv2.circle(img, c, int(rng.uniform(0.03, 0.12) * w), colour, -1)
        else:
            sz = (rng.uniform(0.03, 0.15) * w, rng.uniform(0.03, 0.15) * w)
            pts = cv2.boxPoints((c, sz, float(rng.uniform(0, 90))))
            cv2.fillPoly(img, [np.round(pts).astype(np.int32)], colour)
    box: Box | None = None
    if rng.random() >= p_empty:
        pw = rng.uniform(0.15, 0.45) * w
        ph = pw * rng.uniform(0.6, 1.0)
        cx = rng.uniform(0.5 * pw, w - 0.5 * pw)
        cy = rng.uniform(0.5 * ph, h - 0.5 * ph)
        angle = float(rng.uniform(-12, 12))
        pts = np.round(cv2.boxPoints(((cx, cy), (pw, ph), angle))).astype(np.int32)
        mask = np.zeros((h, w), np.uint8)
        cv2.fillPoly(mask, [pts], 1)
        plate = _texture(rng, h, w, np.array([170.0, 175.0, 185.0]) * rng.uniform(0.7, 1.15), 6.0)
        m = mask.astype(bool)
        img[m] = plate[m]
        # The mounted gear (a disc with a darker rim) and the peg.
        r = int(0.22 * min(pw, ph))
        gc = (int(cx - 0.15 * pw), int(cy))
        cv2.circle(img, gc, r, (200.0, 170.0, 90.0), -1)
        cv2.circle(img, gc, r, (120.0, 100.0, 60.0), max(1, r // 6))
        cv2.circle(img, (int(cx + 0.2 * pw), int(cy)), max(2, r // 3), (40.0, 40.0, 45.0), -1)
        box = box_from_mask(m)
    # Lighting gradient and sensor noise.
    yy, xx = np.mgrid[0:h, 0:w]
    g = 1.0 + rng.uniform(-0.25, 0.25) * (xx / w - 0.5) + rng.uniform(-0.25, 0.25) * (yy / h - 0.5)
    img = img * g[..., None] * rng.uniform(0.7, 1.2) + rng.normal(0.0, rng.uniform(1, 6), img.shape)
    return np.clip(img, 0, 255).astype(np.uint8), box


def make_dataset(
    dir: str | Path,
    n_train: int,
    n_val: int,
    seed: int = 0,
    width: int = 320,
    height: int = 240,
    p_empty: float = 0.1,
    progress: Callable[[int], None] | None = None,
) -> Path:
    """Write a procedural dataset in the :mod:`taskctl.training.dataset` format."""
    rng = np.random.default_rng(seed)
    d = Path(dir)
    k = 0
    for split, n in (("train", n_train), ("val", n_val)):
        for i in range(n):
            rgb, box = render(rng, width, height, p_empty)
            write_sample(d, split, i, rgb, [] if box is None else [box])
            k += 1
            if progress is not None:
                progress(k)
    write_dataset_info(
        d,
        count={"train": n_train, "val": n_val},
        seed=seed,
        image_size=(width, height),
        generator={"kind": "procedural", "p_empty": p_empty},
    )
    return d
