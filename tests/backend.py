"""The one test backend: a real, tiny :class:`~hw.interface.RobotSystem` with one revolute
joint, a gripper, an F/T sensor and a camera that returns a synthetic frame.

The interface tests (``tests/hw``) and the tree and run tests (``tests/bt``, ``tests/run``)
share it. It has no lifecycle or argument checks of its own: every refusal a test sees
comes from the base classes in :mod:`hw.interface`. It records what reaches its hooks, so a
test can show that a refused call never got there and what the runner last commanded.

- ``step()`` advances the clock by one control period (counted, not summed) and moves the
  joint towards its commanded target by at most ``limits.velocity * dt`` (position
  following: a target one period ahead moves it at the commanded velocity, a hold stops it
  exactly, so "the arm is at rest" is observable); the gripper moves towards its goal at
  its speed;
- the F/T sensor reads a constant weight (faults go in through ``ft.faults``, e.g. :class:`MapWrench`);
- the camera renders a synthetic checkerboard, with a depth plane at ``depth`` metres.

It is a backend in its own right, not a stand-in for a named part.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from hw.interface import (
    Arm,
    ForceTorqueSensor,
    Gripper,
    ReturnType,
    RGBDCamera,
    RobotSystem,
    WrenchFault,
)
from hw.readings import CameraIntrinsics, JointLimits, JointState, RGBDFrame, Wrench


class MapWrench(WrenchFault):
    """A wrench fault for tests: every raw reading becomes ``fn(reading)``."""

    def __init__(self, fn: Callable[[Wrench], Wrench]) -> None:
        self.fn = fn

    def corrupt(self, w: Wrench) -> Wrench:
        return self.fn(w)


class OneJointArm(Arm):
    joint_names = ("j0",)

    def __init__(self, system: TinySystem) -> None:
        super().__init__(system)
        one = np.ones(1)
        self.limits = JointLimits(lower=-one, upper=one, velocity=one, acceleration=10 * one,
                                  jerk=100 * one, effort=5 * one)
        self.q = np.zeros(1)
        self.v = np.zeros(1)
        self.target = np.zeros(1)
        self.commands: list[tuple[float, float]] = []  # (target, velocity) of each command that reached the backend

    @property
    def calls(self) -> int:
        """_command calls that reached the backend."""
        return len(self.commands)

    def _read(self) -> JointState:
        return JointState(self.q.copy(), self.v.copy(), self.system.now())

    def _command(self, q: NDArray[np.float64], v: NDArray[np.float64]) -> ReturnType:
        self.target = q.copy()
        self.commands.append((float(q[0]), float(v[0])))
        return ReturnType.OK

    def advance(self, dt: float) -> None:
        step = np.clip(self.target - self.q, -self.limits.velocity * dt, self.limits.velocity * dt)
        self.q = self.q + step
        self.v = step / dt


class TinyGripper(Gripper):
    max_width = 0.08

    def __init__(self, system: TinySystem) -> None:
        super().__init__(system)
        self.w = 0.08
        self.goal = 0.08
        self.speed = 0.1
        self.calls = 0

    def _width(self) -> float:
        return self.w

    def _move(self, width: float, speed: float) -> ReturnType:
        self.calls += 1
        self.goal, self.speed = width, speed
        return ReturnType.OK

    def _grasp(self, width: float, force: float, speed: float) -> ReturnType:
        return self._move(width, speed)

    def _is_moving(self) -> bool:
        return self.w != self.goal

    def advance(self, dt: float) -> None:
        self.w += float(np.clip(self.goal - self.w, -self.speed * dt, self.speed * dt))


class TinyFT(ForceTorqueSensor):
    frame = "hand_world_aligned"

    def __init__(self, system: TinySystem) -> None:
        super().__init__(system)
        self.weight = np.array([0.0, 0.0, -2.0])  # N, the hand's weight

    def _read_raw(self) -> Wrench:
        return Wrench(self.weight.copy(), np.array([0.01, 0.0, 0.0]), self.frame, self.system.now())


class SyntheticCamera(RGBDCamera):
    intrinsics = CameraIntrinsics(width=16, height=12, fx=20.0, fy=20.0, cx=8.0, cy=6.0)

    def __init__(self, system: TinySystem, depth: float = 0.4) -> None:
        super().__init__(system)
        X = np.eye(4)
        X[:3, 3] = (0.05, 0.0, 0.03)
        self.X_HC = X
        self.depth = depth

    def _capture(self) -> RGBDFrame | None:
        K = self.intrinsics
        r, c = np.mgrid[0 : K.height, 0 : K.width]
        board = ((r // 4 + c // 4) % 2 * 200 + 30).astype(np.uint8)
        rgb = np.repeat(board[:, :, None], 3, axis=2)
        return RGBDFrame(rgb=rgb, depth=np.full((K.height, K.width), self.depth, np.float32), intrinsics=K,
                         stamp=self.system.now())


@dataclass
class TinySystem(RobotSystem):
    """One joint, simulated time; the lifecycle and argument checks are the base class's."""

    control_period: float = 0.01
    steps: int = field(default=0, init=False)
    hooks: list[str] = field(default_factory=list, init=False)  # lifecycle hooks in call order

    def _on_configure(self) -> None:
        self.hooks.append("configure")
        self.arm = OneJointArm(self)
        self.gripper = TinyGripper(self)
        self.ft = TinyFT(self)
        self.camera = SyntheticCamera(self)

    def _on_activate(self) -> None:
        self.hooks.append("activate")

    def _on_deactivate(self) -> None:
        self.hooks.append("deactivate")
        self.arm.target = self.arm.q.copy()  # type: ignore[attr-defined]

    def _on_cleanup(self) -> None:
        self.hooks.append("cleanup")

    def _on_shutdown(self) -> None:
        self.hooks.append("shutdown")

    def _step(self) -> ReturnType:
        self.steps += 1
        self.arm.advance(self.control_period)  # type: ignore[attr-defined]
        self.gripper.advance(self.control_period)  # type: ignore[attr-defined]
        return ReturnType.OK

    def _now(self) -> float:
        return self.steps * self.control_period


def active_system(control_period: float = 0.01) -> TinySystem:
    """A configured, ACTIVE tiny system."""
    system = TinySystem(control_period=control_period)
    system.configure()
    system.activate()
    return system
