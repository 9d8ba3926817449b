"""The alignment CNN (the paper's network figure): three conv layers and a linear layer.

Input: an RGB image as float in [0, 1], channels first (N, 3, H, W) -- SB3 transposes and
scales uint8 HWC observations this way, and :mod:`taskctl.policy.weights` repeats it.
Convolutions of stride 4, 2, 2 take 64 x 64 to 4 x 4; an adaptive average pool to 4 x 4
makes any input size work; a linear layer maps the 1024 values to ``features_dim``. About
0.34 M parameters with ``features_dim=256``. The first layer has stride 4, not 2 with more
layers after it: that costs several times more per PPO update on a CPU for no gain, since a
1-pixel shift still changes the stride-4 responses.

:class:`CnnTrunk` and :class:`AlignNet` are plain torch (inference needs no SB3);
:class:`taskctl.training.sb3.AlignCNN` wraps the trunk as an SB3 ``BaseFeaturesExtractor``
for training.

A feeling policy's observation is a dict: the image, and the scaled wrench
(:func:`taskctl.policy.observation.wrench_features`), which a small MLP
(:class:`WrenchNet`: 6 -> 64 -> 64, ReLU) encodes beside the CNN; the features are both,
concatenated (``align_cnn_wrench_v1``).
"""

from __future__ import annotations

import torch
from torch import nn

#: Name recorded in manifests; bump when the layer layout changes.
ARCHITECTURE = "align_cnn_v1"
ARCHITECTURE_WRENCH = "align_cnn_wrench_v1"
DEFAULT_FEATURES_DIM = 256
WRENCH_HIDDEN = 64
#: The image pools a trunk may average its input over before the first convolution.
IMAGE_POOLS = (1, 2)


class CnnTrunk(nn.Module):
    """conv 8x8/4 (32) -> conv 4x4/2 (64) -> conv 3x3/2 (64) -> pool 4x4 -> linear -> ReLU.

    ``image_pool`` > 1 averages the image over that many pixels a side before the first
    convolution (no parameters: the tensors' names and shapes stay those of the plain trunk).
    """

    def __init__(self, in_channels: int = 3, features_dim: int = DEFAULT_FEATURES_DIM, image_pool: int = 1) -> None:
        super().__init__()
        if image_pool not in IMAGE_POOLS:
            raise ValueError(f"image_pool must be one of {', '.join(map(str, IMAGE_POOLS))}, got {image_pool!r}")
        self.image_pool = int(image_pool)
        self.conv = nn.Sequential(
            nn.Conv2d(in_channels, 32, kernel_size=8, stride=4, padding=2),
            nn.ReLU(),
            nn.Conv2d(32, 64, kernel_size=4, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(64, 64, kernel_size=3, stride=2, padding=1),
            nn.ReLU(),
            nn.AdaptiveAvgPool2d((4, 4)),
            nn.Flatten(),
        )
        self.linear = nn.Sequential(nn.Linear(64 * 4 * 4, features_dim), nn.ReLU())
        self.in_channels = in_channels
        self.features_dim = features_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.image_pool > 1:
            x = nn.functional.avg_pool2d(x, self.image_pool)
        return self.linear(self.conv(x))


class WrenchNet(nn.Module):
    """The scaled wrench (N, d) -> (N, hidden): two ReLU layers."""

    def __init__(self, in_dim: int, hidden: int = WRENCH_HIDDEN) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.in_dim, self.hidden = in_dim, hidden

    def forward(self, w: torch.Tensor) -> torch.Tensor:
        return self.net(w)


class AlignNet(nn.Module):
    """Plain-torch inference network: CNN trunk + MLP head (+ PPO's ``log_std``)."""

    def __init__(
        self, *, in_channels: int, features_dim: int, net_arch: list[int], n_outputs: int, with_log_std: bool,
        wrench_dim: int = 0, wrench_hidden: int = 0, image_pool: int = 1,
    ) -> None:
        super().__init__()
        self.features = CnnTrunk(in_channels, features_dim, image_pool)
        self.wrench: WrenchNet | None = WrenchNet(wrench_dim, wrench_hidden) if wrench_dim else None
        self.head = build_head(features_dim + (wrench_hidden if wrench_dim else 0), net_arch, n_outputs)
        self.log_std: nn.Parameter | None = (
            nn.Parameter(torch.zeros(n_outputs)) if with_log_std else None
        )

    def forward(self, x: torch.Tensor, w: torch.Tensor | None = None) -> torch.Tensor:
        """x: float (N, C, H, W) in [0, 1] (and w: the scaled wrench (N, d) for a feeling
        policy) -> head output (PPO mean action or DQN Q values)."""
        f = self.features(x)
        if self.wrench is not None:
            assert w is not None, "this policy reads the wrench"
            f = torch.cat([f, self.wrench(w)], dim=1)
        return self.head(f)


def build_head(in_dim: int, hidden: tuple[int, ...] | list[int], out_dim: int) -> nn.Sequential:
    """MLP head as SB3's ``create_mlp`` builds it: (Linear, ReLU)* then Linear."""
    layers: list[nn.Module] = []
    last = in_dim
    for width in hidden:
        layers += [nn.Linear(last, width), nn.ReLU()]
        last = width
    layers.append(nn.Linear(last, out_dim))
    return nn.Sequential(*layers)


def count_parameters(module: nn.Module) -> int:
    """Number of distinct parameters (shared tensors counted once)."""
    seen: set[int] = set()
    total = 0
    for p in module.parameters():
        if id(p) not in seen:
            seen.add(id(p))
            total += p.numel()
    return total
