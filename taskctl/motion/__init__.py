"""Motion for the Franka Panda: limits, Pinocchio kinematics, Ruckig trajectories, guarded moves."""

from __future__ import annotations

from taskctl.motion.guarded import (
    GuardedMove,
    MotionStatus,
    MotionStep,
    cartesian_offset,
    force_exceeds,
)
from taskctl.motion.kinematics import IKResult, PandaKinematics
from taskctl.motion.limits import Q_READY, panda_limits, panda_urdf_path, scaled
from taskctl.motion.trajectory import CartesianLine, JointReference, JointTrajectory, ServoTarget

__all__ = [
    "Q_READY",
    "CartesianLine",
    "GuardedMove",
    "IKResult",
    "JointReference",
    "JointTrajectory",
    "MotionStatus",
    "MotionStep",
    "PandaKinematics",
    "ServoTarget",
    "cartesian_offset",
    "force_exceeds",
    "panda_limits",
    "panda_urdf_path",
    "scaled",
]
