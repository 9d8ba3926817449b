"""Ruckig joint trajectories, Cartesian lines and online servoing: limits, endpoints, errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest
import ruckig
from hypothesis import given, settings
from hypothesis import strategies as st

from hw.panda import Q_READY
from hw.panda import limits as panda_limits
from taskctl.core.errors import MotionError
from taskctl.motion import (
    CartesianLine,
    JointTrajectory,
    PandaKinematics,
    ServoTarget,
    scaled,
)
from taskctl.motion.se3 import make_pose, rotation_angle, rotz
from taskctl.motion.trajectory import ruckig_finished

LIMITS = panda_limits()
KIN = PandaKinematics()
TOL = 1 + 1e-6
q_ready = np.array(Q_READY)

configs = st.tuples(*[st.floats(float(lo), float(hi)) for lo, hi in zip(LIMITS.lower, LIMITS.upper, strict=True)]).map(np.array)
fractions = st.tuples(*[st.floats(-0.5, 0.5) for _ in range(7)]).map(np.array)


def sample(traj: JointTrajectory, dt: float = 0.001) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ts = np.append(np.arange(0.0, traj.duration, dt), traj.duration)
    q, v, a = zip(*(traj.at(t) for t in ts), strict=True)
    return np.array(q), np.array(v), np.array(a)


def assert_within_limits(q: np.ndarray, v: np.ndarray, a: np.ndarray | None = None) -> None:
    assert np.all(q >= LIMITS.lower - 1e-9) and np.all(q <= LIMITS.upper + 1e-9)
    assert np.all(np.abs(v) <= LIMITS.velocity * TOL)
    if a is not None:
        assert np.all(np.abs(a) <= LIMITS.acceleration * TOL)


def test_panda_limits_are_the_published_ones() -> None:
    np.testing.assert_allclose(LIMITS.velocity, [2.175] * 4 + [2.61] * 3)
    np.testing.assert_allclose(LIMITS.acceleration, [15, 7.5, 10, 12.5, 15, 20, 20])
    np.testing.assert_allclose(LIMITS.jerk, [7500, 3750, 5000, 6250, 7500, 10000, 10000])
    np.testing.assert_allclose(LIMITS.effort, [87] * 4 + [12] * 3)
    assert panda_limits().velocity is not LIMITS.velocity  # fresh arrays each call


@settings(max_examples=25, deadline=None, derandomize=True)
@given(q0=configs, q1=configs, v_frac=fractions)
def test_joint_trajectory_respects_limits_and_reaches_target(q0: np.ndarray, q1: np.ndarray, v_frac: np.ndarray) -> None:
    v0 = v_frac * LIMITS.velocity
    try:
        traj = JointTrajectory.plan(q0, q1, LIMITS, v0=v0)
    except MotionError as exc:  # braking from v0 may overshoot a limit: refused, never violated
        assert "outside its limits" in str(exc)
        traj = JointTrajectory.plan(q0, q1, LIMITS)
        v0 = np.zeros(7)
    q, v, a = sample(traj)
    assert_within_limits(q, v, a)
    np.testing.assert_allclose(q[0], q0, atol=1e-12)
    np.testing.assert_allclose(v[0], v0, atol=1e-12)
    np.testing.assert_allclose(q[-1], q1, atol=1e-9)
    np.testing.assert_allclose(v[-1], 0.0, atol=1e-9)
    np.testing.assert_allclose(traj.at(traj.duration + 5.0)[0], q1, atol=1e-9)
    np.testing.assert_allclose(traj.at(-1.0)[0], q0, atol=1e-12)


def test_speed_scale_stretches_time_exactly() -> None:
    q1 = q_ready + np.array([0.5, -0.3, 0.4, 0.6, -0.5, 0.3, 1.0])
    fast = JointTrajectory.plan(q_ready, q1, LIMITS)
    slow_limits = scaled(LIMITS, 0.5)
    np.testing.assert_allclose(slow_limits.velocity, LIMITS.velocity * 0.5)
    np.testing.assert_allclose(slow_limits.acceleration, LIMITS.acceleration * 0.25)
    np.testing.assert_allclose(slow_limits.jerk, LIMITS.jerk * 0.125)
    np.testing.assert_array_equal(slow_limits.lower, LIMITS.lower)
    slow = JointTrajectory.plan(q_ready, q1, slow_limits)
    assert slow.duration == pytest.approx(2.0 * fast.duration, rel=1e-6)
    np.testing.assert_allclose(slow.at(slow.duration * 0.3)[0], fast.at(fast.duration * 0.3)[0], atol=1e-6)
    for bad in (0.0, -0.1, 1.5, float("nan")):
        with pytest.raises(MotionError, match="speed_scale"):
            scaled(LIMITS, bad)


def test_joint_trajectory_rejects_invalid_input() -> None:
    above = q_ready.copy()
    above[3] = 0.1
    cases = [
        dict(q0=above, q1=q_ready),
        dict(q0=q_ready, q1=above),
        dict(q0=q_ready[:6], q1=q_ready),
        dict(q0=np.full(7, np.nan), q1=q_ready),
        dict(q0=q_ready, q1=q_ready, v0=LIMITS.velocity * 1.1),
        dict(q0=q_ready, q1=q_ready, a0=LIMITS.acceleration * 2),
    ]
    for kw in cases:
        with pytest.raises(MotionError):
            JointTrajectory.plan(limits=LIMITS, **kw)
    bad_limits = dataclasses.replace(LIMITS, velocity=np.zeros(7))
    with pytest.raises(MotionError, match="velocity"):
        JointTrajectory.plan(q_ready, q_ready, bad_limits)
    near = q_ready.copy()
    near[0] = LIMITS.upper[0] - 0.01
    v0 = np.zeros(7)
    v0[0] = 2.0  # braking distance 0.13 rad > 0.01 rad left
    with pytest.raises(MotionError, match="outside its limits"):
        JointTrajectory.plan(near, near, LIMITS, v0=v0)


def line_error(kin: PandaKinematics, line: CartesianLine, dt: float = 0.001) -> tuple[float, float, np.ndarray]:
    """Max distance from the segment (m), max orientation error vs slerp (rad), sampled velocities."""
    p0, p1 = line.X_WS[:3, 3], line.X_WT[:3, 3]
    R0, R1 = line.X_WS[:3, :3], line.X_WT[:3, :3]
    w0 = pin.log3(R0.T @ R1)
    length = np.linalg.norm(p1 - p0)
    u = (p1 - p0) / length
    dist = rot = 0.0
    vs = []
    for t in np.append(np.arange(0.0, line.duration, dt), line.duration):
        q, v = line.at(t)
        vs.append(v)
        X = kin.fk(q, line.frame)
        d = X[:3, 3] - p0
        s = float(d @ u)
        assert -1e-6 <= s <= length + 1e-6  # within the segment, not beyond its ends
        dist = max(dist, float(np.linalg.norm(d - s * u)))
        rot = max(rot, rotation_angle((R0 @ pin.exp3(s / length * w0)).T @ X[:3, :3]))
    return dist, rot, np.array(vs)


def test_cartesian_line_stays_on_line_within_joint_limits() -> None:
    X_start = KIN.fk(q_ready)
    X_goal = make_pose(X_start[:3, 3] + [0.1, 0.12, -0.15], rotz(0.4) @ X_start[:3, :3])
    line = CartesianLine.plan(KIN, q_ready, X_goal, LIMITS)
    dist, rot, v = line_error(KIN, line)
    assert dist < 1e-6 and rot < 1e-6
    assert np.all(np.abs(v) <= LIMITS.velocity * TOL)
    np.testing.assert_allclose(line.at(0.0)[0], q_ready, atol=1e-12)
    X_end = KIN.fk(line.at(line.duration + 1.0)[0])
    assert np.linalg.norm(X_end[:3, 3] - X_goal[:3, 3]) < 1e-6
    assert rotation_angle(X_end[:3, :3].T @ X_goal[:3, :3]) < 1e-6
    np.testing.assert_array_equal(line.at(line.duration)[1], np.zeros(7))
    # Cartesian limits are honoured: 0.22 m at <= 0.1 m/s takes at least 2.2 s.
    assert line.duration >= np.linalg.norm(X_goal[:3, 3] - X_start[:3, 3]) / 0.1


def test_fast_cartesian_line_is_slowed_to_the_joint_limits() -> None:
    kin = PandaKinematics()
    kin.add_frame("tool", "panda_hand", make_pose([0.0, 0.0, 0.1]))
    X_start = kin.fk(q_ready, "tool")
    X_goal = X_start.copy()
    X_goal[:3, 3] += [0.3, 0.0, -0.2]
    line = CartesianLine.plan(kin, q_ready, X_goal, LIMITS, frame="tool", max_lin_speed=3.0,
                              max_lin_acc=30.0, max_lin_jerk=300.0)
    assert line.slowdown > 1.0
    dist, _, v = line_error(kin, line)
    assert dist < 1e-6
    assert np.all(np.abs(v) <= LIMITS.velocity * TOL)
    acc = np.diff(line.v_path, axis=0) / np.diff(line.times)[:, None]
    assert np.all(np.abs(acc) <= LIMITS.acceleration * TOL)


def test_cartesian_line_errors() -> None:
    X_far = make_pose([1.5, 0.0, 0.4], rpy=[np.pi, 0.0, 0.0])
    with pytest.raises(MotionError, match=r"1500\.0.*not reachable"):
        CartesianLine.plan(KIN, q_ready, X_far, LIMITS)
    with pytest.raises(MotionError, match="max_lin_speed"):
        CartesianLine.plan(KIN, q_ready, KIN.fk(q_ready), LIMITS, max_lin_speed=0.0)
    with pytest.raises(MotionError, match="dt"):
        CartesianLine.plan(KIN, q_ready, KIN.fk(q_ready), LIMITS, dt=-1.0)
    with pytest.raises(MotionError, match="4x4"):
        CartesianLine.plan(KIN, q_ready, np.eye(3), LIMITS)


def test_zero_length_line_holds_the_start() -> None:
    line = CartesianLine.plan(KIN, q_ready, KIN.fk(q_ready), LIMITS)
    assert line.duration == 0.0
    q, v = line.at(0.3)
    np.testing.assert_array_equal(q, q_ready)
    np.testing.assert_array_equal(v, np.zeros(7))


def test_servo_target_follows_a_moving_target_within_limits() -> None:
    dt = 0.004
    servo = ServoTarget(q_ready, LIMITS, dt=dt)
    goal_a = q_ready + np.array([0.3, 0.2, 0.0, 0.2, 0.0, -0.2, 0.5])
    goal_b = q_ready + np.array([-0.2, 0.1, 0.1, 0.1, 0.2, 0.0, -0.3])
    servo.set_target(goal_a)
    qs, vs, finished = [], [], False
    for k in range(2000):
        if k == 60:
            servo.set_target(goal_b)  # retarget mid-motion: stays jerk-limited
        q, v, finished = servo.step()
        qs.append(q)
        vs.append(v)
        _, _, a = servo.state
        assert np.all(np.abs(a) <= LIMITS.acceleration * TOL)
        if finished and k > 60:
            break
    assert finished
    q_arr, v_arr = np.array(qs), np.array(vs)
    assert_within_limits(q_arr, v_arr)
    np.testing.assert_allclose(q_arr[-1], goal_b, atol=1e-9)
    np.testing.assert_allclose(v_arr[-1], 0.0, atol=1e-9)
    q, v, finished = servo.step(0.001)  # at rest: stays finished, any period
    assert finished
    np.testing.assert_allclose(q, goal_b, atol=1e-9)


def test_servo_target_rejects_bad_targets() -> None:
    servo = ServoTarget(q_ready, LIMITS)
    bad = q_ready.copy()
    bad[5] = 4.0
    with pytest.raises(MotionError, match=r"target\[5\]"):
        servo.set_target(bad)
    with pytest.raises(MotionError):
        servo.set_target(np.zeros(3))
    with pytest.raises(MotionError, match="dt"):
        ServoTarget(q_ready, LIMITS, dt=0.0)


def test_ruckig_results_map_to_running_done_or_error() -> None:
    assert ruckig_finished(ruckig.Result.Working, "x") is False
    assert ruckig_finished(ruckig.Result.Finished, "x") is True
    for bad in (ruckig.Result.Error, ruckig.Result.ErrorInvalidInput, ruckig.Result.ErrorExecutionTimeCalculation):
        with pytest.raises(MotionError, match=f"plan step: Ruckig failed with {bad.name}"):
            ruckig_finished(bad, "plan step")
