"""The offline grid environment: checkers, the paper's reward, nearest-grid-point moves."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from taskctl.policy.actions import DISCRETE_OFFSETS
from taskctl.training.grid import GridData
from taskctl.training.offline_env import OfflineGridEnv, distance_term

N_X, N_Y = 7, 6  # columns, rows of the small grid; target (3, 3)


def _term(r: int, c: int) -> float:
    return -(abs(c - 3) / N_X + abs(r - 3) / N_Y) / 2


@pytest.mark.parametrize("mode", ["discrete", "continuous"])
@pytest.mark.parametrize("augment", [False, True])
def test_env_passes_both_checkers(small_grid: GridData, mode: str, augment: bool) -> None:
    kw = {"noise_std": 4.0, "jitter_px": 2} if augment else {}
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*minimal resolution.*")  # 32 px test images
        warnings.filterwarnings("ignore", message=".*alternative render modes.*")
        gym_check_env(OfflineGridEnv(small_grid, action_mode=mode, **kw))  # type: ignore[arg-type]
        sb3_check_env(OfflineGridEnv(small_grid, action_mode=mode, **kw), warn=True)  # type: ignore[arg-type]


def test_observation_is_a_copy_of_the_recorded_image(small_grid: GridData) -> None:
    env = OfflineGridEnv(small_grid)
    obs, info = env.reset(seed=0, options={"start": (1, 2)})
    assert obs.dtype == np.uint8 and obs.shape == (32, 32, 3)
    assert np.array_equal(obs, small_grid.images[1, 2]) and not np.shares_memory(obs, small_grid.images)
    assert info["cell"] == (1, 2) and info["path"] == [(1, 2)]
    assert info["offset"] == pytest.approx((-0.001, -0.002))


def test_reward_at_target_one_step_away_and_out_of_bounds(small_grid: GridData) -> None:
    env = OfflineGridEnv(small_grid, action_mode="discrete")
    # One step away from the target: +1 mm in x reaches it -> r = 1, terminated.
    env.reset(options={"start": (3, 2)})
    obs, r, term, trunc, info = env.step(1)
    assert (r, term, trunc, info["is_success"], info["cell"]) == (1.0, True, False, True, (3, 3))
    assert np.array_equal(obs, small_grid.images[3, 3])
    # A non-terminal step: the normalised Manhattan term at the new cell.
    env.reset(options={"start": (3, 0)})
    _, r, term, _, info = env.step(1)
    assert info["cell"] == (3, 1) and not term
    assert r == pytest.approx(-(2 / N_X) / 2) == pytest.approx(_term(3, 1))
    _, r, _, _, info = env.step(7)  # +5 mm in y: (3, 1) -> (8, 1) is off the 6-row grid
    assert info["out_of_bounds"] and info["cell"] == (3, 1)
    assert r == pytest.approx(-(2 / N_X + 5 / N_Y) / 2 - 10.0)
    # Out of bounds across the low edge: the term at the lattice point aimed at, minus beta.
    env.reset(options={"start": (0, 0)})
    _, r, term, trunc, info = env.step(4)  # -1 mm in y -> row -1
    assert term and not trunc and info["out_of_bounds"] and info["path"] == [(0, 0)]
    assert r == pytest.approx(_term(-1, 0) - 10.0)
    assert distance_term(small_grid, 3, 3) == 0.0
    assert distance_term(small_grid, 0, 0) == pytest.approx(-(3 / 7 + 3 / 6) / 2)


def test_discrete_action_table_is_the_papers() -> None:
    mm = {(round(dx * 1000), round(dy * 1000)) for dx, dy in DISCRETE_OFFSETS}
    assert mm == {(-1, 0), (1, 0), (-5, 0), (5, 0), (0, -1), (0, 1), (0, -5), (0, 5)}
    assert len(DISCRETE_OFFSETS) == 8


def test_continuous_actions_go_to_the_nearest_grid_point(small_grid: GridData) -> None:
    env = OfflineGridEnv(small_grid, action_mode="continuous")
    cases = [
        ((0.29, 0.0), (1, 1)),  # +1.45 mm x -> 1 column
        ((0.31, 0.0), (1, 2)),  # +1.55 mm x -> 2 columns
        ((0.0, 0.19), (2, 0)),  # +0.95 mm y -> 1 row
        ((0.05, 0.09), (1, 0)),  # below half a cell: stays
        ((1.0, 0.6), (4, 5)),  # +5 mm x, +3 mm y
        ((3.0, 0.0), (1, 5)),  # clipped to +5 mm
    ]
    for action, cell in cases:
        env.reset(options={"start": (1, 0)})
        _, r, term, _, info = env.step(np.asarray(action, dtype=np.float32))
        assert info["cell"] == cell, action
        assert not term and r == pytest.approx(_term(*cell))
    env.reset(options={"start": (1, 0)})
    _, r, term, _, info = env.step(np.asarray([-0.11, 0.0], dtype=np.float32))  # -0.55 mm -> column -1
    assert term and info["out_of_bounds"] and r == pytest.approx(_term(1, -1) - 10.0)


def test_truncation_after_max_steps(small_grid: GridData) -> None:
    env = OfflineGridEnv(small_grid, max_steps=3)
    env.reset(options={"start": (0, 0)})
    outs = [env.step(a) for a in (1, 0, 1)]  # right, left, right: never terminal
    assert [o[2] for o in outs] == [False] * 3
    assert [o[3] for o in outs] == [False, False, True]
    assert outs[-1][4]["path"] == [(0, 0), (0, 1), (0, 0), (0, 1)]


def test_random_starts_are_uniform_over_non_target_cells(small_grid: GridData) -> None:
    env = OfflineGridEnv(small_grid)
    seen = [env.reset(seed=s)[1]["cell"] for s in range(800)]
    assert (3, 3) not in seen
    assert len(set(seen)) == 41
    counts = np.bincount([r * 7 + c for r, c in seen], minlength=42)
    assert counts[counts > 0].min() >= 5  # 800/41 ~ 19.5 per cell
    a = [OfflineGridEnv(small_grid).reset(seed=11)[1]["cell"] for _ in range(3)]
    assert a[0] == a[1] == a[2]


def test_augmentation_is_seeded_and_off_by_default(small_grid: GridData) -> None:
    env = OfflineGridEnv(small_grid, noise_std=5.0, jitter_px=1)
    o1, _ = env.reset(seed=4, options={"start": (2, 2)})
    o2, _ = env.reset(seed=4, options={"start": (2, 2)})
    assert np.array_equal(o1, o2) and not np.array_equal(o1, small_grid.images[2, 2])
    assert np.abs(o1.astype(int) - small_grid.images[2, 2].astype(int)).mean() < 40
    plain, _ = OfflineGridEnv(small_grid).reset(seed=4, options={"start": (2, 2)})
    assert np.array_equal(plain, small_grid.images[2, 2])
