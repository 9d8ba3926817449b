"""Align's ``avoid_revisits`` in the physics sim: a DQN sent back to a point it was at takes
its best action that goes on; a policy without a ranking is refused by name."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from behaviors.align import Align, AlignParams
from taskctl.core.errors import ConfigError, ModelError
from taskctl.policy.weights import load_policy
from taskctl.run.loop import run_tree
from taskctl.training.grid import save_grid
from taskctl.training.rl import train
from taskctl.training.rl_config import TrainConfig
from taskctl.trials.stage2 import AlignTrials
from tests.training.test_touch import touch_grid

MM = 1e-3


@pytest.fixture(scope="module")
def feeling_dqn(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("dqn")
    cfg = TrainConfig(algo="dqn", grid=save_grid(d / "g.npz", touch_grid()), out=d / "dqn", total_timesteps=64,
                      eval_every=64, net_arch=(16,), features_dim=32)
    cfg = dataclasses.replace(cfg, dqn=dataclasses.replace(cfg.dqn, learning_starts=32, buffer_size=500))
    return train(cfg, progress=False).out_dir


@pytest.fixture(scope="module")
def trials(ideal_trials: AlignTrials) -> AlignTrials:
    return ideal_trials


def test_a_dqns_ranking_is_its_q_values_order_and_a_ppo_has_none(feeling_dqn: Path) -> None:
    pol = load_policy(feeling_dqn)
    g = touch_grid()
    obs = {"image": g.images[:2, 0], "wrench": np.zeros((2, 6), np.float32)}
    ranked = pol.ranked_offsets_batch(obs)
    assert ranked.shape == (2, len(pol.offsets), 2)
    assert np.allclose(ranked[:, 0], pol.predict_batch(obs))  # the first is the greedy action
    for row in ranked:  # each offset once
        assert sorted(map(tuple, row)) == sorted(map(tuple, pol.offsets))
    pol.algo = "ppo"
    with pytest.raises(ModelError, match="no ranking"):
        pol.ranked_offsets_batch(obs)


def test_a_dqn_sent_back_takes_its_next_best_action_in_the_sim(trials: AlignTrials, feeling_dqn: Path) -> None:
    """The policy swings +-1 mm along x (greedy it returns to its start at every second step);
    with the rule its second and fourth steps take its second choice, +1 mm along y."""
    assert trials.approach((3.0, 0.0)) is None  # resting on the peg top, 3 mm off its axis
    pol = load_policy(feeling_dqn)
    calls: list[int] = []

    def ranked(obs: object) -> np.ndarray:
        calls.append(1)
        first = MM if len(calls) % 2 else -MM
        out = np.zeros((len(pol.offsets), 2))
        out[0, 0], out[1, 1], out[2, 1] = first, MM, -MM
        return out

    pol.ranked_offsets = ranked  # type: ignore[method-assign]
    align = Align("Align", AlignParams(method="dqn", policy=str(feeling_dqn), local_search=False, max_steps=4,
                                       avoid_revisits=True))
    setup = {"robot": trials.robot, "models": {f"policy:{feeling_dqn}": pol}}
    run_tree(align, trials.system, max_sim_time=15, setup_kwargs=setup, settle_s=0.0)
    walk = align._walk
    start = np.array(walk.commanded[0])
    steps = np.diff(np.array([*walk.commanded, (align.servo.target_x, align.servo.target_y)]), axis=0) / MM
    assert len(calls) == 4 and align.run.revisits_avoided == 2
    assert np.allclose(steps, [[1, 0], [0, 1], [1, 0], [0, 1]], atol=1e-6), steps
    assert np.allclose(walk.commanded[0], start)
    assert align.attribution()["revisits_avoided"] == 2


def test_assisted_a_step_the_rule_kept_from_returning_is_still_a_stall(trials: AlignTrials, feeling_dqn: Path) -> None:
    """The local search begins where the policy cycles: a return the rule avoided counts as one."""
    assert trials.approach((3.0, 0.0)) is None
    pol = load_policy(feeling_dqn)
    calls: list[int] = []

    def ranked(obs: object) -> np.ndarray:
        calls.append(1)
        out = np.zeros((len(pol.offsets), 2))
        out[0, 0], out[1, 1] = (MM if len(calls) % 2 else -MM), MM
        return out

    pol.ranked_offsets = ranked  # type: ignore[method-assign]
    align = Align("Align", AlignParams(method="dqn", policy=str(feeling_dqn), local_search=True, local_patience=1,
                                       max_steps=2, avoid_revisits=True))
    setup = {"robot": trials.robot, "models": {f"policy:{feeling_dqn}": pol}}
    run_tree(align, trials.system, max_sim_time=15, setup_kwargs=setup, settle_s=0.0)
    assert align.run.revisits_avoided >= 1 and align.run.local_searches >= 1


@pytest.mark.parametrize("method", ["ppo", "spiral"])
def test_the_rule_is_refused_for_a_policy_without_a_ranking(trials: AlignTrials, method: str) -> None:
    align = Align("Align", AlignParams(method=method, avoid_revisits=True))
    with pytest.raises(ConfigError, match="avoid_revisits ranks a DQN's actions"):
        align.setup(system=trials.system, robot=trials.robot, models={})


def test_eval_align_offline_replays_the_rule(feeling_dqn: Path, tmp_path: Path) -> None:
    """`taskctl eval align --offline --set Align.avoid_revisits=true`: the exact evaluation
    with the rule, from the same held-out starts, and the setting in its figures."""
    from taskctl.cli import main
    from taskctl.training.grid import load_grid
    from taskctl.training.touch_env import evaluate_touch, touch_starts

    grid_path = save_grid(tmp_path / "g.npz", touch_grid())
    out = tmp_path / "off.json"
    assert main(["eval", "align", "--method", "dqn", "--policy", str(feeling_dqn), "--offline", "--grid",
                 str(grid_path), "--starts", "30", "--seed", "4", "--set", "Align.avoid_revisits=true",
                 "--json", str(out)]) == 0
    got = json.loads(out.read_text())
    g = load_grid(grid_path)
    want = evaluate_touch(load_policy(feeling_dqn), g, starts=touch_starts(g, 30, 4), avoid_revisits=True)
    assert got["avoid_revisits"] is True
    assert got["success_rate"] == want["success_rate"] and got["offline"]["n_timeout"] == want["n_timeout"]
