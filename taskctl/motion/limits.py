"""The Franka Panda's published joint limits, and speed scaling of them.

Position limits come from the URDF's ``safety_controller`` soft limits, which are Franka's
published joint ranges (the URDF's ``<limit>`` tags are slightly wider); velocity,
acceleration, jerk and effort limits are Franka's datasheet values. Units: rad, rad/s,
rad/s^2, rad/s^3, N m.
"""

from __future__ import annotations

import functools
import os
import xml.etree.ElementTree as ET

import numpy as np

from hw.interface import JointLimits
from taskctl.errors import MotionError

ARM_JOINTS: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS: tuple[str, ...] = ("panda_finger_joint1", "panda_finger_joint2")

VELOCITY = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)  # rad/s
ACCELERATION = (15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0)  # rad/s^2
JERK = (7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0)  # rad/s^3
EFFORT = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)  # N m

#: A comfortable start pose: hand above the table, gripper pointing down (rad).
Q_READY = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)


def panda_urdf_path() -> str:
    """Path of ``pybullet_data``'s ``franka_panda/panda.urdf``."""
    import pybullet_data

    path = os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf")
    if not os.path.isfile(path):
        raise MotionError(f"Panda URDF not found at {path}; reinstall pybullet (it ships pybullet_data)")
    return path


@functools.lru_cache(maxsize=4)
def _urdf_position_limits(path: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    root = ET.parse(path).getroot()
    joints = {j.get("name"): j for j in root.iter("joint")}
    lower, upper = [], []
    for name in ARM_JOINTS:
        joint = joints.get(name)
        sc = None if joint is None else joint.find("safety_controller")
        if sc is None:
            raise MotionError(f"{path}: joint {name} or its <safety_controller> limits are missing")
        lower.append(float(sc.get("soft_lower_limit", "nan")))
        upper.append(float(sc.get("soft_upper_limit", "nan")))
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
        raise MotionError(f"{path}: an arm joint lacks soft_lower_limit/soft_upper_limit")
    return tuple(lower), tuple(upper)


def panda_limits(urdf_path: str | None = None) -> JointLimits:
    """The 7 arm joints' limits (fresh arrays: callers may keep or modify them)."""
    lower, upper = _urdf_position_limits(urdf_path or panda_urdf_path())
    return JointLimits(
        lower=np.array(lower), upper=np.array(upper), velocity=np.array(VELOCITY),
        acceleration=np.array(ACCELERATION), jerk=np.array(JERK), effort=np.array(EFFORT),
    )


def scaled(limits: JointLimits, speed_scale: float) -> JointLimits:
    """Slow a motion down uniformly: velocity x s, acceleration x s^2, jerk x s^3.

    Scaling all three this way stretches a time-optimal rest-to-rest profile by 1/s in
    time without changing its path. Position and effort limits are unchanged.
    """
    s = float(speed_scale)
    if not (np.isfinite(s) and 0.0 < s <= 1.0):
        raise MotionError(f"speed_scale must be in (0, 1], got {speed_scale!r}")
    return JointLimits(
        lower=limits.lower.copy(), upper=limits.upper.copy(), velocity=limits.velocity * s,
        acceleration=limits.acceleration * s**2, jerk=limits.jerk * s**3, effort=limits.effort.copy(),
    )
