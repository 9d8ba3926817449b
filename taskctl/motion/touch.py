"""A fresh touch: lift off the contact, move x/y in free air, set the gear down under the push.

Sliding from one point to the next in contact leaves the static friction of the slide in the
wrist's reading (up to mu * push = 0.9 N sideways, and its moment about the wrist), which
says where the tool came from, not where the peg is. A touch releases it: the reading at
its end is the contact alone, so the sampler's record of a grid node and the policy's reading
at a step see the same thing. The sampler (:mod:`taskctl.training.sample`) and Align both
move this way for policies that read the wrench.

:class:`Touch` drives a :class:`~taskctl.motion.servo.CartesianServo`; each control cycle the
caller passes the contact force and the time and commands the servo's output. Phases: LIFT
(position mode, to ``z_rest + lift``), MOVE (x/y at the servo's speed), TARE (with ``tare``:
``tare_settle`` at rest in free air, then the sensor is zeroed on the mean of ``average`` raw
readings), DESCEND (with ``z_speed``: position mode at that speed down to ``press_gap`` above
``z_rest``), PRESS (force mode down to the push), REST (``rest_time`` in contact without a
break: a bounce off the stiff contact sends it back to PRESS), DONE. A bore over the hole
keeps sinking in PRESS: the caller's drop check sees it (the touch never leaves PRESS then).

``z_speed`` moves the free-air parts (LIFT and DESCEND) faster than the servo's own
``z_speed`` (3 mm/s, the speed the force-mode press meets the peg at, which stays): at
3 mm/s the 0.3 mm lift and set-down took 0.19 s of a 0.52 s touch (the realistic cell,
ppo_touch's walk). The reading is taken at the end of the rest, after the same final press.

Given the sensor, :attr:`Touch.wrench` at DONE is the mean of the last ``average`` readings of
the rest. Both matter for a record that must read as the live cell does: a strain-gauge
sensor's bias drifts (the realistic cell: a random walk of 0.01 N per sqrt(s) and axis), so a
grid of 1500 touches after one tare carries up to about 0.3 N of drift in its last readings,
as large as the contact's own 0.2-0.3 N; a tare in free air before each set-down leaves only
what drifted within the touch, and averaging takes the sensor's white noise (0.05 N a
reading) down by the square root of the count.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from hw.readings import Wrench, mean_wrench
from taskctl.core.config import positive
from taskctl.motion.servo import CartesianServo


class TouchSensor(Protocol):
    """What a touch needs of the force/torque sensor (:class:`hw.interface.ForceTorqueSensor`)."""

    def read(self) -> Wrench: ...

    def read_raw(self) -> Wrench: ...

    def zero_to(self, raw: Sequence[Wrench]) -> None: ...


class TouchPhase(enum.Enum):
    LIFT = "lift"
    MOVE = "move"
    TARE = "tare"
    DESCEND = "descend"
    PRESS = "press"
    REST = "rest"
    DONE = "done"


@dataclass(frozen=True, kw_only=True)
class TouchParams:
    lift: float = positive(0.0003)  # m above the resting height: clear of the peg top's roughness
    press_force: float = positive(3.0)  # N, the push the reading is taken under
    rest_time: float = positive(0.06)  # s in contact before the reading
    contact_fraction: float = positive(0.8)  # of the push: the gear is down
    tare: bool = False  # zero the sensor in free air before each set-down (the drift since is all that is left)
    tare_settle: float = positive(0.03)  # s at rest in free air before the tare: the move's transient
    average: int = positive(1)  # readings averaged: the tare's (raw) and, at the end of the rest, the reading's
    # m/s of the lift and of the set-down in free air (DESCEND, to press_gap above the resting
    # height); 0 = both at the servo's z_speed, and the press begins at the lift height
    z_speed: float = 0.0
    press_gap: float = positive(0.0001)  # m above the resting height where DESCEND hands over to the press

    @property
    def uses_sensor(self) -> bool:
        """Whether the touch reads the sensor itself (tare or averaging): pass it to :class:`Touch`."""
        return self.tare or self.average > 1

    @classmethod
    def from_record(cls, d: Mapping[str, Any]) -> TouchParams:
        """The touch a record (or a policy's manifest, ``obs_wrench.touch``) was taken with; a
        record from before ``tare`` and ``average`` existed took neither."""
        base = cls()
        return cls(lift=float(d["lift"]), press_force=float(d["press_force"]), rest_time=float(d["rest_time"]),
                   tare=bool(d.get("tare", base.tare)), tare_settle=float(d.get("tare_settle", base.tare_settle)),
                   average=int(d.get("average", base.average)), z_speed=float(d.get("z_speed", base.z_speed)),
                   press_gap=float(d.get("press_gap", base.press_gap)))


class Touch:
    """One touch to ``(x, y)`` from a contact at height ``z_rest`` (see the module doc);
    ``sensor`` is required when ``params.uses_sensor`` and read only then (a plain touch
    leaves the reading to its caller: :attr:`wrench` stays None)."""

    def __init__(self, servo: CartesianServo, x: float, y: float, z_rest: float, params: TouchParams,
                 sensor: TouchSensor | None = None) -> None:
        if params.uses_sensor and sensor is None:
            raise ValueError("Touch: a touch that tares or averages needs the force/torque sensor")
        if params.average < 1:
            raise ValueError(f"Touch: average must be >= 1, got {params.average}")
        if not (math.isfinite(params.z_speed) and params.z_speed >= 0):
            raise ValueError(f"Touch: z_speed must be >= 0 m/s (0 = the servo's), got {params.z_speed!r}")
        if params.z_speed > 0 and not 0 < params.press_gap < params.lift:
            raise ValueError(f"Touch: press_gap must lie within the lift (0, {params.lift:g}) m, got {params.press_gap:g}")
        self.servo, self.p = servo, params
        self.sensor = sensor if params.uses_sensor else None
        self.x, self.y = float(x), float(y)
        self.phase = TouchPhase.LIFT
        self._t_down: float | None = None
        self._t_still: float | None = None
        self._raw: list[Wrench] = []
        self._rest: deque[Wrench] = deque(maxlen=params.average)
        self.wrench: Wrench | None = None  # with a sensor: the reading at DONE (the rest's mean)
        self._fast = params.z_speed if params.z_speed > 0 else None
        servo.stop_xy()
        servo.hold_height(z_rest + params.lift, self._fast)
        self._z_lift = z_rest + params.lift
        self._z_gap = z_rest + params.press_gap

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
            if p.tare:
                self.phase, self._t_still = TouchPhase.TARE, now
            else:
                self._set_down()
        elif self.phase is TouchPhase.TARE:
            assert self._t_still is not None and self.sensor is not None
            if now - self._t_still >= p.tare_settle - 1e-9:
                self._raw.append(self.sensor.read_raw())
                if len(self._raw) >= p.average:
                    self.sensor.zero_to(self._raw)
                    self._set_down()
        elif self.phase is TouchPhase.DESCEND:
            # at the gap, or touching already (a peg top above the resting height): the press
            if s.z <= self._z_gap + 1e-9 or f_z >= s.free_air * p.press_force:
                self._press()
        elif self.phase is TouchPhase.PRESS and f_z >= p.contact_fraction * p.press_force:
            self.phase, self._t_down = TouchPhase.REST, now
            self._rest.clear()
        if self.phase is TouchPhase.REST:
            assert self._t_down is not None
            if f_z < p.contact_fraction * p.press_force:  # it bounced off the stiff contact: wait it out
                self.phase, self._t_down = TouchPhase.PRESS, None
                return self.phase
            if self.sensor is not None:
                self._rest.append(self.sensor.read())
            if now - self._t_down >= p.rest_time - 1e-9:
                self.phase = TouchPhase.DONE
                if self._rest:
                    self.wrench = mean_wrench(self._rest)
        return self.phase

    def _set_down(self) -> None:
        if self._fast is None:
            self._press()
        else:
            self.servo.hold_height(self._z_gap, self._fast)
            self.phase = TouchPhase.DESCEND

    def _press(self) -> None:
        self.servo.press(self.p.press_force)
        self.phase = TouchPhase.PRESS

