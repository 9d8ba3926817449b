"""Training the platform detector (:class:`~taskctl.perception.detector.TinyYolo`).

YOLO-style loss: binary cross-entropy on the objectness of every grid cell, with only the
cell holding the true box centre positive (all negative on an empty image), plus a box
loss on that responsible cell: ``1 - GIoU`` and L1 on the decoded, normalised
(cx, cy, w, h). AdamW, linear warm-up then cosine decay, one step per batch. Augmentation
runs batched in torch: flips, HSV-style colour jitter, small translate / scale (boxes
moved with the image) and Gaussian noise.

:func:`train_detector` writes ``weights.safetensors`` and ``manifest.json`` (config,
seed, data size, held-out metrics, sha256, architecture, wall time) atomically.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from tqdm import tqdm

from taskctl.core import config
from taskctl.core.errors import DatasetError
from taskctl.core.io import atomic_write_bytes, atomic_write_text, safetensors_bytes
from taskctl.perception.detector import (
    MANIFEST_FILE,
    MANIFEST_FORMAT,
    WEIGHTS_FILE,
    ArchSpec,
    TinyYolo,
    cxcywh_to_xyxy,
    preprocess,
)
from taskctl.perception.metrics import detection_summary
from taskctl.training.dataset import load_dataset

#: Augmented boxes keeping less than this fraction of their area in view become "no object".
MIN_VISIBLE = 0.5


@dataclass(frozen=True, kw_only=True)
class AugmentConfig:
    """Training-time augmentation (each applied per image with fresh random draws)."""

    flip: bool = True  # horizontal and vertical flips, each with probability 0.5
    hsv_h: float = config.nonnegative(0.02)  # hue shift amplitude, fraction of a turn
    hsv_s: float = config.nonnegative(0.5)  # saturation gain amplitude (gain in 1 +- s)
    hsv_v: float = config.nonnegative(0.3)  # value (brightness) gain amplitude
    translate: float = config.nonnegative(0.1)  # shift amplitude, fraction of the image size
    scale: float = config.nonnegative(0.15)  # zoom amplitude (zoom in 1 +- scale)
    noise: float = config.nonnegative(0.03)  # max std of additive Gaussian noise, in [0, 1] units

    def validate(self) -> None:
        if self.scale >= 1.0:
            raise ValueError(f"augment.scale must be < 1, got {self.scale}")
        if self.translate > 0.5:
            raise ValueError(f"augment.translate must be <= 0.5, got {self.translate}")


@dataclass(frozen=True, kw_only=True)
class DetectorTrainConfig:
    """``configs/train/detector.yaml``. Paths are relative to the working directory."""

    dataset: Path = Path("data/synth")  # dataset dir (see taskctl.training.dataset)
    out: Path = Path("taskctl/models/detector")  # weights + manifest go here
    input_size: tuple[int, int] = (160, 128)  # network input (width, height), px
    widths: tuple[int, ...] = (8, 16, 32, 64)  # channels of each stride-2 stage
    extra: tuple[int, ...] = (0, 1, 1, 1)  # extra stride-1 convs per stage
    anchor: tuple[float, float] = (0.3, 0.3)  # prior box (w, h), fraction of the image
    epochs: int = config.positive(12)
    batch_size: int = config.positive(32)
    lr: float = config.positive(3e-3)  # peak AdamW learning rate
    weight_decay: float = config.nonnegative(5e-4)
    warmup_frac: float = config.nonnegative(0.03)  # fraction of the steps spent warming up
    box_l1_weight: float = config.nonnegative(5.0)  # weight of L1 relative to 1 - GIoU
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    threshold: float = 0.5  # confidence threshold for the held-out metrics
    seed: int = 0
    threads: int = config.positive(1)  # torch intra-op threads (1 beat 2 on the shared 2-core box)

    def arch(self) -> ArchSpec:
        return ArchSpec(input_size=self.input_size, widths=self.widths, extra=self.extra, anchor=self.anchor)

    def validate(self) -> None:
        self.arch().validate()
        self.augment.validate()
        if not 0.0 <= self.threshold <= 1.0:
            raise ValueError(f"threshold must be in [0, 1], got {self.threshold}")
        if self.warmup_frac >= 1.0:
            raise ValueError(f"warmup_frac must be < 1, got {self.warmup_frac}")


# -- data ---------------------------------------------------------------------------------

def prepare(images: NDArray[np.uint8], boxes: NDArray[np.float64], spec: ArchSpec) -> tuple[torch.Tensor, torch.Tensor]:
    """Resize to the network input once: uint8 (N, 3, h, w) and normalised cxcywh (N, 4)."""
    h, w = images.shape[1:3]
    small = np.stack([preprocess(im, spec) for im in images]) if len(images) else np.zeros(
        (0, spec.input_size[1], spec.input_size[0], 3), np.uint8)
    x = torch.from_numpy(small).permute(0, 3, 1, 2).contiguous()
    b = np.asarray(boxes, dtype=float)
    norm = np.stack([(b[:, 0] + b[:, 2]) / 2 / w, (b[:, 1] + b[:, 3]) / 2 / h,
                     (b[:, 2] - b[:, 0]) / w, (b[:, 3] - b[:, 1]) / h], axis=1)
    return x, torch.from_numpy(norm).float()


def _rgb_to_yiq() -> torch.Tensor:
    return torch.tensor([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])


def augment(
    x: torch.Tensor,
    boxes: torch.Tensor,
    cfg: AugmentConfig,
    gen: torch.Generator,
    noise_bank: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Augment a batch: x float (B, 3, h, w) in [0, 1], boxes normalised cxcywh (B, 4), NaN = none.

    ``noise_bank`` (K, 3, h, w) of standard normal fields, drawn from at random, saves
    drawing fresh noise for every batch (a fifth of a step's time on this CPU).
    """
    b = x.shape[0]
    boxes = boxes.clone()

    def u(*shape: int) -> torch.Tensor:  # uniform in [-1, 1]
        return torch.rand(*shape, generator=gen) * 2 - 1

    if cfg.flip:
        fx = torch.rand(b, generator=gen) < 0.5
        fy = torch.rand(b, generator=gen) < 0.5
        x = torch.where(fx.view(b, 1, 1, 1), x.flip(3), x)
        x = torch.where(fy.view(b, 1, 1, 1), x.flip(2), x)
        boxes[:, 0] = torch.where(fx, 1 - boxes[:, 0], boxes[:, 0])
        boxes[:, 1] = torch.where(fy, 1 - boxes[:, 1], boxes[:, 1])
    if cfg.translate > 0 or cfg.scale > 0:
        s = 1 + cfg.scale * u(b)
        t = cfg.translate * u(b, 2)  # fraction of the image
        theta = torch.zeros(b, 2, 3)
        theta[:, 0, 0] = theta[:, 1, 1] = 1 / s
        theta[:, :, 2] = -2 * t / s[:, None]
        grid = F.affine_grid(theta, list(x.shape), align_corners=False)
        x = F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
        c = (boxes[:, :2] - 0.5) * s[:, None] + 0.5 + t
        wh = boxes[:, 2:] * s[:, None]
        lo, hi = (c - wh / 2), (c + wh / 2)
        lo_c, hi_c = lo.clamp(0, 1), hi.clamp(0, 1)
        vis = ((hi_c - lo_c).prod(1) / wh.prod(1))
        boxes = torch.cat([(lo_c + hi_c) / 2, hi_c - lo_c], dim=1)
        boxes[~(vis >= MIN_VISIBLE)] = float("nan")
    if cfg.hsv_h > 0 or cfg.hsv_s > 0 or cfg.hsv_v > 0:
        # Hue = rotation of the chroma plane in YIQ, saturation = chroma gain, value = gain.
        m = _rgb_to_yiq()
        inv = torch.linalg.inv(m)
        ang = 2 * math.pi * cfg.hsv_h * u(b)
        sat = (1 + cfg.hsv_s * u(b)).clamp(min=0)
        val = (1 + cfg.hsv_v * u(b)).clamp(min=0)
        rot = torch.zeros(b, 3, 3)
        rot[:, 0, 0] = 1
        rot[:, 1, 1] = rot[:, 2, 2] = torch.cos(ang) * sat
        rot[:, 1, 2] = -torch.sin(ang) * sat
        rot[:, 2, 1] = torch.sin(ang) * sat
        full = val.view(b, 1, 1) * (inv @ rot @ m)
        x = torch.einsum("bij,bjhw->bihw", full, x)
    if cfg.noise > 0:
        std = cfg.noise * torch.rand(b, 1, 1, 1, generator=gen)
        if noise_bank is None:
            field_ = torch.randn(x.shape, generator=gen)
        else:
            field_ = noise_bank[torch.randint(len(noise_bank), (b,), generator=gen)]
        x = x + std * field_
    return x.clamp(0, 1), boxes


# -- loss ---------------------------------------------------------------------------------

def _xyxy(b: torch.Tensor) -> torch.Tensor:
    return torch.cat([b[..., :2] - b[..., 2:] / 2, b[..., :2] + b[..., 2:] / 2], dim=-1)


def giou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Generalised IoU of matching rows of two (N, 4) cxcywh box tensors."""
    a, b = _xyxy(a), _xyxy(b)
    inter = (torch.min(a[:, 2:], b[:, 2:]) - torch.max(a[:, :2], b[:, :2])).clamp(min=0).prod(1)
    area_a = (a[:, 2:] - a[:, :2]).prod(1)
    area_b = (b[:, 2:] - b[:, :2]).prod(1)
    union = area_a + area_b - inter
    hull = (torch.max(a[:, 2:], b[:, 2:]) - torch.min(a[:, :2], b[:, :2])).prod(1)
    iou = inter / union.clamp(min=1e-9)
    return iou - (hull - union) / hull.clamp(min=1e-9)


def yolo_loss(model: TinyYolo, out: torch.Tensor, boxes: torch.Tensor, box_l1_weight: float) -> tuple[torch.Tensor, dict[str, float]]:
    """Objectness BCE over all cells (responsible cell positive) + box loss on that cell."""
    logits, pred = model.decode(out)
    bsz, rows, cols = out.shape[0], out.shape[2], out.shape[3]
    has = torch.isfinite(boxes).all(dim=1)
    target = torch.zeros_like(logits)
    idx = torch.zeros(bsz, dtype=torch.long)
    if has.any():
        gb = boxes[has]
        col = (gb[:, 0] * cols).floor().clamp(0, cols - 1).long()
        row = (gb[:, 1] * rows).floor().clamp(0, rows - 1).long()
        idx[has] = row * cols + col
        target[has, idx[has]] = 1.0
    obj = F.binary_cross_entropy_with_logits(logits, target, reduction="sum") / bsz
    if has.any():
        pb = pred[has, idx[has]]
        gb = boxes[has]
        box = (1 - giou(pb, gb)).mean() + box_l1_weight * (pb - gb).abs().mean()
    else:
        box = logits.sum() * 0.0
    loss = obj + box
    return loss, {"obj": obj.item(), "box": box.item()}


# -- evaluation ---------------------------------------------------------------------------

@torch.no_grad()
def predict_batch(model: TinyYolo, x_u8: torch.Tensor, threshold: float, size: tuple[int, int],
                  batch: int = 128) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Boxes (N, 4) in pixels of a ``size`` = (w, h) image (NaN below ``threshold``) and confidences."""
    model.eval()
    boxes, confs = [], []
    for i in range(0, len(x_u8), batch):
        conf, b = model.best(x_u8[i:i + batch].float() / 255.0)
        boxes.append(b.double().numpy())
        confs.append(conf.double().numpy())
    if not boxes:
        return np.zeros((0, 4)), np.zeros(0)
    c = np.concatenate(confs)
    px = cxcywh_to_xyxy(np.concatenate(boxes), size[0], size[1])
    px[c < threshold] = np.nan
    return px, c


# -- training -----------------------------------------------------------------------------

def _lr_factor(step: int, total: int, warmup: int) -> float:
    if step < warmup:
        return (step + 1) / warmup
    p = (step - warmup) / max(1, total - warmup)
    return 0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * p))


def train_detector(cfg: DetectorTrainConfig, progress: bool = True) -> dict[str, Any]:
    """Train on ``cfg.dataset`` (train split), evaluate on its val split, write the model.

    Returns the held-out metrics (see :func:`detection_summary`) plus ``train_wall_time_s``
    and the final losses. The model goes to ``cfg.out``/{weights.safetensors, manifest.json}.
    """
    t_start, cpu_start = time.perf_counter(), time.process_time()
    spec = cfg.arch()
    images, boxes = load_dataset(cfg.dataset, "train")
    val_images, val_boxes = load_dataset(cfg.dataset, "val")
    if len(images) == 0:
        raise DatasetError(f"{cfg.dataset}: the train split is empty")
    if len(val_images) == 0:
        raise DatasetError(f"{cfg.dataset}: the val split is empty; held-out metrics need it")
    img_h, img_w = images.shape[1:3]
    x_train, b_train = prepare(images, boxes, spec)
    x_val, _ = prepare(val_images, val_boxes, spec)
    del images, val_images

    prev_threads = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    try:
        torch.manual_seed(cfg.seed)
        gen = torch.Generator().manual_seed(cfg.seed)
        model = TinyYolo(spec).to(memory_format=torch.channels_last)  # type: ignore[call-overload]  # ~25 % faster on CPU
        w_in, h_in = spec.input_size
        noise_bank = torch.randn((64, 3, h_in, w_in), generator=gen)
        losses = _fit(model, x_train, b_train, cfg, gen, noise_bank, progress)
        model.eval()
        pred, _conf = predict_batch(model, x_val, cfg.threshold, (img_w, img_h))
    finally:
        torch.set_num_threads(prev_threads)
    metrics = detection_summary(pred, val_boxes)
    wall = time.perf_counter() - t_start
    metrics["threshold"] = cfg.threshold
    metrics["train_wall_time_s"] = wall
    metrics["train_cpu_time_s"] = time.process_time() - cpu_start
    metrics["final_loss"] = {k: float(v) for k, v in losses.items()}

    _write_model(cfg, spec, model, metrics, wall, x_train, b_train, x_val, (img_w, img_h))
    return metrics


def _fit(model: TinyYolo, x_train: torch.Tensor, b_train: torch.Tensor, cfg: DetectorTrainConfig,
         gen: torch.Generator, noise_bank: torch.Tensor, progress: bool) -> dict[str, float]:
    """AdamW with warm-up and cosine decay over ``cfg.epochs``; the last batch's losses."""
    decay = [p for n, p in model.named_parameters() if p.ndim > 1]
    no_decay = [p for n, p in model.named_parameters() if p.ndim <= 1]
    opt = torch.optim.AdamW(
        [{"params": decay, "weight_decay": cfg.weight_decay}, {"params": no_decay, "weight_decay": 0.0}],
        lr=cfg.lr,
    )
    n = len(x_train)
    steps_per_epoch = max(1, n // cfg.batch_size) if n >= cfg.batch_size else 1
    total = steps_per_epoch * cfg.epochs
    warmup = max(1, int(cfg.warmup_frac * total))
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: _lr_factor(s, total, warmup))
    bar = tqdm(total=total, desc="train detector", unit="step", disable=not progress, leave=False)
    losses: dict[str, float] = {}
    ema: float | None = None
    model.train()
    for _epoch in range(cfg.epochs):
        perm = torch.randperm(n, generator=gen)
        for k in range(steps_per_epoch):
            sel = perm[k * cfg.batch_size:(k + 1) * cfg.batch_size]
            xb, bb = augment(x_train[sel].float().div_(255.0), b_train[sel], cfg.augment, gen, noise_bank)
            xb = xb.contiguous(memory_format=torch.channels_last)
            loss, losses = yolo_loss(model, model(xb), bb, cfg.box_l1_weight)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()
            sched.step()
            ema = loss.item() if ema is None else 0.95 * ema + 0.05 * loss.item()
            bar.update(1)
            bar.set_postfix(loss=f"{ema:.3f}", epoch=_epoch + 1)
    bar.close()
    return losses


def _write_model(cfg: DetectorTrainConfig, spec: Any, model: TinyYolo, metrics: dict[str, Any], wall: float,
                 x_train: torch.Tensor, b_train: torch.Tensor, x_val: torch.Tensor,
                 image_size: tuple[int, int]) -> None:
    """Write the weights and the manifest (config, seed, data, metrics, sha256) to ``cfg.out``."""
    state = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    blob = safetensors_bytes(state)
    sha = hashlib.sha256(blob).hexdigest()
    manifest = {
        "format": MANIFEST_FORMAT,
        "kind": "platform detector (TinyYolo)",
        "weights": WEIGHTS_FILE,
        "sha256": sha,
        "architecture": spec.to_dict(),
        "input_size": list(spec.input_size),
        "preprocess": "plain resize (cv2.INTER_AREA) to input_size, RGB / 255",
        "classes": ["platform"],
        "config": config.to_dict(cfg),
        "seed": cfg.seed,
        "data": {
            "dataset": str(cfg.dataset),
            "train_images": int(len(x_train)),
            "train_objects": int(torch.isfinite(b_train).all(1).sum()),
            "val_images": int(len(x_val)),
            "image_size": [int(image_size[0]), int(image_size[1])],
        },
        "metrics": metrics,
        "train_wall_time_s": wall,
        "train_cpu_time_s": metrics["train_cpu_time_s"],
        "torch": torch.__version__,
        "host": {"machine": platform.machine(), "cpus": os.cpu_count(), "threads": cfg.threads},
    }
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    # Weights first, then the manifest that vouches for them (by sha256): a crash between
    # the two leaves a mismatch that the loader reports, never a silent half-model.
    atomic_write_bytes(out / WEIGHTS_FILE, blob)
    atomic_write_text(out / MANIFEST_FILE, json.dumps(_finite(manifest), indent=2, sort_keys=True) + "\n")


def _finite(x: Any) -> Any:
    """JSON-safe copy: NaN / inf floats become None."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def load_config(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> DetectorTrainConfig:
    """``configs/train/detector.yaml`` (+ ``--set`` overrides) as a DetectorTrainConfig."""
    return config.load(DetectorTrainConfig, path, overrides)


__all__ = [
    "AugmentConfig",
    "DetectorTrainConfig",
    "augment",
    "giou",
    "load_config",
    "train_detector",
    "yolo_loss",
]
