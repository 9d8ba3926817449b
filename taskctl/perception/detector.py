"""Platform detector: a compact single-class YOLO-family network in plain torch.

:class:`TinyYolo` is a few conv-BN-SiLU stages (stride 2 each, total stride
``2 ** len(widths)``) and a 1x1 grid head. Every grid cell predicts an objectness logit and
a box: the centre as ``(col + sigmoid(tx), row + sigmoid(ty)) / grid`` and the size as
``anchor * exp(tw | th)``, all normalised by the image size. The frame's answer is the
cell with the highest objectness (one platform at most).

Input: the RGB frame resized (plain resize, no letterbox, ``cv2.INTER_AREA``) to the
network's fixed input size, scaled to [0, 1]; outputs are normalised, so boxes map back to
any original resolution by multiplying by its width / height.

:class:`YoloDetector` loads trained weights (``weights.safetensors``, never a pickle)
and ``manifest.json`` and satisfies the :class:`Detector` protocol, which is all a
behaviour needs: an integrator can plug any other detector in.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from taskctl.core.errors import ModelError
from taskctl.core.io import MAX_MANIFEST_BYTES, MAX_WEIGHTS_BYTES, load_json, read_bounded
from taskctl.perception.detection import Detection, Detector, SizedDetector  # noqa: F401  (their home before)

#: ``manifest.json`` ``format`` value this code reads and writes.
MANIFEST_FORMAT = "taskctl-detector/1"
WEIGHTS_FILE = "weights.safetensors"
MANIFEST_FILE = "manifest.json"
#: Clamp of the log-size outputs, so exp() stays finite early in training.
_LOG_SIZE_CLAMP = 4.0


@dataclass(frozen=True, kw_only=True)
class ArchSpec:
    """TinyYolo's architecture, stored in the manifest so weights and code must agree.

    ``input_size`` is (width, height) in pixels, each a multiple of the stride;
    ``widths`` the channels of each stride-2 stage; ``extra`` the number of stride-1
    3x3 convs after each stage's first; ``anchor`` the prior box size (w, h) as a
    fraction of the image.
    """

    input_size: tuple[int, int] = (160, 128)
    widths: tuple[int, ...] = (8, 16, 32, 64)
    extra: tuple[int, ...] = (0, 1, 1, 1)
    anchor: tuple[float, float] = (0.3, 0.3)

    @property
    def stride(self) -> int:
        return int(2 ** len(self.widths))

    @property
    def grid(self) -> tuple[int, int]:
        """(columns, rows) of the output grid."""
        return (self.input_size[0] // self.stride, self.input_size[1] // self.stride)

    def validate(self) -> None:
        if len(self.widths) == 0 or len(self.extra) != len(self.widths):
            raise ValueError("widths and extra must be non-empty and of equal length")
        if any(c <= 0 for c in self.widths) or any(e < 0 for e in self.extra):
            raise ValueError("widths must be > 0 and extra >= 0")
        w, h = self.input_size
        if w <= 0 or h <= 0 or w % self.stride or h % self.stride:
            raise ValueError(f"input_size {self.input_size} must be positive multiples of the stride {self.stride}")
        if not all(0 < a <= 2 for a in self.anchor):
            raise ValueError(f"anchor {self.anchor} must be in (0, 2]")

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, d: Any) -> ArchSpec:
        """The spec a manifest records; every value's JSON type and size is checked (a forged
        manifest must not build a network of gigabytes)."""
        if not isinstance(d, dict):
            raise ValueError("architecture must be a mapping")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown architecture key(s) {sorted(unknown)}")
        spec = cls(
            input_size=_ints(d["input_size"], "input_size", 1, MAX_INPUT_SIDE, (2, 2)),  # type: ignore[arg-type]
            widths=_ints(d["widths"], "widths", 1, MAX_WIDTH, (1, MAX_STAGES)),
            extra=_ints(d["extra"], "extra", 0, MAX_EXTRA, (1, MAX_STAGES)),
            anchor=_floats(d["anchor"], "anchor"),
        )
        spec.validate()
        return spec


#: Bounds on a manifest's architecture: input side (px), stage width, stages, extra convs a stage.
MAX_INPUT_SIDE, MAX_WIDTH, MAX_STAGES, MAX_EXTRA = 1024, 1024, 8, 8


def _ints(v: Any, key: str, low: int, high: int, count: tuple[int, int]) -> tuple[int, ...]:
    ok = isinstance(v, list) and count[0] <= len(v) <= count[1] and all(
        isinstance(x, int) and not isinstance(x, bool) and low <= x <= high for x in v)
    if not ok:
        raise ValueError(f"{key} must be a list of {count[0]}..{count[1]} integers in [{low}, {high}], got "
                         f"{json.dumps(v)[:60]}")
    return tuple(v)


def _floats(v: Any, key: str) -> tuple[float, float]:
    if not (isinstance(v, list) and len(v) == 2
            and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)):
        raise ValueError(f"{key} must be a list of two numbers, got {json.dumps(v)[:60]}")
    return float(v[0]), float(v[1])


def _conv(c_in: int, c_out: int, stride: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False), nn.BatchNorm2d(c_out), nn.SiLU(inplace=True)
    )


class TinyYolo(nn.Module):
    """Backbone of conv-BN-SiLU stages and a per-cell (objectness, tx, ty, tw, th) head.

    ``forward(x)``: x (B, 3, H, W) float in [0, 1] -> raw head output (B, 5, rows, cols).
    """

    def __init__(self, spec: ArchSpec) -> None:
        super().__init__()
        spec.validate()
        self.spec = spec
        layers: list[nn.Module] = []
        c = 3
        for width, extra in zip(spec.widths, spec.extra, strict=True):
            layers.append(_conv(c, width, 2))
            layers.extend(_conv(width, width, 1) for _ in range(extra))
            c = width
        self.backbone = nn.Sequential(*layers)
        self.head = nn.Conv2d(c, 5, 1)
        bias = self.head.bias
        assert bias is not None
        with torch.no_grad():
            bias.zero_()
            bias[0] = -4.0  # few cells hold the object: start with low objectness

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.backbone(x - 0.5))

    def decode(self, out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw output -> (objectness logits (B, rows*cols), boxes (B, rows*cols, 4)).

        Boxes are (cx, cy, w, h) normalised by the image size; cells in row-major order.
        """
        b, _, rows, cols = out.shape
        gy, gx = torch.meshgrid(
            torch.arange(rows, dtype=out.dtype), torch.arange(cols, dtype=out.dtype), indexing="ij"
        )
        cx = (gx + torch.sigmoid(out[:, 1])) / cols
        cy = (gy + torch.sigmoid(out[:, 2])) / rows
        logs = out[:, 3:5].clamp(-_LOG_SIZE_CLAMP, _LOG_SIZE_CLAMP)
        anchor = torch.tensor(self.spec.anchor, dtype=out.dtype).view(1, 2, 1, 1)
        wh = anchor * torch.exp(logs)
        boxes = torch.stack([cx, cy, wh[:, 0], wh[:, 1]], dim=-1).reshape(b, rows * cols, 4)
        return out[:, 0].reshape(b, rows * cols), boxes

    @torch.no_grad()
    def best(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per image the highest-objectness cell: (confidence (B,), box cx,cy,w,h (B, 4))."""
        logits, boxes = self.decode(self(x))
        conf, idx = logits.max(dim=1)
        return torch.sigmoid(conf), boxes[torch.arange(boxes.shape[0]), idx]


def preprocess(rgb: NDArray[np.uint8], spec: ArchSpec) -> NDArray[np.uint8]:
    """Resize an RGB frame to the network input (plain resize, INTER_AREA); uint8 HWC."""
    w, h = spec.input_size
    if rgb.shape[1] == w and rgb.shape[0] == h:
        return np.ascontiguousarray(rgb)
    return np.asarray(cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA), dtype=np.uint8)


def to_tensor(images: NDArray[np.uint8]) -> torch.Tensor:
    """uint8 (N, H, W, 3) or (H, W, 3) -> float (N, 3, H, W) in [0, 1]."""
    a = images[None] if images.ndim == 3 else images
    return torch.from_numpy(np.ascontiguousarray(a)).permute(0, 3, 1, 2).float().div_(255.0)


def cxcywh_to_xyxy(b: NDArray[np.float64], w: float, h: float) -> NDArray[np.float64]:
    """Normalised (cx, cy, w, h) rows -> pixel (x0, y0, x1, y1) rows for a w x h image."""
    b = np.asarray(b, dtype=float)
    out = np.stack(
        [(b[..., 0] - b[..., 2] / 2) * w, (b[..., 1] - b[..., 3] / 2) * h,
         (b[..., 0] + b[..., 2] / 2) * w, (b[..., 1] + b[..., 3] / 2) * h],
        axis=-1,
    )
    out[..., 0::2] = np.clip(out[..., 0::2], 0.0, w)
    out[..., 1::2] = np.clip(out[..., 1::2], 0.0, h)
    return out


def _fuse_bn(model: TinyYolo) -> nn.Module:
    """An inference copy of ``model`` with each BatchNorm folded into its conv."""
    layers: list[nn.Module] = []
    for block in model.backbone:
        assert isinstance(block, nn.Sequential)
        conv, bn, act = block[0], block[1], block[2]
        assert isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d)
        assert bn.running_var is not None and bn.running_mean is not None
        stride = conv.stride[0] if isinstance(conv.stride, tuple) else conv.stride
        fused = nn.Conv2d(conv.in_channels, conv.out_channels, 3, int(stride), 1, bias=True)
        scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
        with torch.no_grad():
            fused.weight.copy_(conv.weight * scale.view(-1, 1, 1, 1))
            assert fused.bias is not None
            fused.bias.copy_(bn.bias - bn.running_mean * scale)
        layers.extend([fused, act])
    return nn.Sequential(*layers).eval()


class YoloDetector:
    """A trained :class:`TinyYolo` from ``weights_dir`` (``manifest.json`` + weights).

    The manifest's sha256 is checked before the weights are parsed, the weights are read
    with safetensors (no code runs on load), and the architecture must match exactly;
    anything else raises one-line :class:`ModelError` naming the file.
    ``threshold``: detections with confidence below it are reported as None.
    """

    def __init__(self, weights_dir: str | Path, device: str = "cpu", threshold: float = 0.5,
                 num_threads: int | None = 1) -> None:
        """``num_threads``: torch threads during ``predict`` (None = leave the process
        setting). One thread measured 1.5 ms a frame against 2.3 ms for two on the 2-core
        box, but switching costs ~14 ms when OpenMP spin-waits, so the switch is made only
        under ``OMP_WAIT_POLICY=PASSIVE`` (the CLI sets it) or when already matching."""
        if not 0.0 <= threshold <= 1.0:
            raise ModelError(f"detector threshold {threshold} must be in [0, 1]")
        self.dir = Path(weights_dir)
        self.threshold = float(threshold)
        self.num_threads = num_threads
        try:
            self.device = torch.device(device)
        except RuntimeError:
            raise ModelError(f"detector device {device!r} is not a torch device (e.g. 'cpu', 'cuda')") from None
        self.manifest = read_manifest(self.dir)
        self.spec = ArchSpec.from_dict(self.manifest["architecture"])
        self.model = load_model(self.dir, self.manifest, self.spec)
        self._net = _fuse_bn(self.model).to(self.device)
        self._head = self.model.head.to(self.device)

    @property
    def input_shape(self) -> tuple[int, int, int]:
        """(height, width, 3): the network's input (every frame is resized to it)."""
        w, h = self.spec.input_size
        return h, w, 3

    def _run(self, x: torch.Tensor) -> tuple[float, NDArray[np.float64]]:
        with torch.inference_mode():
            out = self._head(self._net(x.to(self.device) - 0.5))
            logits, boxes = self.model.decode(out.cpu())
            i = int(torch.argmax(logits[0]))
            return float(torch.sigmoid(logits[0, i])), boxes[0, i].double().numpy()

    def predict(self, rgb: NDArray[np.uint8]) -> Detection | None:
        """The platform in one RGB frame (H, W, 3) uint8, box in that frame's pixels."""
        a = np.asarray(rgb)
        if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
            raise ValueError(f"rgb must be uint8 (H, W, 3), got {a.dtype} {a.shape}")
        x = to_tensor(preprocess(a, self.spec))
        prev = torch.get_num_threads()
        if (
            self.num_threads is None
            or self.device.type != "cpu"
            or prev == self.num_threads
            or os.environ.get("OMP_WAIT_POLICY", "").upper() != "PASSIVE"
        ):
            conf, b = self._run(x)
        else:
            torch.set_num_threads(self.num_threads)
            try:
                conf, b = self._run(x)
            finally:
                torch.set_num_threads(prev)
        if conf < self.threshold:
            return None
        x0, y0, x1, y1 = cxcywh_to_xyxy(b, a.shape[1], a.shape[0])
        return Detection((float(x0), float(y0), float(x1), float(y1)), conf)


def read_manifest(weights_dir: str | Path) -> dict[str, Any]:
    """Read and check ``manifest.json`` (format, sha256, architecture present)."""
    path = Path(weights_dir) / MANIFEST_FILE
    if not path.is_file():
        raise ModelError(f"{path}: detector manifest missing; train one with `taskctl train detector`")
    try:
        m = load_json(read_bounded(path, MAX_MANIFEST_BYTES, "detector manifest", ModelError))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelError(f"{path}: corrupt manifest, not valid JSON ({exc.__class__.__name__})") from None
    if not isinstance(m, dict) or m.get("format") != MANIFEST_FORMAT:
        got = m.get("format") if isinstance(m, dict) else None
        raise ModelError(f"{path}: format {got!r} is not {MANIFEST_FORMAT!r}; retrain the detector")
    for key in ("sha256", "architecture"):
        if key not in m:
            raise ModelError(f"{path}: missing key {key!r}; retrain the detector")
    if not isinstance(m["sha256"], str):
        raise ModelError(f"{path}: key 'sha256': expected a hex string, got {json.dumps(m['sha256'])[:60]}")
    try:
        ArchSpec.from_dict(m["architecture"])
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise ModelError(f"{path}: invalid architecture ({exc}); retrain the detector") from None
    return m


def load_model(weights_dir: str | Path, manifest: dict[str, Any], spec: ArchSpec) -> TinyYolo:
    """Build :class:`TinyYolo` from ``spec`` and load the checked safetensors weights."""
    from safetensors.torch import load as st_load

    path = Path(weights_dir) / WEIGHTS_FILE
    if not path.is_file():
        raise ModelError(f"{path}: detector weights missing; train one with `taskctl train detector`")
    data = read_bounded(path, MAX_WEIGHTS_BYTES, "detector weights file", ModelError)
    digest = hashlib.sha256(data).hexdigest()
    if digest != manifest["sha256"]:
        raise ModelError(
            f"{path}: sha256 {digest[:12]}... does not match the manifest's "
            f"{str(manifest['sha256'])[:12]}...; the file is corrupt or from another model"
        )
    try:
        state = st_load(data)
    except Exception as exc:  # safetensors raises its own error types on any bad header
        raise ModelError(f"{path}: not a valid safetensors file ({exc.__class__.__name__})") from None
    model = TinyYolo(spec)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()
        detail = " ".join(s.strip() for s in first[1:3]) if len(first) > 1 else first[0] if first else ""
        raise ModelError(
            f"{path}: weights do not match the manifest's architecture ({detail[:200]})"
        ) from None
    return model.eval()
