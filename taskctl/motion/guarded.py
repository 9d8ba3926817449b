"""Guarded moves (follow a reference until a force condition holds, then stop smoothly) and
Cartesian offsets for servoing.

Pure logic: nothing here talks to hardware. Each control cycle the caller reads the wrench
(``hw.interface.ForceTorqueSensor.read()``), calls :meth:`GuardedMove.update` and writes
the returned (q, v) with ``Arm.command(q, v)``.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import ruckig
from numpy.typing import ArrayLike, NDArray

from hw.readings import JointLimits, Wrench
from taskctl.core.errors import MotionError
from taskctl.motion.se3 import rotz
from taskctl.motion.trajectory import JointReference, ruckig_trajectory

Vec = NDArray[np.float64]
StopCondition = Callable[[Wrench], bool]


class MotionStatus(enum.Enum):
    RUNNING = "running"  # following the reference
    DONE = "done"  # the reference finished without the force condition
    STOPPED = "stopped"  # the force condition held: braking to rest, then holding


@dataclass(frozen=True)
class MotionStep:
    """The joint reference for this control cycle (rad, rad/s) and the move's status."""

    q: Vec
    v: Vec
    status: MotionStatus


def force_exceeds(threshold: float, axis: int = 2) -> StopCondition:
    """Stop when ``force[axis] >= threshold`` (N), or when the reading is not finite (fail safe).

    With the :class:`~hw.readings.Wrench` sign convention, pressing down onto a part gives
    a positive ``force[2]``.
    """
    if not 0 <= axis <= 2:
        raise MotionError(f"force_exceeds: axis must be 0, 1 or 2, got {axis}")

    def condition(w: Wrench) -> bool:
        f = float(w.force[axis])
        return not math.isfinite(f) or f >= threshold

    return condition


class GuardedMove:
    """Follow ``reference`` (sampled by time since the move's start) until ``stop_when(wrench)``.

    On the first cycle where the condition holds, a Ruckig velocity-control profile brakes
    the reference from its current (q, v, a) to zero velocity within ``limits``; after it
    the move holds still. A move that reaches its end first reports DONE and holds its goal.
    """

    def __init__(self, reference: JointReference, stop_when: StopCondition, limits: JointLimits) -> None:
        self.reference = reference
        self.stop_when = stop_when
        self.limits = limits
        self.status = MotionStatus.RUNNING
        self.t_stop: float | None = None  # s, move time at which the condition held
        self._stop: ruckig.Trajectory | None = None

    def update(self, t: float, wrench: Wrench | None) -> MotionStep:
        """The reference at move time t (s) given the latest wrench (``None``: no reading)."""
        if self.status is MotionStatus.RUNNING:
            if wrench is not None and self.stop_when(wrench):
                self._begin_stop(t)
            elif t >= self.reference.duration:
                self.status = MotionStatus.DONE
        if self.status is MotionStatus.STOPPED:
            assert self._stop is not None and self.t_stop is not None
            tau = min(max(t - self.t_stop, 0.0), self._stop.duration)
            q, v, _ = self._stop.at_time(tau)
            q_arr = np.clip(np.asarray(q), self.limits.lower, self.limits.upper)
            v_arr = np.zeros(len(q)) if tau >= self._stop.duration else np.asarray(v)
            return MotionStep(q_arr, v_arr, self.status)
        q_ref, v_ref, _ = self.reference.state(t)
        if self.status is MotionStatus.DONE:
            v_ref = np.zeros_like(v_ref)
        return MotionStep(q_ref, v_ref, self.status)

    @property
    def stop_duration(self) -> float:
        """Length (s) of the braking profile; 0 until stopped."""
        return 0.0 if self._stop is None else float(self._stop.duration)

    def _begin_stop(self, t: float) -> None:
        q, v, a = self.reference.state(t)
        n = len(q)
        inp = ruckig.InputParameter(n)
        inp.control_interface = ruckig.ControlInterface.Velocity
        inp.current_position, inp.current_velocity = q.tolist(), v.tolist()
        inp.current_acceleration = a.tolist()
        inp.target_velocity = [0.0] * n
        inp.target_acceleration = [0.0] * n
        inp.max_velocity = self.limits.velocity.tolist()
        inp.max_acceleration = self.limits.acceleration.tolist()
        inp.max_jerk = self.limits.jerk.tolist()
        traj = ruckig_trajectory(inp, "GuardedMove stop")
        self._stop, self.t_stop, self.status = traj, float(t), MotionStatus.STOPPED


def cartesian_offset(X_WE: ArrayLike, dx: float = 0.0, dy: float = 0.0, dz: float = 0.0,
                     dyaw: float = 0.0) -> Vec:
    """``X_WE`` moved by (dx, dy, dz) m along the world axes and turned by dyaw (rad) about
    the world z axis through its own origin (the servoing step of the held gear)."""
    X = np.asarray(X_WE, dtype=float)
    if X.shape != (4, 4):
        raise MotionError(f"cartesian_offset: X_WE must be 4x4, got shape {X.shape}")
    out = X.copy()
    out[:3, :3] = rotz(dyaw) @ X[:3, :3]
    out[:3, 3] = X[:3, 3] + np.array([dx, dy, dz])
    return out
