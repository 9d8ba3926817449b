"""Shared plumbing of the robot behaviours: hardware from ``setup``, reference following,
force reading, and stopping the arm when a leaf is pre-empted.

Every robot leaf gets ``system=`` (a :class:`hw.interface.RobotSystem`) and ``robot=`` (a
:class:`taskctl.motion.robot.RobotMotion`, built from the system when absent) in
``setup(**kwargs)``; ``models=`` may carry preloaded models by path.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import py_trees
from py_trees.common import Access, Status

from hw.interface import RobotSystem
from taskctl.core.errors import HardwareError
from taskctl.motion.guarded import GuardedMove, MotionStatus
from taskctl.motion.robot import RobotMotion
from taskctl.motion.trajectory import JointReference


class RobotLeaf(py_trees.behaviour.Behaviour):
    """Base of the leaves that drive the arm."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.system: RobotSystem | None = None
        self.robot: RobotMotion | None = None
        self.models: dict[str, Any] = {}
        self.bb = self.attach_blackboard_client(name=f"{name}.bb")
        self._ref: JointReference | GuardedMove | None = None
        self._t0 = 0.0

    def keys(self, read: tuple[str, ...] = (), write: tuple[str, ...] = ()) -> None:
        for k in read:
            self.bb.register_key(key=k, access=Access.READ)
        for k in write:
            self.bb.register_key(key=k, access=Access.WRITE)

    def setup(self, **kwargs: Any) -> None:
        system = kwargs.get("system")
        if not isinstance(system, RobotSystem):
            raise HardwareError(f"{self.name}: setup() needs system=<RobotSystem>, got {type(system).__name__}")
        self.system = system
        robot = kwargs.get("robot")
        self.robot = robot if isinstance(robot, RobotMotion) else RobotMotion(system)
        self.models = dict(kwargs.get("models") or {})

    # -- helpers --------------------------------------------------------------------------
    @property
    def sys(self) -> RobotSystem:
        assert self.system is not None, f"{self.name}: setup() was not called"
        return self.system

    @property
    def arm(self) -> RobotMotion:
        assert self.robot is not None, f"{self.name}: setup() was not called"
        return self.robot

    def now(self) -> float:
        return self.sys.now()

    def fz(self) -> float:
        """Bias-removed vertical contact force (N, + = pushed up); NaN if the sensor says so."""
        f = self.sys.ft.read().force
        return float(f[2]) if np.all(np.isfinite(f)) else math.nan

    def follow(self, ref: JointReference | GuardedMove) -> None:
        self._ref, self._t0 = ref, self.now()

    def track(self) -> MotionStatus:
        """Command this cycle's reference; RUNNING until it ends (DONE) or a guard fires (STOPPED)."""
        assert self._ref is not None
        t = self.now() - self._t0
        if isinstance(self._ref, GuardedMove):
            step = self._ref.update(t, self.sys.ft.read())
            self.arm.command(step.q, step.v)
            return step.status
        q, v, _ = self._ref.state(t)
        done = t >= self._ref.duration
        self.arm.command(q, np.zeros_like(v) if done else v)
        return MotionStatus.DONE if done else MotionStatus.RUNNING

    def terminate(self, new_status: Status) -> None:
        # Pre-empted (a timeout, a halt, a sibling's failure): stop where we are.
        if new_status == Status.INVALID and self.system is not None and self.robot is not None:
            try:
                self.robot.hold()
            except HardwareError:
                pass
        self._ref = None
