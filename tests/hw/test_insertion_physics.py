"""The contact physics of the insertion: with the gear held by the real Grasp behaviour, the
real guarded descent (ApproachUntilForce, via bench_insertion's helper) seats the bore on the
peg at 0 mm lateral offset and stops on the peg top at 1 mm (0.15 mm radial clearance)."""

from __future__ import annotations

import math
from collections.abc import Iterator

import py_trees
import pytest

from behaviors.grasp import Grasp, GraspParams
from hw.pybullet import BackendConfig, PybulletSystem
from taskctl import keys
from taskctl.evaluation.bench_insertion import _guarded_descent, _lift, _tool_yaw
from taskctl.motion.robot import RobotMotion
from taskctl.runner import run_tree

F_Z = 5.0  # N, contact threshold of the descent


@pytest.fixture(scope="module")
def held() -> Iterator[tuple[PybulletSystem, RobotMotion]]:
    system = PybulletSystem(BackendConfig())
    system.configure()
    system.activate()
    try:
        robot = RobotMotion(system)
        res = run_tree(Grasp("Grasp", GraspParams()), system, max_sim_time=20, setup_kwargs={"robot": robot})
        assert res.success, res.reason
        yield system, robot
    finally:
        system.shutdown()


def descend(system: PybulletSystem, robot: RobotMotion, offset: float, direction: float) -> dict[str, float | bool]:
    d = (offset * math.cos(direction), offset * math.sin(direction))
    try:
        return _guarded_descent(system, robot, d, _tool_yaw(robot), F_Z)
    finally:
        _lift(system, robot, 0.03)  # clear of the peg for the next descent
        assert system.gripper.holding()  # type: ignore[attr-defined]


def test_aligned_gear_seats_on_the_peg(held: tuple[PybulletSystem, RobotMotion]) -> None:
    system, robot = held
    r = descend(system, robot, 0.0, 0.0)
    assert r["seated"], r
    assert r["lateral_error_mm"] < 0.15  # within the radial clearance
    assert r["final_height_mm"] < -2.0  # down the peg, not on its top
    assert r["peak_force_z_n"] < F_Z  # it slid on without a stop


def test_gear_one_mm_off_stops_on_the_peg_top(held: tuple[PybulletSystem, RobotMotion]) -> None:
    system, robot = held
    r = descend(system, robot, 1e-3, math.radians(-30))
    assert not r["seated"], r
    assert abs(r["final_height_mm"]) < 0.1, r  # resting on the peg top face
    assert r["lateral_error_mm"] == pytest.approx(1.0, abs=0.1)
    assert F_Z <= r["peak_force_z_n"] < 25.0  # the guard fired, gently
    contact = float(py_trees.blackboard.Blackboard.get(keys.CONTACT_HEIGHT))
    assert contact == pytest.approx(system.cell.peg_top_z, abs=0.5e-3)  # the tcp felt the peg top
