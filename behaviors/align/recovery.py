"""Align's RECOVER phase, the safety net's second half: the gear slid off the peg's edge, so
lift it clear of the peg top, set it down ``slide_back`` against the step that slid it off,
and let the policy resume."""

from __future__ import annotations

from py_trees.common import Status

from behaviors.align.machine import AlignBase
from behaviors.align.state import Phase, Point, PolicyWalk, Reading, slide_back_point
from taskctl.motion.touch import Touch, TouchParams, TouchPhase

#: s the tool holds still between the slide off the peg's edge and the recovery's lift
RECOVER_HOLD = 0.05
#: m/s: the recovery's lift and set-down when ``touch_z_speed`` is 0 (the record's)
RECOVER_Z_SPEED = 0.01


class RecoveryPhases(AlignBase):
    """RECOVER (see the module doc)."""

    def _begin_recovery(self, dropped_at: Point) -> bool:
        """Slid off the peg's edge: lift clear of the peg top, move ``slide_back`` against the
        step that slid it off, set down under the push (a touch); False when there is no
        recovery to try (off, used up, or no step to turn back from)."""
        if not self.recovers or self.run.recoveries >= self.p.recoveries or self.run.z_rest is None:
            return False
        back = slide_back_point(dropped_at, self._walk.moved_from, self.p.slide_back)
        if back is None:
            return False
        servo = self._servo
        servo.stop_xy()
        servo.limits = self._free_limits if self._free_limits is not None else servo.limits
        # stop the sink first: reversing it into the lift at once kicks the wrist sensor past
        # the safety limit within one control cycle
        servo.hold_height(float(servo.z))
        lift = self.run.z_rest + self.p.recover_lift - float(servo.z)
        self._recover, self._recover_to, self._recover_at = None, back, self.now() + RECOVER_HOLD
        self._probe = None
        self.run.recoveries += 1
        self.run.record(self._here())
        self._enter(Phase.RECOVER)
        self.feedback_message = (f"slid off the peg's edge: lifting {lift * 1e3:.1f} mm and setting down "
                                 f"{self.p.slide_back * 1e3:.0f} mm back")
        return True

    def _lifting(self) -> bool:
        """The recovery's lift and move back, in free air beside the peg: no drop to detect."""
        return self.phase is Phase.RECOVER and (self._recover is None or self._recover.phase in (
            TouchPhase.LIFT, TouchPhase.MOVE, TouchPhase.DESCEND))

    def _recover_tick(self, r: Reading) -> Status | None:
        """Tick the move back; once down and at rest on the peg top, the policy resumes afresh
        (its step schedule and visited points begin again; its step count goes on)."""
        touch = self._recover
        if touch is None:
            if r.now < self._recover_at:
                return None
            assert self.run.z_rest is not None
            params = TouchParams(lift=self.p.recover_lift, press_force=self.p.press_force, rest_time=self.p.rest_time,
                                 z_speed=self.p.touch_z_speed or RECOVER_Z_SPEED)
            touch = self._recover = Touch(self._servo, *self._recover_to, self.run.z_rest, params)
        if touch.tick(float(r.force[2]), r.now) is not TouchPhase.DONE:
            return None
        self._recover = None
        local_runs = self._walk.local_runs
        self._search = PolicyWalk(local_runs=local_runs)
        self.run.record(self._here())
        self._enter(Phase.POLICY)
        own = self.touch_params
        if own is not None and own.uses_sensor:  # a feeling policy's first reading, as at the start
            self._walk.touch = self._touch(self._servo.target_x, self._servo.target_y, own)
        return None


__all__ = ["RECOVER_HOLD", "RecoveryPhases"]
