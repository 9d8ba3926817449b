"""Settings of an offline RL training run (``taskctl train ppo|dqn``): SB3 PPO and DQN
hyperparameters, the offline env, the run's own settings; and what a run produced.

Defaults are the settings that train this grid task (``shared/notes/rl.md``): PPO with 8
envs, n_steps 128, batch 128, 10 epochs, lr 3e-4, ent_coef 0, log_std_init -1; DQN with a 50k
buffer, learning_starts 1000, exploration fraction 0.3, target update 1000, lr 1e-4. The
training itself is :mod:`taskctl.training.rl`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from taskctl.core.config import nonnegative, positive
from taskctl.policy.actions import DEFAULT_STEP_FLOOR, StepSchedule
from taskctl.policy.networks import IMAGE_POOLS
from taskctl.training.screen import ScreenParams
from taskctl.training.touch_env import PLAY

__all__ = ["DQNParams", "EnvParams", "PPOParams", "TrainConfig", "TrainResult"]


@dataclass(frozen=True, kw_only=True)
class PPOParams:
    """SB3 PPO hyperparameters."""

    n_envs: int = positive(8)
    n_steps: int = positive(128)  # per env per rollout
    batch_size: int = positive(128)
    n_epochs: int = positive(10)
    learning_rate: float = positive(3e-4)
    # the rate at the end of total_timesteps, linear from learning_rate (None: constant)
    learning_rate_final: float | None = None
    ent_coef: float = nonnegative(0.0)
    log_std_init: float = -1.0  # log of the initial action std (actions in [-1, 1])
    gamma: float = positive(0.99)
    gae_lambda: float = positive(0.95)
    clip_range: float = positive(0.2)
    vf_coef: float = nonnegative(0.5)
    max_grad_norm: float = positive(0.5)
    # an update's epochs stop once the policy's approximate KL from the rollout's passes 1.5x
    # this (SB3's target_kl; None: all n_epochs)
    target_kl: float | None = None

    def validate(self) -> None:
        if self.target_kl is not None and not (math.isfinite(self.target_kl) and self.target_kl > 0):
            raise ValueError(f"ppo.target_kl must be a positive number (or absent), got {self.target_kl!r}")
        f = self.learning_rate_final
        if f is not None and not (math.isfinite(f) and 0 < f <= self.learning_rate):
            raise ValueError(f"ppo.learning_rate_final must lie in (0, learning_rate = {self.learning_rate:g}], got {f!r}")


@dataclass(frozen=True, kw_only=True)
class DQNParams:
    """SB3 DQN hyperparameters."""

    buffer_size: int = positive(50_000)  # 50k 64x64x3 transitions take about 1.6 GB RAM
    learning_starts: int = nonnegative(1000)
    exploration_fraction: float = positive(0.3)
    exploration_initial_eps: float = nonnegative(1.0)
    exploration_final_eps: float = nonnegative(0.05)
    target_update_interval: int = positive(1000)
    learning_rate: float = positive(1e-4)
    batch_size: int = positive(32)
    train_freq: int = positive(4)
    gradient_steps: int = positive(1)
    gamma: float = positive(0.99)
    # n-step returns (SB3's n_steps): each target sums n rewards before bootstrapping, so a
    # success's value reaches the starts n times faster than with one-step targets
    n_steps: int = positive(1)


@dataclass(frozen=True, kw_only=True)
class EnvParams:
    """Offline grid environment settings (the paper's values by default)."""

    max_steps: int = positive(30)  # episode length limit
    beta: float = nonnegative(10.0)  # out-of-grid penalty
    max_step: float = positive(0.005)  # m (YAML max_step_mm), PPO's action scale
    noise_std: float = nonnegative(0.0)  # grey levels of Gaussian observation noise (0 = off)
    jitter_px: int = nonnegative(0)  # random image shift in pixels (0 = off)
    wrench_noise: float = nonnegative(0.0)  # N (and N m per cm) of Gaussian wrench noise, touch grids only
    play: float = positive(PLAY)  # m (YAML play_mm): success within this of the hole, touch grids only
    eval_starts: int = positive(500)  # held-out starts of the exact evaluation on a touch grid
    near_starts: float = nonnegative(0.0)  # touch grids: the fraction of episodes starting near the hole
    near_radius: float = positive(0.002)  # m (YAML near_radius_mm)
    torque_lever: float = positive(0.1)  # m (YAML torque_lever_mm): the wrench noise's torque = its force x this
    progress: float = nonnegative(0.0)  # touch grids: potential-based reward per mm closed on the hole (0 = off)
    travel: float = nonnegative(0.0)  # touch grids: reward paid per mm the gear moved (0 = off)
    action_curve: Literal["linear", "quadratic"] = "linear"  # PPO: the action's per-axis curve (taskctl.policy.actions)
    # touch grids: the policy also reads its own last step (taskctl.policy.observation.history_features),
    # to learn the step schedule instead of having one imposed (manifest obs_wrench.history)
    history: bool = False
    action_table: Literal["fine", "fine01"] = "fine"  # touch grids, DQN: the discrete table (taskctl.policy.actions)
    rotate: float = nonnegative(0.0)  # rad (YAML rotate_deg), touch grids: an episode's view turned within +-this
    # touch grids: the exact evaluations move by the policy's offsets through Align's step-size
    # schedule (AlignParams.step_decay, step_min_gain): the policy scored as it is deployed (1 = off)
    eval_step_decay: float = positive(1.0)
    eval_step_min_gain: float = positive(DEFAULT_STEP_FLOOR)

    def validate(self) -> None:
        try:  # the schedule's own rule checks its range
            StepSchedule(self.eval_step_decay, self.eval_step_min_gain)
        except ValueError as exc:
            raise ValueError(f"env.eval_step_decay / env.eval_step_min_gain: {exc}") from None


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """One offline training run (``configs/train/ppo.yaml``, ``configs/train/dqn.yaml``)."""

    algo: Literal["ppo", "dqn"]
    grid: Path = Path("data/grid.npz")  # grid file recorded by `taskctl sample`
    # touch records of further cells: each episode replays one of grid + these, drawn at random
    more_grids: tuple[Path, ...] = ()
    # a touch record of a cell not trained on: the exact evaluations' (held-out cell and starts);
    # None = the first training record's (held-out starts only)
    eval_grid: Path | None = None
    out: Path  # policy directory (manifest.json + policy.safetensors)
    total_timesteps: int = positive(200_000)  # environment steps (upper bound)
    seed: int = 0
    eval_every: int = positive(10_000)  # environment steps between exact evaluations
    target_success: float = positive(0.99)  # success rate that counts as solved
    stop_after: int = nonnegative(3)  # stop once solved this many evals in a row (0 = never)
    # what the stop rule exports: "best" = the best of its solved evaluations in a row (higher SR,
    # then fewer mean steps), "last" = the last of them, the most trained policy that held
    stop_export: Literal["best", "last"] = "best"
    tensorboard: Path | None = None  # SB3 tensorboard log dir (needs `tensorboard`)
    features_dim: int = positive(256)  # CNN output width
    net_arch: tuple[int, ...] = ()  # hidden widths of the MLP head after the CNN
    # the CNN averages the image over this many pixels a side first (1 = off; 2: 64 px -> 32 px,
    # about half the cost of a PPO update on this machine's CPU)
    image_pool: int = positive(1)
    device: str = "cpu"  # torch device for SB3 ("cpu", "cuda", "auto")
    torch_threads: int = nonnegative(0)  # torch intra-op threads (0 = torch default)
    env: EnvParams = field(default_factory=EnvParams)
    # a rehearsal in the physics sim the stop rule's export must pass (taskctl.training.screen; starts 0 = none)
    screen: ScreenParams = field(default_factory=ScreenParams)
    ppo: PPOParams = field(default_factory=PPOParams)
    dqn: DQNParams = field(default_factory=DQNParams)

    def validate(self) -> None:
        if self.target_success > 1.0:
            raise ValueError(f"target_success must be <= 1, got {self.target_success}")
        if any(w <= 0 for w in self.net_arch):
            raise ValueError(f"net_arch widths must be > 0, got {list(self.net_arch)}")
        if self.dqn.exploration_fraction > 1.0:
            raise ValueError("dqn.exploration_fraction must be <= 1")
        if self.image_pool not in IMAGE_POOLS:
            raise ValueError(f"image_pool must be one of {', '.join(map(str, IMAGE_POOLS))}, got {self.image_pool}")


@dataclass
class TrainResult:
    """What a training run produced (best = the best exact evaluation)."""

    algo: str
    out_dir: Path
    manifest: Path
    best_metrics: dict[str, Any]
    best_step: int
    total_steps: int
    wall_time_s: float  # including evaluations
    eval_time_s: float
    steps_per_s: float  # environment steps per second of training (evaluations and screens excluded)
    stopped_early: bool
    history: list[dict[str, Any]]
    model: Any = field(default=None, repr=False)  # the SB3 model, best weights restored
    screen_time_s: float = 0.0  # wall time of the sim screens (in wall_time_s)
    screens: list[dict[str, Any]] = field(default_factory=list)  # one record per sim screen
