"""Offline training of the alignment policies (PPO, DQN) with stable-baselines3.

Every ``eval_every`` environment steps (and at the end) the deterministic policy is
evaluated EXACTLY from every non-target start cell; the best evaluation is kept (greedy
DQN swings between evaluations) and exported to ``out``; training stops early once the
success rate has been >= ``target_success`` for ``stop_after`` evaluations in a row, and
then the export is the best of those: a single solved evaluation between unsolved ones
(PPO swings too) does not carry over to the sim, a run of them does. ``stop_export: last``
exports the last of the solved run instead, the most trained policy that held
(docs/results/train_speed/). The settings are :mod:`taskctl.training.rl_config`'s.
"""

from __future__ import annotations

import copy
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from taskctl.core.config import to_dict
from taskctl.core.errors import ConfigError
from taskctl.core.io import sha256_file
from taskctl.training.evaluate import SB3Predictor, evaluate_offline
from taskctl.training.grid import GridData, load_grid
from taskctl.training.nstep import NStepDictReplayBuffer
from taskctl.training.offline_env import OfflineGridEnv
from taskctl.training.rl_config import TrainConfig, TrainResult
from taskctl.training.sb3 import AlignCNN, export_policy
from taskctl.training.screen import SCREEN_SEED_BASE, SimScreen
from taskctl.training.touch_env import TouchGridEnv, evaluate_touch, touch_starts

__all__ = ["build_model", "evaluate_offline", "make_env", "policy_kwargs", "sb3_model", "train"]


def make_env(grid: GridData, config: TrainConfig, more: Sequence[GridData] = ()) -> OfflineGridEnv | TouchGridEnv:
    """The training environment for ``config`` (discrete for DQN, continuous for PPO): the
    touch env (image + wrench, continuous state, the real play) on a grid with a touch record,
    else the paper's grid env."""
    e = config.env
    if grid.touched:
        return TouchGridEnv([grid, *more], jitter_px=e.jitter_px, action_mode="discrete" if config.algo == "dqn" else "continuous",
                            max_steps=e.max_steps, beta=e.beta, max_step=e.max_step, noise_std=e.noise_std,
                            wrench_noise=e.wrench_noise, play=e.play, near_starts=e.near_starts,
                            near_radius=e.near_radius, torque_lever=e.torque_lever, progress=e.progress,
                            gamma=config.dqn.gamma if config.algo == "dqn" else config.ppo.gamma,
                            table=e.action_table, rotate=e.rotate, travel=e.travel, curve=e.action_curve,
                            history=e.history)
    return OfflineGridEnv(
        grid,
        action_mode="discrete" if config.algo == "dqn" else "continuous",
        max_steps=e.max_steps,
        beta=e.beta,
        max_step=e.max_step,
        noise_std=e.noise_std,
        jitter_px=e.jitter_px,
    )


#: Fields of the PPO/DQN settings that are not SB3 keyword arguments.
_NOT_SB3 = ("n_envs", "log_std_init", "learning_rate_final")


def policy_kwargs(algo: str, features_dim: int, net_arch: list[int] | tuple[int, ...],
                  log_std_init: float | None = None, image_pool: int = 1) -> dict[str, Any]:
    """SB3 ``policy_kwargs``: the paper's CNN (:class:`AlignCNN`) and a ReLU MLP head of ``net_arch``."""
    from torch import nn


    hidden = [int(v) for v in net_arch]
    kw: dict[str, Any] = {
        "features_extractor_class": AlignCNN,
        "features_extractor_kwargs": {"features_dim": int(features_dim), "image_pool": int(image_pool)},
        "activation_fn": nn.ReLU,
        "net_arch": {"pi": hidden, "vf": hidden} if algo == "ppo" else hidden,
    }
    if log_std_init is not None:
        kw["log_std_init"] = log_std_init
    return kw


def sb3_model(algo: str, venv: Any, params: Any, policy_kw: dict[str, Any], *, seed: int, device: str,
              tensorboard_log: str | None = None) -> Any:
    """SB3 PPO or DQN (``CnnPolicy``) on ``venv``; ``params`` is a PPO/DQN settings dataclass,
    whose field names are SB3's keyword arguments (less :data:`_NOT_SB3`); DQN's ``n_steps`` on
    dict observations goes to :class:`~taskctl.training.nstep.NStepDictReplayBuffer`."""
    import gymnasium as gym
    from stable_baselines3 import DQN, PPO
    from stable_baselines3.common.utils import LinearSchedule

    kw = {k: v for k, v in to_dict(params).items() if k not in _NOT_SB3}
    final = getattr(params, "learning_rate_final", None)
    if final is not None:  # SB3 calls it with the fraction of the run left, 1 -> 0
        kw["learning_rate"] = LinearSchedule(kw["learning_rate"], final, 1.0)
    cls = PPO if algo == "ppo" else DQN
    dict_obs = isinstance(venv.observation_space, gym.spaces.Dict)
    kind = "MultiInputPolicy" if dict_obs else "CnnPolicy"
    if algo == "dqn" and dict_obs and kw.get("n_steps", 1) > 1:  # SB3 sets n-step targets up for arrays only
        kw.update(replay_buffer_class=NStepDictReplayBuffer,
                  replay_buffer_kwargs={"n_steps": kw.pop("n_steps"), "gamma": kw["gamma"]})
    model = cls(kind, venv, **kw, policy_kwargs=policy_kw, seed=seed, device=device,
                tensorboard_log=tensorboard_log, verbose=0)
    if tensorboard_log is None:
        # SB3's default logger makes an empty tempdir/SB3-<date> folder on every learn() even
        # with no output: a logger of no outputs and no folder instead
        from stable_baselines3.common.logger import Logger

        model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def build_model(config: TrainConfig, grid: GridData, more: Sequence[GridData] = ()) -> Any:
    """The untrained SB3 model of ``config`` on ``grid`` (and the ``more`` cells' records)."""
    from stable_baselines3.common.env_util import make_vec_env

    tb = str(config.tensorboard) if config.tensorboard else None
    if tb is not None:
        try:
            import tensorboard  # noqa: F401
        except ImportError:
            raise ConfigError("tensorboard: the `tensorboard` package is not installed; pip install tensorboard or drop the key") from None
    ppo = config.algo == "ppo"
    params = config.ppo if ppo else config.dqn
    venv = make_vec_env(lambda: make_env(grid, config, more), n_envs=config.ppo.n_envs if ppo else 1, seed=config.seed)
    kw = policy_kwargs(config.algo, config.features_dim, config.net_arch, config.ppo.log_std_init if ppo else None,
                       config.image_pool)
    return sb3_model(config.algo, venv, params, kw, seed=config.seed, device=config.device, tensorboard_log=tb)


def _better(a: dict[str, Any], b: dict[str, Any] | None) -> bool:
    """Is evaluation ``a`` better than ``b``: higher SR, then fewer mean steps."""
    if b is None:
        return True
    if a["success_rate"] != b["success_rate"]:
        return bool(a["success_rate"] > b["success_rate"])
    inf = float("inf")
    return bool((a["mean_steps"] or inf) < (b["mean_steps"] or inf))


def train(
    config: TrainConfig, progress: bool = True, log: Callable[[str], None] | None = None
) -> TrainResult:
    """Train ``config.algo`` on the grid file, keep the best exact evaluation, export it.

    ``progress`` shows SB3's tqdm/rich progress bar; ``log`` receives one line per
    evaluation. Raises DatasetError for a bad grid file, ConfigError for bad settings.
    """
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import torch

    if config.torch_threads:
        torch.set_num_threads(config.torch_threads)
    grid = load_grid(config.grid)
    more = [load_grid(p) for p in config.more_grids]
    if more and not (grid.touched and all(g.touched for g in more)):
        raise ConfigError("more_grids: several records train a feeling policy only: every grid needs a touch record")
    eval_grid = load_grid(config.eval_grid) if config.eval_grid is not None else grid
    if eval_grid.touched != grid.touched:
        raise ConfigError(f"eval_grid: {config.eval_grid} {'has' if eval_grid.touched else 'lacks'} a touch record, "
                          f"the training grid {'has' if grid.touched else 'lacks'} one")
    if config.algo == "ppo" and config.ppo.batch_size > config.ppo.n_envs * config.ppo.n_steps:
        raise ConfigError(
            f"ppo.batch_size {config.ppo.batch_size} exceeds n_envs * n_steps = {config.ppo.n_envs * config.ppo.n_steps}"
        )
    model = build_model(config, grid, more)
    screen = None
    if config.screen.starts:
        e = config.env
        screen = SimScreen(config.screen, method=config.algo,
                           seed=SCREEN_SEED_BASE + config.seed if config.screen.seed is None else config.screen.seed,
                           align={"step_decay": e.eval_step_decay, "step_min_gain": e.eval_step_min_gain})
    keeper = _BestKeeper(config, eval_grid, model, log or (lambda _msg: None), train_meta=grid.meta, screen=screen)
    keeper.cells = sorted({int(g.meta["seed"]) for g in (grid, *more, eval_grid)
                           if isinstance(g.meta.get("seed"), int) and not isinstance(g.meta.get("seed"), bool)})
    cb = _eval_callback(keeper, config.eval_every)
    try:
        model.learn(total_timesteps=config.total_timesteps, callback=cb, progress_bar=progress)
        steps = int(model.num_timesteps)
        if cb.last_eval != steps and not cb.stopped:
            keeper.evaluate(steps)
    finally:
        if screen is not None:
            screen.close()
    if keeper.screens and not any(s["passed"] for s in keeper.screens):
        keeper.say(f"no sim screen passed ({len(keeper.screens)} run): the export is the best offline evaluation")
        keeper.chosen = f"the best evaluation (none of {len(keeper.screens)} sim screens passed)"
    wall = time.perf_counter() - keeper.t0
    # Restore the best weights and export them with the run's final provenance.
    model.policy.load_state_dict(keeper.best_weights)
    manifest = keeper.export(keeper.best, keeper.best_step, wall, steps)
    return TrainResult(
        algo=config.algo,
        out_dir=Path(config.out),
        manifest=manifest,
        best_metrics=keeper.best or {},
        best_step=keeper.best_step,
        total_steps=steps,
        wall_time_s=wall,
        eval_time_s=keeper.eval_time,
        steps_per_s=steps / (wall - keeper.off_time) if wall > keeper.off_time else 0.0,
        stopped_early=cb.stopped,
        history=keeper.history,
        model=model,
        screen_time_s=keeper.screen_time,
        screens=keeper.screens,
    )


class _BestKeeper:
    """Exact offline evaluations during training; keeps (and exports) the best weights."""

    def __init__(self, config: TrainConfig, grid: GridData, model: Any, say: Callable[[str], None],
                 train_meta: dict[str, Any] | None = None,
                 screen: Callable[[Callable[[Path], Any]], dict[str, Any]] | None = None) -> None:
        self.config, self.grid, self.model, self.say = config, grid, model, say
        # the sim screen (taskctl.training.screen.SimScreen) the stop rule's export must pass; None = none
        self.screen = screen
        self.screens: list[dict[str, Any]] = []
        self.train_meta = grid.meta if train_meta is None else train_meta
        self.records = {"more_grids": [{"path": str(p), "sha256": sha256_file(p)} for p in config.more_grids],
                        "eval_grid": None if config.eval_grid is None else
                        {"path": str(config.eval_grid), "sha256": sha256_file(config.eval_grid)}}
        self.cfg_dict = to_dict(config)
        self.cells: list[int] = []  # the scene seeds of the records trained and chosen on (the manifest's)
        self.best: dict[str, Any] | None = None
        self.best_step = 0
        self.best_weights: Any = None
        self.solved_in_row = 0
        # the best of the current run of solved evaluations: (metrics, step, weights)
        self.run_best: tuple[dict[str, Any], int, Any] | None = None
        self.chosen = "the best evaluation"
        self.eval_time = 0.0
        self.history: list[dict[str, Any]] = []
        self.t0 = time.perf_counter()
        self._since: tuple[int, float] = (0, self.t0)  # (step, time) at the end of the last evaluation
        # a touch grid: held-out starts off the nodes, fixed for the run (seeded apart from training)
        self.starts = touch_starts(grid, config.env.eval_starts, seed=10_000 + config.seed) if grid.touched else None

    @property
    def screen_time(self) -> float:
        """Wall time of the sim screens."""
        return sum(r["wall_s"] for r in self.screens)

    @property
    def off_time(self) -> float:
        """Wall time not spent training: the evaluations and the screens."""
        return self.eval_time + self.screen_time

    def evaluate(self, step: int) -> bool:
        """Exact evaluation at ``step``; returns True when training should stop."""
        config, t0 = self.config, self.t0
        te = time.perf_counter()
        # training throughput since the last evaluation (its own time left out)
        train_rate = (step - self._since[0]) / (te - self._since[1]) if te > self._since[1] else 0.0
        predictor = SB3Predictor(self.model, config.env.max_step,
                                 table=config.env.action_table if self.grid.touched else "paper",
                                 curve=config.env.action_curve)
        if self.starts is not None:
            metrics = evaluate_touch(predictor, self.grid, starts=self.starts, max_steps=config.env.max_steps,
                                     play=config.env.play, step_decay=config.env.eval_step_decay,
                                     step_min_gain=config.env.eval_step_min_gain, history=config.env.history)
        else:
            metrics = evaluate_offline(predictor, self.grid, max_steps=config.env.max_steps, beta=config.env.beta)
        row = {
            "step": step,
            "wall_s": round(time.perf_counter() - t0, 3),
            "eval_s": round(time.perf_counter() - te, 3),
            "success_rate": metrics["success_rate"],
            "mean_steps": metrics["mean_steps"],
            "ats": metrics["ats"],
            "train_steps_per_s": round(train_rate, 1),
        }
        if self.starts is not None and config.env.eval_step_decay < 1.0:
            # beside the score as deployed, the policy's own offsets (what the stop rule read before)
            row["success_rate_plain"] = evaluate_touch(predictor, self.grid, starts=self.starts,
                                                       max_steps=config.env.max_steps,
                                                       play=config.env.play, history=config.env.history)["success_rate"]
        self.history.append(row)
        self.eval_time += row["eval_s"]
        improved = _better(metrics, self.best)
        if improved:
            self.best, self.best_step = metrics, step
            self.best_weights = copy.deepcopy(self.model.policy.state_dict())
            self.export(metrics, step, time.perf_counter() - t0, step)
        ats_txt = f"{metrics['ats']:.2f}" if metrics["ats"] is not None else "-"
        steps_txt = f"{metrics['mean_steps']:.1f}" if metrics["mean_steps"] is not None else "-"
        self.say(
            f"eval @ {step} steps: SR {metrics['success_rate']:.3f} ({metrics['n_success']}/{metrics['n_starts']}), "
            f"mean steps {steps_txt}, ATS {ats_txt}; {train_rate:.0f} env steps/s training, eval {row['eval_s']:.1f} s"
            f"{'  [best]' if improved else ''}"
        )
        solved = metrics["success_rate"] >= config.target_success
        self.solved_in_row = self.solved_in_row + 1 if solved else 0
        if not solved:
            self.run_best = None
        elif self.run_best is None or _better(metrics, self.run_best[0]):
            weights = self.best_weights if improved else copy.deepcopy(self.model.policy.state_dict())
            self.run_best = (metrics, step, weights)
        stop = bool(config.stop_after and self.solved_in_row >= config.stop_after)
        if stop:
            stop = self._stop(step, metrics)
        self._since = (step, time.perf_counter())
        return stop

    def _stop(self, step: int, metrics: dict[str, Any]) -> bool:
        """The stop rule has fired at ``step``: pick the export (``stop_export``); with a sim
        screen, stop only when that policy passes it, else train on (the next solved evaluation
        is screened; a candidate that failed once gives way to the newest)."""
        config, n = self.config, self.solved_in_row
        last = config.stop_export == "last"
        assert self.run_best is not None
        cand: tuple[dict[str, Any], int, Any] = (metrics, step, None) if last else self.run_best  # None: live weights
        passed = ""
        if self.screen is not None:
            if any(r["step"] == cand[1] for r in self.screens):  # it failed a screen before
                cand, last = (metrics, step, None), True
            record = self._screen(cand)
            if not record["passed"]:
                return False
            passed = f", passed the sim screen ({record['aligned']}/{record['starts']} aligned by the policy)"
        c_metrics, c_step, c_weights = cand
        if c_step != self.best_step:
            self.best, self.best_step = c_metrics, c_step
            self.best_weights = copy.deepcopy(self.model.policy.state_dict()) if c_weights is None else c_weights
            if not last:
                self.say(f"export: the best of the {n} solved evaluations in a row, @ {c_step} "
                         "steps (a better one before them did not hold)")
        if last:
            self.say(f"export: the last of the {n} solved evaluations in a row, @ {c_step} steps")
        self.chosen = (f"the last of {n} solved evaluations in a row (the stop rule){passed}" if last else
                       f"the best of the last {n} solved evaluations in a row (the stop rule){passed}")
        return True

    def _screen(self, cand: tuple[dict[str, Any], int, Any]) -> dict[str, Any]:
        """Run the sim screen on candidate (metrics, step, weights or None = live); record it."""
        assert self.screen is not None
        metrics, step, weights = cand
        live = None if weights is None else copy.deepcopy(self.model.policy.state_dict())

        def export(folder: Path) -> None:
            if weights is not None:
                self.model.policy.load_state_dict(weights)
            try:
                self.export(metrics, step, time.perf_counter() - self.t0, step, out=folder)
            finally:
                if live is not None:
                    self.model.policy.load_state_dict(live)

        record = {"step": step, **self.screen(export)}
        self.screens.append(record)
        verdict = "passed" if record["passed"] else "failed: training on"
        self.say(f"screen @ {step} steps: {record['aligned']}/{record['ran']} aligned by the policy in the {record['world']} sim "
                 f"(of {record['starts']}, seed {record['seed']}; {record['confirmed_on_peg']} on the peg), "
                 f"{record['wall_s']:.0f} s: {verdict}")
        return record

    def export(self, metrics: dict[str, Any] | None, best_step: int, wall: float, steps: int,
               out: Path | None = None) -> Path:
        config = self.config
        return export_policy(
            self.model, config.out if out is None else out, max_step=config.env.max_step, config=self.cfg_dict, seed=config.seed,
            curve=config.env.action_curve, history=config.env.history,
            grid_path=config.grid, grid_meta=self.train_meta,
            metrics={k: v for k, v in (metrics or {}).items() if k != "failed_starts"},
            action_table=config.env.action_table if self.grid.touched else "paper",
            touch=self.grid.meta.get("touch") if self.grid.touched else None,
            training_cells=self.cells,
            decoding={"schedule": {"step_decay": config.env.eval_step_decay,
                                   "step_min_gain": config.env.eval_step_min_gain}}
            if config.env.eval_step_decay < 1.0 else None,
            train_info={
                "best_step": best_step, "chosen": self.chosen, "steps": steps, "wall_time_s": round(wall, 3),
                "eval_time_s": round(self.eval_time, 3),
                **({"screen_time_s": round(self.screen_time, 3), "screens": list(self.screens)} if self.screens else {}),
                "train_steps_per_s": round(steps / (wall - self.off_time), 2) if wall > self.off_time else None,
                "history": list(self.history),
                **self.records,
            },
        )


def _eval_callback(keeper: _BestKeeper, every: int) -> Any:
    """An SB3 callback that runs ``keeper.evaluate`` every ``every`` steps and stops on its word."""
    from stable_baselines3.common.callbacks import BaseCallback

    class _Eval(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.last_eval = 0
            self.stopped = False

        def _on_step(self) -> bool:
            if self.num_timesteps - self.last_eval >= every:
                self.last_eval = self.num_timesteps
                if keeper.evaluate(self.num_timesteps):
                    self.stopped = True
                    return False
            return True

    return _Eval()
