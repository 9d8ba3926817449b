"""Ground truth of a simulated cell (:class:`hw.interface.GroundTruth`), one definition for every
engine: an engine says where the held gear is (:meth:`CellGroundTruth.gear_pose`); what counts
as on the peg, seated and meshed follows from that pose and the cell's geometry."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray


class CellGroundTruth:
    """The held gear and the peg as the simulator knows them (world frame W, metres).

    ``system`` has ``cell`` (``peg_axis_xy``, ``peg_top_z``, ``shoulder_top_z``, ``mesh_phase``)
    and ``gear_spec`` (``pitch_angle``); a subclass gives :meth:`gear_pose`."""

    def __init__(self, system: Any) -> None:
        self._sys = system

    def gear_pose(self) -> NDArray[np.float64]:
        """The held gear's bottom-face frame in W (4x4)."""
        raise NotImplementedError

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
        return self.lateral_error() < 0.5e-3 and self.gear_pose()[2, 3] < self._sys.cell.peg_top_z - 2e-3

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
