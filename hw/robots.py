"""The robot descriptions the backends and the motion layer share: the Franka Panda and the FR3.

A :class:`RobotDescription` names the arm's joints, its hand link, its ready pose, the URDF
the motion layer builds its Pinocchio kinematics from, and its published limits. An adapter
says which robot it drives (:attr:`hw.interface.Arm.robot`, a name of :data:`ROBOTS`); the
motion layer takes the kinematics and limits from that description (:func:`get`).

- ``panda``: the original Franka Emika Panda (:mod:`hw.panda`: ``pybullet_data``'s URDF).
- ``fr3``: the Franka Research 3, from its own URDF (``hw/data/fr3/fr3.urdf``, Franka's
  ``franka_description`` as franky-sim ships it; Apache-2.0, see ``hw/data/fr3/NOTICE``).
  Position limits are the URDF's ``<safety_controller>`` soft limits (for the FR3 they equal
  its ``<limit>``s); velocity, acceleration, jerk and effort are Franka's FR3 datasheet values
  (velocity as in the URDF). Joints 4 and 6 have ranges unlike the Panda's (joint 6:
  0.44-4.62 rad against the Panda's -0.02-3.75 rad), so a Panda pose is not always an FR3 one.

Units: rad, rad/s, rad/s^2, rad/s^3, N m.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hw import panda
from hw.readings import JointLimits
from taskctl.core.errors import HardwareError

DATA = Path(__file__).resolve().parent / "data"


@dataclass(frozen=True)
class RobotDescription:
    """One arm: joint and link names, the ready pose, its URDF and its published rate limits."""

    name: str
    arm_joints: tuple[str, ...]
    finger_joints: tuple[str, ...]
    hand_link: str  # the hand flange frame H of hw.interface
    q_ready: tuple[float, ...]  # rad, hand above the table, gripper pointing down
    velocity: tuple[float, ...]  # rad/s
    acceleration: tuple[float, ...]  # rad/s^2
    jerk: tuple[float, ...]  # rad/s^3
    effort: tuple[float, ...]  # N m
    _urdf: Callable[[], str]

    def urdf_path(self) -> str:
        return self._urdf()

    def limits(self) -> JointLimits:
        """The 7 arm joints' limits (fresh arrays: callers may keep or modify them)."""
        lower, upper = panda.soft_position_limits(self.urdf_path(), self.arm_joints)
        return JointLimits(lower=np.array(lower), upper=np.array(upper), velocity=np.array(self.velocity),
                           acceleration=np.array(self.acceleration), jerk=np.array(self.jerk),
                           effort=np.array(self.effort))


def _fr3_urdf() -> str:
    path = DATA / "fr3" / "fr3.urdf"
    if not path.is_file():
        raise HardwareError(f"FR3 URDF not found at {path}; reinstall taskctl (it ships hw/data/fr3)")
    return str(path)


PANDA = RobotDescription(
    name="panda", arm_joints=panda.ARM_JOINTS, finger_joints=panda.FINGER_JOINTS, hand_link=panda.HAND_LINK,
    q_ready=panda.Q_READY, velocity=panda.VELOCITY, acceleration=panda.ACCELERATION, jerk=panda.JERK,
    effort=panda.EFFORT, _urdf=panda.urdf_path,
)

FR3 = RobotDescription(
    name="fr3", arm_joints=tuple(f"fr3_joint{i}" for i in range(1, 8)),
    finger_joints=("fr3_finger_joint1", "fr3_finger_joint2"), hand_link="fr3_hand",
    # the Panda's ready pose is inside the FR3's ranges (joint 4 -2.356 in [-3.077, -0.117],
    # joint 6 1.571 in [0.440, 4.622]) and puts the hand at the same place: the same URDF chain
    q_ready=panda.Q_READY,
    velocity=(2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26),
    acceleration=(10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0),
    jerk=(5000.0, 5000.0, 5000.0, 5000.0, 5000.0, 5000.0, 5000.0),
    effort=(87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0),
    _urdf=_fr3_urdf,
)

#: Every description by the name an adapter gives (``Arm.robot``).
ROBOTS: dict[str, RobotDescription] = {r.name: r for r in (PANDA, FR3)}


def get(name: str) -> RobotDescription:
    """The description called ``name``; HardwareError naming the known ones."""
    robot = ROBOTS.get(name)
    if robot is None:
        raise HardwareError(f"unknown robot {name!r}; known robots: {', '.join(sorted(ROBOTS))}")
    return robot
