"""The physics-sim alignment env (the real Align behaviour, sparse reward) and `taskctl finetune`."""

from __future__ import annotations

import hashlib
import json
import math
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from behaviors.align.state import Phase
from taskctl import cli
from taskctl.policy.actions import DISCRETE_OFFSETS
from taskctl.training.sim_env import SimAlignEnv

REPO = Path(__file__).resolve().parents[2]
PPO_DIR = REPO / "taskctl/models/policies/ppo"


@pytest.fixture(scope="module")
def env() -> Iterator[SimAlignEnv]:
    e = SimAlignEnv(action_mode="discrete")
    yield e
    e.close()


def test_check_env(env: SimAlignEnv) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker's warnings (similar but unequal data) fail too
        check_env(env, skip_render_check=True)


def test_reset_and_step_shapes_continuous(env: SimAlignEnv) -> None:
    cont = SimAlignEnv(action_mode="continuous", max_steps=2, trials=env.trials)  # shares the grasped cell
    obs, info = cont.reset(seed=7)
    assert obs.shape == (64, 64, 3) and obs.dtype == np.uint8 and cont.observation_space.contains(obs)
    assert info["steps"] == 0 and info["outcome"] == "running" and not info["is_success"]
    x, y = info["start_mm"]
    assert 0.5 <= np.hypot(x, y) <= 15.0
    # the approach put the gear over the TRUE peg + start: the true lateral error is the start's
    assert info["lateral_error_mm"] == pytest.approx(np.hypot(x, y), abs=0.2)
    assert cont.action_space.shape == (2,)
    obs2, reward, term, trunc, info2 = cont.step(np.array([0.2, -0.2], dtype=np.float32))
    assert obs2.shape == (64, 64, 3) and obs2.dtype == np.uint8 and isinstance(reward, float)
    assert info2["steps"] == 1 and info2["sim_time_s"] > info["sim_time_s"]
    if not (term or trunc):
        _, _, term, trunc, info3 = cont.step(np.array([0.2, -0.2], dtype=np.float32))
        assert term or (trunc and info3["outcome"] == "max_steps")  # max_steps = 2


def test_the_drop_onto_the_peg_is_rewarded(env: SimAlignEnv) -> None:
    truth = env.system.truth
    assert truth is not None
    left = DISCRETE_OFFSETS.index((-0.001, 0.0))
    away = DISCRETE_OFFSETS.index((0.0, +0.005))
    # 1 mm beside the peg along +x the gear rests on the peg top; 5 mm further along y it does not drop
    env.reset(options={"start_mm": (1.0, 0.0)})
    _, reward, term, _, info = env.step(away)
    assert reward == 0.0 and not term and info["outcome"] == "running" and not truth.on_peg()
    # -1 mm along x puts the bore over the peg: it drops, the probes verify it, reward 1
    obs, info = env.reset(options={"start_mm": (1.0, 0.0)})
    assert info["lateral_error_mm"] > 0.5 and not truth.on_peg()
    obs, reward, term, trunc, info = env.step(left)
    assert reward == 1.0 and term and not trunc
    assert info["outcome"] == "on_peg" and info["is_success"] and truth.on_peg()
    assert obs.shape == (64, 64, 3)
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(left)


def test_a_seeded_evaluation_meets_the_same_cells_and_the_episode_gets_its_own_back(env: SimAlignEnv) -> None:
    """evaluate_sim(seed=...) runs start i in the cell drawn from (seed, i), whatever ran before
    (the fine-tune's parent and its child meet the same cells); a training env sharing the cell
    redraws its episode's own calibration after such an evaluation."""
    from taskctl.training.sim_env import evaluate_sim
    from taskctl.trials.stage2 import cell_seed

    cells = env.trials.imperfect
    assert cells is not None and env.trials.world == "realistic"
    left = DISCRETE_OFFSETS.index((-0.001, 0.0))
    starts = [(1.0, 0.0), (1.0, 0.0)]
    other = SimAlignEnv(action_mode="discrete", trials=env.trials)
    other.reset(seed=5)
    own = cells.imperfections()
    first = evaluate_sim(env, lambda _obs: left, starts, seed=11)
    drawn = cells.imperfections()
    env.reset(seed=99)  # the env's own draws in between
    again = evaluate_sim(env, lambda _obs: left, starts, seed=11)
    assert first["trials"] == again["trials"] and cells.imperfections() == drawn != own
    assert env.cell_seed == cell_seed(11, 1)  # eval align's cell for the same seed and start
    other.redraw_cell()
    assert cells.imperfections() == own


def test_align_waits_for_the_agent_and_commands_nothing_meanwhile(env: SimAlignEnv,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    align = env.align
    obs, _ = env.reset(options={"start_mm": (1.0, 0.0)})
    assert align.phase is Phase.POLICY and align.awaiting is not None
    np.testing.assert_array_equal(obs, align.awaiting)
    commands: list[object] = []
    monkeypatch.setattr(align.arm, "command", lambda q, v: commands.append(q))
    t = env.system.now()
    align.tick_once()  # unanswered: it takes a fresh picture and waits again
    assert align.awaiting is not None and align.run.steps == 0 and commands == [] and env.system.now() == t
    monkeypatch.undo()
    _, reward, term, _, _ = env.step(DISCRETE_OFFSETS.index((-0.001, 0.0)))  # answered through act()
    assert reward == 1.0 and term and align.phase is Phase.CENTRE and align.awaiting is None
    assert align.run.steps == 1


def test_weights_round_trip_into_sb3() -> None:
    """The shipped policy's tensors load into an SB3 model that acts as the exported policy does."""
    from stable_baselines3.common.env_util import make_vec_env

    from taskctl.policy.weights import load_policy
    from taskctl.training.finetune import FinetuneConfig, _read_parent, build_model
    from taskctl.training.grid import make_synthetic_grid
    from taskctl.training.offline_env import OfflineGridEnv

    grid = make_synthetic_grid(n_rows=3, n_cols=4, image_size=64, seed=1)
    manifest, tensors, sha = _read_parent(PPO_DIR, "ppo")
    assert sha == hashlib.sha256((PPO_DIR / "policy.safetensors").read_bytes()).hexdigest()
    venv = make_vec_env(lambda: OfflineGridEnv(grid, action_mode="continuous"), n_envs=1, seed=0)
    model = build_model(FinetuneConfig(algo="ppo"), venv, manifest, tensors)
    obs = grid.images.reshape(-1, 64, 64, 3)
    sb3, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(sb3, load_policy(PPO_DIR).actions_batch(obs), atol=1e-5)
    assert float(model.policy.value_net.weight.detach().abs().sum()) == 0.0  # the fresh value head starts at 0


def test_finetune_ppo_cli_end_to_end(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    from taskctl.training import finetune as ft

    monkeypatch.setattr(cli, "COMMAND_MODULES", ("taskctl.commands.finetune",))
    envs: list[SimAlignEnv] = []

    def spy_env(*args: object, **kwargs: object) -> SimAlignEnv:
        envs.append(SimAlignEnv(*args, **kwargs))  # type: ignore[arg-type]
        return envs[-1]

    monkeypatch.setattr(ft, "SimAlignEnv", spy_env)
    out = tmp_path / "ppo_ft"
    rc = cli.main(["finetune", "ppo", "--policy", str(PPO_DIR), "--steps", "64", "--out", str(out), "--seed", "3",
                   "--config", str(REPO / "configs/train/finetune.yaml"), "--no-progress", "--max-wall-s", "300",
                   "--set", "ppo.n_steps=64", "--set", "eval_starts=1", "--set", "eval_every=1000",
                   "--set", "final_eval_starts=1", "--set", "align.step_decay=0.7",
                   "--set", "backend.scene.platform.yaw_deg=0.5"])
    assert rc == 0
    # the config's Align parameters (policy only, from the file; the schedule, from --set) are
    # the training and evaluation envs' own, and so is its cell (the platform turned by 0.5 deg)
    assert len(envs) == 2 and all(not e.align.p.local_search and e.align.p.step_decay == 0.7 for e in envs)
    assert envs[0].system is envs[1].system
    assert envs[0].system.cfg.scene.platform.yaw == pytest.approx(math.radians(0.5))  # type: ignore[attr-defined]
    m = json.loads((out / "manifest.json").read_text())
    assert m["config"]["align"] == {"local_search": False, "step_decay": 0.7}
    assert m["config"]["backend"]["scene"]["platform"] == {"yaw_deg": 0.5}
    parent = m["train"]["parent"]
    assert m["algo"] == "ppo" and m["train"]["kind"] == "finetune" and m["seed"] == 3
    assert parent["path"] == str(PPO_DIR)
    assert parent["sha256"] == hashlib.sha256((PPO_DIR / "policy.safetensors").read_bytes()).hexdigest()
    assert m["train"]["steps"] == 64 and m["config"]["ppo"]["learning_rate"] == pytest.approx(1e-5)
    assert [h["step"] for h in m["train"]["history"]] == [0, 64]
    assert set(m["train"]["comparison"]) >= {"parent", "finetuned", "starts_mm"}
    assert 0.0 <= m["metrics"]["sim"]["success_rate"] <= 1.0
    from taskctl.policy.weights import load_policy

    assert load_policy(out).algo == "ppo"
    text = capsys.readouterr().out
    assert "fine-tuned" in text and str(out / "manifest.json") in text


def test_finetune_refuses_a_parent_of_the_other_algo(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(cli, "COMMAND_MODULES", ("taskctl.commands.finetune",))
    rc = cli.main(["finetune", "dqn", "--policy", str(PPO_DIR), "--steps", "8", "--out", str(tmp_path / "x"),
                   "--config", str(REPO / "configs/train/finetune.yaml"), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "parent policy is 'ppo'" in err and "\n" not in err


@pytest.mark.parametrize("setting, words", [("align.step_dcay=0.7", ["align", "step_dcay", "did you mean 'step_decay'"]),
                                            ("align.max_steps=5", ["align", "env.max_steps"]),
                                            ("backend.scene.platfrom.yaw_deg=3", ["backend.scene", "platfrom"]),
                                            ("backend.type=kinematic", ["backend.type", "pybullet"])])
def test_finetune_refuses_a_bad_align_parameter_by_name(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                        capsys: pytest.CaptureFixture[str], setting: str,
                                                        words: list[str]) -> None:
    monkeypatch.setattr(cli, "COMMAND_MODULES", ("taskctl.commands.finetune",))
    out = tmp_path / "x"
    rc = cli.main(["finetune", "ppo", "--policy", str(PPO_DIR), "--steps", "8", "--out", str(out),
                   "--config", str(REPO / "configs/train/finetune.yaml"), "--no-progress", "--set", setting])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and all(w in err for w in words) and "finetune.yaml" in err and "\n" not in err, err
    assert not out.exists()


def test_a_feeling_parent_loads_into_sb3_and_its_sim_env_feels(tmp_path: Path) -> None:
    """A feeling policy's tensors (CNN, wrench MLP, head) round-trip into SB3 for the fine-tune,
    its image pool with them (the parent averages 2 x 2 pixels first); its sim env returns
    {"image", "wrench"} and steps Align by touches."""
    import dataclasses

    from stable_baselines3.common.env_util import make_vec_env

    from taskctl.motion.touch import TouchParams
    from taskctl.policy.weights import load_policy
    from taskctl.training.finetune import FinetuneConfig, _read_parent, build_model
    from taskctl.training.grid import save_grid
    from taskctl.training.rl import train
    from taskctl.training.rl_config import TrainConfig
    from taskctl.training.touch_env import TouchGridEnv
    from tests.training.test_touch import touch_grid

    grid = touch_grid()
    cfg = TrainConfig(algo="ppo", grid=save_grid(tmp_path / "g.npz", grid), out=tmp_path / "p", total_timesteps=128,
                      eval_every=128, net_arch=(16,), features_dim=32, image_pool=2)
    cfg = dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, n_envs=2, n_steps=64, batch_size=64, n_epochs=1))
    parent = train(cfg, progress=False).out_dir
    manifest, tensors, _ = _read_parent(parent, "ppo")
    venv = make_vec_env(lambda: TouchGridEnv(grid, action_mode="continuous"), n_envs=1, seed=0)
    model = build_model(FinetuneConfig(algo="ppo"), venv, manifest, tensors)  # checks the round trip itself
    assert manifest["architecture"]["image_pool"] == 2 and model.policy.features_extractor.trunk.image_pool == 2
    env = TouchGridEnv(grid, action_mode="continuous")
    obs = [env.reset(seed=i)[0] for i in range(4)]
    batch = {k: np.stack([o[k] for o in obs]) for k in ("image", "wrench")}
    np.testing.assert_allclose(model.predict(batch, deterministic=True)[0], load_policy(parent).actions_batch(batch),
                               atol=1e-5)
    sim = SimAlignEnv(action_mode="continuous", obs_size=(16, 16), feel=TouchParams(),
                      backend={"type": "pybullet", "world": "ideal"})
    try:
        o, _ = sim.reset(seed=0, options={"start_mm": (3.0, 0.0)})
        assert set(o) == {"image", "wrench"} and o["image"].shape == (16, 16, 3) and 0.2 < o["wrench"][2] < 0.4
        o, _, term, trunc, info = sim.step(np.array([-0.2, 0.0]))  # 1 mm towards the axis, by a touch
        assert set(o) == {"image", "wrench"} and not term and info["steps"] == 1
        assert sim.align.run.path[-1][0] == pytest.approx(sim.align.run.path[0][0] - 0.001, abs=1e-4)
    finally:
        sim.close()


def test_a_step_history_agent_reads_the_last_step_align_commanded_beside_the_wrench() -> None:
    """The live cell's Align hands a step-history policy its own last step after the wrench
    (zeros before the first), as the touch env trains it to read it."""
    from taskctl.motion.touch import TouchParams

    sim = SimAlignEnv(action_mode="continuous", obs_size=(16, 16), feel=TouchParams(), history=True,
                      backend={"type": "pybullet", "world": "ideal"})
    try:
        assert sim.observation_space["wrench"].shape == (8,)
        o, _ = sim.reset(seed=0, options={"start_mm": (3.0, 0.0)})
        assert o["wrench"].shape == (8,) and np.array_equal(o["wrench"][6:], [0.0, 0.0])
        o, *_ = sim.step(np.array([-0.2, 0.1]))  # 1 mm towards the axis, 0.5 mm across
        assert o["wrench"][6:] == pytest.approx([-0.2, 0.1]) and sim.align.last_step == pytest.approx((-1e-3, 5e-4))
        o, _ = sim.reset(seed=1, options={"start_mm": (3.0, 0.0)})
        assert np.array_equal(o["wrench"][6:], [0.0, 0.0])  # a new walk has no last step
    finally:
        sim.close()
    with pytest.raises(ValueError, match="needs feel"):
        SimAlignEnv(action_mode="continuous", obs_size=(16, 16), history=True, backend={"type": "kinematic"})


def test_a_feeling_dqn_parent_fine_tunes_with_its_own_n_step_targets(tmp_path: Path) -> None:
    """``dqn.n_steps`` reaches the fine-tune's replay buffer (the feeling DQN's dict observations
    need the n-step dict buffer), with the config's gamma."""
    import dataclasses

    from stable_baselines3.common.env_util import make_vec_env

    from taskctl.training.finetune import FinetuneConfig, FinetuneDQN, _read_parent, build_model
    from taskctl.training.grid import save_grid
    from taskctl.training.nstep import NStepDictReplayBuffer
    from taskctl.training.rl import train
    from taskctl.training.rl_config import TrainConfig
    from taskctl.training.touch_env import TouchGridEnv
    from tests.training.test_touch import touch_grid

    grid = touch_grid()
    cfg = TrainConfig(algo="dqn", grid=save_grid(tmp_path / "g.npz", grid), out=tmp_path / "p", total_timesteps=64,
                      eval_every=64, net_arch=(16,), features_dim=32)
    cfg = dataclasses.replace(cfg, dqn=dataclasses.replace(cfg.dqn, learning_starts=16, buffer_size=256))
    parent = train(cfg, progress=False).out_dir
    manifest, tensors, _ = _read_parent(parent, "dqn")
    venv = make_vec_env(lambda: TouchGridEnv(grid, action_mode="discrete", table="fine"), n_envs=1, seed=0)
    for n in (1, 3):
        conf = FinetuneConfig(algo="dqn", dqn=FinetuneDQN(n_steps=n, gamma=0.9))
        model = build_model(conf, venv, manifest, tensors)
        buf = model.replay_buffer
        assert isinstance(buf, NStepDictReplayBuffer) == (n > 1)
        if n > 1:
            assert (buf.n_steps, buf.gamma) == (3, 0.9)  # type: ignore[attr-defined]
        assert model.gamma == 0.9
