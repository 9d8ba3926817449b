"""The Stable-Baselines3 side of the alignment policy, for training only.

:class:`AlignCNN` is the features extractor SB3 trains (the plain-torch
:class:`~taskctl.policy.networks.CnnTrunk`, and a :class:`~taskctl.policy.networks.WrenchNet`
beside it for a feeling policy); :func:`export_policy` writes a trained PPO or DQN as a policy
folder (``policy.safetensors`` + ``manifest.json``, the format :mod:`taskctl.policy.weights`
loads without SB3); :func:`convert_sb3_zip` converts a trusted SB3 ``.zip`` once.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import stable_baselines3
import torch
from stable_baselines3 import DQN, PPO
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

import taskctl
from taskctl.core.errors import ModelError
from taskctl.core.io import atomic_write_bytes, safetensors_bytes, sha256_file
from taskctl.policy.actions import DEFAULT_MAX_STEP, discrete_offsets
from taskctl.policy.networks import (
    ARCHITECTURE,
    ARCHITECTURE_WRENCH,
    DEFAULT_FEATURES_DIM,
    WRENCH_HIDDEN,
    CnnTrunk,
    WrenchNet,
)
from taskctl.policy.observation import HISTORY_LAST_STEP
from taskctl.policy.weights import MANIFEST_FORMAT, MANIFEST_NAME, MANIFEST_VERSION, WEIGHTS_NAME


class AlignCNN(BaseFeaturesExtractor):
    """SB3 features extractor around :class:`CnnTrunk` (channels-first image spaces), and for a
    dict space ``{"image", "wrench"}`` a :class:`WrenchNet` beside it (features concatenated)."""

    def __init__(self, observation_space: gym.spaces.Box | gym.spaces.Dict,
                 features_dim: int = DEFAULT_FEATURES_DIM, image_pool: int = 1) -> None:
        if isinstance(observation_space, gym.spaces.Dict):
            image, wrench = observation_space["image"], observation_space["wrench"]
            assert wrench.shape is not None and len(wrench.shape) == 1, "AlignCNN: the wrench must be a vector"
            wrench_dim = int(wrench.shape[0])
        else:
            image, wrench_dim = observation_space, 0
        super().__init__(observation_space, features_dim + (WRENCH_HIDDEN if wrench_dim else 0))
        shape = image.shape
        assert shape is not None and len(shape) == 3, "AlignCNN needs an image observation space"
        self.trunk = CnnTrunk(int(shape[0]), features_dim, image_pool)
        self.wrench_net: WrenchNet | None = WrenchNet(wrench_dim) if wrench_dim else None

    def forward(self, observations: torch.Tensor | dict[str, torch.Tensor]) -> torch.Tensor:
        if isinstance(observations, dict):
            assert self.wrench_net is not None
            return torch.cat([self.trunk(observations["image"]), self.wrench_net(observations["wrench"])], dim=1)
        return self.trunk(observations)


# -- export ------------------------------------------------------------------------------
def _linear_widths(seq: nn.Sequential) -> list[int]:
    return [m.out_features for m in seq if isinstance(m, nn.Linear)]


def _prefixed(prefix: str, module: nn.Module) -> dict[str, torch.Tensor]:
    out: dict[str, torch.Tensor] = {}
    for key, t in module.state_dict().items():
        out[f"{prefix}{key}"] = t.detach().to("cpu").clone().contiguous()
    return out


def inference_state(model: Any) -> tuple[str, dict[str, torch.Tensor], dict[str, Any]]:
    """(algo, canonical tensors, architecture) of an SB3 PPO or DQN model with :class:`AlignCNN`."""
    policy = model.policy
    fe: Any
    if isinstance(model, PPO):
        algo = "ppo"
        fe = policy.features_extractor
        if not getattr(policy, "share_features_extractor", False) or policy.pi_features_extractor is not fe:
            raise ModelError("export: PPO policy must share its features extractor (share_features_extractor=True)")
        hidden = _linear_widths(policy.mlp_extractor.policy_net)
        tensors = _prefixed("features.", fe.trunk)
        tensors.update(_prefixed("head.", policy.mlp_extractor.policy_net))
        for key, t in policy.action_net.state_dict().items():
            tensors[f"head.{2 * len(hidden)}.{key}"] = t.detach().cpu().clone().contiguous()
        tensors["log_std"] = policy.log_std.detach().cpu().clone().contiguous()
        n_out = int(policy.action_net.out_features)
    elif isinstance(model, DQN):
        algo = "dqn"
        fe = policy.q_net.features_extractor
        hidden = _linear_widths(policy.q_net.q_net)[:-1]
        tensors = _prefixed("features.", fe.trunk)
        tensors.update(_prefixed("head.", policy.q_net.q_net))
        n_out = int(policy.q_net.action_space.n)
    else:
        raise ModelError(f"export: unsupported model type {type(model).__name__}; expected SB3 PPO or DQN")
    if not isinstance(fe, AlignCNN):
        raise ModelError(f"export: features extractor is {type(fe).__name__}; only AlignCNN policies can be exported")
    arch: dict[str, Any] = {
        "name": ARCHITECTURE,
        "in_channels": int(fe.trunk.in_channels),
        "features_dim": int(fe.trunk.features_dim),
        "net_arch": hidden,
        "n_outputs": n_out,
    }
    if fe.trunk.image_pool > 1:  # written only when on: earlier manifests read as before
        arch["image_pool"] = int(fe.trunk.image_pool)
    if fe.wrench_net is not None:
        tensors.update(_prefixed("wrench.", fe.wrench_net))
        arch.update(name=ARCHITECTURE_WRENCH, wrench_dim=fe.wrench_net.in_dim, wrench_hidden=fe.wrench_net.hidden)
    return algo, tensors, arch


def export_policy(
    model: Any,
    out_dir: str | Path,
    *,
    max_step: float = DEFAULT_MAX_STEP,
    curve: str = "linear",
    history: bool = False,
    config: Mapping[str, Any] | None = None,
    seed: int | None = None,
    grid_path: str | Path | None = None,
    grid_meta: Mapping[str, Any] | None = None,
    metrics: Mapping[str, Any] | None = None,
    train_info: Mapping[str, Any] | None = None,
    action_table: str = "paper",
    touch: Mapping[str, Any] | None = None,
    training_cells: Sequence[int] = (),
    decoding: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``policy.safetensors`` and ``manifest.json`` for an SB3 model; returns the manifest path.

    ``training_cells``: the scene seeds of the records it was trained and chosen on (an
    evaluation counts its cells among them); ``decoding``: the hand-written decodings it was
    scored through (Align's ``decode``: ``{"schedule": {...}, "revisits": bool}``).

    ``history``: the policy reads its last step after the wrench (manifest ``obs_wrench.history``).

    ``max_step`` (metres) scales PPO's [-1, 1] actions through ``curve``
    (:func:`~taskctl.policy.actions.continuous_offsets`); DQN uses :data:`DISCRETE_OFFSETS`.
    """
    algo, tensors, arch = inference_state(model)
    space = model.observation_space
    image_space = space["image"] if isinstance(space, gym.spaces.Dict) else space
    shape = tuple(int(v) for v in (image_space.shape or ()))
    c, h, w = shape  # SB3 holds the channels-first (transposed) space
    if c != 3:
        h, w, c = shape
    payload = safetensors_bytes(tensors, {"format": MANIFEST_FORMAT, "algo": algo})
    out = Path(out_dir)
    weights = out / WEIGHTS_NAME
    atomic_write_bytes(weights, payload)
    if algo == "dqn":
        table = discrete_offsets(action_table)
        if len(table) != arch["n_outputs"]:
            raise ModelError(f"export: the DQN has {arch['n_outputs']} actions but the {action_table!r} table "
                             f"{len(table)}")
        action: dict[str, Any] = {"mode": "discrete", "table": action_table, "offsets_m": [list(o) for o in table]}
    else:
        action = {"mode": "continuous", "max_step_m": float(max_step), "low": -1.0, "high": 1.0,
                  **({"curve": curve} if curve != "linear" else {})}
    grid_info: dict[str, Any] | None = None
    if grid_path is not None:
        grid_info = {"path": str(grid_path), "sha256": sha256_file(grid_path), "meta": dict(grid_meta or {})}
    manifest = {
        "format": MANIFEST_FORMAT,
        "format_version": MANIFEST_VERSION,
        "algo": algo,
        "architecture": arch,
        "obs_shape": [h, w, 3],
        "obs_dtype": "uint8",
        "obs_layout": "HWC RGB, scaled to [0, 1] and transposed to CHW inside the network",
        **({"obs_wrench": {"dim": int(arch["wrench_dim"]), "features": "taskctl.policy.observation.wrench_features",
                           "touch": dict(touch or {}),
                           **({"history": HISTORY_LAST_STEP,
                               "history_features": "taskctl.policy.observation.history_features"} if history else {})}}
           if "wrench_dim" in arch else {}),
        "action": action,
        "weights": {"file": WEIGHTS_NAME, "sha256": hashlib.sha256(payload).hexdigest(), "bytes": len(payload)},
        "seed": seed,
        "config": dict(config or {}),
        "grid": grid_info,
        "metrics": dict(metrics or {}),
        "train": dict(train_info or {}),
        "training_cells": {"scene_seeds": sorted({int(v) for v in training_cells})},
        **({"decoding": dict(decoding)} if decoding else {}),
        "versions": {"taskctl": taskctl.__version__, "torch": torch.__version__, "stable_baselines3": stable_baselines3.__version__},
    }
    path = out / MANIFEST_NAME
    atomic_write_bytes(path, (json.dumps(manifest, indent=2, sort_keys=True, allow_nan=False) + "\n").encode())
    return path


def convert_sb3_zip(path: str | Path, out_dir: str | Path, *, allow_pickle: bool = False,
                    max_step: float = DEFAULT_MAX_STEP) -> Path:
    """Convert a stable-baselines3 ``.zip`` (PPO or DQN with this project's network) into a
    safetensors policy folder; returns its manifest path.

    An SB3 zip holds pickled objects, so loading one can run code. It is refused unless the
    operator opts in (the ``allow_pickle`` argument) for a file they trust; the conversion is
    the only place that ever unpickles, and everything loads as data afterwards.
    """
    p = Path(path)
    if not allow_pickle:
        raise ModelError(
            f"{p}: refusing to load a stable-baselines3 .zip (it unpickles objects, which can run code); "
            "if you trust the file, convert it once with --trust-pickle"
        )
    if p.suffix.lower() != ".zip" or not p.is_file():
        raise ModelError(f"{p}: not a stable-baselines3 .zip file")
    errors = []
    for cls in (PPO, DQN):
        try:
            model = cls.load(str(p), device="cpu")
            break
        except Exception as exc:  # SB3 raises many kinds; report them together below
            errors.append(f"{cls.__name__}: {exc.__class__.__name__}")
    else:
        raise ModelError(f"{p}: not a loadable PPO or DQN model ({'; '.join(errors)})")
    try:
        return export_policy(model, out_dir, max_step=max_step, train_info={"converted_from": str(p)})
    except (KeyError, ValueError, RuntimeError) as exc:
        raise ModelError(f"{p}: the model's network is not this project's AlignCNN policy ({exc})".replace("\n", " ")) from None
