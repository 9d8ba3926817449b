"""Grasp the gear from the placement tray, and release it on the peg.

The gear lies at a known pose on the tray (the paper pre-programs this motion too). The
tool frame ``tcp`` is the held gear's bottom-face centre at the nominal grasp, so the grasp
puts ``tcp`` on the gear's bottom-face centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from py_trees.common import Status

from behaviors.base import RobotLeaf
from behaviors.registry import register
from taskctl.core import keys
from taskctl.core.config import param, positive
from taskctl.motion.guarded import MotionStatus
from taskctl.motion.robot import tool_down


@dataclass(frozen=True, kw_only=True)
class GraspParams:
    gear: tuple[float, float, float] = param((0.40, -0.30, 0.06), unit="m",
                                             doc="the gear's bottom-face centre on the tray (world frame)")
    yaw: float = param(0.0, unit="rad", doc="the tool yaw for the grasp, kept through the assembly (fingers "
                                            "across the gear centre line)")
    approach_height: float = positive(0.04, unit="m", doc="above the gear before descending")
    lift_height: float = positive(0.06, unit="m", doc="to lift the gear off the tray")
    force: float = positive(20.0, le=70.0, why="the Franka Hand's continuous force", unit="N", doc="finger force")
    width: float = positive(0.022, unit="m", doc="the expected finger width on the gear (its tip diameter)")
    pre_width: float = positive(0.035, unit="m", doc="open this far before descending (a short close)")
    width_tolerance: float = positive(0.003, unit="m", doc="the measured width's allowed difference from width")
    descend_speed: float = positive(0.1, unit="m/s", doc="down onto the gear and up with it")


@register("Grasp", params=GraspParams)
class Grasp(RobotLeaf):
    """Open, move above the tray gear, descend, close with force, verify by finger width, lift."""

    def __init__(self, name: str, params: GraspParams) -> None:
        super().__init__(name)
        self.p = params
        self.keys(write=(keys.GEAR_IN_HAND, keys.TOOL_YAW))
        self._phase = ""
        self._t_phase = 0.0

    def _goto(self, phase: str) -> None:
        self._phase, self._t_phase = phase, self.now()
        g = np.asarray(self.p.gear)
        if phase == "above":
            self.follow(self.arm.plan_joint(tool_down(g + (0, 0, self.p.approach_height), self.p.yaw)))
        elif phase == "descend":
            self.follow(self.arm.plan_line(tool_down(g, self.p.yaw), speed=self.p.descend_speed))
        elif phase == "close":
            self.sys.gripper.grasp(0.0, self.p.force, 0.1)
        elif phase == "lift":
            self.follow(self.arm.plan_line(tool_down(g + (0, 0, self.p.lift_height), self.p.yaw),
                                           speed=self.p.descend_speed))

    def initialise(self) -> None:
        self.bb.set(keys.GEAR_IN_HAND, False)
        self.sys.gripper.release(self.p.pre_width)
        self._goto("above")

    def update(self) -> Status:
        gripper = self.sys.gripper
        if self._phase in ("above", "descend", "lift"):
            if self.track() is MotionStatus.DONE:
                if self._phase == "lift":
                    self.feedback_message = f"holding the gear, finger width {gripper.width() * 1e3:.1f} mm"
                    self.bb.set(keys.GEAR_IN_HAND, True)
                    self.bb.set(keys.TOOL_YAW, self.p.yaw)
                    return Status.SUCCESS
                if self._phase == "above" and gripper.width() < self.p.pre_width - 2e-3:
                    self.feedback_message = "waiting for the gripper to open"
                    return Status.RUNNING
                self._goto("descend" if self._phase == "above" else "close")
            self.feedback_message = f"{self._phase}"
            return Status.RUNNING
        # close: the fingers stop on the gear
        self.arm.hold()
        settled = self.now() - self._t_phase > 0.1 and not gripper.is_moving()
        if not settled:
            self.feedback_message = f"closing, width {gripper.width() * 1e3:.1f} mm"
            return Status.RUNNING if self.now() - self._t_phase < 2.0 else self._fail("the fingers did not stop")
        w = gripper.width()
        if abs(w - self.p.width) > self.p.width_tolerance:
            return self._fail(f"grasp check failed: finger width {w * 1e3:.1f} mm, expected "
                              f"{self.p.width * 1e3:.1f} +- {self.p.width_tolerance * 1e3:.1f} mm (no gear?)")
        self._goto("lift")
        return Status.RUNNING

    def _fail(self, why: str) -> Status:
        self.feedback_message = why
        return Status.FAILURE


@dataclass(frozen=True, kw_only=True)
class ReleaseParams:
    width: float = positive(0.07, unit="m", doc="open to this width")
    timeout: float = positive(1.5, unit="s", doc="for the fingers to open")


@register("Release", params=ReleaseParams)
class Release(RobotLeaf):
    """Open the gripper and leave the gear where it is."""

    def __init__(self, name: str, params: ReleaseParams) -> None:
        super().__init__(name)
        self.p = params
        self.keys(write=(keys.GEAR_IN_HAND,))
        self._t = 0.0

    def initialise(self) -> None:
        self._t = self.now()
        self.arm.hold()
        self.sys.gripper.release(self.p.width)

    def update(self) -> Status:
        self.arm.hold()
        w = self.sys.gripper.width()
        self.feedback_message = f"opening, width {w * 1e3:.1f} mm"
        if w >= self.p.width - 1e-3:
            self.bb.set(keys.GEAR_IN_HAND, False)
            return Status.SUCCESS
        return Status.RUNNING if self.now() - self._t < self.p.timeout else Status.FAILURE
