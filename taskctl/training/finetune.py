"""Fine-tuning an offline alignment policy in the physics sim with the sparse reward.

The paper pre-trains offline on the recorded grid and fine-tunes on the real robot for about
ten minutes. Here the "real robot" is the pybullet cell (:class:`~taskctl.training.sim_env.SimAlignEnv`,
driving the real Align behaviour): reward 1 when the gear drops onto the peg, else 0.

- The parent policy's inference weights (safetensors export) are loaded into an SB3 model of
  the same architecture as :mod:`taskctl.training.rl` builds (AlignCNN trunk, ReLU head,
  ``net_arch`` and ``features_dim`` from the parent's manifest); a round trip through
  :func:`~taskctl.training.sb3.inference_state` must give back the parent's tensors.
- PPO: the export has no value head, so it starts fresh, with its output layer ZEROED:
  the value starts at 0 everywhere and (the CNN being shared by the actor and the critic) no
  value-loss gradient reaches the pre-trained trunk until the head has learnt something.
- DQN: ``q_net_target`` starts as a copy of ``q_net``; exploration stays low (eps 0.05 -> 0.02).
- Every ``eval_every`` environment steps (and at the start: the parent) the deterministic
  policy runs from ``eval_starts`` fixed starts (:func:`~taskctl.evaluation.align.draw_starts`
  with ``eval_seed``, each start in the same re-calibrated cell every time, drawn from
  ``eval_seed``) in a second env on the same grasped cell (the training episode's state and
  its cell are restored after it); the best evaluation (success rate, then fewer
  steps, then less simulated time) is kept and exported to ``out``. Training stops at
  ``total_timesteps`` or when ``max_wall_s`` of wall time (evaluations included) is spent.
- Finally the parent and the best fine-tuned policy, both loaded back from their files, run
  from the same ``final_eval_starts`` starts in the same cells (``final_eval_seed``), recorded
  in the manifest.
"""

from __future__ import annotations

import copy
import hashlib
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from behaviors.align import AlignParams
from taskctl.core.config import build, nonnegative, positive, to_dict
from taskctl.core.errors import ConfigError, ModelError
from taskctl.models import MODELS_DIR, resolve
from taskctl.motion.touch import TouchParams
from taskctl.policy.observation import reads_history
from taskctl.policy.weights import WEIGHTS_NAME, load_policy, read_manifest, read_weights
from taskctl.training.rl import policy_kwargs, sb3_model
from taskctl.training.sb3 import export_policy, inference_state
from taskctl.training.sim_env import SimAlignEnv, evaluate_sim, policy_actor
from taskctl.trials.stage2 import draw_starts

__all__ = [
    "FinetuneConfig",
    "FinetuneDQN",
    "FinetunePPO",
    "FinetuneResult",
    "SimEnvParams",
    "build_model",
    "finetune",
    "load_inference_weights",
]


@dataclass(frozen=True, kw_only=True)
class FinetunePPO:
    """SB3 PPO settings for fine-tuning (one sim env)."""

    n_steps: int = positive(128)  # env steps per rollout
    batch_size: int = positive(32)
    n_epochs: int = positive(4)
    learning_rate: float = positive(1e-5)
    ent_coef: float = nonnegative(0.0)
    gamma: float = positive(0.95)  # sparse reward within 30 steps
    gae_lambda: float = positive(0.95)
    clip_range: float = positive(0.1)
    vf_coef: float = nonnegative(0.5)
    max_grad_norm: float = positive(0.5)


@dataclass(frozen=True, kw_only=True)
class FinetuneDQN:
    """SB3 DQN settings for fine-tuning: low exploration, small buffer."""

    buffer_size: int = positive(5000)  # 64x64x3 uint8: about 120 MB with next observations
    learning_starts: int = nonnegative(64)
    exploration_fraction: float = positive(0.5)
    exploration_initial_eps: float = nonnegative(0.05)
    exploration_final_eps: float = nonnegative(0.02)
    target_update_interval: int = positive(200)
    learning_rate: float = positive(5e-5)
    batch_size: int = positive(32)
    train_freq: int = positive(4)
    gradient_steps: int = positive(1)
    gamma: float = positive(0.95)
    # n-step returns, as the offline trainer's dqn.n_steps (a feeling parent's 3 with gamma 0.9:
    # its Q-values are those targets' fixed point; other targets re-fit them from the small buffer)
    n_steps: int = positive(1)


@dataclass(frozen=True, kw_only=True)
class SimEnvParams:
    """:class:`~taskctl.training.sim_env.SimAlignEnv` settings."""

    max_steps: int = positive(30)  # actions per episode
    reach: float = positive(0.015)  # m (YAML reach_mm): starts within this of the peg axis
    step_time_limit: float = positive(10.0)  # s of simulated time for one action


@dataclass(frozen=True, kw_only=True)
class FinetuneConfig:
    """One fine-tuning run (``configs/train/finetune.yaml``; ``algo`` comes from the command)."""

    algo: Literal["ppo", "dqn"]
    policy: Path | None = None  # parent policy dir (default taskctl/models/policies/<algo>)
    out: Path | None = None  # output dir (default taskctl/models/policies/<algo>_finetuned)
    total_timesteps: int = positive(2000)  # env steps (upper bound; PPO rounds up to n_steps)
    max_wall_s: float = positive(600.0)  # s of wall time for training + periodic evaluations
    seed: int = 0
    eval_every: int = positive(256)  # env steps between evaluations
    eval_starts: int = positive(10)  # fixed starts of the periodic evaluation
    eval_seed: int = 1000
    final_eval_starts: int = nonnegative(20)  # parent vs fine-tuned at the end (0 = skip)
    final_eval_seed: int = 2000
    device: str = "cpu"
    torch_threads: int = nonnegative(1)  # torch intra-op threads (0 = torch default)
    env: SimEnvParams = field(default_factory=SimEnvParams)
    # Align parameters of the sim env, as a task file gives them (e.g. the feeling PPO's step
    # schedule, step_decay 0.7 / step_min_gain 0.3): the policy is tuned as it is deployed
    align: dict[str, Any] = field(default_factory=dict)
    # the cell it is tuned in, as a task file's backend: (the pybullet backend; e.g. the
    # deployment cell's platform turned by 3 deg: scene.platform.yaw_deg: 3); {} = the default cell
    backend: dict[str, Any] = field(default_factory=dict)
    ppo: FinetunePPO = field(default_factory=FinetunePPO)
    dqn: FinetuneDQN = field(default_factory=FinetuneDQN)

    def validate(self) -> None:
        if self.dqn.exploration_fraction > 1.0:
            raise ValueError("dqn.exploration_fraction must be <= 1")
        if self.ppo.batch_size > self.ppo.n_steps:
            raise ValueError(f"ppo.batch_size {self.ppo.batch_size} exceeds ppo.n_steps {self.ppo.n_steps}")
        if {"method", "policy", "max_steps"} & set(self.align):
            raise ValueError("align: method, policy and max_steps are the fine-tune's own (its algo, the agent, "
                             "env.max_steps)")
        if self.backend.get("type", "pybullet") != "pybullet":
            raise ValueError(f"backend.type: the fine-tune's cell is the pybullet backend's, got {self.backend['type']!r}")
        try:
            build(AlignParams, {"method": self.algo, **self.align}, source="align")
        except ConfigError as exc:
            raise ValueError(str(exc)) from None

    def parent_dir(self) -> Path:

        return Path(resolve(self.policy or f"models/policies/{self.algo}"))

    def out_dir(self) -> Path:

        return Path(self.out) if self.out is not None else MODELS_DIR / "policies" / f"{self.algo}_finetuned"


@dataclass
class FinetuneResult:
    """What a fine-tuning run produced."""

    algo: str
    out_dir: Path
    manifest: Path
    parent_metrics: dict[str, Any]  # periodic-evaluation metrics of the parent (step 0)
    best_metrics: dict[str, Any]
    best_step: int
    total_steps: int
    wall_time_s: float
    eval_time_s: float
    stopped_by_wall: bool
    history: list[dict[str, Any]]
    comparison: dict[str, Any] | None  # parent vs fine-tuned on the final starts
    model: Any = field(default=None, repr=False)


# -- the SB3 model from an exported policy -------------------------------------------------------
def load_inference_weights(model: Any, tensors: dict[str, Any], arch: dict[str, Any]) -> None:
    """Copy an export's tensors (``features.*``, ``head.*``, ``log_std``) into an SB3 PPO/DQN model.

    PPO's value head is not in the export: its output layer is zeroed (see the module doc).
    DQN's target network becomes a copy of its Q network. Raises ModelError on a mismatch.
    """
    import torch
    from stable_baselines3 import DQN, PPO


    feats = {k.removeprefix("features."): v for k, v in tensors.items() if k.startswith("features.")}
    wrench = {k.removeprefix("wrench."): v for k, v in tensors.items() if k.startswith("wrench.")}
    head = {k.removeprefix("head."): v for k, v in tensors.items() if k.startswith("head.")}
    n_hidden = len(arch["net_arch"])
    try:
        if isinstance(model, PPO):
            pol: Any = model.policy
            pol.features_extractor.trunk.load_state_dict(feats, strict=True)
            if wrench:
                pol.features_extractor.wrench_net.load_state_dict(wrench, strict=True)
            last = f"{2 * n_hidden}."
            pol.mlp_extractor.policy_net.load_state_dict(
                {k: v for k, v in head.items() if not k.startswith(last)}, strict=True)
            pol.action_net.load_state_dict({k.removeprefix(last): v for k, v in head.items() if k.startswith(last)},
                                           strict=True)
            with torch.no_grad():
                pol.log_std.copy_(tensors["log_std"])
                pol.value_net.weight.zero_()
                pol.value_net.bias.zero_()
        elif isinstance(model, DQN):
            qn: Any = model.policy.q_net
            qn.features_extractor.trunk.load_state_dict(feats, strict=True)
            if wrench:
                qn.features_extractor.wrench_net.load_state_dict(wrench, strict=True)
            qn.q_net.load_state_dict(head, strict=True)
            model.policy.q_net_target.load_state_dict(qn.state_dict())
        else:
            raise ModelError(f"fine-tune: unsupported model type {type(model).__name__}")
    except (RuntimeError, KeyError, AttributeError) as exc:
        first = " ".join(str(exc).strip().splitlines())[:300]
        raise ModelError(f"fine-tune: the parent's tensors do not fit the SB3 model ({first})") from None
    _, back, _ = inference_state(model)
    if set(back) != set(tensors) or any(not torch.equal(back[k], tensors[k].to(back[k].dtype)) for k in back):
        raise ModelError("fine-tune: the SB3 model does not reproduce the parent's tensors after loading")


def build_model(config: FinetuneConfig, venv: Any, parent_manifest: dict[str, Any], tensors: dict[str, Any]) -> Any:
    """SB3 PPO/DQN on ``venv`` with the parent's architecture and weights (see the module doc)."""

    arch = parent_manifest["architecture"]
    kw = policy_kwargs(config.algo, arch["features_dim"], arch["net_arch"], image_pool=int(arch.get("image_pool", 1)))
    params = config.ppo if config.algo == "ppo" else config.dqn
    model = sb3_model(config.algo, venv, params, kw, seed=config.seed, device=config.device)
    load_inference_weights(model, tensors, arch)
    return model


def _read_parent(parent: Path, algo: str) -> tuple[dict[str, Any], dict[str, Any], str]:
    """(manifest, tensors, weights sha256) of the parent policy, checked as load_policy checks it."""
    from safetensors.torch import load as st_load


    load_policy(parent)  # every check of the loader: sha256, architecture, tensor shapes
    mpath, manifest = read_manifest(parent)
    if manifest["algo"] != algo:
        raise ConfigError(f"{mpath}: the parent policy is {manifest['algo']!r} but the command fine-tunes {algo!r}; "
                          f"pass --policy taskctl/models/policies/{algo}")
    payload = read_weights(mpath.parent / str(manifest["weights"].get("file", WEIGHTS_NAME)), manifest["weights"])
    return manifest, st_load(payload), hashlib.sha256(payload).hexdigest()


def _better(a: dict[str, Any], b: dict[str, Any] | None) -> bool:
    """Is evaluation ``a`` better than ``b``: higher SR, then fewer mean steps, then less sim time."""
    if b is None:
        return True
    if a["success_rate"] != b["success_rate"]:
        return bool(a["success_rate"] > b["success_rate"])
    inf = float("inf")
    ka = (a["mean_steps"] if a["mean_steps"] is not None else inf, a["mean_sim_time_s"] or inf)
    kb = (b["mean_steps"] if b["mean_steps"] is not None else inf, b["mean_sim_time_s"] or inf)
    return ka < kb


def _summary(m: dict[str, Any] | None) -> dict[str, Any]:
    """Metrics without the per-trial records (nothing before the first evaluation)."""
    return {k: v for k, v in (m or {}).items() if k != "trials"}


def finetune(
    config: FinetuneConfig, progress: bool = True, log: Callable[[str], None] | None = None,
    source: str = "fine-tune config",
) -> FinetuneResult:
    """Fine-tune the parent policy in the sim (see the module doc); export the best to ``out``.

    ``source`` names the config in errors (a bad ``backend:`` key is found as the cell is built,
    before anything is written)."""
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import torch
    from stable_baselines3.common.env_util import make_vec_env

    say = log or (lambda _msg: None)
    if config.torch_threads:
        torch.set_num_threads(config.torch_threads)
    parent = config.parent_dir()
    out = config.out_dir()
    if out.resolve() == parent.resolve():
        raise ConfigError(f"fine-tune: --out {out} is the parent policy's folder; write the fine-tuned policy elsewhere")
    manifest, tensors, parent_sha = _read_parent(parent, config.algo)
    h, w, _ = (int(v) for v in manifest["obs_shape"])
    max_step = float(manifest["action"].get("max_step_m", 0.005))
    mode: Literal["discrete", "continuous"] = "discrete" if config.algo == "dqn" else "continuous"
    e = config.env
    ow = manifest.get("obs_wrench")
    feel = None if not isinstance(ow, dict) else TouchParams.from_record(ow["touch"])
    table = str(manifest["action"].get("table", "paper"))

    def make_env(trials: Any = None) -> SimAlignEnv:
        return SimAlignEnv(action_mode=mode, max_steps=e.max_steps, max_step=max_step, obs_size=(h, w),
                           reach_mm=e.reach * 1e3, step_time_limit=e.step_time_limit, trials=trials,
                           feel=feel, action_table=table, curve=str(manifest["action"].get("curve", "linear")),
                           history=reads_history(manifest),
                           align_overrides=config.align,
                           backend={**config.backend, "type": "pybullet"}, source=source)

    t0 = time.perf_counter()
    train_env = make_env()
    # The evaluation env shares the grasped cell: the training episode's state is saved
    # before an evaluation and restored after it (Align in the training env is paused
    # waiting for an action meanwhile), so training goes on where it was: the same images
    # after the restore, the gear within 1e-8 m of where it would have been without it.
    eval_env = make_env(train_env.trials)
    try:
        venv = make_vec_env(lambda: train_env, n_envs=1, seed=config.seed)
        model = build_model(config, venv, manifest, tensors)
        run = _FinetuneRun(config, model, train_env, eval_env, manifest, parent_sha, max_step, t0, say)
        run.evaluate(0)  # the parent, through the SB3 model that now holds its weights
        cb = _finetune_callback(run)
        model.learn(total_timesteps=config.total_timesteps, callback=cb, progress_bar=progress)
        steps = int(model.num_timesteps)
        if cb.last_eval != steps:
            run.evaluate(steps)
        model.policy.load_state_dict(run.best_weights)
        manifest_path = run.export(run.best, steps)
        comparison: dict[str, Any] | None = None
        if config.final_eval_starts:
            comparison = run.compare(parent, out)
            manifest_path = run.export(run.best, steps, comparison)
        wall = time.perf_counter() - t0
        return FinetuneResult(
            algo=config.algo, out_dir=out, manifest=manifest_path, parent_metrics=_summary(run.parent),
            best_metrics=_summary(run.best), best_step=run.best_step, total_steps=steps,
            wall_time_s=wall, eval_time_s=run.eval_time, stopped_by_wall=cb.by_wall, history=run.history,
            comparison=comparison, model=model,
        )
    finally:
        eval_env.close()
        train_env.close()


class _FinetuneRun:
    """The evaluations of one fine-tune on fixed starts; keeps (and exports) the best weights."""

    def __init__(self, config: FinetuneConfig, model: Any, train_env: SimAlignEnv, eval_env: SimAlignEnv,
                 manifest: dict[str, Any], parent_sha: str, max_step: float, t0: float,
                 say: Callable[[str], None]) -> None:
        self.config, self.model, self.say, self.t0 = config, model, say, t0
        self.train_env, self.eval_env, self.max_step = train_env, eval_env, max_step
        parent, out = config.parent_dir(), config.out_dir()
        self.starts = draw_starts(config.eval_starts, config.eval_seed, config.env.reach * 1e3)
        self.cfg_dict = to_dict(config)
        self.cfg_dict.update(policy=str(parent), out=str(out))
        self.action_table = str(manifest["action"].get("table", "paper"))
        self.curve = str(manifest["action"].get("curve", "linear"))
        self.reads_history = reads_history(manifest)
        ow = manifest.get("obs_wrench")
        self.touch = dict(ow["touch"]) if isinstance(ow, dict) else None
        self.parent_info = {
            "path": str(parent), "sha256": parent_sha, "algo": manifest["algo"],
            "offline_metrics": manifest.get("metrics", {}), "grid": manifest.get("grid"),
            "seed": manifest.get("seed"),
        }
        self.best: dict[str, Any] | None = None
        self.best_step = 0
        self.best_weights: Any = None
        self.eval_time = 0.0
        self.parent: dict[str, Any] | None = None
        self.history: list[dict[str, Any]] = []
        self.value_note = ("PPO value head not in the parent export: initialised fresh with its output layer zeroed"
                           if config.algo == "ppo" else "DQN q_net_target copied from q_net")
        say(f"fine-tune {config.algo}: parent {parent} (sha256 {parent_sha[:12]}...), {self.value_note}")

    def export(self, metrics: dict[str, Any] | None, steps: int, comparison: dict[str, Any] | None = None) -> Path:
        wall = time.perf_counter() - self.t0
        config = self.config
        return export_policy(
            self.model, config.out_dir(), max_step=self.max_step, curve=self.curve, history=self.reads_history,
            config=self.cfg_dict,
            seed=config.seed, metrics={"sim": _summary(metrics)}, action_table=self.action_table, touch=self.touch,
            train_info={
                "kind": "finetune", "env": "SimAlignEnv (pybullet, real Align behaviour, sparse reward)",
                "parent": self.parent_info, "note": self.value_note, "best_step": self.best_step, "steps": steps,
                "wall_time_s": round(wall, 3), "eval_time_s": round(self.eval_time, 3),
                "eval_starts_mm": self.starts.round(4).tolist(), "parent_sim_metrics": _summary(self.parent),
                "history": list(self.history), "comparison": comparison,
            },
        )

    def shared_eval(self, act: Callable[[Any], Any], where: Any, seed: int) -> dict[str, Any]:
        """Evaluate in the eval env, start ``i`` in the cell drawn from ``(seed, i)``; the training
        episode's state is saved and restored around it, and its cell redrawn."""
        snapshots = self.train_env.trials.snapshots
        snap = snapshots.save_state()
        try:
            return evaluate_sim(self.eval_env, act, where, seed=seed)
        finally:
            snapshots.restore_state(snap)
            self.train_env.redraw_cell()

    def evaluate(self, step: int) -> None:
        te = time.perf_counter()
        m = self.shared_eval(policy_actor(self.model), self.starts, self.config.eval_seed)
        dt = time.perf_counter() - te
        self.eval_time += dt
        row = {"step": step, "wall_s": round(time.perf_counter() - self.t0, 2), "eval_s": round(dt, 2),
               **{k: m[k] for k in ("success_rate", "n_success", "mean_steps", "mean_sim_time_s", "outcomes")}}
        self.history.append(row)
        if self.parent is None:
            self.parent = m
        improved = _better(m, self.best)
        if improved:
            self.best, self.best_step = m, step
            self.best_weights = copy.deepcopy(self.model.policy.state_dict())
            self.export(m, step)
        steps_txt = f"{m['mean_steps']:.2f}" if m["mean_steps"] is not None else "-"
        self.say(f"eval @ {step} steps ({row['wall_s']:.0f} s): SR {m['success_rate']:.3f} "
                 f"({m['n_success']}/{m['n_starts']}), mean steps {steps_txt}, "
                 f"outcomes {m['outcomes']}{'  [best]' if improved else ''}")

    def compare(self, parent: Path, out: Path) -> dict[str, Any]:
        """The parent and the exported fine-tune on the final starts (the same for both)."""
        config = self.config
        final = draw_starts(config.final_eval_starts, config.final_eval_seed, config.env.reach * 1e3)
        comparison: dict[str, Any] = {"starts_mm": final.round(4).tolist(), "seed": config.final_eval_seed}
        for name, path in (("parent", parent), ("finetuned", out)):
            m = self.shared_eval(policy_actor(load_policy(path)), final, config.final_eval_seed)
            comparison[name] = m
            steps_txt = f"{m['mean_steps']:.2f}" if m["mean_steps"] is not None else "-"
            self.say(f"final {name} on {len(final)} starts: SR {m['success_rate']:.3f}, mean steps {steps_txt}, "
                     f"mean sim time {m['mean_sim_time_s']} s, outcomes {m['outcomes']}")
        return comparison


def _finetune_callback(run: _FinetuneRun) -> Any:
    """An SB3 callback: evaluate every ``eval_every`` steps, stop at the wall budget."""
    from stable_baselines3.common.callbacks import BaseCallback

    config = run.config

    class _Cb(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.last_eval = 0
            self.by_wall = False

        def _on_step(self) -> bool:
            if self.num_timesteps - self.last_eval >= config.eval_every:
                self.last_eval = self.num_timesteps
                run.evaluate(self.num_timesteps)
            if time.perf_counter() - run.t0 >= config.max_wall_s:
                self.by_wall = True
                return False
            return True

    return _Cb()
