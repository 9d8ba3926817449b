"""The product's safetensors writer: the same tensors give the same bytes (and sha256), and the
library reads them back exactly, metadata included."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors import safe_open
from safetensors.torch import load

from taskctl.core.io import safetensors_bytes
from taskctl.policy.weights import load_policy
from taskctl.training.sb3 import export_policy
from tests.conftest import all_images


def test_same_tensors_same_bytes_and_the_library_reads_them(tmp_path: Path) -> None:
    g = torch.Generator().manual_seed(0)
    tensors = {"head.0.weight": torch.randn(4, 3, generator=g), "cnn.bias": torch.randn(7, generator=g).double(),
               "steps": torch.arange(5), "mask": torch.tensor([True, False])}
    a = safetensors_bytes(tensors, {"format": "taskctl-policy", "algo": "ppo"})
    b = safetensors_bytes(dict(reversed(list(tensors.items()))), {"algo": "ppo", "format": "taskctl-policy"})
    assert a == b and hashlib.sha256(a).digest() == hashlib.sha256(b).digest()
    header_len = int.from_bytes(a[:8], "little")
    assert header_len % 8 == 0 and a[8:9] == b"{"
    back = load(a)
    assert sorted(back) == sorted(tensors) and all(torch.equal(back[k], tensors[k]) for k in tensors)
    path = tmp_path / "w.safetensors"
    path.write_bytes(a)
    with safe_open(str(path), "pt") as f:
        assert f.metadata() == {"format": "taskctl-policy", "algo": "ppo"}
    with pytest.raises(ValueError, match="complex64"):
        safetensors_bytes({"z": torch.zeros(2, dtype=torch.complex64)})


def test_two_exports_of_one_model_are_byte_identical(small_grid, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    from taskctl.core import config as cfg
    from taskctl.training.rl import build_model
    from taskctl.training.rl_config import TrainConfig

    torch.set_num_threads(1)
    conf = cfg.build(TrainConfig, {"algo": "ppo", "out": str(tmp_path / "a"), "net_arch": [16], "features_dim": 32,
                                   "ppo": {"n_envs": 1, "n_steps": 16, "batch_size": 16}})
    model = build_model(conf, small_grid)
    export_policy(model, tmp_path / "a")
    export_policy(model, tmp_path / "b")
    wa, wb = ((tmp_path / d / "policy.safetensors").read_bytes() for d in "ab")
    assert wa == wb
    policy = load_policy(tmp_path / "a")
    imgs = all_images(small_grid)
    sb3, _ = model.predict(imgs, deterministic=True)
    np.testing.assert_allclose(policy.actions_batch(imgs), sb3, atol=1e-6)
