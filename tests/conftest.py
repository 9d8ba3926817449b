"""Shared fixtures: a clean blackboard for every test; a small procedural grid (6 x 7 cells,
32 x 32 images) for the policy and training tests; a detector trained for 2 epochs for the
detector training and loading tests."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import py_trees
import pytest

from taskctl.training.grid import GridData, make_synthetic_grid, save_grid
from taskctl.training.procedural import make_dataset
from taskctl.training.train_detector import DetectorTrainConfig, train_detector


@pytest.fixture(autouse=True)
def clean_blackboard() -> None:
    py_trees.blackboard.Blackboard.clear()


@pytest.fixture(scope="session")
def small_grid() -> GridData:
    """6 rows x 7 cols, target (3, 3); each image a window of one seeded texture."""
    return make_synthetic_grid(n_rows=6, n_cols=7, image_size=32, seed=3)


@pytest.fixture(scope="session")
def small_grid_file(small_grid: GridData, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_grid(tmp_path_factory.mktemp("grid") / "grid.npz", small_grid)


@pytest.fixture(scope="session")
def cell_of_image(small_grid: GridData) -> dict[bytes, tuple[int, int]]:
    """Image bytes -> cell (the synthetic images are all distinct)."""
    table = {
        small_grid.images[r, c].tobytes(): (r, c)
        for r in range(small_grid.n_rows)
        for c in range(small_grid.n_cols)
    }
    assert len(table) == small_grid.n_rows * small_grid.n_cols
    return table


@pytest.fixture(scope="session")
def trained_detector(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 2-epoch model on 40 procedural images (wiring only, not quality)."""
    root = tmp_path_factory.mktemp("det")
    make_dataset(root / "data", 32, 8, seed=5)
    cfg = DetectorTrainConfig(dataset=root / "data", out=root / "model", epochs=2, batch_size=8, threads=1)
    train_detector(cfg, progress=False)
    return root / "model"


def all_images(grid: GridData) -> np.ndarray:
    """(R*C, H, W, 3) images in row-major cell order."""
    return grid.images.reshape(-1, *grid.image_shape)


def script_offline_evaluations(monkeypatch: pytest.MonkeyPatch, rates: list[float],
                               steps: list[float]) -> dict[int, Any]:
    """The trainer's exact evaluations, scripted: the i-th returns (SR, mean steps) = the i-th of
    ``rates``, ``steps``. Returns {i: the policy's weights at evaluation i}, filled as they run."""
    from taskctl.training import rl

    script = iter(zip(rates, steps, strict=True))
    weights_at: dict[int, Any] = {}

    def scripted(predictor: Any, grid: Any, **_: Any) -> dict[str, Any]:
        sr, n = next(script)
        weights_at[len(weights_at) + 1] = {k: v.clone() for k, v in predictor.model.policy.state_dict().items()}
        return {"success_rate": sr, "mean_steps": n, "ats": 1.0, "n_success": int(sr * 10), "n_starts": 10}

    monkeypatch.setattr(rl, "evaluate_offline", scripted)
    return weights_at
