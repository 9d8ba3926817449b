"""The one description of the Franka Panda that the backends and the motion layer read.

Joint names, the ready pose, the URDF and Franka's published limits. Units: rad, rad/s,
rad/s^2, rad/s^3, N m.

Position limits: the URDF (``pybullet_data``'s ``franka_panda/panda.urdf``) carries two sets,
``<limit lower/upper>`` (e.g. joint 1 +-2.9671) and ``<safety_controller soft_*_limit>``
(joint 1 +-2.8973). The soft ones are Franka's published joint ranges (the robot's own
controller refuses to go beyond them), so they are the limits everywhere: the motion layer's
IK and trajectory checks, the backends' command clipping and the safety monitor. The
``<limit>`` values are the mechanical stops, 0.07 rad wider on every joint. Velocity,
acceleration and jerk come from Franka's datasheet; effort from the URDF (the datasheet's).
"""

from __future__ import annotations

import functools
import os
import xml.etree.ElementTree as ET

import numpy as np

from hw.readings import JointLimits
from taskctl.core.errors import HardwareError

ARM_JOINTS: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS: tuple[str, ...] = ("panda_finger_joint1", "panda_finger_joint2")
#: The joint whose reaction is the wrist force/torque (the hand's mount on the flange).
HAND_JOINT = "panda_hand_joint"
HAND_LINK = "panda_hand"

VELOCITY = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)  # rad/s
ACCELERATION = (15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0)  # rad/s^2
JERK = (7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0)  # rad/s^3
EFFORT = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)  # N m

#: A comfortable start pose: hand above the table, gripper pointing down (rad).
Q_READY: tuple[float, ...] = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)
#: Finger travel, each finger (m).
FINGER_MAX = 0.04


def urdf_path() -> str:
    """Path of ``pybullet_data``'s ``franka_panda/panda.urdf``."""
    import pybullet_data

    path = os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf")
    if not os.path.isfile(path):
        raise HardwareError(f"Panda URDF not found at {path}; reinstall pybullet (it ships pybullet_data)")
    return path


@functools.lru_cache(maxsize=8)
def soft_position_limits(path: str, arm_joints: tuple[str, ...] = tuple(ARM_JOINTS)
                         ) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The ``<safety_controller>`` soft limits of ``arm_joints`` in the URDF at ``path`` (any robot's)."""
    root = ET.parse(path).getroot()
    joints = {j.get("name"): j for j in root.iter("joint")}
    lower, upper = [], []
    for name in arm_joints:
        joint = joints.get(name)
        sc = None if joint is None else joint.find("safety_controller")
        if sc is None:
            raise HardwareError(f"{path}: joint {name} or its <safety_controller> limits are missing")
        lower.append(float(sc.get("soft_lower_limit", "nan")))
        upper.append(float(sc.get("soft_upper_limit", "nan")))
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
        raise HardwareError(f"{path}: an arm joint lacks soft_lower_limit/soft_upper_limit")
    return tuple(lower), tuple(upper)


def limits(path: str | None = None) -> JointLimits:
    """The 7 arm joints' limits (fresh arrays: callers may keep or modify them)."""
    lower, upper = soft_position_limits(path or urdf_path())
    return JointLimits(
        lower=np.array(lower), upper=np.array(upper), velocity=np.array(VELOCITY),
        acceleration=np.array(ACCELERATION), jerk=np.array(JERK), effort=np.array(EFFORT),
    )
