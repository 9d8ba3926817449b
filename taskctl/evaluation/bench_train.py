"""Offline training throughput: environment steps per second of a PPO/DQN training config on
its own records, for each (image_pool, torch threads) variant, all measured in one run, the
first variant the baseline. Each variant builds a fresh model (the config's seed), learns one
warm-up rollout, then ``steps`` more, timed; a callback splits the timed wall into rollout
collection (env steps and the policy's forward passes) and the rest (PPO's update epochs,
DQN's gradient steps)."""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Sequence
from typing import Any

from taskctl.training.grid import load_grid
from taskctl.training.rl import build_model
from taskctl.training.rl_config import TrainConfig


def _timer() -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class _Rollouts(BaseCallback):
        """Wall time spent inside rollout collection."""

        def __init__(self) -> None:
            super().__init__()
            self.rollout_s, self._t = 0.0, 0.0

        def _on_rollout_start(self) -> None:
            self._t = time.perf_counter()

        def _on_rollout_end(self) -> None:
            self.rollout_s += time.perf_counter() - self._t

        def _on_step(self) -> bool:
            return True

    return _Rollouts()


def bench_train(config: TrainConfig, variants: Sequence[tuple[int, int]], steps: int) -> dict[str, Any]:
    """Time ``steps`` environment steps of ``config`` per (image_pool, threads) variant."""
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import torch

    grid = load_grid(config.grid)
    more = [load_grid(p) for p in config.more_grids]
    rollout = config.ppo.n_envs * config.ppo.n_steps if config.algo == "ppo" else config.dqn.learning_starts + 1
    before = torch.get_num_threads()
    rows: list[dict[str, Any]] = []
    try:
        for pool, threads in variants:
            torch.set_num_threads(threads)
            cfg = dataclasses.replace(config, image_pool=pool, torch_threads=threads)
            cfg.validate()
            model = build_model(cfg, grid, more)
            model.learn(total_timesteps=rollout, progress_bar=False)  # warm-up: buffers, first update
            done = int(model.num_timesteps)
            timer = _timer()
            t0 = time.perf_counter()
            model.learn(total_timesteps=steps, callback=timer, reset_num_timesteps=False, progress_bar=False)
            wall = time.perf_counter() - t0
            n = int(model.num_timesteps) - done
            rows.append({"image_pool": pool, "threads": threads, "steps": n, "wall_s": round(wall, 3),
                         "rollout_s": round(timer.rollout_s, 3), "update_s": round(wall - timer.rollout_s, 3),
                         "steps_per_s": round(n / wall, 1)})
    finally:
        torch.set_num_threads(before)
    base = rows[0]["steps_per_s"]
    for r in rows:
        r["speedup"] = round(r["steps_per_s"] / base, 2) if base > 0 else None
    return {"algo": config.algo, "grid": str(config.grid), "more_grids": [str(p) for p in config.more_grids],
            "steps": steps, "cpus": os.cpu_count(), "variants": rows}
