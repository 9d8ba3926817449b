"""After the drop: lower the gear to h_t along the peg, then rotate it into mesh.

Heights are measured down from the contact height of the approach (the peg top), so they
do not depend on the perception's z estimate: ``h_t`` = how far below the peg top to lower
the gear before rotating (the mounted gear's teeth start 4 mm below the peg top here).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from py_trees.common import Status

from behaviors.base import RobotLeaf
from behaviors.registry import register
from taskctl.core import keys
from taskctl.core.config import MAX_GUARDED_SPEED, positive
from taskctl.core.errors import MotionError
from taskctl.motion.servo import CartesianServo


class _ServoLeaf(RobotLeaf):
    servo: CartesianServo | None = None
    _z0 = 0.0  # m, the height depths are measured down from

    def _contact(self) -> float:
        """The peg top's height (see keys.PEG_TOP_Z); the current height when nobody wrote it."""
        return next((float(self.bb.get(k)) for k in (keys.PEG_TOP_Z, keys.CONTACT_HEIGHT) if self.bb.exists(k)),
                    float(self.arm.tcp_pose()[2, 3]))

    def _depth(self) -> float:
        return self._z0 - float(self.arm.tcp_pose()[2, 3])

    def _step(self, fz: float) -> Status | None:
        assert self.servo is not None
        try:
            q, v = self.servo.update(fz)
        except MotionError as exc:
            self.arm.hold()
            self.feedback_message = str(exc)
            return Status.FAILURE
        self.arm.command(q, v)
        return None


@dataclass(frozen=True, kw_only=True)
class LowerParams:
    h_t: float = positive(0.0036, unit="m", doc="below the peg top (the contact height)")
    speed: float = positive(0.01, le=MAX_GUARDED_SPEED, why="a guarded speed", unit="m/s", doc="the guarded descent")
    f_block: float = positive(4.0, unit="N", doc="stopped on the mounted gear's teeth before h_t (fine: rotate next)")
    f_max: float = positive(25.0, unit="N", doc="the safety limit: above it the lowering fails")
    timeout: float = positive(3.0, unit="s", doc="for the descent")


@register("LowerTo", params=LowerParams)
class LowerTo(_ServoLeaf):
    """z-only descent along the peg until the height threshold h_t (or the teeth stop it)."""

    def __init__(self, name: str, params: LowerParams) -> None:
        super().__init__(name)
        self.p = params
        self.keys(read=(keys.PEG_TOP_Z, keys.CONTACT_HEIGHT), write=(keys.GEAR_Z_BLOCK,))

    def initialise(self) -> None:
        self._z0 = self._contact()
        self._t = self.now()
        self.servo = self.arm.servo()
        self.servo.limits = dataclasses.replace(self.servo.limits, z_speed=self.p.speed)
        self.servo.hold_height(self._z0 - self.p.h_t)

    def update(self) -> Status:
        fz = self.fz()
        if not math.isfinite(fz) or fz > self.p.f_max:
            self.arm.hold()
            self.feedback_message = f"force {fz:.1f} N: unsafe or invalid; stopping"
            return Status.FAILURE
        depth = self._depth()
        if fz > self.p.f_block or depth >= self.p.h_t - 2e-5:
            self.arm.hold()
            self.bb.set(keys.GEAR_Z_BLOCK, float(self.arm.tcp_pose()[2, 3]))
            self.feedback_message = (f"at {depth * 1e3:.2f} mm below the peg top"
                                     + (f", on the teeth ({fz:.1f} N)" if fz > self.p.f_block else ""))
            return Status.SUCCESS
        if self.now() - self._t > self.p.timeout:
            self.feedback_message = f"stuck at {depth * 1e3:.2f} mm below the peg top"
            return Status.FAILURE
        self.feedback_message = f"lowering, {depth * 1e3:.2f} mm below the peg top"
        return self._step(fz) or Status.RUNNING


@dataclass(frozen=True, kw_only=True)
class RotateParams:
    press_force: float = positive(2.0, unit="N", doc="the light downward push while turning")
    sweep: float = positive(math.radians(10.0), unit="rad",
                            doc="each way (a tooth pitch is 18 deg: +-half covers every phase)")
    yaw_speed: float = positive(0.25, unit="rad/s", doc="of the sweep")
    mesh_depth: float = positive(0.0025, unit="m", doc="below the teeth's top: the gear went into mesh")
    seat_speed: float = positive(0.006, le=MAX_GUARDED_SPEED, why="a guarded speed", unit="m/s",
                                 doc="then down the rest of the face width onto the shoulder")
    seat_depth: float = positive(0.0095, unit="m", doc="below the teeth's top: fully down (face width 10 mm)")
    seat_timeout: float = positive(2.0, unit="s", doc="for the seating descent")
    sink_depth: float = positive(0.0002, unit="m",
                                 doc="the teeth started to enter: stop turning, yield, let the gear drop")
    teeth_depth: float = positive(0.004, unit="m", doc="from the peg top down to the mounted gear's teeth")
    comply_gain: float = positive(4.0, unit="rad/(N m s)", doc="yielding to the torque of the teeth's flanks")
    drop_time: float = positive(0.5, unit="s", doc="of yielding before the sweep resumes")
    f_max: float = positive(25.0, unit="N", doc="the safety limit: above it the meshing fails")


@register("RotateToMesh", params=RotateParams)
class RotateToMesh(_ServoLeaf):
    """Turn about z with a light push, about half a tooth pitch each way, until the gear drops into mesh."""

    def __init__(self, name: str, params: RotateParams) -> None:
        super().__init__(name)
        self.p = params
        self.keys(read=(keys.PEG_TOP_Z, keys.CONTACT_HEIGHT, keys.TOOL_YAW), write=(keys.MESHED, keys.GEAR_Z_BLOCK))

    def initialise(self) -> None:
        self.servo = self.arm.servo()
        self.servo.limits = dataclasses.replace(self.servo.limits, yaw_speed=self.p.yaw_speed)
        self.servo.press(self.p.press_force)
        # sweep first towards the nominal tool yaw: the fingers clear the mounted gear only
        # within about 10 deg of it
        R = self.arm.tcp_pose()[:3, :3]
        yaw = math.atan2(R[1, 0], R[0, 0])
        nominal = float(self.bb.get(keys.TOOL_YAW)) if self.bb.exists(keys.TOOL_YAW) else yaw
        off = (yaw - nominal + math.pi) % (2 * math.pi) - math.pi
        first = -math.copysign(self.p.sweep, off) if abs(off) > 1e-3 else self.p.sweep
        self._legs = [first, -first, 0.0]
        self._phase, self._t_phase = "touch", self.now()
        self._z0 = self._contact() - self.p.teeth_depth  # the mounted gear's teeth top
        self._loaded = 0
        self.bb.set(keys.MESHED, False)

    def update(self) -> Status:
        servo = self.servo
        assert servo is not None
        w = self.sys.ft.read()
        fz = float(w.force[2])
        if not math.isfinite(fz) or fz > self.p.f_max:
            self.arm.hold()
            self.feedback_message = f"force {fz:.1f} N: unsafe or invalid; stopping"
            return Status.FAILURE
        now = self.now()
        if self._phase == "touch":  # press down until the gear rests on the teeth
            if self._depth() > self.p.mesh_depth:  # it went into mesh without turning
                self._phase, self._t_phase = "seat", now
            elif fz >= 0.7 * self.p.press_force:  # resting on the teeth
                self.bb.set(keys.GEAR_Z_BLOCK, float(self.arm.tcp_pose()[2, 3]))
                self._phase, self._t_phase = "turn", now
                servo.turn_to(self._legs.pop(0))
            self.feedback_message = "pressing onto the mounted gear's teeth"
            return self._step(fz) or Status.RUNNING
        depth = self._depth()
        if self._phase == "seat":
            # landed on the shoulder: loaded for several cycles in a row (one spike is a flank rubbing)
            self._loaded = self._loaded + 1 if fz >= 0.7 * self.p.press_force else 0
            if self._loaded >= 5 or depth >= self.p.seat_depth or now - self._t_phase > self.p.seat_timeout:
                return self._meshed()
            servo.comply_yaw(float(w.torque[2]), self.p.comply_gain)  # let the flanks centre the teeth
            self.feedback_message = f"in mesh, sliding down: {depth * 1e3:.1f} mm below the teeth's top"
            return self._step(fz) or Status.RUNNING
        if depth > self.p.mesh_depth:
            self._phase, self._t_phase = "seat", now
            servo.turn_to(servo.yaw)
            servo.limits = dataclasses.replace(servo.limits, z_speed=self.p.seat_speed)
            return self._step(fz) or Status.RUNNING
        if self._phase == "turn":
            if depth > self.p.sink_depth:
                self._phase, self._t_phase = "drop", now
            elif servo.yaw_settled:
                if not self._legs:
                    self.arm.hold()
                    self.feedback_message = "swept a tooth pitch without meshing"
                    return Status.FAILURE
                servo.turn_to(self._legs.pop(0))
        if self._phase == "drop":
            if now - self._t_phase > self.p.drop_time and depth <= self.p.sink_depth:
                self._phase = "turn"
                servo.turn_to(self._legs[0] if self._legs else 0.0)
            else:
                servo.comply_yaw(float(w.torque[2]), self.p.comply_gain)
        self.feedback_message = f"{self._phase}: {math.degrees(servo.yaw):+.1f} deg, {depth * 1e3:.2f} mm down"
        return self._step(fz) or Status.RUNNING

    def _meshed(self) -> Status:
        assert self.servo is not None
        self.arm.hold()
        self.bb.set(keys.MESHED, True)
        self.feedback_message = (f"in mesh, {self._depth() * 1e3:.1f} mm below the teeth's top, "
                                 f"turned {math.degrees(self.servo.yaw):+.1f} deg")
        return Status.SUCCESS
