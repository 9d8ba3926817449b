"""Grasp in the physics sim: it lifts the gear off the tray in its fingers, or, with no gear
where it closes, fails the finger check and leaves the gear on the tray."""

from __future__ import annotations

import numpy as np
import py_trees

from behaviors.grasp import Grasp, GraspParams
from taskctl.core import keys
from tests.behaviors.cell import Cell

Blackboard = py_trees.blackboard.Blackboard


def test_grasp_lifts_the_gear_in_its_fingers(cell: Cell) -> None:
    cell.start("fresh")
    grasp = Grasp("Grasp", GraspParams())
    res = cell.run(grasp)
    assert res.success, grasp.feedback_message
    p = grasp.p
    assert abs(cell.system.gripper.width() - p.width) < p.width_tolerance  # the fingers stopped on the gear
    assert cell.holding()  # the simulator has it between the fingers
    assert Blackboard.get(keys.GEAR_IN_HAND) is True and Blackboard.get(keys.TOOL_YAW) == p.yaw
    G = cell.truth.gear_pose()
    assert np.linalg.norm(G[:3, 3] - (np.asarray(p.gear) + (0.0, 0.0, p.lift_height))) < 1e-3  # lifted
    assert np.linalg.norm(G[:3, 3] - cell.tcp()) < 0.5e-3  # its bottom-face centre is the tool frame
    assert G[2, 2] > 0.999  # upright


def test_grasp_with_no_gear_between_the_fingers_fails_and_leaves_the_gear(cell: Cell) -> None:
    cell.start("fresh")
    on_tray = cell.truth.gear_pose()
    grasp = Grasp("Grasp", GraspParams(gear=(0.40, -0.20, 0.06)))  # 10 cm beside the gear, in free air
    res = cell.run(grasp)
    assert not res.success and res.reason.startswith("Grasp failed: "), res.reason
    assert grasp.feedback_message.startswith("grasp check failed: finger width 0.0 mm"), grasp.feedback_message
    assert cell.system.gripper.width() < 1e-3 and not cell.holding()
    assert Blackboard.get(keys.GEAR_IN_HAND) is False and not Blackboard.exists(keys.TOOL_YAW)
    assert np.allclose(cell.truth.gear_pose(), on_tray, atol=1e-4)  # still on the tray, untouched
    assert cell.at_rest()
