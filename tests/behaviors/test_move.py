"""Return and Retreat in the physics sim: Return brings the held gear to the viewing pose (a
seeded one when asked), Retreat lifts the tool straight up away from the meshed gear; a pose
out of reach is a MotionError before the arm moves."""

from __future__ import annotations

import numpy as np
import py_trees
import pytest
from py_trees.common import ParallelPolicy, Status

from behaviors.grasp import Release, ReleaseParams
from behaviors.move import Retreat, RetreatParams, Return, ReturnParams
from taskctl.core import keys
from taskctl.core.errors import MotionError
from tests.behaviors.cell import Cell, tool_yaw

Blackboard = py_trees.blackboard.Blackboard


class TcpRecorder(py_trees.behaviour.Behaviour):
    """Records the tool position every tick."""

    def __init__(self, cell: Cell) -> None:
        super().__init__("recorder")
        self.cell = cell
        self.tcp: list[np.ndarray] = []

    def update(self) -> Status:
        self.tcp.append(self.cell.tcp())
        return Status.RUNNING


def gear_in_tool(cell: Cell) -> np.ndarray:
    """X_TG: the held gear's bottom-face frame in the tool frame."""
    return np.linalg.inv(cell.robot.tcp_pose()) @ cell.truth.gear_pose()


def test_return_brings_the_held_gear_to_the_viewing_pose(cell: Cell) -> None:
    cell.start("grasped")
    X_TG = gear_in_tool(cell)
    ret = Return("Return", ReturnParams())
    res = cell.run(ret)
    assert res.success, ret.feedback_message
    X = cell.robot.tcp_pose()
    assert np.linalg.norm(X[:3, 3] - ret.p.view) < 1e-3
    assert X[2, 2] < -0.9999  # pointing down
    assert tool_yaw(X) == pytest.approx(Blackboard.get(keys.TOOL_YAW), abs=1e-3)  # the grasp's yaw, kept
    assert np.allclose(gear_in_tool(cell), X_TG, atol=0.5e-3)  # the gear came along, in the same grip
    assert cell.at_rest()


def test_return_to_a_seeded_viewing_pose_keeps_the_tool_yaw(cell: Cell) -> None:
    params = ReturnParams(xy_range=(0.05, 0.05))
    ends = {}
    for seed in (5, 5, 6):
        cell.start("grasped")
        Blackboard.set(keys.SEED, seed)
        Blackboard.set(keys.TOOL_YAW, 0.1)
        assert cell.run(Return("Return", params)).success
        X = cell.robot.tcp_pose()
        assert tool_yaw(X) == pytest.approx(0.1, abs=1e-3) and X[2, 2] < -0.9999
        off = X[:3, 3] - params.view
        assert np.all(np.abs(off[:2]) <= np.asarray(params.xy_range) + 1e-3) and abs(off[2]) < 1e-3
        assert np.linalg.norm(off[:2]) > 1e-3  # a random pose, not the nominal one
        if seed in ends:
            assert np.allclose(X[:3, 3], ends[seed], atol=1e-9)  # the same seed, the same pose
        ends[seed] = X[:3, 3]
    assert np.linalg.norm(ends[5] - ends[6]) > 1e-3


def test_return_out_of_reach_raises_before_the_arm_moves(cell: Cell) -> None:
    cell.start("grasped")
    x0 = cell.tcp()
    with pytest.raises(MotionError, match="unreachable pose"):
        cell.run(Return("Return", ReturnParams(view=(1.5, 0.0, 0.36))))  # 1.5 m out: beyond the Panda's reach
    assert np.linalg.norm(cell.tcp() - x0) < 1e-4 and cell.at_rest()


def test_retreat_out_of_reach_raises_before_the_arm_moves(cell: Cell) -> None:
    cell.start("grasped")
    x0 = cell.tcp()
    with pytest.raises(MotionError, match="not reachable along the line"):
        cell.run(Retreat("Retreat", RetreatParams(height=1.0)))  # 1 m up from the lift pose
    assert np.linalg.norm(cell.tcp() - x0) < 1e-4 and cell.at_rest()


def test_retreat_lifts_straight_up_and_leaves_the_gear_in_mesh(cell: Cell) -> None:
    cell.start("meshed")
    assert cell.run(Release("Release", ReleaseParams())).success
    assert not cell.holding()
    x0, G0 = cell.tcp(), cell.truth.gear_pose()
    retreat = Retreat("Retreat", RetreatParams())
    recorder = TcpRecorder(cell)
    root = py_trees.composites.Parallel("retreat", policy=ParallelPolicy.SuccessOnSelected([retreat]),
                                        children=[retreat, recorder])
    res = cell.run(root)
    assert res.success, retreat.feedback_message
    assert cell.tcp()[2] - x0[2] == pytest.approx(retreat.p.height, abs=0.5e-3)
    path = np.array(recorder.tcp)
    assert len(path) > 10 and np.abs(path[:, :2] - x0[:2]).max() < 0.2e-3  # straight up
    assert np.all(np.diff(path[:, 2]) > -1e-5)  # never down towards the gear
    assert cell.truth.meshed()  # the gear stayed where it was assembled
    assert np.allclose(cell.truth.gear_pose(), G0, atol=0.2e-3)
    assert cell.at_rest()
