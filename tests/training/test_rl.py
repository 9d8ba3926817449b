"""DQN/PPO wiring (64 training steps), safe export/load, exact offline evaluation."""

from __future__ import annotations

import hashlib
import json
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from safetensors.torch import load_file

from taskctl.core import config as cfg
from taskctl.core.errors import ModelError
from taskctl.policy.networks import CnnTrunk, count_parameters
from taskctl.policy.weights import load_policy
from taskctl.training.evaluate import SB3Predictor, evaluate_offline
from taskctl.training.grid import GridData
from taskctl.training.offline_env import OfflineGridEnv
from taskctl.training.rl import train
from taskctl.training.rl_config import TrainConfig
from taskctl.training.sb3 import AlignCNN, export_policy
from tests.conftest import all_images, script_offline_evaluations

REPO = Path(__file__).resolve().parents[2]
TINY = ["ppo.n_envs=2", "ppo.n_steps=32", "ppo.batch_size=32", "ppo.n_epochs=2",
        "dqn.learning_starts=16", "dqn.buffer_size=500", "dqn.target_update_interval=20"]


def _tiny_config(algo: str, grid_file: Path, out: Path) -> TrainConfig:
    return cfg.load(TrainConfig, REPO / "configs" / "train" / f"{algo}.yaml",
                    [f"grid={grid_file}", f"out={out}", "total_timesteps=64", "eval_every=32", *TINY])


@pytest.fixture(scope="module", params=["ppo", "dqn"])
def trained(request: pytest.FixtureRequest, small_grid_file: Path, tmp_path_factory: pytest.TempPathFactory) -> Any:
    """(algo, TrainResult); ``result.model`` holds the exported (best) weights."""
    import torch

    torch.set_num_threads(1)
    algo = request.param
    out = tmp_path_factory.mktemp(algo) / "policy"
    result = train(_tiny_config(algo, small_grid_file, out), progress=False)
    return algo, result


def test_training_runs_and_exports(trained: Any, small_grid: GridData) -> None:
    algo, result = trained
    assert result.total_steps == 64 and len(result.history) == 2  # evals at 32 and 64 steps
    assert result.manifest.is_file() and (result.out_dir / "policy.safetensors").is_file()
    manifest = json.loads(result.manifest.read_text())
    assert manifest["algo"] == algo and manifest["obs_shape"] == [32, 32, 3]
    assert manifest["grid"]["sha256"] and manifest["grid"]["meta"]["source"] == "synthetic"
    assert manifest["metrics"]["n_starts"] == 41 and manifest["train"]["steps"] == 64
    assert manifest["config"]["algo"] == algo and manifest["seed"] == 0
    weights = (result.out_dir / "policy.safetensors").read_bytes()
    assert manifest["weights"]["sha256"] == hashlib.sha256(weights).hexdigest()
    keys = set(load_file(str(result.out_dir / "policy.safetensors")))
    assert not any(("pi_features" in k) or ("vf_features" in k) or ("target" in k) or ("value" in k) for k in keys)
    assert ("log_std" in keys) == (algo == "ppo")
    assert result.best_metrics["success_rate"] == max(h["success_rate"] for h in result.history)


def test_exported_policy_acts_as_the_sb3_model(trained: Any, small_grid: GridData) -> None:
    """Export/load gives the trained SB3 model's deterministic action on every cell."""
    algo, result = trained
    model = result.model
    policy = load_policy(result.out_dir)
    assert policy.algo == algo and policy.obs_shape == (32, 32, 3)
    imgs = all_images(small_grid)
    sb3_actions, _ = model.predict(imgs, deterministic=True)
    ours = policy.actions_batch(imgs)
    if algo == "dqn":
        assert np.array_equal(ours, sb3_actions)
    else:
        np.testing.assert_allclose(ours, sb3_actions, rtol=0, atol=1e-6)
    for i in (0, 7, 20, 41):  # one image at a time
        single = policy.predict_action(imgs[i])
        sb3_single, _ = model.predict(imgs[i], deterministic=True)
        np.testing.assert_allclose(np.asarray(single, dtype=np.float64), np.asarray(sb3_single, dtype=np.float64), atol=1e-6)
        off = policy.predict(imgs[i])
        assert off.shape == (2,) and np.all(np.abs(off) <= 0.005 + 1e-12)
    # The evaluator's SB3 adapter (used during training) commands the same offsets.
    np.testing.assert_allclose(SB3Predictor(model).predict_batch(imgs), policy.predict_batch(imgs), rtol=0, atol=1e-8)
    # The exported weights are the best evaluation's: the evaluator agrees with the manifest.
    manifest = json.loads(result.manifest.read_text())
    assert evaluate_offline(policy, small_grid)["success_rate"] == manifest["metrics"]["success_rate"]


def test_export_matches_live_sb3_model(small_grid: GridData, tmp_path: Path) -> None:
    """Export a live SB3 model with a hidden head layer and compare on every cell."""
    import torch

    from taskctl.training.rl import build_model

    torch.set_num_threads(1)
    imgs = all_images(small_grid)
    for algo in ("ppo", "dqn"):
        config = cfg.build(TrainConfig, {"algo": algo, "out": str(tmp_path / algo), "net_arch": [16],
                                         "features_dim": 32, "ppo": {"n_envs": 1, "n_steps": 16, "batch_size": 16},
                                         "dqn": {"buffer_size": 100}})
        model = build_model(config, small_grid)
        export_policy(model, tmp_path / algo)
        policy = load_policy(tmp_path / algo / "manifest.json")
        sb3_actions, _ = model.predict(imgs, deterministic=True)
        if algo == "dqn":
            assert np.array_equal(policy.actions_batch(imgs), sb3_actions)
        else:
            np.testing.assert_allclose(policy.actions_batch(imgs), sb3_actions, atol=1e-6)
            np.testing.assert_allclose(policy.predict_batch(imgs), np.clip(sb3_actions, -1, 1) * 0.005, atol=1e-8)


def test_exact_evaluation_matches_stepping_the_env(trained: Any, small_grid: GridData) -> None:
    algo, result = trained
    policy = load_policy(result.out_dir / "policy.safetensors")
    metrics = evaluate_offline(policy, small_grid)
    env = OfflineGridEnv(small_grid, action_mode="discrete" if algo == "dqn" else "continuous")
    succ, steps, failed = 0, [], []
    for start in small_grid.start_cells():
        obs, _ = env.reset(options={"start": start})
        term = trunc = False
        while not (term or trunc):
            obs, _, term, trunc, info = env.step(policy.predict_action(obs))
        if info["is_success"]:
            succ += 1
            steps.append(len(info["path"]) - 1)
        else:
            failed.append(list(start))
    assert metrics["n_success"] == succ and metrics["failed_starts"] == failed
    assert metrics["success_rate"] == pytest.approx(succ / 41)
    assert metrics["mean_steps"] == (pytest.approx(np.mean(steps)) if steps else None)


def test_evaluation_of_an_oracle(small_grid: GridData, cell_of_image: dict[bytes, tuple[int, int]]) -> None:
    """A policy that knows the cell: continuous moves straight (ATS 1), axis moves Manhattan."""

    def straight(obs: np.ndarray) -> np.ndarray:
        xy = np.array([small_grid.offset_of(*cell_of_image[o.tobytes()]) for o in obs])
        return np.clip(-xy, -0.005, 0.005)

    m = evaluate_offline(straight, small_grid)
    assert m["success_rate"] == 1.0 and m["n_out_of_bounds"] == 0 and m["mean_steps"] == 1.0
    assert m["ats"] == pytest.approx(1.0)

    def manhattan(obs: np.ndarray) -> np.ndarray:
        out = []
        for o in obs:
            x, y = small_grid.offset_of(*cell_of_image[o.tobytes()])
            out.append((-np.sign(x) * 0.001, 0.0) if abs(x) > 1e-9 else (0.0, -np.sign(y) * 0.001))
        return np.array(out)

    m = evaluate_offline(manhattan, small_grid)
    dists = [(abs(c - 3), abs(r - 3)) for r, c in small_grid.start_cells()]
    assert m["success_rate"] == 1.0
    assert m["mean_steps"] == pytest.approx(np.mean([dx + dy for dx, dy in dists]))
    assert m["ats"] == pytest.approx(np.mean([(dx + dy) / np.hypot(dx, dy) for dx, dy in dists]))

    def away(obs: np.ndarray) -> np.ndarray:
        return np.tile([0.005, 0.0], (len(obs), 1))

    m = evaluate_offline(away, small_grid)
    assert m["success_rate"] == 0.0 and m["n_out_of_bounds"] == 41 and m["ats"] is None


def test_sb3_predictor_and_cnn_size(small_grid: GridData) -> None:
    import gymnasium as gym
    import torch

    trunk = CnnTrunk(3, 256)
    assert 200_000 < count_parameters(trunk) < 600_000
    for size in (32, 64, 96):
        assert trunk(torch.zeros(2, 3, size, size)).shape == (2, 256)
    ext = AlignCNN(gym.spaces.Box(0, 255, (3, 64, 64), np.uint8))
    assert ext.features_dim == 256 and ext.trunk.in_channels == 3


# -- refusal of bad files ----------------------------------------------------------------
@pytest.fixture()
def policy_dir(trained: Any, tmp_path: Path) -> Path:
    _, result = trained
    dst = tmp_path / "copy"
    dst.mkdir()
    for f in result.out_dir.iterdir():
        (dst / f.name).write_bytes(f.read_bytes())
    return dst


def _one_line(exc: pytest.ExceptionInfo[ModelError]) -> str:
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


def test_missing_and_corrupt_weights(policy_dir: Path) -> None:
    load_policy(policy_dir)  # the copy is fine
    weights = policy_dir / "policy.safetensors"
    raw = bytearray(weights.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    weights.write_bytes(bytes(raw))
    with pytest.raises(ModelError) as err:
        load_policy(policy_dir)
    assert "sha256" in _one_line(err)
    # Garbage whose sha256 is recorded: the safetensors parser refuses it.
    weights.write_bytes(b"\x00" * 64)
    _set_sha(policy_dir, b"\x00" * 64)
    with pytest.raises(ModelError) as err:
        load_policy(policy_dir)
    assert "corrupt safetensors" in _one_line(err)
    weights.unlink()
    with pytest.raises(ModelError) as err:
        load_policy(policy_dir)
    assert "weights file not found" in _one_line(err)
    (policy_dir / "manifest.json").write_text("{ not json")
    with pytest.raises(ModelError) as err:
        load_policy(policy_dir)
    assert "unreadable manifest" in _one_line(err)
    (policy_dir / "manifest.json").unlink()
    with pytest.raises(ModelError) as err:
        load_policy(policy_dir)
    assert "manifest not found" in _one_line(err)


def test_mismatched_architecture(policy_dir: Path) -> None:
    manifest = json.loads((policy_dir / "manifest.json").read_text())
    manifest["architecture"]["features_dim"] = 128
    (policy_dir / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ModelError) as err:
        load_policy(policy_dir)
    assert "do not fit" in _one_line(err)


def _set_sha(policy_dir: Path, payload: bytes) -> None:
    manifest = json.loads((policy_dir / "manifest.json").read_text())
    manifest["weights"]["sha256"] = hashlib.sha256(payload).hexdigest()
    manifest["weights"]["bytes"] = len(payload)  # the size the loader checks before it reads
    (policy_dir / "manifest.json").write_text(json.dumps(manifest))


class _Evil:
    """Unpickling this creates the file named by ``path``."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self) -> tuple[Any, ...]:
        return (Path.touch, (self.path,))


def test_crafted_pickle_is_refused(policy_dir: Path, tmp_path: Path) -> None:
    sentinel = tmp_path / "pwned"
    payload = pickle.dumps({"weights": _Evil(sentinel)})
    pickle.loads(payload)  # the payload really is live ...
    assert sentinel.exists()
    sentinel.unlink()
    # ... as a weights file whose sha256 the manifest records,
    (policy_dir / "policy.safetensors").write_bytes(payload)
    _set_sha(policy_dir, payload)
    with pytest.raises(ModelError):
        load_policy(policy_dir)
    # ... as an SB3-style .zip / .pt / .pkl handed to the loader directly,
    for name in ("policy.zip", "policy.pt", "policy.pkl"):
        (tmp_path / name).write_bytes(payload)
        with pytest.raises(ModelError) as err:
            load_policy(tmp_path / name)
        assert "refusing" in _one_line(err)
    # ... and as a weights file the manifest names with another suffix.
    (policy_dir / "weights.pt").write_bytes(payload)
    manifest = json.loads((policy_dir / "manifest.json").read_text())
    manifest["weights"]["file"] = "weights.pt"
    (policy_dir / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ModelError) as err:
        load_policy(policy_dir)
    assert "refusing" in _one_line(err)
    assert not sentinel.exists()


def test_bad_observation_is_a_model_error(trained: Any) -> None:
    _, result = trained
    policy = load_policy(result.out_dir)
    with pytest.raises(ModelError, match="obs_shape"):
        policy.predict(np.zeros((64, 64, 3), dtype=np.uint8))
    with pytest.raises(ModelError, match="uint8"):
        policy.predict(np.zeros((32, 32, 3), dtype=np.float32))


def test_dqn_n_step_returns_reach_sb3_and_train(small_grid_file: Path, tmp_path: Path) -> None:
    """``dqn.n_steps`` is SB3's n-step target: its replay buffer sums n discounted rewards."""
    import torch
    from stable_baselines3.common.buffers import NStepReplayBuffer

    torch.set_num_threads(1)
    config = cfg.load(TrainConfig, REPO / "configs" / "train" / "dqn.yaml",
                      [f"grid={small_grid_file}", f"out={tmp_path / 'dqn'}", "total_timesteps=64", "eval_every=32",
                       *TINY, "dqn.n_steps=3"])
    result = train(config, progress=False)
    model = result.model
    assert model.n_steps == 3 and isinstance(model.replay_buffer, NStepReplayBuffer)
    assert model.replay_buffer.n_steps == 3 and model.replay_buffer.pos > 0
    assert (result.out_dir / "manifest.json").is_file()
    manifest = json.loads((result.out_dir / "manifest.json").read_text())
    assert manifest["config"]["dqn"]["n_steps"] == 3


@pytest.mark.parametrize("algo", ["ppo", "dqn"])
def test_training_leaves_nothing_in_the_temp_dir(algo: str, small_grid_file: Path, tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """SB3's default logger makes an empty ``SB3-<date>`` folder in the temp dir on every
    ``learn()``; a training run here makes none (torch may keep its own caches there)."""
    import tempfile

    import torch

    torch.set_num_threads(1)
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    train(_tiny_config(algo, small_grid_file, tmp_path / "policy"), progress=False)
    assert [p.name for p in scratch.iterdir() if p.name.startswith("SB3-")] == []
    assert (tmp_path / "policy" / "manifest.json").is_file()


def test_ppo_learning_rate_falls_linearly_to_its_final_value(small_grid_file: Path, tmp_path: Path) -> None:
    """``ppo.learning_rate_final``: SB3's optimiser steps at a rate that falls linearly from
    learning_rate at the start of total_timesteps to the final value at its end."""
    import torch

    torch.set_num_threads(1)
    config = cfg.load(TrainConfig, REPO / "configs" / "train" / "ppo.yaml",
                      [f"grid={small_grid_file}", f"out={tmp_path / 'ppo'}", "total_timesteps=128", "eval_every=64",
                       *TINY, "ppo.learning_rate=4e-4", "ppo.learning_rate_final=1e-4"])
    result = train(config, progress=False)
    model = result.model
    assert [model.lr_schedule(f) for f in (1.0, 0.5, 0.0)] == pytest.approx([4e-4, 2.5e-4, 1e-4])
    # two rollouts of 64 steps: the last update ran at the end of the run, at the final rate
    assert model.policy.optimizer.param_groups[0]["lr"] == pytest.approx(1e-4)
    manifest = json.loads((result.out_dir / "manifest.json").read_text())
    assert manifest["config"]["ppo"]["learning_rate_final"] == pytest.approx(1e-4)
    for bad in ("5e-4", "0", "nan"):
        with pytest.raises(cfg.ConfigError, match="learning_rate_final"):
            cfg.load(TrainConfig, REPO / "configs" / "train" / "ppo.yaml", [f"ppo.learning_rate_final={bad}"])


def test_ppo_target_kl_reaches_sb3_and_cuts_an_updates_epochs(small_grid_file: Path, tmp_path: Path) -> None:
    """``ppo.target_kl`` is SB3's: with a tiny target an update stops after its first minibatch
    step, so the optimiser takes fewer steps than n_epochs x minibatches."""
    import torch

    torch.set_num_threads(1)

    def steps(*extra: str) -> int:
        config = cfg.load(TrainConfig, REPO / "configs" / "train" / "ppo.yaml",
                          [f"grid={small_grid_file}", f"out={tmp_path / str(len(extra))}", "total_timesteps=64",
                           "eval_every=64", *TINY, *extra])
        model = train(config, progress=False).model
        state = model.policy.optimizer.state_dict()["state"]
        return int(next(iter(state.values()))["step"])

    full, cut = steps(), steps("ppo.target_kl=1e-9")
    assert full == 2 * (64 // 32) and cut < full  # n_epochs 2 x 2 minibatches of 32
    with pytest.raises(cfg.ConfigError, match="target_kl"):
        cfg.load(TrainConfig, REPO / "configs" / "train" / "ppo.yaml", ["ppo.target_kl=-1"])


@pytest.mark.parametrize("rates, steps, rule, exported, chosen", [
    # a lucky early evaluation (fewest steps), then three solved in a row: the best of the three
    ([1.0, 0.5, 1.0, 1.0, 1.0], [2.0, 9.0, 5.0, 4.0, 6.0], "best", 4, "the best of the last 3 solved"),
    # the same run, stop_export last: the third of the three, though it took more steps
    ([1.0, 0.5, 1.0, 1.0, 1.0], [2.0, 9.0, 5.0, 4.0, 6.0], "last", 5, "the last of 3 solved"),
    # never three in a row: the best evaluation, as before, whichever rule
    ([1.0, 0.5, 1.0, 1.0, 0.2, 0.9], [2.0, 9.0, 5.0, 4.0, 9.0, 9.0], "best", 1, "the best evaluation"),
    ([1.0, 0.5, 1.0, 1.0, 0.2, 0.9], [2.0, 9.0, 5.0, 4.0, 9.0, 9.0], "last", 1, "the best evaluation"),
])
def test_after_the_stop_rule_the_export_is_the_solved_runs_best_or_last(
        small_grid_file: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, rates: list[float],
        steps: list[float], rule: str, exported: int, chosen: str) -> None:
    """Scripted exact evaluations (SR, mean steps) at every 32 env steps: with stop_after 3 the
    exported weights are those of the best (stop_export best) or the last (stop_export last) of
    the last three solved evaluations, not of a better single one before them; the manifest
    says which rule chose them."""
    import torch


    torch.set_num_threads(1)
    weights_at = script_offline_evaluations(monkeypatch, rates, steps)
    config = cfg.load(TrainConfig, REPO / "configs" / "train" / "ppo.yaml",
                      [f"grid={small_grid_file}", f"out={tmp_path / 'ppo'}", f"total_timesteps={32 * len(rates)}",
                       "eval_every=32", *TINY, "ppo.n_envs=1", "ppo.n_steps=32", "stop_after=3",
                       "target_success=0.99", f"stop_export={rule}"])
    result = train(config, progress=False)
    assert result.best_step == 32 * exported
    manifest = json.loads((result.out_dir / "manifest.json").read_text())
    assert manifest["train"]["best_step"] == 32 * exported and chosen in manifest["train"]["chosen"]
    assert manifest["metrics"]["mean_steps"] == steps[exported - 1]
    live = result.model.policy.state_dict()
    assert all(torch.equal(live[k], v) for k, v in weights_at[exported].items())
    tensors = load_file(str(result.out_dir / "policy.safetensors"))
    assert tensors and load_policy(result.out_dir).algo == "ppo"


def test_n_step_dict_buffer_sums_rewards_up_to_an_episode_end() -> None:
    """Hand-computed n-step targets on a dict buffer: a full window, one cut by a termination
    (no bootstrap), one cut by a time limit (bootstrap after it), one at the newest transition."""
    import gymnasium as gym

    from taskctl.training.nstep import NStepDictReplayBuffer

    space = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (2, 2, 3), np.uint8),
                             "wrench": gym.spaces.Box(-np.inf, np.inf, (6,), np.float32)})
    buf = NStepDictReplayBuffer(16, space, gym.spaces.Discrete(4), device="cpu", n_steps=3, gamma=0.5)
    # t:      0    1    2    3(done) 4    5(time limit) 6    7 (newest)
    rewards = [1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0]
    done = [False, False, False, True, False, True, False, False]
    limit = [False] * 5 + [True, False, False]

    def obs(t: int) -> dict[str, np.ndarray]:
        return {"image": np.full((1, 2, 2, 3), t, np.uint8), "wrench": np.full((1, 6), t, np.float32)}

    for t, r in enumerate(rewards):
        buf.add(obs(t), obs(t + 1), np.array([[t % 4]]), np.array([r]), np.array([done[t]]),
                [{"TimeLimit.truncated": limit[t]}])
    s = buf._get_samples(np.array([0, 1, 4, 6, 7]))
    returns = s.rewards.numpy().ravel()
    np.testing.assert_allclose(returns, [1 + 0.5 * 2 + 0.25 * 4,  # t=0: three rewards, then bootstrap at 3
                                         2 + 0.5 * 4 + 0.25 * 8,  # t=1: ends at the termination at 3
                                         16 + 0.5 * 32,  # t=4: cut at the time limit at 5
                                         64 + 0.5 * 128,  # t=6: the newest transition ends it
                                         128])
    np.testing.assert_allclose(s.discounts.numpy().ravel(), [0.125, 0.125, 0.25, 0.25, 0.5])
    assert s.dones.numpy().ravel().tolist() == [0, 1, 0, 0, 0]  # a time limit is not a termination
    assert s.next_observations["wrench"][:, 0].numpy().tolist() == [3, 4, 6, 8, 8]
    assert s.observations["image"][:, 0, 0, 0].numpy().tolist() == [0, 1, 4, 6, 7]
    assert s.actions.numpy().ravel().tolist() == [0, 1, 0, 2, 3]



def test_image_pool_trains_exports_and_loads_as_the_sb3_model(small_grid: GridData, small_grid_file: Path,
                                                               tmp_path: Path) -> None:
    """``image_pool: 2``: the trunk averages 2 x 2 pixels before its first convolution, in
    training and in the exported policy alike; the tensors are the plain trunk's (the pool has
    no parameters) and the manifest records the pool; a pool the trunk does not offer is refused
    by name, in a config and in a manifest."""
    import torch

    torch.set_num_threads(1)
    for algo in ("ppo", "dqn"):
        out = tmp_path / algo
        result = train(cfg.load(TrainConfig, REPO / "configs" / "train" / f"{algo}.yaml",
                                [f"grid={small_grid_file}", f"out={out}", "total_timesteps=32", "eval_every=32",
                                 "image_pool=2", *TINY]), progress=False)
        manifest = json.loads((out / "manifest.json").read_text())
        assert manifest["architecture"]["image_pool"] == 2 and manifest["config"]["image_pool"] == 2
        policy = load_policy(out)
        imgs = all_images(small_grid)
        sb3_actions, _ = result.model.predict(imgs, deterministic=True)
        if algo == "dqn":
            assert np.array_equal(policy.actions_batch(imgs), sb3_actions)
        else:
            np.testing.assert_allclose(policy.actions_batch(imgs), sb3_actions, atol=1e-6)
    # the pool is the first thing the trunk does; the weights are the plain trunk's
    pooled, plain = CnnTrunk(3, 32, image_pool=2), CnnTrunk(3, 32)
    assert set(pooled.state_dict()) == set(plain.state_dict())
    plain.load_state_dict(pooled.state_dict())
    x = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        torch.testing.assert_close(pooled(x), plain(torch.nn.functional.avg_pool2d(x, 2)))
        assert not torch.allclose(pooled(x), plain(x))
    with pytest.raises(cfg.ConfigError, match="image_pool"):
        cfg.load(TrainConfig, REPO / "configs" / "train" / "ppo.yaml", ["image_pool=3"])
    manifest["architecture"]["image_pool"] = 3
    (out / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ModelError, match="architecture.image_pool"):
        load_policy(out)
