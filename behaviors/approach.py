"""Stage 1 -> 2: go above the peg estimate and descend until the vertical force passes f_z.

A retry starts where the last try left the gear: on the peg top, perhaps with the bore
caught on the peg's edge. A joint move from there would drag the gear sideways across the
peg (a stiff contact: tens of newtons within a millimetre), so when the tool starts below the
clearance height near the peg it first lifts straight up to that height.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from py_trees.common import Status

from behaviors.base import RobotLeaf
from behaviors.registry import register
from taskctl.core import keys
from taskctl.core.config import MAX_GUARDED_SPEED, positive
from taskctl.motion.guarded import GuardedMove, MotionStatus, force_exceeds
from taskctl.motion.robot import tool_down


@dataclass(frozen=True, kw_only=True)
class ApproachParams:
    f_z: float = positive(4.0, unit="N", doc="the contact threshold (the paper's f_z)")
    f_max: float = positive(25.0, unit="N", doc="the safety limit: above it the approach fails")
    clearance: float = positive(0.010, unit="m", doc="above the estimated peg top, where the tool moves first")
    slow_zone: float = positive(0.003, unit="m", doc="above the estimate, where the slow guarded descent starts")
    fast_speed: float = positive(0.05, unit="m/s", doc="down to the slow zone")
    travel: float = positive(0.025, unit="m", doc="of descent below the start before giving up (no contact)")
    speed: float = positive(0.008, le=MAX_GUARDED_SPEED, why="a guarded speed", unit="m/s",
                            doc="the guarded descent (contact here is stiff: about 75 N/mm)")
    on_peg_depth: float = positive(
        0.0015, unit="m", doc="contact this far below the estimated peg top: the bore went over the peg")
    lift_radius: float = positive(
        0.04, unit="m", doc="starting below the clearance height this close to the peg, lift first")
    lift_speed: float = positive(0.02, unit="m/s", doc="of that first lift")
    tare_settle: float = positive(
        0.1, unit="s", doc="held still above the peg before the F/T sensor is tared: when a move's set-points "
                           "end the arm still rings, and a tare taken then would bias every later reading")


@register("ApproachUntilForce", params=ApproachParams)
class ApproachUntilForce(RobotLeaf):
    """Move above the peg estimate and descend until f_z; fail on no contact or over f_max."""

    def __init__(self, name: str, params: ApproachParams) -> None:
        super().__init__(name)
        self.p = params
        self.keys(read=(keys.PEG_POSITION, keys.TOOL_YAW), write=(keys.CONTACT_HEIGHT, keys.PEG_TOP_Z))
        self._phase = ""
        self._peak = 0.0
        self._t_tare = 0.0

    def initialise(self) -> None:
        peg = np.asarray(self.bb.get(keys.PEG_POSITION), dtype=float)
        self._yaw = float(self.bb.get(keys.TOOL_YAW)) if self.bb.exists(keys.TOOL_YAW) else 0.0
        self._peg = peg
        self._start = peg + (0.0, 0.0, self.p.clearance)
        self._peak = 0.0
        X = self.arm.tcp_pose()
        near = float(np.hypot(*(X[:2, 3] - peg[:2]))) < self.p.lift_radius
        if near and X[2, 3] < self._start[2] - 1e-3:
            up = X.copy()
            up[2, 3] = self._start[2]
            self._phase = "lift"
            self.follow(self.arm.plan_line(up, speed=self.p.lift_speed))
        else:
            self._phase = "above"
            self.follow(self.arm.plan_joint(tool_down(self._start, self._yaw)))

    def update(self) -> Status:
        status = self.track()
        fz = self.fz()
        if not np.isfinite(fz):
            self.feedback_message = "the force sensor reads NaN; stopping"
            self.arm.hold()
            return Status.FAILURE
        self._peak = max(self._peak, fz)
        if self._peak > self.p.f_max:
            self.arm.hold()
            self.feedback_message = f"force {self._peak:.1f} N above the safety limit {self.p.f_max:.1f} N"
            return Status.FAILURE
        if self._phase == "lift":
            if status is MotionStatus.DONE:
                self._phase = "above"
                self.follow(self.arm.plan_joint(tool_down(self._start, self._yaw)))
            self.feedback_message = "lifting clear of the peg"
            return Status.RUNNING
        if self._phase == "above":
            if status is MotionStatus.DONE:
                self._phase, self._t_tare = "tare", self.sys.now()  # track() holds the end point
            self.feedback_message = "moving above the peg estimate"
            return Status.RUNNING
        if self._phase == "tare":
            if self.sys.now() - self._t_tare >= self.p.tare_settle - 1e-9:
                self.sys.ft.zero()  # the held gear's weight, at rest in free air
                zone = tool_down(self._peg + (0.0, 0.0, self.p.slow_zone), self._yaw)
                self.follow(GuardedMove(self.arm.plan_line(zone, speed=self.p.fast_speed),
                                        force_exceeds(self.p.f_z), self.arm.limits))
                self._phase = "fast"
            self.feedback_message = "settling before the force sensor is tared"
            return Status.RUNNING
        if self._phase == "fast" and status is MotionStatus.DONE:
            down = tool_down(self._start - (0.0, 0.0, self.p.travel), self._yaw)
            self.follow(GuardedMove(self.arm.plan_line(down, speed=self.p.speed), force_exceeds(self.p.f_z),
                                    self.arm.limits))
            self._phase = "descend"
            return Status.RUNNING
        z = float(self.arm.tcp_pose()[2, 3])
        if status is not MotionStatus.STOPPED and z < self._peg[2] - 2 * self.p.on_peg_depth:
            # no contact this far below the estimated top: the bore went straight over the peg
            self.arm.hold()
            self.bb.set(keys.CONTACT_HEIGHT, z)
            self.bb.set(keys.PEG_TOP_Z, float(self._peg[2]))
            self.feedback_message = (f"no contact {(self._peg[2] - z) * 1e3:.1f} mm below the estimated peg top: "
                                     "the bore went straight over the peg")
            return Status.SUCCESS
        if status is MotionStatus.STOPPED:
            self.bb.set(keys.CONTACT_HEIGHT, z)
            on_peg = z < self._peg[2] - self.p.on_peg_depth
            self.bb.set(keys.PEG_TOP_Z, float(self._peg[2]) if on_peg else z)
            self.feedback_message = f"contact at z = {z * 1e3:.2f} mm, f_z = {fz:.1f} N" + (
                f", {(self._peg[2] - z) * 1e3:.1f} mm below the peg top: the bore went straight over the peg"
                if on_peg else "")
            return Status.SUCCESS
        if status is MotionStatus.DONE:
            self.feedback_message = f"no contact within {self.p.travel * 1e3:.0f} mm of descent"
            return Status.FAILURE
        self.feedback_message = f"descending, f_z = {fz:.2f} N"
        return Status.RUNNING
