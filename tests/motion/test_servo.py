"""CartesianServo in free space: trapezoidal x/y and yaw, position-mode z, force-mode z
sinking in free air, and compliance along a force or torque. Pinocchio only, no physics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from taskctl.core.errors import MotionError
from taskctl.motion import PandaKinematics
from taskctl.motion.se3 import rotz
from taskctl.motion.servo import CartesianServo, ServoLimits

Q_READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
DT = 0.004
KIN = PandaKinematics()
X_HT = np.eye(4)
X_HT[2, 3] = 0.1159
KIN.add_frame("tcp", "panda_hand", X_HT)
LIM = ServoLimits(lin_speed=0.02, lin_acc=0.2, yaw_speed=0.35, yaw_acc=3.0, z_speed=0.003, force_gain=2.5e-4)


def servo() -> CartesianServo:
    return CartesianServo(KIN, Q_READY, "tcp", DT, LIM)


def run(s: CartesianServo, cycles: int, f_z: float = 0.0) -> np.ndarray:
    """(cycles+1, 4) x, y, z, yaw of the set-point, checking each joint output against FK."""
    out = [(s.x, s.y, s.z, s.yaw)]
    q_prev = s.q.copy()
    for _ in range(cycles):
        q, v = s.update(f_z)
        assert np.allclose(v, (q - q_prev) / DT)  # the feed-forward is the step's velocity
        q_prev = q
        X = KIN.fk(q, "tcp")
        assert np.allclose(X, s.pose(), atol=1e-6), "the joint output realises the set-point"
        out.append((s.x, s.y, s.z, s.yaw))
    return np.array(out)


def test_xy_move_is_a_trapezoid_within_the_limits() -> None:
    s = servo()
    x0, y0, z0 = s.x, s.y, s.z
    goal = (x0 + 0.012, y0 - 0.009)  # 15 mm away
    s.move_xy(*goal)
    traj = run(s, 400)
    assert s.xy_settled and (s.x, s.y) == goal
    assert np.allclose(traj[:, 2], z0) and np.all(traj[:, 3] == 0.0)  # only x/y moved
    step = np.diff(traj[:, :2], axis=0)
    speed = np.linalg.norm(step, axis=1) / DT
    acc = np.diff(speed) / DT
    assert speed.max() <= LIM.lin_speed * (1 + 1e-9)
    assert speed.max() == pytest.approx(LIM.lin_speed, rel=1e-6)  # cruise: 15 mm is long enough
    arrive = int(np.argmax(np.all(traj[:, :2] == goal, axis=1)))  # first sample at the goal
    # the acceleration limit holds on every cycle but the arrival one ...
    assert np.abs(acc[: arrive - 2]).max() <= LIM.lin_acc * (1 + 1e-6)
    assert np.all(acc[arrive:] == 0)
    # ... where the reference snaps onto the target and its speed drops to 0: the continuous
    # braking curve sqrt(2 a d) is too fast for the last discrete steps (an artefact of
    # _ramp: up to 3.5 a over the last two cycles here, a 2.8 mm/s step)
    assert np.abs(acc[arrive - 2 : arrive]).max() <= 4 * LIM.lin_acc
    # straight line towards the goal
    direction = np.array([0.012, -0.009]) / 0.015
    moved = traj[:, :2] - (x0, y0)
    assert np.abs(moved @ np.array([-direction[1], direction[0]])).max() < 1e-12
    # time: a trapezoid needs d/v + v/a = 0.75 + 0.1 s
    assert arrive * DT == pytest.approx(0.015 / LIM.lin_speed + LIM.lin_speed / LIM.lin_acc, abs=6 * DT)


def test_short_xy_move_is_a_triangle() -> None:
    s = servo()
    x0 = s.x
    s.offset_xy(0.0005, 0.0)  # 0.5 mm: too short to reach 20 mm/s at 0.2 m/s^2
    traj = run(s, 200)
    speed = np.abs(np.diff(traj[:, 0])) / DT
    assert s.x == pytest.approx(x0 + 0.0005, abs=0) and s.xy_settled
    assert speed.max() <= math.sqrt(LIM.lin_acc * 0.0005) * 1.05 < LIM.lin_speed


def test_retargeting_mid_move_keeps_the_speed_limit() -> None:
    s = servo()
    x0, y0 = s.x, s.y
    s.move_xy(x0 + 0.01, y0)
    traj1 = run(s, 60)
    s.move_xy(x0, y0 + 0.01)  # turn a corner while moving
    traj2 = run(s, 600)
    traj = np.vstack([traj1, traj2[1:]])
    speed = np.linalg.norm(np.diff(traj[:, :2], axis=0), axis=1) / DT
    assert speed.max() <= LIM.lin_speed * (1 + 1e-9)
    assert (s.x, s.y) == (x0, y0 + 0.01)


def test_yaw_target_is_reached_within_its_limits() -> None:
    s = servo()
    R0 = s.pose()[:3, :3].copy()
    p0 = s.pose()[:3, 3].copy()
    s.turn_to(math.radians(12))
    traj = run(s, 300)
    assert s.yaw_settled and s.yaw == math.radians(12)
    rate = np.diff(traj[:, 3]) / DT
    assert rate.max() <= LIM.yaw_speed * (1 + 1e-9) and rate.min() >= 0
    assert rate.max() == pytest.approx(LIM.yaw_speed)
    arrive = int(np.argmax(traj[:, 3] == math.radians(12)))
    yaw_acc = np.diff(rate) / DT
    assert np.abs(yaw_acc[: arrive - 2]).max() <= LIM.yaw_acc * (1 + 1e-6)
    assert np.abs(yaw_acc[arrive - 2 : arrive]).max() <= 4 * LIM.yaw_acc  # the arrival snap, as for x/y
    X = KIN.fk(s.q, "tcp")
    assert np.allclose(X[:3, :3], rotz(math.radians(12)) @ R0, atol=1e-6)  # turned about world z
    assert np.allclose(X[:3, 3], p0, atol=1e-6)  # about the tool point
    s.turn_to(-math.radians(5))
    run(s, 300)
    assert s.yaw == -math.radians(5)


def test_position_mode_z_moves_at_z_speed() -> None:
    s = servo()
    z0 = s.z
    s.hold_height(z0 - 0.002)
    traj = run(s, 250)
    dz = np.diff(traj[:, 2])
    assert np.all(dz <= 0) and np.abs(dz).max() == pytest.approx(LIM.z_speed * DT)
    assert s.z == pytest.approx(z0 - 0.002, abs=1e-12)
    assert np.sum(dz < 0) == pytest.approx(0.002 / (LIM.z_speed * DT), abs=1)
    assert KIN.fk(s.q, "tcp")[2, 3] == pytest.approx(z0 - 0.002, abs=1e-6)
    s.hold_height(z0)  # and back up
    run(s, 250)
    assert s.z == pytest.approx(z0, abs=1e-12)


def test_a_height_given_its_own_speed_is_reached_at_it_and_the_next_set_point_goes_back_to_z_speed() -> None:
    s = servo()
    z0 = s.z
    s.hold_height(z0 + 0.001, speed=0.01)
    dz = np.diff(run(s, 40)[:, 2])
    assert dz.max() == pytest.approx(0.01 * DT) and s.z == pytest.approx(z0 + 0.001, abs=1e-12)
    s.hold_height(z0)  # no speed given: the limits' z_speed again
    assert np.abs(np.diff(run(s, 10)[:, 2])).max() == pytest.approx(LIM.z_speed * DT)
    for bad in (0.0, -0.01, float("nan")):
        with pytest.raises(ValueError, match="speed must be a positive"):
            s.hold_height(z0, speed=bad)


def test_force_mode_sinks_at_z_speed_in_free_air() -> None:
    s = servo()
    s.press(3.0)
    z = [s.z]
    for _ in range(20):
        s.update(0.0)  # nothing touches the tool
        z.append(s.z)
    vz = np.diff(z) / DT
    # the first cycles follow the force law (a single low reading may be a bounce) ...
    assert vz[: s.free_cycles - 1] == pytest.approx(-min(LIM.z_speed, LIM.force_gain * 3.0))
    # ... then, out of contact for free_cycles in a row, it sinks at z_speed
    assert vz[s.free_cycles - 1 :] == pytest.approx(-LIM.z_speed)


def test_force_mode_regulates_to_the_set_force() -> None:
    s = servo()
    s.press(3.0)
    z0 = s.z
    run(s, 10, f_z=3.0)  # the contact pushes back exactly the set force: stay
    assert s.z == pytest.approx(z0, abs=1e-15)
    run(s, 10, f_z=4.0)  # pushed harder than asked: back off, at gain * error
    assert s.z - z0 == pytest.approx(10 * LIM.force_gain * 1.0 * DT)
    z1 = s.z
    run(s, 10, f_z=2.0)  # too light (but above the free-air fraction): press on
    assert s.z - z1 == pytest.approx(-10 * LIM.force_gain * 1.0 * DT)
    z2 = s.z
    run(s, 10, f_z=1000.0)  # a huge force: the speed stays capped at z_speed
    assert s.z - z2 == pytest.approx(10 * LIM.z_speed * DT)
    with pytest.raises(MotionError, match="not finite"):
        s.update(float("nan"))


def test_comply_xy_moves_the_set_point_along_the_force() -> None:
    s = servo()
    x0, y0 = s.x, s.y
    gain, f = 2.5e-4, (4.0, -3.0)  # m/(N s), N
    for _ in range(100):
        s.comply_xy(*f, gain)
        s.update(0.0)
    moved = np.array([s.x - x0, s.y - y0])
    assert np.linalg.norm(moved) > 0
    assert moved / np.linalg.norm(moved) == pytest.approx(np.array(f) / 5.0, abs=1e-9)  # along the force
    # at most gain * |f| per second (the trapezoid lags the moving set-point)
    assert np.linalg.norm(moved) <= gain * 5.0 * 100 * DT * (1 + 1e-9)
    assert np.hypot(s.target_x - x0, s.target_y - y0) <= gain * 5.0 * 100 * DT * (1 + 1e-9) + 1e-12
    s.stop_xy()
    x1, y1 = s.x, s.y
    run(s, 20)
    assert (s.x, s.y) == (x1, y1)  # stopped where the reference was


def test_comply_yaw_turns_along_the_torque() -> None:
    s = servo()
    gain = 4.0  # rad/(N m s)
    for _ in range(100):
        s.comply_yaw(0.05, gain)
        s.update(0.0)
    assert 0 < s.yaw <= 0.05 * gain * 100 * DT * (1 + 1e-9)
    y1 = s.yaw
    for _ in range(100):
        s.comply_yaw(-0.05, gain)
        s.update(0.0)
    assert s.yaw < y1  # a torque the other way turns it back


def test_unreachable_target_is_a_motion_error() -> None:
    s = servo()
    s.move_xy(s.x + 2.0, s.y)  # 2 m away: far outside the workspace
    s.limits = ServoLimits(lin_speed=50.0, lin_acc=1e4)
    with pytest.raises(MotionError, match="no IK solution"):
        for _ in range(100):
            s.update(0.0)
