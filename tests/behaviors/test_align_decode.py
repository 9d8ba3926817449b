"""Align's decodings: named (``decode``), read from the policy's manifest, counted, and credited.

The network's own action is what the servo executes unless a decoding is named; a hole found
after a decoding changed an action is the policy's and that decoding's together, never the
policy's alone. A policy folder whose algorithm is not the node's method is refused at setup.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from behaviors.align import Align, AlignParams
from taskctl.core.config import build
from taskctl.core.errors import ConfigError
from taskctl.models import resolve
from taskctl.policy.weights import load_policy
from taskctl.run.loop import run_tree
from taskctl.trials.stage2 import AlignTrials

MM = 1e-3
PPO_TOUCH = "models/policies/ppo_touch"


def _setup(align: Align, trials: AlignTrials, models: dict[str, object] | None = None) -> None:
    align.setup(system=trials.system, clock=trials.system.now, robot=trials.robot, models=models or {})


def test_decode_reads_the_schedule_from_the_manifest(ideal_trials: AlignTrials) -> None:
    align = Align("Align", AlignParams(method="ppo", policy=PPO_TOUCH, decode=("schedule",)))
    _setup(align, ideal_trials)
    manifest = json.loads((resolve(PPO_TOUCH) / "manifest.json").read_text())
    want = manifest["decoding"]["schedule"]
    assert align.decoding.record() == {"schedule": want, "revisits": False}
    raw = Align("Align", AlignParams(method="ppo", policy=PPO_TOUCH))
    _setup(raw, ideal_trials)
    assert raw.decoding.record() == {"schedule": None, "revisits": False}  # the network alone


def test_decode_refuses_what_the_manifest_lacks_and_double_spellings(ideal_trials: AlignTrials) -> None:
    with pytest.raises(ConfigError, match=r"decode \['revisits'\].*no such decoding"):
        _setup(Align("Align", AlignParams(method="ppo", policy=PPO_TOUCH, decode=("revisits",))), ideal_trials)
    with pytest.raises(ConfigError, match="either it or step_decay"):
        build(AlignParams, {"decode": ["schedule"], "step_decay": 0.5}, source="t.yaml")
    with pytest.raises(ConfigError, match="decode"):
        build(AlignParams, {"decode": ["schedules"]}, source="t.yaml")


def test_a_policy_folder_of_another_algorithm_is_refused(ideal_trials: AlignTrials) -> None:
    with pytest.raises(ConfigError, match=r"method: dqn but the policy folder models/policies/ppo_touch holds a "
                                          r"ppo policy"):
        _setup(Align("Align", AlignParams(method="dqn", policy=PPO_TOUCH)), ideal_trials)


def test_a_copied_manifest_with_another_algorithm_is_refused(ideal_trials: AlignTrials, tmp_path: Path) -> None:
    """The folder says what it is: its manifest's algo, not the node's method, decides."""
    folder = tmp_path / "p"
    shutil.copytree(resolve("models/policies/dqn_touch"), folder)
    with pytest.raises(ConfigError, match="holds a dqn policy"):
        _setup(Align("Align", AlignParams(method="ppo", policy=str(folder))), ideal_trials)


def test_a_hole_found_after_the_schedule_acted_is_not_the_policys_alone(ideal_trials: AlignTrials) -> None:
    """A policy that swings 4 mm back and forth across the axis from 2 mm off it: the schedule
    shrinks each reversal's offset (the walk converges on the axis) and is named where it acted."""
    trials = ideal_trials
    pol = load_policy(resolve(PPO_TOUCH))
    calls: list[int] = []

    def predict(obs: object) -> np.ndarray:
        calls.append(1)
        return np.array([(4 * MM if len(calls) % 2 else -4 * MM), 0.0])

    pol.predict = predict  # type: ignore[method-assign]
    assert trials.approach((-2.0, 0.0)) is None
    align = Align("Align", AlignParams(method="ppo", policy=PPO_TOUCH, local_search=False, max_steps=12,
                                       decode=("schedule",)))
    run_tree(align, trials.system, max_sim_time=30, settle_s=0.0,
             setup_kwargs={"robot": trials.robot, "models": {f"policy:{PPO_TOUCH}": pol}})
    rec = align.attribution()
    assert rec["scheduled_steps"] > 0 and rec["decoded_by"] == ["schedule"]
    assert rec["decoding"]["schedule"] == {"step_decay": 0.7, "step_min_gain": 0.3}
    assert rec["found_by"] in (None, "policy+schedule")  # never the policy's alone


def test_attribution_names_each_decoding_that_acted() -> None:
    from behaviors.align.state import Run

    run = Run(t0=0.0, z_contact=0.0, path=[(0.0, 0.0)])
    assert run.decodings_acted() == []
    run.scheduled, run.revisits_avoided = 3, 1
    rec = run.attribution(spiral=False)
    assert rec["decoded_by"] == ["schedule", "revisits"] and rec["scheduled_steps"] == 3
