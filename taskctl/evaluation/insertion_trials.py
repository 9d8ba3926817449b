"""The held-gear insertion trial shared by the insertion and capture benches.

With the gear held in the gripper (grasped by the real ``Grasp`` behaviour), a trial
starts from a post-grasp snapshot, puts the gear's axis at a known lateral offset from the
peg's axis (simulator ground truth, the grasp offset included: these benches check physics,
not perception) with its teeth in phase with the mounted gear, and runs the real
``ApproachUntilForce`` guarded descent, watching the contacts as it goes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import py_trees
from numpy.typing import NDArray

from behaviors.approach import ApproachParams, ApproachUntilForce
from behaviors.grasp import Grasp, GraspParams
from hw.pybullet import BackendConfig, PybulletSystem
from hw.pybullet._quiet import pybullet as p
from taskctl.core import keys
from taskctl.core.errors import RunError
from taskctl.motion.robot import RobotMotion, tool_down
from taskctl.run.loop import run_tree

#: directions of the offsets in the platform frame P: +x (towards the mounted gear), +y, -x, -y
DIRECTIONS_DEG = (0.0, 90.0, 180.0, 270.0)
#: m: a resting gear is at its seat (or on the peg top) within this. Resting contacts sink by
#: the contact slop (10 um) and the contract allows 30 um of penetration; the next place the
#: gear can stop, a jam in the bore or the mounted gear's teeth, is 0.1 mm to 10 mm away.
HEIGHT_TOLERANCE = 0.05e-3
ENTRY_HEIGHT = 0.2e-3  # m above the peg top: the gear's offset is read last at this height


class Monitor(py_trees.behaviour.Behaviour):
    """Records, at every control tick while its sibling runs, the peak vertical force, the
    deepest contact between the held gear and the platform's bodies (pybullet's
    ``contactDistance``, negative when penetrating) and the gear's lateral offset from the
    peg's axis on its way down to the peg top. Never finishes by itself."""

    def __init__(self, system: PybulletSystem) -> None:
        super().__init__("monitor")
        self.system, self.peak, self.penetration = system, 0.0, 0.0
        self.entry = np.full(2, np.nan)

    def update(self) -> py_trees.common.Status:
        sys, cell = self.system, self.system.cell
        self.peak = max(self.peak, float(sys.ft.read().force[2]))
        if isinstance(sys, PybulletSystem):
            for body in cell.platform_bodies:
                for c in p.getContactPoints(cell.gear, body, physicsClientId=sys.cid):
                    self.penetration = max(self.penetration, -float(c[8]))
        else:  # another engine's cell (hw.mujoco) reports its own deepest gear-platform contact
            self.penetration = max(self.penetration, float(sys.gear_penetration()))
        X = sys.cell_truth.gear_pose()
        if X[2, 3] > cell.peg_top_z + ENTRY_HEIGHT:
            self.entry = X[:2, 3] - cell.peg_axis_xy
        return py_trees.common.Status.RUNNING


def tool_yaw(robot: RobotMotion) -> float:
    R = robot.tcp_pose()[:3, :3]
    return math.atan2(R[1, 0], R[0, 0])


def in_phase_yaw(system: PybulletSystem, robot: RobotMotion) -> float:
    """The tool yaw at which the held gear's teeth are in phase with the mounted gear's."""
    return tool_yaw(robot) - system.cell_truth.gear_yaw_error()


def _grasp_shift(system: PybulletSystem, robot: RobotMotion, yaw: float) -> NDArray[np.float64]:
    """World x/y (m) from the tool centre point to the held gear's axis once the tool is at ``yaw``."""
    X_TG = np.linalg.inv(robot.tcp_pose()) @ system.cell_truth.gear_pose()
    return (tool_down((0.0, 0.0, 0.0), yaw)[:3, :3] @ X_TG[:3, 3])[:2]


def guarded_descent(system: PybulletSystem, robot: RobotMotion, offset_xy: tuple[float, float],
                     yaw: float, f_z: float, travel: float = 0.02) -> dict[str, Any]:
    """ApproachUntilForce with the gear's axis ``offset_xy`` (m, world) from the peg's axis."""
    peg = system.cell_truth.peg_top()
    shift = _grasp_shift(system, robot, yaw)
    bb = py_trees.blackboard.Blackboard
    bb.set(keys.PEG_POSITION, peg + (offset_xy[0] - shift[0], offset_xy[1] - shift[1], 0.0))
    bb.set(keys.TOOL_YAW, yaw)
    monitor = Monitor(system)
    # on_peg_depth: let a seated bore slide on down to the teeth (the default stops 3 mm down)
    approach = ApproachUntilForce("ApproachUntilForce", ApproachParams(f_z=f_z, f_max=1e3, travel=travel,
                                                                       on_peg_depth=travel))
    root = py_trees.composites.Parallel("descent", policy=py_trees.common.ParallelPolicy.SuccessOnSelected([approach]),
                                        children=[approach, monitor])
    run_tree(root, system, max_sim_time=20, setup_kwargs={"robot": robot})
    truth, cell = system.cell_truth, system.cell
    X = truth.gear_pose()
    result = outcome(system)
    return {"seated": result == "seated", "outcome": result,
            "peak_force_z_n": round(monitor.peak, 3),
            "peak_penetration_mm": round(monitor.penetration * 1e3, 4),
            "final_height_mm": round((X[2, 3] - peg[2]) * 1e3, 4),
            "seat_height_error_mm": round((X[2, 3] - cell.shoulder_top_z) * 1e3, 4),
            "entry_offset_mm": round(float(np.hypot(*monitor.entry)) * 1e3, 4),
            "lateral_error_mm": round(truth.lateral_error() * 1e3, 4)}


def outcome(system: PybulletSystem) -> str:
    """``seated`` (on the shoulder at the geometric seat height), ``blocked`` (on the peg's
    top face) or ``stopped`` (anywhere else) for the gear's pose now."""
    z, cell = system.cell_truth.gear_pose()[2, 3], system.cell
    if abs(z - cell.shoulder_top_z) <= HEIGHT_TOLERANCE and system.cell_truth.lateral_error() < 0.5e-3:
        return "seated"
    return "blocked" if abs(z - cell.peg_top_z) <= HEIGHT_TOLERANCE else "stopped"


def grasped(backend: BackendConfig | None = None,
            make: Callable[[], Any] | None = None) -> tuple[PybulletSystem, RobotMotion]:
    """An active cell whose gear the real Grasp behaviour holds; shut the system down after use.

    ``make``: a factory of another engine's cell (``hw.mujoco``'s, built by the command line,
    which alone imports the optional engines); default the pybullet cell of ``backend``."""
    # the contact model alone, exact sensors
    system = make() if make is not None else PybulletSystem(backend or BackendConfig(world="ideal"))
    system.configure()
    system.activate()
    robot = RobotMotion(system)
    res = run_tree(Grasp("Grasp", GraspParams()), system, max_sim_time=20, setup_kwargs={"robot": robot})
    if not res.success:
        system.shutdown()
        raise RunError(f"bench insertion: the gear could not be grasped ({res.reason})")
    return system, robot


def offset_trial(system: PybulletSystem, robot: RobotMotion, snapshot: object, offset_mm: float,
                 direction_deg: float, f_z: float = 5.0) -> dict[str, Any]:
    """One descent from ``snapshot`` with the gear ``offset_mm`` off the peg's axis, in the
    direction ``direction_deg`` of the platform frame, teeth in phase, down to the shoulder."""
    system.restore_state(snapshot)
    a = math.radians(direction_deg)
    d = system.cell.X_WP[:2, :2] @ np.array([math.cos(a), math.sin(a)]) * offset_mm * 1e-3
    trial = guarded_descent(system, robot, (float(d[0]), float(d[1])), in_phase_yaw(system, robot), f_z,
                             travel=0.03)
    return {"offset_mm": offset_mm, "direction_deg": direction_deg, **trial}


def directions(seed: int) -> tuple[float, ...]:
    """Seed 0: +x, +y, -x, -y of the platform frame; otherwise four evenly spaced from a seeded angle."""
    if seed == 0:
        return DIRECTIONS_DEG
    start = float(np.random.default_rng(seed).uniform(0.0, 90.0))
    return tuple(round(start + k * 90.0, 3) for k in range(4))
