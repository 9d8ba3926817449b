"""Ground truth of the simulated cell (:class:`hw.interface.GroundTruth`): evaluation, sampling, tests."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import pybullet as p
from numpy.typing import NDArray

from hw.pybullet.scene import Cell, pose_matrix

if TYPE_CHECKING:  # the system owns its truth; only the type is needed here
    from hw.pybullet.system import PybulletSystem


class CellTruth:
    """The held gear and the peg as the simulator knows them (world frame W, metres)."""

    def __init__(self, system: PybulletSystem) -> None:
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

    def peg_top(self) -> NDArray[np.float64]:
        c = self._sys.cell
        return np.array([c.peg_axis_xy[0], c.peg_axis_xy[1], c.peg_top_z])

    def lateral_error(self) -> float:
        """Distance (m) between the gear's axis and the peg's axis."""
        return float(np.linalg.norm(self.gear_pose()[:2, 3] - self._sys.cell.peg_axis_xy))

    def on_peg(self) -> bool:
        """The bore is around the peg: within its play of the axis and below the peg's top."""
        return self.lateral_error() < 0.35e-3 and self.gear_pose()[2, 3] < self._sys.cell.peg_top_z - 0.5e-3

    def seated(self) -> bool:
        """The gear's bore is over the peg and the gear is down on it (>= 2 mm below the peg top)."""
        X = self.gear_pose()
        c = self._sys.cell
        return self.lateral_error() < 0.5e-3 and X[2, 3] < c.peg_top_z - 2e-3

    def meshed(self) -> bool:
        """Seated and down within 1 mm of the shoulder: only possible with the teeth in mesh."""
        X = self.gear_pose()
        return self.seated() and X[2, 3] < self._sys.cell.shoulder_top_z + 1e-3 and abs(X[2, 2]) > 0.999

    def gear_yaw_error(self) -> float:
        """Signed yaw (rad) of the held gear from the nearest meshing phase."""
        X = self.gear_pose()
        yaw = math.atan2(X[1, 0], X[0, 0])
        pitch = self._sys.gear_spec.pitch_angle
        return float((yaw - self._sys.cell.mesh_phase + pitch / 2) % pitch - pitch / 2)

    def mesh_pitch(self) -> float:
        """Rad between two meshing phases of the held gear: one tooth pitch."""
        return float(self._sys.gear_spec.pitch_angle)
