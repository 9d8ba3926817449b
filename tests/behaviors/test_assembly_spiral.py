"""End to end with the real behaviours on the pybullet cell: grasp, return, a peg estimate
1.1 mm off, the force-guarded approach, the spiral alignment, lowering, the rotary search
into mesh, release and retreat; and a halt in the middle of the alignment."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import py_trees
import pytest
from py_trees.common import Access, Status

from behaviors.align import Align, AlignParams
from behaviors.approach import ApproachParams, ApproachUntilForce
from behaviors.grasp import Grasp, GraspParams, Release, ReleaseParams
from behaviors.mesh import LowerParams, LowerTo, RotateParams, RotateToMesh
from behaviors.move import Retreat, RetreatParams, Return, ReturnParams
from hw.pybullet import BackendConfig, PybulletSystem
from hw.pybullet.truth import CellTruth
from taskctl.core import keys
from taskctl.motion.robot import RobotMotion
from taskctl.run.loop import run_tree

#: The perception error injected into the peg estimate (m, world x/y).
ESTIMATE_ERROR = (1.0e-3, -0.5e-3)


class InjectPegEstimate(py_trees.behaviour.Behaviour):
    """Stands in for Detect: writes the true peg top + ``error`` to the peg-position key."""

    def __init__(self, name: str, error: tuple[float, float]) -> None:
        super().__init__(name)
        self.error = np.array([error[0], error[1], 0.0])
        self.bb = self.attach_blackboard_client(name)
        self.bb.register_key(key=keys.PEG_POSITION, access=Access.WRITE)
        self.system: PybulletSystem | None = None

    def setup(self, **kwargs: Any) -> None:
        self.system = kwargs["system"]

    def update(self) -> Status:
        assert self.system is not None and self.system.truth is not None
        self.bb.set(keys.PEG_POSITION, self.system.truth.peg_top() + self.error)
        return Status.SUCCESS


class RecordingAlign(Align):
    """The real Align, recording the statuses its terminate() was called with."""

    def __init__(self, name: str, params: AlignParams) -> None:
        super().__init__(name, params)
        self.terminated: list[Status] = []

    def terminate(self, new_status: Status) -> None:
        self.terminated.append(new_status)
        super().terminate(new_status)


def to_the_peg() -> list[py_trees.behaviour.Behaviour]:
    return [Grasp("Grasp", GraspParams()), Return("Return", ReturnParams()),
            InjectPegEstimate("PegEstimate", ESTIMATE_ERROR), ApproachUntilForce("Approach", ApproachParams())]


@pytest.fixture
def system() -> Iterator[PybulletSystem]:
    py_trees.blackboard.Blackboard.clear()
    s = PybulletSystem(BackendConfig())
    s.configure()
    s.activate()
    yield s
    s.shutdown()


def test_spiral_assembly_seats_and_meshes_the_gear(system: PybulletSystem) -> None:
    robot = RobotMotion(system)
    align = RecordingAlign("Align", AlignParams(method="spiral"))
    root = py_trees.composites.Sequence("assembly", memory=True, children=[
        *to_the_peg(), align, LowerTo("LowerTo", LowerParams()), RotateToMesh("RotateToMesh", RotateParams()),
        Release("Release", ReleaseParams()), Retreat("Retreat", RetreatParams())])
    res = run_tree(root, system, max_sim_time=40, setup_kwargs={"robot": robot}, seed=0)
    messages = {n.name: n.feedback_message for n in root.children}
    assert res.success, (res.reason, messages)
    assert [s.status for s in res.stages] == ["SUCCESS"] * len(root.children)
    truth = system.truth
    assert isinstance(truth, CellTruth)
    assert truth.seated() and truth.meshed(), messages
    assert not system.gripper.holding()  # type: ignore[attr-defined]
    bb = py_trees.blackboard.Blackboard
    assert bb.get(keys.MESHED) is True and bb.get(keys.GEAR_IN_HAND) is False
    # the spiral started at the (wrong) estimate and travelled about the error to find the hole
    path = np.asarray(bb.get(keys.ALIGN_PATH))
    peg = truth.peg_top()
    assert np.linalg.norm(path[0] - peg[:2] - ESTIMATE_ERROR) < 0.3e-3
    assert np.linalg.norm(path[-1] - peg[:2]) < 0.3e-3
    assert 0 < bb.get(keys.ALIGN_TIME) < 10
    assert bb.get(keys.CONTACT_HEIGHT) == pytest.approx(peg[2], abs=0.5e-3)
    assert align.terminated == [Status.SUCCESS]
    # the gear stays put once released and the tool has gone
    assert truth.lateral_error() < 0.25e-3  # within the bore play (its axis may tilt a little)
    assert truth.gear_pose()[2, 3] < truth.cell.shoulder_top_z + 1e-3


def test_halting_mid_align_stops_the_arm(system: PybulletSystem) -> None:
    robot = RobotMotion(system)
    prefix = py_trees.composites.Sequence("to the peg", memory=True, children=to_the_peg())
    res = run_tree(prefix, system, max_sim_time=20, setup_kwargs={"robot": robot})
    assert res.success, res.reason
    align = RecordingAlign("Align", AlignParams(method="spiral"))
    # 0.5 s into the spiral (about 0.7 mm out of the 1.1 mm it needs) the time limit halts it
    res = run_tree(align, system, max_sim_time=0.5, setup_kwargs={"robot": robot}, settle_s=0.1)
    assert not res.success and res.reason == "timeout"
    assert align.terminated == [Status.INVALID]  # pre-empted, not finished
    assert align.status == Status.INVALID
    assert "spiral" in align.feedback_message  # it was searching when stopped
    js = system.arm.read()
    assert np.abs(js.velocity).max() < 2e-3, js.velocity  # rad/s: at rest after the settle
    # and it stays where it stopped: no motion left over from the search
    x0 = robot.tcp_pose()[:3, 3]
    for _ in range(50):
        system.step()
    assert np.linalg.norm(robot.tcp_pose()[:3, 3] - x0) < 2e-5
    assert system.truth is not None and not system.truth.seated()
