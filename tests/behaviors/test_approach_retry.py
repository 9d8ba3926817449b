"""ApproachUntilForce started with the gear on the peg top (a retry) lifts clear first."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import py_trees
import pytest
from py_trees.common import ParallelPolicy, Status

from behaviors.approach import ApproachParams, ApproachUntilForce
from taskctl.core import keys
from taskctl.run.loop import run_tree
from taskctl.trials.stage2 import AlignTrials


class _Recorder(py_trees.behaviour.Behaviour):
    """Records the tool pose and the contact force every tick."""

    def __init__(self, trials: AlignTrials) -> None:
        super().__init__("recorder")
        self.trials, self.tcp, self.force = trials, [], []

    def update(self) -> Status:
        self.tcp.append(self.trials.robot.tcp_pose()[:3, 3].copy())
        self.force.append(float(np.linalg.norm(self.trials.system.ft.read().force)))
        return Status.RUNNING


@pytest.fixture(scope="module")
def trials() -> Iterator[AlignTrials]:
    t = AlignTrials("spiral", None)
    yield t
    t.close()


def test_a_retry_from_the_peg_top_lifts_straight_up_before_moving_sideways(trials: AlignTrials) -> None:
    assert trials.approach((0.6, 0.0)) is None  # resting on the peg top, 0.6 mm off its axis
    sys = trials.system
    peg = sys.truth.peg_top()
    start = trials.robot.tcp_pose()[:3, 3].copy()
    assert start[2] == pytest.approx(peg[2], abs=5e-4)
    # a new estimate 3 mm away, as after a re-detection
    py_trees.blackboard.Blackboard.set(keys.PEG_POSITION, peg + (0.0, 0.003, 0.0))
    approach = ApproachUntilForce("ApproachUntilForce", ApproachParams())
    rec = _Recorder(trials)
    root = py_trees.composites.Parallel("retry", policy=ParallelPolicy.SuccessOnSelected([approach]),
                                        children=[approach, rec])
    res = run_tree(root, sys, max_sim_time=20, setup_kwargs={"robot": trials.robot}, settle_s=0.0)
    assert res.success, approach.feedback_message
    tcp = np.array(rec.tcp)
    low = tcp[:, 2] < start[2] + 0.008  # until the gear is 8 mm up, it only rises
    first_high = int(np.argmin(low))
    assert first_high > 0
    drift = np.linalg.norm(tcp[:first_high, :2] - start[:2], axis=1)
    assert drift.max() < 2e-4, f"moved {drift.max() * 1e3:.2f} mm sideways while still near the peg top"
    assert max(rec.force) < 15.0


def test_the_force_sensor_is_tared_at_rest_not_while_the_arm_still_rings(trials: AlignTrials) -> None:
    # at the end of the joint move above the peg the wrist read a 6 N lateral transient; a tare
    # taken then biased every later reading (Align's yields, the policy's wrench) by it
    assert trials.approach((2.0, 0.0)) is None
    bias_f, _ = trials.system.ft.bias
    assert np.hypot(bias_f[0], bias_f[1]) < 0.2, f"lateral bias {bias_f[:2]} N: tared while moving"
    assert bias_f[2] == pytest.approx(-10.15, abs=0.3)  # the hand, fingers and gear's weight
    f = trials.system.ft.read().force  # resting on the peg top 2 mm off its axis
    assert abs(f[1]) < 0.5 and 0.3 < f[0] < 2.0, f"{f}: the lateral force should push the bore back along +x"
