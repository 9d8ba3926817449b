"""The physics contract of the cell: does the bore seat on the peg when (and only when) it
should, and do the teeth block or mesh as real teeth do?

With the gear held in the gripper (grasped by the real ``Grasp`` behaviour), each trial puts
the gear's axis at a known lateral offset from the peg's axis (simulator ground truth: this
checks physics, not perception) and runs the real ``ApproachUntilForce`` guarded descent.
Then the mesh checks: teeth in phase (the gear should slide down into mesh untouched), half
a tooth pitch out (blocked on the mounted gear's teeth) and, from there, the bounded rotary
search of ``RotateToMesh``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import py_trees

from behaviors.approach import ApproachParams, ApproachUntilForce
from behaviors.grasp import Grasp, GraspParams
from behaviors.mesh import RotateParams, RotateToMesh
from behaviors.move import Retreat, RetreatParams
from hw import registry
from hw.capabilities import CapabilityError
from hw.interface import GroundTruth, RobotSystem
from taskctl import keys
from taskctl.errors import RunError
from taskctl.motion.robot import RobotMotion
from taskctl.runner import run_tree

OFFSETS_MM = (0.0, 0.05, 0.1, 0.2, 0.3, 0.5, 1.0, 3.0)


class _Peak(py_trees.behaviour.Behaviour):
    """Records the peak vertical force while its sibling runs (never finishes by itself)."""

    def __init__(self, system: RobotSystem) -> None:
        super().__init__("peak")
        self.system, self.peak = system, 0.0

    def update(self) -> py_trees.common.Status:
        self.peak = max(self.peak, float(self.system.ft.read().force[2]))
        return py_trees.common.Status.RUNNING


def _tool_yaw(robot: RobotMotion) -> float:
    R = robot.tcp_pose()[:3, :3]
    return math.atan2(R[1, 0], R[0, 0])


def _guarded_descent(system: RobotSystem, robot: RobotMotion, offset_xy: tuple[float, float],
                     yaw: float, f_z: float, travel: float = 0.02) -> dict[str, Any]:
    truth = _truth(system)
    peg = truth.peg_top()
    bb = py_trees.blackboard.Blackboard
    bb.set(keys.PEG_POSITION, peg + (offset_xy[0], offset_xy[1], 0.0))
    bb.set(keys.TOOL_YAW, yaw)
    peak = _Peak(system)
    # on_peg_depth: let a seated bore slide on down to the teeth (the default stops 3 mm down)
    approach = ApproachUntilForce("ApproachUntilForce", ApproachParams(f_z=f_z, f_max=1e3, travel=travel,
                                                                       on_peg_depth=travel))
    root = py_trees.composites.Parallel("descent", policy=py_trees.common.ParallelPolicy.SuccessOnSelected([approach]),
                                        children=[approach, peak])
    run_tree(root, system, max_sim_time=20, setup_kwargs={"robot": robot})
    X = truth.gear_pose()
    return {"seated": bool(truth.seated()), "peak_force_z_n": round(peak.peak, 3),
            "final_height_mm": round((X[2, 3] - peg[2]) * 1e3, 4),
            "lateral_error_mm": round(truth.lateral_error() * 1e3, 4)}


def _truth(system: RobotSystem) -> GroundTruth:
    if system.truth is None:
        raise CapabilityError(f"bench insertion needs a simulator's ground truth; {type(system).__name__} has none")
    return system.truth


def _lift(system: RobotSystem, robot: RobotMotion, height: float = 0.03) -> None:
    run_tree(Retreat("Retreat", RetreatParams(height=height, speed=0.1, settle=0.0)), system, max_sim_time=10,
             setup_kwargs={"robot": robot})


def bench_insertion(offsets_mm: tuple[float, ...] = OFFSETS_MM, seed: int = 0, f_z: float = 5.0) -> dict[str, Any]:
    system = registry.create({"type": "pybullet"}, "bench insertion")
    system.configure()
    system.activate()
    try:
        robot = RobotMotion(system)
        res = run_tree(Grasp("Grasp", GraspParams()), system, max_sim_time=20, setup_kwargs={"robot": robot})
        if not res.success:
            raise RunError(f"bench insertion: the gear could not be grasped ({res.reason}); nothing was measured")
        rng = np.random.default_rng(seed)
        trials = []
        yaw0 = _tool_yaw(robot)
        for off in offsets_mm:
            ang = rng.uniform(0, 2 * math.pi)  # direction of the offset, seeded
            d = off * 1e-3
            trial = _guarded_descent(system, robot, (d * math.cos(ang), d * math.sin(ang)), yaw0, f_z)
            trials.append({"offset_mm": off, **trial})
            _lift(system, robot, 0.03 if trial["seated"] else 0.01)
        # Mesh checks at zero offset: yaw the tool so the teeth are in phase, then half a pitch out.
        truth = _truth(system)
        pitch = truth.mesh_pitch()
        in_phase = _guarded_descent(system, robot, (0.0, 0.0), _tool_yaw(robot) - truth.gear_yaw_error(),
                                    f_z, travel=0.03)
        in_phase_seated = bool(truth.meshed())
        _lift(system, robot, 0.03)
        half = _guarded_descent(system, robot, (0.0, 0.0),
                                _tool_yaw(robot) - truth.gear_yaw_error() + pitch / 2, f_z, travel=0.03)
        py_trees.blackboard.Blackboard.set(keys.TOOL_YAW, yaw0)  # the grasp's nominal yaw
        # the descent stopped on the teeth: the rotary search measures its depths from the peg top
        py_trees.blackboard.Blackboard.set(keys.PEG_TOP_Z, float(truth.peg_top()[2]))
        half_blocked = bool(truth.seated() and not truth.meshed()
                            and half["final_height_mm"] > -4.5)
        rotate = RotateToMesh("RotateToMesh", RotateParams())
        rot = run_tree(rotate, system, max_sim_time=10, setup_kwargs={"robot": robot})
        rotary = bool(rot.success and truth.meshed())
        return {
            "trials": trials,
            "mesh": {"in_phase_seated": in_phase_seated, "half_pitch_blocked": half_blocked,
                     "rotary_search_meshed": rotary,
                     "in_phase_final_height_mm": in_phase["final_height_mm"],
                     "half_pitch_final_height_mm": half["final_height_mm"],
                     "rotary_search_time_s": round(rot.sim_time, 3),
                     "rotary_search_message": rotate.feedback_message},
        }
    finally:
        system.shutdown()
