"""A fresh touch: lift off the contact, move x/y in free air, set the gear down under the push.

Sliding from one point to the next in contact leaves the static friction of the slide in the
wrist's reading (up to mu * push = 0.9 N sideways, and its moment about the wrist), which
says where the tool came from, not where the peg is. A touch releases it: the reading at
its end is the contact alone, so the sampler's record of a grid node and the policy's reading
at a step see the same thing. The sampler (:mod:`taskctl.training.sample`) and Align both
move this way for policies that read the wrench.

:class:`Touch` drives a :class:`~taskctl.motion.servo.CartesianServo`; each control cycle the
caller passes the contact force and the time and commands the servo's output. Phases: LIFT
(position mode, to ``z_rest + lift``), MOVE (x/y at the servo's speed), PRESS (force mode
down to the push), REST (``rest_time`` in contact without a break: a bounce off the stiff
contact sends it back to PRESS), DONE. A bore over the hole keeps sinking
in PRESS: the caller's drop check sees it (the touch never leaves PRESS then).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from taskctl.config import positive
from taskctl.motion.servo import CartesianServo


class TouchPhase(enum.Enum):
    LIFT = "lift"
    MOVE = "move"
    PRESS = "press"
    REST = "rest"
    DONE = "done"


@dataclass(frozen=True, kw_only=True)
class TouchParams:
    lift: float = positive(0.0003)  # m above the resting height: clear of the peg top's roughness
    press_force: float = positive(3.0)  # N, the push the reading is taken under
    rest_time: float = positive(0.06)  # s in contact before the reading
    contact_fraction: float = positive(0.8)  # of the push: the gear is down


class Touch:
    """One touch to ``(x, y)`` from a contact at height ``z_rest`` (see the module doc)."""

    def __init__(self, servo: CartesianServo, x: float, y: float, z_rest: float, params: TouchParams) -> None:
        self.servo, self.p = servo, params
        self.x, self.y = float(x), float(y)
        self.phase = TouchPhase.LIFT
        self._t_down: float | None = None
        servo.stop_xy()
        servo.hold_height(z_rest + params.lift)
        self._z_lift = z_rest + params.lift

    @property
    def done(self) -> bool:
        return self.phase is TouchPhase.DONE

    @property
    def moving(self) -> bool:
        """Not yet at rest in contact (LIFT, MOVE, PRESS, REST): contact checks do not apply."""
        return self.phase is not TouchPhase.DONE

    def tick(self, f_z: float, now: float) -> TouchPhase:
        """Advance on this cycle's contact force (N, + = pushed up) and time (s)."""
        s, p = self.servo, self.p
        if self.phase is TouchPhase.LIFT and s.z >= self._z_lift - 1e-9:
            s.move_xy(self.x, self.y)
            self.phase = TouchPhase.MOVE
        if self.phase is TouchPhase.MOVE and s.xy_settled:
            s.press(p.press_force)
            self.phase = TouchPhase.PRESS
        elif self.phase is TouchPhase.PRESS and f_z >= p.contact_fraction * p.press_force:
            self.phase, self._t_down = TouchPhase.REST, now
        elif self.phase is TouchPhase.REST:
            assert self._t_down is not None
            if f_z < p.contact_fraction * p.press_force:  # it bounced off the stiff contact: wait it out
                self.phase, self._t_down = TouchPhase.PRESS, None
            elif now - self._t_down >= p.rest_time - 1e-9:
                self.phase = TouchPhase.DONE
        return self.phase
