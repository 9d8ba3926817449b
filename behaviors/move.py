"""Free-space moves: back to the viewing pose (Return) and away from the cell (Retreat)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from py_trees.common import Status

from behaviors.base import RobotLeaf
from behaviors.registry import register
from taskctl.core import keys
from taskctl.core.config import nonnegative, param, positive
from taskctl.motion.guarded import MotionStatus
from taskctl.motion.robot import tool_down


@dataclass(frozen=True, kw_only=True)
class ReturnParams:
    view: tuple[float, float, float] = param((0.55, 0.10, 0.36), unit="m",
                                             doc="the tool position of the viewing pose (world frame)")
    xy_range: tuple[float, float] = nonnegative((0.0, 0.0), unit="m",
                                                doc="+- uniform random offset of the viewing pose (seeded)")
    yaw: float | None = param(None, unit="rad", doc="the tool yaw; null: keep the grasp's")


@register("Return", params=ReturnParams)
class Return(RobotLeaf):
    """Back to the viewing pose above the bench (optionally a seeded random one)."""

    def __init__(self, name: str, params: ReturnParams) -> None:
        super().__init__(name)
        self.p = params
        self.keys(read=(keys.SEED, keys.TOOL_YAW))

    def initialise(self) -> None:
        seed = int(self.bb.get(keys.SEED)) if self.bb.exists(keys.SEED) else 0
        rng = np.random.default_rng([seed, 11])
        off = rng.uniform(-1, 1, 2) * np.asarray(self.p.xy_range)
        yaw = self.p.yaw if self.p.yaw is not None else (float(self.bb.get(keys.TOOL_YAW)) if self.bb.exists(keys.TOOL_YAW) else 0.0)
        target = np.asarray(self.p.view) + (off[0], off[1], 0.0)
        self.feedback_message = f"to the viewing pose {np.round(target * 1e3, 1).tolist()} mm"
        self.follow(self.arm.plan_joint(tool_down(target, yaw)))

    def update(self) -> Status:
        return Status.SUCCESS if self.track() is MotionStatus.DONE else Status.RUNNING


@dataclass(frozen=True, kw_only=True)
class RetreatParams:
    height: float = positive(0.05, unit="m", doc="straight up")
    speed: float = positive(0.1, unit="m/s", doc="of the retreat")
    settle: float = nonnegative(0.1, unit="s", doc="to wait before checking the part")


@register("Retreat", params=RetreatParams)
class Retreat(RobotLeaf):
    """Move the tool straight up, away from the assembled gear."""

    def __init__(self, name: str, params: RetreatParams) -> None:
        super().__init__(name)
        self.p = params

    def initialise(self) -> None:
        X = self.arm.tcp_pose()
        X[2, 3] += self.p.height
        self.follow(self.arm.plan_line(X, speed=self.p.speed))

    def update(self) -> Status:
        return Status.SUCCESS if self.track() is MotionStatus.DONE else Status.RUNNING
