"""Cartesian set-point servoing of the tool with a force-regulated z axis.

The contact phases (alignment, lowering, rotating into mesh) move the held gear in x/y and
yaw while pressing it down lightly: a hybrid force/position law, as a real cell's
controller (pitasc, a Cartesian impedance) does it. Each control cycle:

- x, y and yaw move towards their targets with a trapezoidal velocity profile
  (``lin_speed``/``lin_acc``, ``yaw_speed``/``yaw_acc``);
- z either tracks a height (``z_mode="position"``, at ``z_speed`` or the speed
  :meth:`CartesianServo.hold_height` was given) or regulates the measured contact force
  to ``force`` (``z_mode="force"``): ``dz/dt = -clip(gain * (force - f_z), z_speed)`` in
  contact, and ``-z_speed`` once the force has stayed below 30 % of the set force for a few
  cycles (free air, or the gear just dropped). The loop gain per cycle is ``gain * stiffness * dt``: keep it well below 1 (the
  contacts here are 75-250 N/mm, so 2.5e-4 m/(N s) at 4 ms gives 0.08-0.25);
- one warm-started IK step (the target moved by micrometres) gives the joint reference and
  its velocity feed-forward.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from taskctl.core.errors import MotionError
from taskctl.motion.kinematics import PandaKinematics
from taskctl.motion.se3 import rotz

Vec = NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class ServoLimits:
    lin_speed: float = 0.02  # m/s in x/y
    lin_acc: float = 0.2  # m/s^2
    yaw_speed: float = 0.35  # rad/s
    yaw_acc: float = 3.0  # rad/s^2
    z_speed: float = 0.003  # m/s
    force_gain: float = 2.5e-4  # m/(N s): force error -> z velocity, in contact


def _ramp(x: float, v: float, target: float, vmax: float, amax: float, dt: float) -> tuple[float, float]:
    """One step of a 1-D trapezoidal move from (x, v) towards ``target`` (rest at the end)."""
    err = target - x
    # the speed from which we can still brake before the target
    v_brake = math.copysign(min(vmax, math.sqrt(2 * amax * abs(err))), err)
    dv = max(-amax * dt, min(amax * dt, v_brake - v))
    v_new = v + dv
    x_new = x + v_new * dt
    if (target - x_new) * err <= 0:  # passed or reached it
        return target, 0.0
    return x_new, v_new


class CartesianServo:
    """Servo the ``frame`` of ``kin`` from joint state ``q0`` (see module docstring)."""

    def __init__(self, kin: PandaKinematics, q0: Vec, frame: str, dt: float, limits: ServoLimits | None = None) -> None:
        self.kin, self.frame, self.dt = kin, frame, dt
        self.limits = limits or ServoLimits()
        self.q = np.asarray(q0, dtype=float).copy()
        X = kin.fk(self.q, frame)
        self._R0 = X[:3, :3].copy()  # orientation at yaw offset 0
        self.x, self.y, self.z = (float(v) for v in X[:3, 3])
        self.yaw = 0.0  # rad, turned about world z from the start orientation
        self._vx = self._vy = self._vyaw = 0.0
        self.target_x, self.target_y, self.target_yaw = self.x, self.y, 0.0
        self.z_mode: Literal["position", "force"] = "position"
        self.target_z = self.z
        self._z_hold_speed: float | None = None  # m/s of the height set-point in position mode (None: z_speed)
        self.force = 0.0
        self.free_air = 0.3  # below this fraction of the set force the tool is not in contact
        self.free_cycles = 5  # ... for this many cycles in a row
        self._free = 0

    # -- set-points ---------------------------------------------------------------------
    def move_xy(self, x: float, y: float) -> None:
        self.target_x, self.target_y = float(x), float(y)

    def offset_xy(self, dx: float, dy: float) -> None:
        self.move_xy(self.target_x + dx, self.target_y + dy)

    def comply_xy(self, fx: float, fy: float, gain: float) -> None:
        """Yield to a lateral contact force (N): move the x/y set-point along it by gain*f*dt.

        A bore caught on the peg's edge is pushed towards the peg's axis, so yielding to the
        force centres it, as a laterally compliant (impedance-controlled) arm would.
        """
        self.stop_xy()
        self.target_x += gain * fx * self.dt
        self.target_y += gain * fy * self.dt

    def stop_xy(self) -> None:
        """Freeze the x/y set-point where the reference is now."""
        self.target_x, self.target_y = self.x, self.y
        self._vx = self._vy = 0.0

    def comply_yaw(self, tz: float, gain: float) -> None:
        """Yield to a contact torque about z (N m): turn the yaw set-point by gain*tz*dt."""
        self.target_yaw = self.yaw + gain * tz * self.dt
        self._vyaw = 0.0

    def turn_to(self, yaw: float) -> None:
        self.target_yaw = float(yaw)

    def hold_height(self, z: float, speed: float | None = None) -> None:
        """Go to height ``z`` and hold it, at ``speed`` (m/s; default the limits' ``z_speed``)."""
        if speed is not None and not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"CartesianServo.hold_height: speed must be a positive number of m/s, got {speed!r}")
        self.z_mode, self.target_z, self._z_hold_speed = "position", float(z), speed

    def press(self, force: float) -> None:
        self.z_mode, self.force = "force", float(force)

    # -- state ----------------------------------------------------------------------------
    @property
    def xy_settled(self) -> bool:
        return self.x == self.target_x and self.y == self.target_y

    @property
    def yaw_settled(self) -> bool:
        return self.yaw == self.target_yaw

    def pose(self) -> Vec:
        X = np.eye(4)
        X[:3, :3] = rotz(self.yaw) @ self._R0
        X[:3, 3] = (self.x, self.y, self.z)
        return X

    def update(self, f_z: float) -> tuple[Vec, Vec]:
        """One control cycle given the measured contact force (N, + = pushed up): (q, v)."""
        lim, dt = self.limits, self.dt
        # x/y: one trapezoid along the straight line to the target
        ex, ey = self.target_x - self.x, self.target_y - self.y
        dist = math.hypot(ex, ey)
        if dist > 0:
            ux, uy = ex / dist, ey / dist
            speed = self._vx * ux + self._vy * uy
            s, speed = _ramp(0.0, speed, dist, lim.lin_speed, lim.lin_acc, dt)
            self.x, self.y = (self.target_x, self.target_y) if s >= dist else (self.x + ux * s, self.y + uy * s)
            self._vx, self._vy = ux * speed, uy * speed
        else:
            self._vx = self._vy = 0.0
        self.yaw, self._vyaw = _ramp(self.yaw, self._vyaw, self.target_yaw, lim.yaw_speed, lim.yaw_acc, dt)
        if self.z_mode == "force":
            if not math.isfinite(f_z):
                raise MotionError("CartesianServo: the force reading is not finite; stopping")
            # out of contact for a few cycles (free air, or the gear dropped): sink at z_speed;
            # a single low reading is a bounce of the stiff contact, not free air
            self._free = self._free + 1 if f_z < self.free_air * self.force else 0
            if self._free >= self.free_cycles:
                vz = -lim.z_speed
            else:
                vz = -max(-lim.z_speed, min(lim.z_speed, lim.force_gain * (self.force - f_z)))
            self.z += vz * dt
        else:
            dz = self.target_z - self.z
            step = (lim.z_speed if self._z_hold_speed is None else self._z_hold_speed) * dt
            self.z += max(-step, min(step, dz))
        res = self.kin.ik(self.pose(), self.q, self.frame, tol_pos=1e-7, tol_rot=1e-6, max_iter=20, retry_wrist=False)
        if not res.success:
            raise MotionError(
                f"CartesianServo: no IK solution at {np.round(self.pose()[:3, 3] * 1e3, 1).tolist()} mm "
                f"(error {res.pos_error * 1e3:.3f} mm); the target is outside the reachable workspace"
            )
        v = (res.q - self.q) / dt
        self.q = res.q
        return self.q.copy(), v
