"""The arm as the behaviours see it: a RobotSystem plus shared kinematics and limits.

One :class:`RobotMotion` is built per run and handed to every behaviour's ``setup`` as
``robot=``. It owns the Pinocchio model of the robot the adapter drives (``system.arm.robot``, a
description of :mod:`hw.robots`: the Panda or the FR3), with the tool frame ``tcp`` (the held
gear's bottom-face centre at the nominal grasp), the arm's limits scaled by ``speed_scale``, and
plans joint and straight-line moves from the measured joint state. Behaviours then follow
the references one control cycle per tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hw import panda, robots
from hw.interface import ReturnType, RobotSystem
from taskctl.core.config import MAX_GUARDED_SPEED, positive
from taskctl.core.errors import HardwareError, MotionError
from taskctl.motion.kinematics import PandaKinematics
from taskctl.motion.limits import scaled
from taskctl.motion.se3 import rotx, rotz
from taskctl.motion.servo import CartesianServo, ServoLimits
from taskctl.motion.trajectory import CartesianLine, JointTrajectory

Vec = NDArray[np.float64]
TCP = "tcp"
#: The Panda's ready pose, gripper down (rad); a run's IK posture is its robot's (RobotMotion.q_ready).
Q_READY = np.array(panda.Q_READY)


@dataclass(frozen=True, kw_only=True)
class MotionConfig:
    speed_scale: float = positive(0.6)  # of the Panda's published joint limits
    tcp_offset: float = positive(0.1159)  # m, flange to the held gear's bottom face along the hand z axis
    line_speed: float = positive(0.25)  # m/s, straight-line moves in free space
    line_acc: float = positive(1.5)  # m/s^2
    contact_speed: float = positive(0.02, le=MAX_GUARDED_SPEED, why="a guarded speed")  # m/s, x/y servoing in contact
    z_speed: float = positive(0.003, le=MAX_GUARDED_SPEED, why="a guarded speed")  # m/s, force-regulated z in free air
    force_gain: float = positive(2.5e-4)  # m/(N s), in contact

    def validate(self) -> None:
        if self.speed_scale > 1.0:  # checked at load: the same bound scaled() enforces at run time
            raise ValueError(f"speed_scale: {self.speed_scale:g} is above 1 (the Panda's published limits); "
                             "give a fraction in (0, 1]")


def tool_down(position: Vec | tuple[float, float, float], yaw: float) -> Vec:
    """X_WT of the tool pointing down (hand z = -world z) at ``position``, turned by ``yaw``."""
    X = np.eye(4)
    X[:3, :3] = rotz(yaw) @ rotx(math.pi)
    X[:3, 3] = position
    return X


class RobotMotion:
    def __init__(self, system: RobotSystem, cfg: MotionConfig | None = None) -> None:
        self.system = system
        self.cfg = cfg or MotionConfig()
        self.description = robots.get(system.arm.robot)
        self.kin = PandaKinematics(robot=self.description)
        #: the IK posture (rad): the robot's ready pose
        self.q_ready = np.array(self.description.q_ready)
        X_HT = np.eye(4)
        X_HT[2, 3] = self.cfg.tcp_offset
        self.kin.add_frame(TCP, self.kin.hand, X_HT)
        self.limits = scaled(system.arm.limits, self.cfg.speed_scale)
        self.dt = system.control_period

    # -- state ----------------------------------------------------------------------------
    def q(self) -> Vec:
        return self.system.arm.read().position

    def tcp_pose(self, q: Vec | None = None) -> Vec:
        return self.kin.fk(self.q() if q is None else q, TCP)

    def hand_pose(self, q: Vec | None = None) -> Vec:
        return self.kin.fk(self.q() if q is None else q, self.kin.hand)

    # -- planning -------------------------------------------------------------------------
    def solve(self, X_WT: Vec, seed: Vec | None = None, frame: str = TCP) -> Vec:
        seed = self.q() if seed is None else seed
        res = self.kin.ik(X_WT, seed, frame, q_posture=self.q_ready)
        if not res.success:
            res = self.kin.ik(X_WT, self.q_ready, frame)
        if not res.success:
            raise MotionError(
                f"unreachable pose: tool at {np.round(X_WT[:3, 3] * 1e3, 1).tolist()} mm "
                f"(IK error {res.pos_error * 1e3:.2f} mm, {math.degrees(res.rot_error):.2f} deg)"
            )
        return res.q

    def plan_joint(self, X_WT: Vec, frame: str = TCP) -> JointTrajectory:
        """Time-optimal joint move to the IK solution of ``X_WT`` (seeded from the current state)."""
        q0 = self.q()
        return JointTrajectory.plan(q0, self.solve(X_WT, q0, frame), self.limits)

    def plan_joint_q(self, q_goal: Vec) -> JointTrajectory:
        return JointTrajectory.plan(self.q(), q_goal, self.limits)

    def plan_line(self, X_WT: Vec, speed: float | None = None, frame: str = TCP) -> CartesianLine:
        return CartesianLine.plan(self.kin, self.q(), X_WT, self.limits, frame=frame,
                                  max_lin_speed=speed or self.cfg.line_speed, max_lin_acc=self.cfg.line_acc,
                                  max_lin_jerk=self.cfg.line_acc * 10, dt=self.dt)

    def servo(self) -> CartesianServo:
        c = self.cfg
        return CartesianServo(self.kin, self.q(), TCP, self.dt,
                              ServoLimits(lin_speed=c.contact_speed, z_speed=c.z_speed, force_gain=c.force_gain))

    # -- commands -------------------------------------------------------------------------
    def command(self, q: Vec, v: Vec) -> None:
        if self.system.arm.command(q, v) is not ReturnType.OK:
            raise HardwareError(f"the arm refused the joint target {np.round(q, 4).tolist()} (outside limits or not finite)")

    def hold(self) -> None:
        self.system.arm.hold()
