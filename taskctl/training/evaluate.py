"""Exact offline evaluation: run a deterministic policy from every non-target start cell.

All episodes step in lock-step with batched inference, using the same transition and the
same limits as :class:`~taskctl.training.offline_env.OfflineGridEnv`, so the numbers are
what the environment would give, without sampling.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from taskctl.core.metrics import ats, path_length
from taskctl.policy.actions import DEFAULT_MAX_STEP, continuous_offsets, discrete_offsets
from taskctl.training.grid import GridData
from taskctl.training.offline_env import DEFAULT_BETA, DEFAULT_MAX_STEPS, transition


@runtime_checkable
class OffsetPredictor(Protocol):
    """Anything that maps a batch of uint8 (N, H, W, 3) images to (N, 2) offsets in metres."""

    def predict_batch(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray: ...


class SB3Predictor:
    """:class:`OffsetPredictor` over an SB3 PPO/DQN model (its own deterministic ``predict``)."""

    def __init__(self, model: Any, max_step: float = DEFAULT_MAX_STEP, table: str = "paper",
                 curve: str = "linear") -> None:
        import gymnasium as gym

        self.model = model
        self.discrete = isinstance(model.action_space, gym.spaces.Discrete)
        self.max_step, self.curve = float(max_step), curve
        self._offsets = np.asarray(discrete_offsets(table), dtype=np.float64)

    def predict_batch(self, obs: Any, deterministic: bool = True) -> np.ndarray:
        actions, _ = self.model.predict(obs, deterministic=deterministic)
        if self.discrete:
            return self._offsets[np.asarray(actions, dtype=np.int64).reshape(-1)]
        return continuous_offsets(actions, self.max_step, self.curve)


class _CallablePredictor:
    def __init__(self, fn: Callable[[np.ndarray], np.ndarray]) -> None:
        self.fn = fn

    def predict_batch(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        return np.asarray(self.fn(obs), dtype=np.float64).reshape(-1, 2)


def as_predictor(policy: Any, max_step: float = DEFAULT_MAX_STEP) -> OffsetPredictor:
    """Wrap an AlignPolicy, an SB3 model or a callable ``obs_batch -> offsets`` as a predictor."""
    if hasattr(policy, "policy") and hasattr(policy, "predict") and hasattr(policy, "action_space"):
        return SB3Predictor(policy, max_step)
    if isinstance(policy, OffsetPredictor):
        return policy
    if callable(policy):
        return _CallablePredictor(policy)
    raise TypeError(f"cannot evaluate {type(policy).__name__}: expected an AlignPolicy, SB3 model or callable")


def lockstep(solved: np.ndarray, predictor: Any, observe: Callable[[np.ndarray], Any],
             advance: Callable[[int, np.ndarray], str | None], *, max_steps: int,
             batch_size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Deterministic episodes stepped in lock-step with batched inference.

    ``solved``: episodes already successful at their start; ``observe(idx)`` gives the batch of
    observations of the active episodes ``idx``; ``advance(i, offset)`` applies episode ``i``'s
    offset (m; a predictor that ranks its actions gives (N, K, 2) and ``advance`` its (K, 2)) and says ``"out"`` (it ended in failure), ``"success"`` or None (it goes on).
    Returns the boolean ``success`` and ``out`` arrays and the steps each episode took.
    """
    n = len(solved)
    success, done = solved.astype(bool).copy(), solved.astype(bool).copy()
    out = np.zeros(n, dtype=bool)
    steps = np.zeros(n, dtype=np.int64)
    for _ in range(max_steps):
        active = np.flatnonzero(~done)
        if active.size == 0:
            break
        for lo in range(0, active.size, batch_size):
            idx = active[lo: lo + batch_size]
            offsets = np.asarray(predictor.predict_batch(observe(idx), deterministic=True), dtype=np.float64)
            offsets = offsets.reshape(len(idx), -1, 2) if offsets.ndim == 3 else offsets.reshape(-1, 2)
            for i, d in zip(idx, offsets, strict=True):
                steps[i] += 1
                outcome = advance(int(i), d)
                if outcome == "out":
                    out[i] = done[i] = True
                elif outcome == "success":
                    success[i] = done[i] = True
    return success, out, steps


def episode_counts(success: np.ndarray, out: np.ndarray, steps: np.ndarray,
                   trials: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The counts every exact evaluation reports: success rate, out of bounds, timeouts, and
    the successes' mean steps and path length (``trials``' ``path_xy``; None without one)."""
    n, n_success = len(success), int(success.sum())
    lengths = [path_length(t["path_xy"]) for t in trials if t["success"]]
    return {"success_rate": n_success / n, "n_starts": n, "n_success": n_success,
            "n_out_of_bounds": int(out.sum()), "n_timeout": int((~success & ~out).sum()),
            "mean_steps": float(steps[success].mean()) if n_success else None,
            "mean_path_length_m": float(np.mean(lengths)) if lengths else None}


def evaluate_offline(
    policy: Any,
    grid: GridData,
    *,
    max_steps: int = DEFAULT_MAX_STEPS,
    beta: float = DEFAULT_BETA,
    max_step: float = DEFAULT_MAX_STEP,
    starts: Sequence[tuple[int, int]] | None = None,
    batch_size: int = 512,
) -> dict[str, Any]:
    """Success rate, mean steps and ATS of ``policy`` (deterministic) from every start cell.

    Returns a JSON-able dict: ``success_rate``, ``n_starts``, ``n_success``,
    ``n_out_of_bounds``, ``n_timeout``, ``mean_steps`` (successful episodes; None if none),
    ``ats`` (mean traveling score of successful episodes over the visited grid points;
    None if none), ``failed_starts`` ([[r, c], ...]).
    ``max_step`` (m) scales an SB3 PPO model's actions; AlignPolicy carries its own.
    """
    predictor = as_predictor(policy, max_step)
    cells: list[tuple[int, int]] = [
        (int(s[0]), int(s[1])) for s in (starts if starts is not None else grid.start_cells())
    ]
    n = len(cells)
    if n == 0:
        raise ValueError("evaluate_offline: no start cells")
    paths: list[list[tuple[int, int]]] = [[c] for c in cells]

    def observe(idx: np.ndarray) -> np.ndarray:
        return grid.images[[paths[i][-1][0] for i in idx], [paths[i][-1][1] for i in idx]]

    def advance(i: int, d: np.ndarray) -> str | None:
        cell, _, terminated, oob = transition(grid, paths[i][-1], float(d[0]), float(d[1]), beta)
        if oob:
            return "out"
        paths[i].append(cell)
        return "success" if terminated else None

    # a start on the target counts as solved in 0 steps
    solved = np.array([c == grid.target_rc for c in cells], dtype=bool)
    success, out, steps = lockstep(solved, predictor, observe, advance, max_steps=max_steps, batch_size=batch_size)
    trials: list[dict[str, Any]] = [
        {"success": bool(success[i]), "path_xy": [grid.offset_of(*c) for c in paths[i]]}
        for i in range(n)
        if cells[i] != grid.target_rc
    ]
    return {
        **episode_counts(success, out, steps, trials),
        "ats": ats(trials),
        "max_steps": max_steps,
        "failed_starts": [list(cells[i]) for i in np.flatnonzero(~success)],
    }
