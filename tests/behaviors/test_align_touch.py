"""Align with a policy that feels: each step a fresh touch (lift, move, set down), the wrench
read at rest beside the image. Physics sim; a small policy trained here on a synthetic record."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import py_trees
import pytest
from py_trees.common import ParallelPolicy, Status

from behaviors.align import Align, AlignParams
from taskctl.policy.weights import load_policy
from taskctl.runner import run_tree
from taskctl.training.grid import save_grid
from taskctl.training.rl import TrainConfig, train
from taskctl.training.trials import AlignTrials
from tests.training.test_touch import touch_grid


@pytest.fixture(scope="module")
def feeling_policy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("feel")
    cfg = TrainConfig(algo="ppo", grid=save_grid(d / "g.npz", touch_grid()), out=d / "ppo", total_timesteps=128,
                      eval_every=128, net_arch=(16,), features_dim=32)
    cfg = dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, n_envs=2, n_steps=64, batch_size=64, n_epochs=1))
    return train(cfg, progress=False).out_dir


@pytest.fixture(scope="module")
def trials() -> Iterator[AlignTrials]:
    t = AlignTrials("ppo", None, {"type": "pybullet", "world": "ideal"})
    yield t
    t.close()


class _Heights(py_trees.behaviour.Behaviour):
    def __init__(self, trials: AlignTrials) -> None:
        super().__init__("heights")
        self.trials, self.z = trials, []

    def update(self) -> Status:
        self.z.append(float(self.trials.robot.tcp_pose()[2, 3]))
        return Status.RUNNING


def test_a_feeling_policys_steps_are_touches_and_it_reads_the_wrench(trials: AlignTrials, feeling_policy: Path) -> None:
    assert trials.approach((3.0, 0.0)) is None  # resting on the peg top, 3 mm off its axis
    align = Align("Align", AlignParams(method="ppo", policy=str(feeling_policy), local_search=False, max_steps=3))
    seen: list[object] = []
    heights = _Heights(trials)
    root = py_trees.composites.Parallel("a", policy=ParallelPolicy.SuccessOnSelected([align]), children=[align, heights])
    policy = load_policy(feeling_policy)
    predict = policy.predict

    def spy(obs: object, deterministic: bool = True) -> np.ndarray:
        seen.append(obs)
        return predict(obs, deterministic)  # type: ignore[arg-type]

    policy.predict = spy  # type: ignore[method-assign]
    setup = {"robot": trials.robot, "models": {f"policy:{feeling_policy}": policy}}
    res = run_tree(root, trials.system, max_sim_time=15, setup_kwargs=setup, settle_s=0.0)
    assert len(seen) >= 1 and all(isinstance(o, dict) and set(o) == {"image", "wrench"} for o in seen)
    w = seen[0]["wrench"]  # type: ignore[index]
    assert w.shape == (6,) and 2.0 < w[2] * 10.0 < 4.0  # read at rest under the 3 N push
    z = np.array(heights.z)
    if len(seen) >= 2:  # between two readings the gear was lifted clear of the peg top
        assert z.max() - z.min() > 0.25e-3
    assert res.success or "policy steps" in align.feedback_message, align.feedback_message
