"""Align's policy steps in the physics sim: one picture and one offset per step, the step
limit, the clip on one step, and a real exported policy behind the same interface."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from taskctl.core import config as cfg
from taskctl.policy.weights import load_policy
from taskctl.training.grid import load_grid
from taskctl.training.rl import build_model
from taskctl.training.rl_config import TrainConfig
from taskctl.training.sb3 import export_policy
from taskctl.trials.stage2 import AlignTrials
from tests.behaviors.test_align_fallback import ScriptedPolicy, run


@pytest.fixture(scope="module")
def cell() -> Iterator[AlignTrials]:
    t = AlignTrials("dqn", "scripted")
    yield t
    t.close()


def test_policy_steps_stop_at_the_step_limit_and_are_clipped(cell: AlignTrials,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    # 11 mm out the gear rests on the peg top with its bore clear of the peg: no catch, no drop
    monkeypatch.setattr(cell, "align_overrides", {"max_steps": 3, "max_offset": 0.001})
    policy = ScriptedPolicy([(0.0, 0.004)])  # clipped to 1 mm
    res = run(cell, policy, (11.0, 0.0))
    assert not res["success"] and res["note"] == "no drop after 3 policy steps"
    assert policy.calls == 3
    steps = np.diff(np.asarray(res["path_mm"]), axis=0)
    assert steps == pytest.approx(np.array([[0.0, 1.0]] * 3), abs=1e-3)


def test_a_loaded_policy_drives_align(cell: AlignTrials, small_grid_file: Path, tmp_path: Path,
                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """A real exported policy behind Align (untrained weights suffice for the interface)."""
    grid = load_grid(small_grid_file)
    conf = cfg.build(TrainConfig, {"algo": "dqn", "out": str(tmp_path), "dqn": {"buffer_size": 100}})
    export_policy(build_model(conf, grid), tmp_path)
    monkeypatch.setattr(cell, "align_overrides", {"max_steps": 1})
    res = run(cell, load_policy(tmp_path), (0.0, 12.0))  # type: ignore[arg-type]  # an AlignPolicy, not scripted
    assert res["note"] == "no drop after 1 policy steps"
    path = np.asarray(res["path_mm"])
    assert len(path) == 2
    assert tuple(np.round(path[1] - path[0]).astype(int)) in {
        (-1, 0), (1, 0), (-5, 0), (5, 0), (0, -1), (0, 1), (0, -5), (0, 5)}
