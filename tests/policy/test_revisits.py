"""Align's ``avoid_revisits`` rule: a DQN's best action that returns to a point it was at
gives way to its best one that does not (the choice, the ranking, the offline replay)."""

from __future__ import annotations

import numpy as np
import pytest

from taskctl.policy.actions import REVISIT_TOL, StepSchedule, pick_unvisited
from taskctl.training.touch_env import evaluate_touch
from tests.training.test_touch import touch_grid

MM = 1e-3


def test_the_first_ranked_move_that_lands_on_a_new_point_is_taken() -> None:
    ranked = np.array([[-MM, 0.0], [0.0, MM], [MM, 0.0]])
    here, visited = (MM, 0.0), [(0.0, 0.0)]
    assert pick_unvisited(ranked, here, visited, StepSchedule()) == 1  # -x would return to the start
    assert pick_unvisited(ranked, here, [], StepSchedule()) == 0
    # every move returns: the policy's best, as the greedy policy would
    assert pick_unvisited(ranked, here, [(0.0, 0.0), (MM, MM), (2 * MM, 0.0)], StepSchedule()) == 0
    # a point REVISIT_TOL or nearer is the same point; farther is a new one
    near = [(0.0, 0.5 * REVISIT_TOL)]
    assert pick_unvisited(ranked, here, near, StepSchedule()) == 1
    assert pick_unvisited(ranked, here, [(0.0, 2 * REVISIT_TOL)], StepSchedule()) == 0


def test_the_moves_are_judged_through_the_step_schedule_which_peeking_leaves_alone() -> None:
    """After +1 mm, a reversal through a 0.5 schedule moves 0.5 mm: -1 mm returns to the
    start only without the schedule."""
    sched = StepSchedule(0.5, 0.25)
    assert sched((MM, 0.0)) == (MM, 0.0)
    assert sched.peek((-MM, 0.0)) == (-0.5 * MM, 0.0) and sched.gain == 1.0 and sched.last == (MM, 0.0)
    ranked = np.array([[-MM, 0.0], [0.0, MM]])
    assert pick_unvisited(ranked, (MM, 0.0), [(0.0, 0.0)], sched) == 0  # lands at 0.5 mm: new
    assert pick_unvisited(ranked, (MM, 0.0), [(0.0, 0.0)], StepSchedule()) == 1


class _Cycler:
    """A DQN-like policy without memory that steps 0.5 mm along x against the push, +x where
    the push is nil: below a hole (+y) it swings between the hole's x and 0.5 mm beside it
    for ever; its second choice is +0.5 mm along y, the third -0.5 mm."""

    def predict_batch(self, obs: dict[str, np.ndarray], deterministic: bool = True) -> np.ndarray:
        return self.ranked_offsets_batch(obs)[:, 0]

    def ranked_offsets_batch(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        fx = obs["wrench"][:, 0]  # pushed away from the hole: +x right of it, -x left
        first = np.where(fx > 0, -0.5 * MM, 0.5 * MM)
        out = np.zeros((len(fx), 3, 2))
        out[:, 0, 0] = first
        out[:, 1, 1] = 0.5 * MM
        out[:, 2, 1] = -0.5 * MM
        return out


def test_offline_a_cycling_greedy_policy_fails_and_with_the_rule_goes_on_to_the_hole() -> None:
    g = touch_grid(hole=(0.0, 5e-4))
    starts = [(5e-4, 0.0)]
    greedy = evaluate_touch(_Cycler(), g, starts=starts, max_steps=8)
    assert greedy["success_rate"] == 0.0 and greedy["n_timeout"] == 1
    ruled = evaluate_touch(_Cycler(), g, starts=starts, max_steps=8, avoid_revisits=True)
    assert ruled["success_rate"] == 1.0
    with pytest.raises(ValueError, match="ranks its actions"):
        class Plain:
            def predict_batch(self, obs: object, deterministic: bool = True) -> np.ndarray:
                return np.zeros((1, 2))
        evaluate_touch(Plain(), g, starts=starts, avoid_revisits=True)
