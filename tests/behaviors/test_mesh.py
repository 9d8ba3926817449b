"""LowerTo and RotateToMesh in the physics sim, the gear 6 deg out of mesh phase on the peg.

LowerTo lowers it to h_t below the peg top, or stops on the mounted gear's teeth, or fails
when pressing on would pass its safety limit; RotateToMesh turns it into mesh and down onto
the shoulder, or fails on the teeth when its sweep is too narrow to find the mesh.
"""

from __future__ import annotations

import math

import py_trees
import pytest

from behaviors.mesh import LowerParams, LowerTo, RotateParams, RotateToMesh
from taskctl.core import keys
from tests.behaviors.cell import Cell, tool_yaw

Blackboard = py_trees.blackboard.Blackboard


def test_lower_to_stops_h_t_below_the_peg_top_with_the_gear_on_the_peg(cell: Cell) -> None:
    cell.start("on_peg")
    assert cell.truth.on_peg()
    peg_top = float(Blackboard.get(keys.PEG_TOP_Z))
    lower = LowerTo("LowerTo", LowerParams())
    res = cell.run(lower)
    assert res.success, lower.feedback_message
    assert "teeth" not in lower.feedback_message
    z = cell.tcp()[2]
    assert z == pytest.approx(peg_top - lower.p.h_t, abs=5e-5)
    assert Blackboard.get(keys.GEAR_Z_BLOCK) == pytest.approx(z, abs=2e-5)
    gear_z = cell.truth.gear_pose()[2, 3]
    assert cell.truth.peg_top()[2] - gear_z == pytest.approx(lower.p.h_t, abs=1e-4)  # the gear, in truth
    assert cell.truth.on_peg() and gear_z > cell.truth.cell.mounted_top_z  # down the peg, above the teeth


def test_lower_to_past_the_teeth_stops_on_them(cell: Cell) -> None:
    cell.start("on_peg")
    lower = LowerTo("LowerTo", LowerParams(h_t=0.008))  # 8 mm: past the teeth, 4 mm down, out of phase
    res = cell.run(lower)
    assert res.success, lower.feedback_message
    assert "on the teeth" in lower.feedback_message
    z = cell.tcp()[2]
    assert z == pytest.approx(cell.truth.cell.mounted_top_z, abs=3e-4)
    assert Blackboard.get(keys.GEAR_Z_BLOCK) == pytest.approx(z, abs=2e-5)
    assert not cell.truth.meshed()


def test_lower_to_fails_and_holds_when_blocked_beyond_its_force_limit(cell: Cell) -> None:
    cell.start("on_peg")
    # the teeth do not count as done (f_block above f_max): it presses on until the safety limit
    lower = LowerTo("LowerTo", LowerParams(h_t=0.008, f_block=30.0, f_max=25.0))
    res = cell.run(lower)
    assert not res.success and res.reason.startswith("LowerTo failed: "), res.reason
    assert lower.feedback_message.startswith("force ") and "unsafe" in lower.feedback_message
    assert not Blackboard.exists(keys.GEAR_Z_BLOCK)
    assert cell.truth.gear_pose()[2, 3] > cell.truth.cell.mounted_top_z - 0.5e-3  # not forced into the teeth
    assert cell.at_rest()


def test_rotate_to_mesh_turns_the_gear_into_mesh_and_onto_the_shoulder(cell: Cell) -> None:
    cell.start("lowered")
    error = cell.truth.gear_yaw_error()
    assert abs(error) > math.radians(5)  # out of phase: it cannot drop without turning
    yaw0 = tool_yaw(cell.robot.tcp_pose())
    rotate = RotateToMesh("RotateToMesh", RotateParams())
    res = cell.run(rotate, max_sim_time=8.0)
    assert res.success, rotate.feedback_message
    assert Blackboard.get(keys.MESHED) is True
    assert cell.truth.meshed()  # on the peg, upright, down within 1 mm of the shoulder
    assert abs(cell.truth.gear_yaw_error()) < math.radians(1.5)
    assert cell.truth.gear_pose()[2, 3] == pytest.approx(cell.truth.cell.shoulder_top_z, abs=1e-3)
    assert tool_yaw(cell.robot.tcp_pose()) - yaw0 == pytest.approx(-error, abs=math.radians(1.5))


def test_rotate_to_mesh_with_too_narrow_a_sweep_fails_on_the_teeth(cell: Cell) -> None:
    cell.start("lowered")
    rotate = RotateToMesh("RotateToMesh", RotateParams(sweep=math.radians(3)))  # +-3 deg; it is 6 deg out
    res = cell.run(rotate, max_sim_time=8.0)
    assert not res.success and res.reason.startswith("RotateToMesh failed: "), res.reason
    assert rotate.feedback_message == "swept a tooth pitch without meshing"
    assert Blackboard.get(keys.MESHED) is False and not cell.truth.meshed()
    assert cell.truth.gear_pose()[2, 3] == pytest.approx(cell.truth.cell.mounted_top_z, abs=3e-4)  # on the teeth
    assert cell.at_rest()
