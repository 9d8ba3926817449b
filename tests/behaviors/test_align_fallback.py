"""Align's local search when a 1 mm-grid policy cannot resolve the goal, in the physics sim.

A scripted policy stands in for the learned one so that the path is known: the tests
exercise the behaviour's fallback, not the network (the shipped policies are evaluated by
``taskctl eval align``).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import py_trees
import pytest

from taskctl.core import keys
from taskctl.trials.stage2 import AlignTrials, slid_off


class ScriptedPolicy:
    """Returns ``offsets`` (m) in turn, whatever the image."""

    obs_shape = (64, 64, 3)
    wrench_dim = 0  # reads the image alone, as the paper's policies do
    algo = "dqn"  # what its manifest would say: the trials run it as method dqn
    manifest: dict[str, object] = {}  # no decoding offered

    def __init__(self, offsets: list[tuple[float, float]]) -> None:
        self.offsets, self.calls = offsets, 0

    def predict(self, obs: np.ndarray) -> np.ndarray:
        assert obs.shape == self.obs_shape and obs.dtype == np.uint8
        out = self.offsets[self.calls % len(self.offsets)]
        self.calls += 1
        return np.asarray(out)


@pytest.fixture(scope="module")
def trials() -> Iterator[AlignTrials]:
    t = AlignTrials("dqn", "scripted")
    yield t
    t.close()


def run(trials: AlignTrials, policy: ScriptedPolicy, start_mm: tuple[float, float]) -> dict:
    trials.models["policy:scripted"] = policy
    return trials.trial(start_mm)


def test_a_policy_cycling_around_the_goal_is_searched_about_the_cycle_centre(trials: AlignTrials) -> None:
    # Up 1 mm, down 1 mm, ...: it cycles between (0.3, -1.2) and (0.3, -0.2) mm, neither
    # within the 0.15 mm play. The peg is 1.24 mm from the point it comes back to (out of
    # a 1.2 mm local spiral about that point) and 0.76 mm from the cycle's centre.
    policy = ScriptedPolicy([(0.0, 0.001), (0.0, -0.001)])
    res = run(trials, policy, (0.3, -1.2))
    assert res["success"], res["note"]
    assert "centred by probing" in res["note"]
    assert policy.calls == 3  # up, down, then back at the first point: local spiral
    assert res["time_s"] < 10.0
    # the cycle's centre became the peg estimate (for a fallback's re-approach)
    peg = trials.system.truth.peg_top()
    estimate = np.asarray(py_trees.blackboard.Blackboard.get(keys.PEG_POSITION))
    assert (estimate[:2] - peg[:2]) * 1e3 == pytest.approx([0.3, -0.7], abs=0.02)


def test_local_patience_lets_the_policy_cycle_before_the_local_search(trials: AlignTrials,
                                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    # the same cycle; with a patience of 3 the first two returns are executed as policy steps
    # (up, down, up, down), the third starts the local spiral about the same centre
    monkeypatch.setattr(trials, "align_overrides", {"local_patience": 3})
    policy = ScriptedPolicy([(0.0, 0.001), (0.0, -0.001)])
    res = run(trials, policy, (0.3, -1.2))
    assert res["success"], res["note"]
    assert policy.calls == 5 and res["policy_steps"] == 5 and res["local_searches"] == 1
    assert res["found_by"] == "local_search"


def test_each_further_local_spiral_is_larger(trials: AlignTrials) -> None:
    # The policy "arrives" 1.5 mm from the peg: the first local spiral (1.2 mm) misses,
    # the policy is asked again and stays, and the second (1.8 mm) finds the hole.
    policy = ScriptedPolicy([(0.0, 0.0)])
    res = run(trials, policy, (1.5, 0.0))
    assert res["success"], res["note"]
    assert policy.calls == 2


def test_a_gear_slid_off_the_peg_edge_is_set_back_on_its_top(trials: AlignTrials) -> None:
    # 2 mm outward twice from 13 mm: the peg top bears the gear to about 16 mm, so the second
    # step slides it off; the probes meet nothing, the safety net lifts it and sets it down 15 mm
    # back against that step (about 0.6 mm from the axis), the policy "arrives" there and the
    # local spiral finds the hole. The evaluations' slide-off watch does not stop such a run.
    policy = ScriptedPolicy([(0.002, 0.0), (0.002, 0.0), (0.0, 0.0)])
    trials.models["policy:scripted"] = policy
    res = trials.trial((13.0, 0.0), stop=slid_off)
    assert res["success"] and res["reported"], res["note"]
    assert res["recoveries"] == 1 and res["found_by"] == "local_search"  # not the policy's alone
    assert res.get("stopped") is None and policy.calls == 3
    path = np.asarray(res["path_mm"])
    assert path[:2] == pytest.approx(np.array([[13.0, 0.0], [15.0, 0.0]]), abs=0.02)
    assert np.hypot(*path[2]) > 15.5  # it dropped beside the peg ...
    assert np.hypot(*path[4]) < 2.0  # ... and was set back down near the axis
    # the traveling score is on the whole measured path to the real drop: out 3 mm, probes, 15 mm back
    assert res["measured_length_mm"] > 18.0 and res["measured_ats"] > 1.3


@pytest.mark.parametrize("overrides", [{"local_search": False}, {"recoveries": 0}])
def test_without_the_safety_net_a_slide_off_ends_the_run(trials: AlignTrials, overrides: dict,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(trials, "align_overrides", overrides)
    policy = ScriptedPolicy([(0.002, 0.0), (0.002, 0.0), (0.0, 0.0)])
    res = run(trials, policy, (13.0, 0.0))
    assert not res["success"] and res["recoveries"] == 0 and policy.calls == 2
    assert res["note"].endswith("it slid off the peg's edge")
