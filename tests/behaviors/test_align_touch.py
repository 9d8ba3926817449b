"""Align with a policy that feels: each step a fresh touch (lift, move, set down), the wrench
read at rest beside the image. Physics sim; a small policy trained here on a synthetic record."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import py_trees
import pytest
from py_trees.common import ParallelPolicy, Status

from behaviors.align import Align, AlignParams
from hw.readings import Wrench
from taskctl.core.errors import ModelError
from taskctl.motion.touch import Touch, TouchParams
from taskctl.policy.weights import load_policy
from taskctl.run.loop import run_tree
from taskctl.training.grid import save_grid
from taskctl.training.rl import train
from taskctl.training.rl_config import TrainConfig
from taskctl.trials.stage2 import AlignTrials
from tests.training.test_touch import touch_grid


@pytest.fixture(scope="module")
def feeling_policy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("feel")
    cfg = TrainConfig(algo="ppo", grid=save_grid(d / "g.npz", touch_grid()), out=d / "ppo", total_timesteps=128,
                      eval_every=128, net_arch=(16,), features_dim=32)
    cfg = dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, n_envs=2, n_steps=64, batch_size=64, n_epochs=1))
    return train(cfg, progress=False).out_dir


@pytest.fixture(scope="module")
def trials(ideal_trials: AlignTrials) -> AlignTrials:
    return ideal_trials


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


def _with_touch(policy: Path, out: Path, **touch: object) -> Path:
    """A copy of ``policy`` whose manifest's touch (``obs_wrench.touch``) has ``touch`` set."""
    shutil.copytree(policy, out)
    m = json.loads((out / "manifest.json").read_text())
    m["obs_wrench"]["touch"].update(touch)
    (out / "manifest.json").write_text(json.dumps(m))
    return out


@pytest.fixture(scope="module")
def tared_policy(feeling_policy: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same weights, recorded with tared, averaged touches (as configs/sample_touch.yaml)."""
    return _with_touch(feeling_policy, tmp_path_factory.mktemp("tared") / "ppo", tare=True, tare_settle=0.03, average=10)


def test_a_tared_policys_readings_each_follow_a_tare_in_free_air(trials: AlignTrials, tared_policy: Path) -> None:
    """Its first reading is a touch in place, and every reading it acts on is a touch's own
    mean, taken after the sensor was zeroed in free air above the peg top."""
    assert trials.approach((3.0, 0.0)) is None
    align = Align("Align", AlignParams(method="ppo", policy=str(tared_policy), local_search=False, max_steps=3))
    ft = trials.system.ft
    events: list[tuple[str, float]] = []
    zero_to = ft.zero_to

    def spy_zero(raw: Sequence[Wrench]) -> None:
        events.append(("tare", float(trials.robot.tcp_pose()[2, 3])))
        zero_to(raw)

    policy = load_policy(tared_policy)
    predict = policy.predict

    def spy_predict(obs: object, deterministic: bool = True) -> np.ndarray:
        events.append(("read", float(np.asarray(obs["wrench"])[2]) * 10.0))  # type: ignore[index]
        return predict(obs, deterministic)  # type: ignore[arg-type]

    ft.zero_to = spy_zero  # type: ignore[method-assign]
    policy.predict = spy_predict  # type: ignore[method-assign]
    try:
        setup = {"robot": trials.robot, "models": {f"policy:{tared_policy}": policy}}
        run_tree(align, trials.system, max_sim_time=15, setup_kwargs=setup, settle_s=0.0)
    finally:
        del ft.zero_to
    kinds = [k for k, _ in events]
    assert kinds[:2] == ["tare", "read"], kinds  # the first reading comes after a touch in place
    assert all(kinds[i - 1] == "tare" for i, k in enumerate(kinds) if k == "read")
    assert all(2.0 < fz < 4.0 for k, fz in events if k == "read")  # at rest under the 3 N push
    z_tares = [z for k, z in events if k == "tare"]
    z_rest = align.run.z_rest
    assert z_rest is not None and min(z_tares) > z_rest + 0.2e-3  # lifted clear of the peg top


def _touches(trials: AlignTrials, params: TouchParams, n: int) -> tuple[np.ndarray, float]:
    """The readings (n, 3) N of ``n`` touches at one place 0.5 mm off the peg's axis, each
    coming from 1 mm away in another direction, and the simulated seconds they took."""
    assert trials.approach((0.5, 0.0)) is None
    sys, robot = trials.system, trials.robot
    servo = robot.servo()
    z_rest, x0, y0 = float(robot.tcp_pose()[2, 3]), servo.x, servo.y
    readings, t0 = [], sys.now()
    for k in range(n):
        a = 2 * math.pi * k / n
        for x, y in ((x0 + 1e-3 * math.cos(a), y0 + 1e-3 * math.sin(a)), (x0, y0)):
            touch = Touch(servo, x, y, z_rest, params, sys.ft)
            while not touch.done:
                fz = float(sys.ft.read().force[2])
                touch.tick(fz, sys.now())
                robot.command(*servo.update(fz))
                sys.step()
        w = touch.wrench if touch.wrench is not None else sys.ft.read()
        readings.append(w.force.copy())
    return np.asarray(readings), sys.now() - t0


def _spread_of_touches(trials: AlignTrials, params: TouchParams, n: int) -> float:
    """N, RMS of the lateral force's deviation from its mean over the ``n`` touches of :func:`_touches`."""
    f = _touches(trials, params, n)[0][:, :2]
    assert float(np.linalg.norm(f.mean(axis=0))) > 0.1  # the bore's edge pushes it away from the axis
    return float(np.sqrt(((f - f.mean(axis=0)) ** 2).sum(axis=1).mean()))


def test_tared_averaged_touches_repeat_closer_in_the_realistic_cell() -> None:
    """The realistic sensor (0.05 N of white noise a reading, a drifting bias): the tare in
    free air and the mean of 20 readings cut the touch-to-touch spread at one place (measured
    in the cell: 0.13 N -> 0.04 N between two touches)."""
    t = AlignTrials("ppo", None, {"type": "pybullet", "scene": {"seed": 3}})
    try:
        plain = _spread_of_touches(t, TouchParams(), 8)
        tared = _spread_of_touches(t, TouchParams(tare=True, average=20), 8)
    finally:
        t.close()
    assert tared < 0.6 * plain, (tared, plain)


def test_touches_fast_in_free_air_read_as_the_records_slow_ones_in_the_realistic_cell() -> None:
    """Align's touches lift and set down at 10 mm/s in free air (touch_z_speed), the record's at
    the servo's 3 mm/s; the press that meets the peg is the same. At one place the readings
    agree within their own touch-to-touch spread, and the touches take a fifth less time."""
    t = AlignTrials("ppo", None, {"type": "pybullet", "scene": {"seed": 3}})
    record = TouchParams(tare=True, average=20)
    try:
        slow, t_slow = _touches(t, record, 8)
        fast, t_fast = _touches(t, dataclasses.replace(record, z_speed=AlignParams().touch_z_speed), 8)
    finally:
        t.close()
    spread = float(np.sqrt(((slow[:, :2] - slow[:, :2].mean(axis=0)) ** 2).sum(axis=1).mean()))
    assert float(np.linalg.norm(fast[:, :2].mean(axis=0) - slow[:, :2].mean(axis=0))) < max(spread, 0.03), (fast, slow)
    assert abs(float(fast[:, 2].mean() - slow[:, 2].mean())) < 0.1
    assert t_fast < 0.85 * t_slow, (t_fast, t_slow)


@pytest.mark.parametrize(("key", "value"), [("tare", "yes"), ("average", 0), ("average", 2.5), ("tare_settle", -1)])
def test_a_manifests_bad_touch_is_refused_by_name(feeling_policy: Path, tmp_path: Path, key: str, value: object) -> None:
    d = _with_touch(feeling_policy, tmp_path / "ppo", **{key: value})
    with pytest.raises(ModelError, match=f"obs_wrench.touch.{key}"):
        load_policy(d)
