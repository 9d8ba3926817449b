"""Motion for the Franka Panda (described in :mod:`hw.panda`): speed scaling, Pinocchio kinematics, Ruckig trajectories, guarded moves."""

from __future__ import annotations

from taskctl.motion.guarded import (
    GuardedMove,
    MotionStatus,
    MotionStep,
    cartesian_offset,
    force_exceeds,
)
from taskctl.motion.kinematics import IKResult, PandaKinematics
from taskctl.motion.limits import scaled
from taskctl.motion.trajectory import CartesianLine, JointReference, JointTrajectory, ServoTarget

__all__ = [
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
    "scaled",
]
