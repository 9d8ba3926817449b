"""An SB3 zip becomes a policy only through the operator's explicit opt-in."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import numpy as np
import pytest

from taskctl.cli import main
from taskctl.core import config as cfg
from taskctl.policy.weights import load_policy
from taskctl.training.grid import GridData
from taskctl.training.rl_config import TrainConfig
from tests.conftest import all_images


class _Boom:
    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (os.system, (f"touch {self.marker}",))


def test_zip_refused_without_opt_in(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    marker = tmp_path / "executed"
    z = tmp_path / "evil.zip"
    z.write_bytes(pickle.dumps(_Boom(str(marker))))
    assert main(["import-policy", str(z), "--out", str(tmp_path / "p")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--trust-pickle" in err
    assert not marker.exists() and not (tmp_path / "p").exists()


def test_trusted_zip_converts_to_a_data_policy(small_grid: GridData, tmp_path: Path) -> None:
    import torch

    from taskctl.training.rl import build_model

    torch.set_num_threads(1)
    config = cfg.build(TrainConfig, {"algo": "dqn", "out": str(tmp_path / "x"), "net_arch": [16],
                                     "features_dim": 32, "dqn": {"buffer_size": 100}})
    model = build_model(config, small_grid)
    model.save(str(tmp_path / "model.zip"))
    assert main(["import-policy", str(tmp_path / "model.zip"), "--out", str(tmp_path / "pol"), "--trust-pickle"]) == 0
    policy = load_policy(tmp_path / "pol")
    imgs = all_images(small_grid)
    assert np.array_equal(policy.actions_batch(imgs), model.predict(imgs, deterministic=True)[0])
