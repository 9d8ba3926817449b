"""GuardedMove: a scripted force sequence stops the move smoothly; cartesian_offset."""

from __future__ import annotations

import numpy as np
import pytest

from hw.panda import Q_READY
from hw.panda import limits as panda_limits
from hw.readings import Wrench
from taskctl.core.errors import MotionError
from taskctl.motion import (
    CartesianLine,
    GuardedMove,
    JointTrajectory,
    MotionStatus,
    PandaKinematics,
    cartesian_offset,
    force_exceeds,
)
from taskctl.motion.se3 import make_pose, rotz

LIMITS = panda_limits()
KIN = PandaKinematics()
DT = 0.004
q_ready = np.array(Q_READY)


def wrench(fz: float, t: float) -> Wrench:
    return Wrench(force=np.array([0.0, 0.0, fz]), torque=np.zeros(3), frame="hand_z_up", stamp=t)


def approach() -> CartesianLine:
    X_goal = KIN.fk(q_ready)
    X_goal[2, 3] -= 0.10  # straight down 10 cm
    return CartesianLine.plan(KIN, q_ready, X_goal, LIMITS, max_lin_speed=0.05, max_lin_acc=0.5)


def run(move: GuardedMove, force_at: float, steps: int) -> tuple[np.ndarray, np.ndarray, list[MotionStatus]]:
    """Scripted contact: fz = 0 N before ``force_at`` seconds, 12 N from then on."""
    qs, vs, status = [], [], []
    for k in range(steps):
        t = k * DT
        step = move.update(t, wrench(12.0 if t >= force_at else 0.0, t))
        qs.append(step.q)
        vs.append(step.v)
        status.append(step.status)
    return np.array(qs), np.array(vs), status


def test_force_stops_the_move_smoothly_and_holds() -> None:
    line = approach()
    move = GuardedMove(line, force_exceeds(5.0), LIMITS)
    force_at = 1.0
    steps = int((line.duration + 1.0) / DT)
    q, v, status = run(move, force_at, steps)
    k_stop = int(np.ceil(force_at / DT - 1e-9))
    assert all(s is MotionStatus.RUNNING for s in status[:k_stop])
    assert all(s is MotionStatus.STOPPED for s in status[k_stop:])
    assert move.t_stop == pytest.approx(k_stop * DT)
    # Before contact the reference is the line's; at the stop the velocity is continuous.
    for k in (0, k_stop // 2, k_stop - 1):
        np.testing.assert_allclose(q[k], line.at(k * DT)[0], atol=1e-12)
    np.testing.assert_allclose(v[k_stop], line.at(k_stop * DT)[1], atol=1e-12)
    assert np.abs(v[k_stop]).max() > 1e-3  # it was moving when the force came
    # Smooth: acceleration (finite difference) within the limits all through the stop.
    acc = np.diff(v, axis=0) / DT
    assert np.all(np.abs(acc) <= LIMITS.acceleration * (1 + 1e-3))
    # Braking ends at zero velocity, then holds still.
    k_rest = k_stop + int(np.ceil(move.stop_duration / DT)) + 1
    assert move.stop_duration > 0 and k_rest < steps
    np.testing.assert_array_equal(v[k_rest:], 0.0)
    np.testing.assert_array_equal(q[k_rest:], np.broadcast_to(q[k_rest], q[k_rest:].shape))
    # It stopped short of the goal, near where contact happened.
    z = [KIN.fk(qk)[2, 3] for qk in (q[k_stop], q[-1], line.q_goal)]
    assert z[2] < z[1] - 0.02 and abs(z[1] - z[0]) < 0.005


def test_stays_stopped_when_the_force_goes_away() -> None:
    move = GuardedMove(approach(), force_exceeds(5.0), LIMITS)
    move.update(0.0, wrench(0.0, 0.0))
    assert move.update(0.4, wrench(20.0, 0.4)).status is MotionStatus.STOPPED
    step = move.update(3.0, wrench(0.0, 3.0))
    assert step.status is MotionStatus.STOPPED
    np.testing.assert_array_equal(step.v, 0.0)


def test_move_without_contact_is_done_at_the_goal() -> None:
    traj = JointTrajectory.plan(q_ready, q_ready + np.array([0.2, -0.1, 0.0, 0.1, 0.0, 0.1, 0.3]), LIMITS)
    move = GuardedMove(traj, force_exceeds(5.0), LIMITS)
    assert move.update(0.5 * traj.duration, wrench(1.0, 0.0)).status is MotionStatus.RUNNING
    assert move.update(0.6 * traj.duration, None).status is MotionStatus.RUNNING  # dropped reading
    step = move.update(traj.duration, wrench(0.0, 0.0))
    assert step.status is MotionStatus.DONE
    np.testing.assert_allclose(step.q, traj.q_goal, atol=1e-9)
    np.testing.assert_array_equal(step.v, 0.0)
    assert move.update(traj.duration + 1.0, wrench(50.0, 0.0)).status is MotionStatus.DONE


def test_non_finite_force_stops_fail_safe() -> None:
    move = GuardedMove(approach(), force_exceeds(5.0), LIMITS)
    assert move.update(0.5, wrench(float("nan"), 0.5)).status is MotionStatus.STOPPED
    assert not force_exceeds(5.0)(wrench(4.9, 0.0))
    assert force_exceeds(-1.0, axis=0)(Wrench(np.array([-0.5, 0, 0]), np.zeros(3), "w", 0.0))
    with pytest.raises(MotionError):
        force_exceeds(1.0, axis=3)


def test_cartesian_offset_is_in_the_world_frame() -> None:
    X = make_pose([0.5, 0.1, 0.3], rotz(0.2) @ np.diag([1.0, -1.0, -1.0]))
    Y = cartesian_offset(X, dx=0.01, dy=-0.002, dz=0.003, dyaw=0.1)
    np.testing.assert_allclose(Y[:3, 3], [0.51, 0.098, 0.303], atol=1e-15)
    np.testing.assert_allclose(Y[:3, :3], rotz(0.1) @ X[:3, :3], atol=1e-15)
    np.testing.assert_array_equal(cartesian_offset(X), X)
    with pytest.raises(MotionError):
        cartesian_offset(np.eye(3), 0.1)
