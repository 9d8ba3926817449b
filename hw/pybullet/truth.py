"""Ground truth of the simulated cell (:class:`hw.interface.GroundTruth`): evaluation, sampling, tests."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pybullet as p
from numpy.typing import NDArray

from hw.cell.truth import CellGroundTruth
from hw.pybullet.scene import Cell, pose_matrix

if TYPE_CHECKING:  # the system owns its truth; only the type is needed here
    from hw.pybullet.system import PybulletSystem


class CellTruth(CellGroundTruth):
    """The held gear and the peg as the simulator knows them (world frame W, metres)."""

    def __init__(self, system: PybulletSystem) -> None:
        super().__init__(system)
        self._sys = system

    @property
    def cell(self) -> Cell:
        return self._sys.cell

    def gear_pose(self) -> NDArray[np.float64]:
        pos, quat = p.getBasePositionAndOrientation(self._sys.cell.gear, physicsClientId=self._sys.cid)
        # base position is the centre of mass: shift back to the bottom-face frame
        X = pose_matrix(pos, quat)
        X[:3, 3] -= X[:3, :3] @ np.array([0, 0, self._sys.gear_spec.face_width / 2])
        return X
