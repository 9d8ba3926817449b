"""One physics cell shared by the behaviour tests, and the state before each stage.

The cell is built through :func:`hw.registry.create` and run with :func:`run_tree`, as a run
builds and runs it. :meth:`Cell.start` puts it (physics, backend state and blackboard) in
the state just before a stage of the assembly: from a snapshot when it has one, else by
running the real behaviours that lead there once and snapshotting the result. A snapshot
restores the grasp it was taken with, so the snapshots of a held gear are dropped whenever
the gear is let go (a Release, a Grasp, which opens first, or a fresh start) and remade on
demand: the runs are deterministic, so the remade states are the same.

The gear lies on the tray 6 deg out of its meshing phase (the shipped cell's 9 deg is in
phase), so that LowerTo meets the mounted gear's teeth and RotateToMesh has to turn.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from typing import Any, Literal

import numpy as np
import py_trees
from numpy.typing import NDArray

from behaviors.align import Align, AlignParams
from behaviors.approach import ApproachParams, ApproachUntilForce
from behaviors.grasp import Grasp, GraspParams, Release
from behaviors.mesh import LowerParams, LowerTo, RotateParams, RotateToMesh
from behaviors.move import Return, ReturnParams
from hw import registry
from hw.pybullet import PybulletSystem
from taskctl.core import keys
from taskctl.motion.robot import RobotMotion
from taskctl.run.loop import RunResult, run_tree

BACKEND = {"type": "pybullet", "scene": {"tray": {"gear_yaw_deg": 3}}}
#: m, world x/y/z: the peg estimate the approach gets, off the true peg top, so that the
#: gear lands on the peg top and Align's spiral has a hole to find (as after a detection)
ESTIMATE_ERROR = (0.6e-3, 0.0, 0.0)

Stage = Literal["fresh", "grasped", "viewing", "on_peg", "lowered", "meshed"]
Board = dict[str, Any]
Saved = tuple[dict[str, Any], Board]  # backend snapshot, blackboard contents
Blackboard = py_trees.blackboard.Blackboard


def tool_yaw(X_WT: NDArray[np.float64]) -> float:
    """Yaw (rad) about world z of a tool pointing down (see ``tool_down``)."""
    return math.atan2(X_WT[1, 0], X_WT[0, 0])


class Cell:
    """The pybullet cell, the run's :class:`RobotMotion` and models, and stage snapshots."""

    def __init__(self) -> None:
        system = registry.create(BACKEND, "tests/behaviors")
        assert isinstance(system, PybulletSystem)
        system.configure()
        system.activate()
        self.system = system
        self.truth = system.cell_truth  # ground truth: for scoring, in tests only
        self.robot = RobotMotion(system)
        self.models: dict[str, Any] = {}  # the detector, loaded once
        self._fresh: Saved = (system.save_state(), {})
        self._held: dict[Stage, Saved] = {}

    def close(self) -> None:
        self.system.shutdown()

    def run(self, root: py_trees.behaviour.Behaviour, max_sim_time: float = 20.0) -> RunResult:
        """Run ``root`` to the end as a run does (the cell's robot and models), without settling."""
        if any(isinstance(n, (Grasp, Release)) for n in root.iterate()):
            self._held.clear()  # it lets go of the gear (a Grasp first opens): those snapshots' grasp goes
        return run_tree(root, self.system, max_sim_time=max_sim_time,
                        setup_kwargs={"robot": self.robot, "models": self.models}, settle_s=0.0)

    def tcp(self) -> NDArray[np.float64]:
        return self.robot.tcp_pose()[:3, 3].copy()

    def at_rest(self) -> bool:
        """Every joint slower than 5 mrad/s (a finished move, one control period later)."""
        return bool(np.abs(self.system.arm.read().velocity).max() < 5e-3)

    def holding(self) -> bool:
        return self.system.grasp_pose() is not None

    def start(self, stage: Stage) -> None:
        """Put the cell in the state just before ``stage``, the blackboard included."""
        if stage == "fresh":
            self._held.clear()
            if self.holding():
                self.system.gripper.release()  # the fresh snapshot has no grasp to restore
            self._restore(self._fresh)
            return
        if not self.holding():
            self._held.clear()
        if stage not in self._held:
            self._held[stage] = self._build(stage)
        self._restore(self._held[stage])

    def _build(self, stage: Stage) -> Saved:
        before, leaves = _STAGES[stage]
        self.start(before)
        if stage == "on_peg":
            Blackboard.set(keys.PEG_POSITION, self.truth.peg_top() + ESTIMATE_ERROR)
        root = py_trees.composites.Sequence(stage, memory=True, children=leaves())
        res = self.run(root)
        assert res.success, (stage, res.reason, [(n.name, n.feedback_message) for n in root.children])
        return self.system.save_state(), copy.deepcopy(dict(Blackboard.storage))

    def _restore(self, saved: Saved) -> None:
        snapshot, board = saved
        self.system.restore_state(snapshot)
        Blackboard.clear()
        for key, value in copy.deepcopy(board).items():
            Blackboard.set(key, value)
        # one held control period: the wrist reading is the physics' joint reaction of the
        # last step, which a restored snapshot does not carry
        self.system.arm.hold()
        self.system.step()


#: stage -> (the stage before it, the behaviours that lead from there to it)
_STAGES: dict[Stage, tuple[Stage, Callable[[], list[py_trees.behaviour.Behaviour]]]] = {
    "grasped": ("fresh", lambda: [Grasp("Grasp", GraspParams())]),
    "viewing": ("grasped", lambda: [Return("Return", ReturnParams())]),
    "on_peg": ("viewing", lambda: [ApproachUntilForce("ApproachUntilForce", ApproachParams()),
                                   Align("Align", AlignParams(method="spiral"))]),
    "lowered": ("on_peg", lambda: [LowerTo("LowerTo", LowerParams())]),
    "meshed": ("lowered", lambda: [RotateToMesh("RotateToMesh", RotateParams())]),
}
