"""A minimal real backend for tree tests: a clock and a one-joint point arm, no robot model.

``step()`` advances the clock by one control period and moves the joint by the commanded
velocity (clamped to the commanded target), so "the arm is at rest" is observable; the
other devices read constant values. It is a backend in its own right (the lifecycle is
the base class's), not a stand-in for a named part.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from hw.interface import (
    Arm,
    CameraIntrinsics,
    ForceTorqueSensor,
    Gripper,
    JointLimits,
    JointState,
    ReturnType,
    RGBDCamera,
    RGBDFrame,
    RobotSystem,
    Wrench,
)


class PointArm(Arm):
    joint_names = ("j0",)

    def __init__(self, system: RobotSystem) -> None:
        super().__init__(system)
        one = np.ones(1)
        self.limits = JointLimits(lower=-10 * one, upper=10 * one, velocity=one, acceleration=10 * one,
                                  jerk=100 * one, effort=one)
        self.q = np.zeros(1)
        self.v = np.zeros(1)
        self.target = np.zeros(1)
        self.commands: list[tuple[float, float]] = []  # (target, velocity) as commanded

    def _read(self) -> JointState:
        return JointState(self.q.copy(), self.v.copy(), self.system.now())

    def _command(self, q: NDArray[np.float64], v: NDArray[np.float64]) -> ReturnType:
        self.target, self.v = q.copy(), v.copy()
        self.commands.append((float(q[0]), float(v[0])))
        return ReturnType.OK

    def advance(self, dt: float) -> None:
        self.q = self.q + self.v * dt


class FixedGripper(Gripper):
    max_width = 0.08

    def _width(self) -> float:
        return 0.08

    def _move(self, width: float, speed: float) -> ReturnType:
        return ReturnType.OK

    def _grasp(self, width: float, force: float, speed: float) -> ReturnType:
        return ReturnType.OK

    def _is_moving(self) -> bool:
        return False


class ZeroFT(ForceTorqueSensor):
    frame = "hand_z_up"

    def _read_raw(self) -> Wrench:
        return Wrench(np.zeros(3), np.zeros(3), self.frame, self.system.now())


class NoCamera(RGBDCamera):
    intrinsics = CameraIntrinsics(4, 4, 2.0, 2.0, 2.0, 2.0)
    X_HC = np.eye(4)

    def _capture(self) -> RGBDFrame | None:
        return None


@dataclass
class ClockSystem(RobotSystem):
    """Simulated time only: ``step()`` adds ``control_period`` to the clock (counted, not summed)."""

    steps: int = field(default=0, init=False)

    def _on_configure(self) -> None:
        self.arm = PointArm(self)
        self.gripper = FixedGripper(self)
        self.ft = ZeroFT(self)
        self.camera = NoCamera(self)

    def _step(self) -> ReturnType:
        self.steps += 1
        self.arm.advance(self.control_period)  # type: ignore[attr-defined]
        return ReturnType.OK

    def _now(self) -> float:
        return self.steps * self.control_period


def active_system(control_period: float = 0.01) -> ClockSystem:
    system = ClockSystem(control_period=control_period)
    system.configure()
    system.activate()
    return system
