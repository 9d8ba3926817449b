"""PandaKinematics: FK against pybullet, FK/IK round trips, Jacobians, limits, tool frames."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from hw.panda import Q_READY
from hw.panda import limits as panda_limits
from taskctl.core.errors import MotionError
from taskctl.evaluation.bench_motion import gripper_down_targets, pybullet_hand_poses
from taskctl.motion import PandaKinematics
from taskctl.motion.se3 import make_pose, rotation_angle

LIMITS = panda_limits()
KIN = PandaKinematics()
X_WB = make_pose([0.1, -0.2, 0.3], rpy=[0.1, -0.2, 0.7])
KIN_BASE = PandaKinematics(X_WB=X_WB)
SETTINGS = settings(max_examples=40, deadline=None, derandomize=True)

configs = st.tuples(*[st.floats(float(lo), float(hi)) for lo, hi in zip(LIMITS.lower, LIMITS.upper, strict=True)]).map(np.array)
# Solutions on a joint limit lose a degree of freedom; the round trip asks for interior ones.
MARGIN = 0.02
interior = st.tuples(*[st.floats(float(lo) + MARGIN, float(hi) - MARGIN)
                       for lo, hi in zip(LIMITS.lower, LIMITS.upper, strict=True)]).map(np.array)
offsets = st.tuples(*[st.floats(-0.15, 0.15) for _ in range(7)]).map(np.array)


def well_conditioned(kin: PandaKinematics, q: np.ndarray) -> bool:
    return float(np.linalg.svd(kin.jacobian(q), compute_uv=False)[-1]) > 0.05


def test_reduced_model_and_limits() -> None:
    assert KIN.model.nq == 7 and KIN.model.nv == 7
    np.testing.assert_allclose(KIN.lower, [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
    np.testing.assert_allclose(KIN.upper, [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
    assert KIN.within_limits(np.array(Q_READY))


def test_fk_matches_pybullet_on_50_configs() -> None:
    rng = np.random.default_rng(1)
    qs = rng.uniform(KIN.lower, KIN.upper, size=(50, 7))
    ref = pybullet_hand_poses(qs)
    for q, X_ref in zip(qs, ref, strict=True):
        X = KIN.fk(q)
        assert np.linalg.norm(X[:3, 3] - X_ref[:3, 3]) < 1e-6
        assert rotation_angle(X[:3, :3].T @ X_ref[:3, :3]) < 1e-5


def test_base_pose_moves_every_frame() -> None:
    q = np.array(Q_READY)
    for frame in ("panda_hand", "panda_link4", "panda_grasptarget"):
        np.testing.assert_allclose(KIN_BASE.fk(q, frame), X_WB @ KIN.fk(q, frame), atol=1e-12)


@SETTINGS
@given(q=interior, dq=offsets)
def test_fk_ik_round_trip(q: np.ndarray, dq: np.ndarray) -> None:
    assume(well_conditioned(KIN_BASE, q))
    X_WT = KIN_BASE.fk(q)
    res = KIN_BASE.ik(X_WT, np.clip(q + dq, KIN.lower, KIN.upper))
    assert res.success, res
    X = KIN_BASE.fk(res.q)
    assert np.linalg.norm(X[:3, 3] - X_WT[:3, 3]) <= 1e-5
    assert rotation_angle(X[:3, :3].T @ X_WT[:3, :3]) <= 1e-4
    assert res.pos_error <= 1e-5 and res.rot_error <= 1e-4
    assert KIN_BASE.within_limits(res.q)


def test_ik_from_ready_pose_on_gripper_down_targets() -> None:
    _, targets = gripper_down_targets(KIN, 60, np.random.default_rng(3))
    ok = sum(KIN.ik(X, np.array(Q_READY)).success for X in targets)
    assert ok >= 58


def test_wrist_retry_solves_targets_yawed_half_a_turn_from_the_seed() -> None:
    q = np.array([0.193, -0.253, 0.138, -2.461, 0.354, 2.141, -2.286])  # yaw ~3.07 rad from Q_READY
    X = KIN.fk(q)
    assert not KIN.ik(X, np.array(Q_READY), retry_wrist=False).success  # joint 7 stalls at its limit
    res = KIN.ik(X, np.array(Q_READY))
    assert res.success and KIN.within_limits(res.q)
    np.testing.assert_allclose(KIN.fk(res.q)[:3, 3], X[:3, 3], atol=1e-5)


def test_ik_seeded_at_solution_converges_at_once() -> None:
    q = np.array(Q_READY)
    res = KIN.ik(KIN.fk(q), q)
    assert res.success and res.iterations == 0
    np.testing.assert_array_equal(res.q, q)


@SETTINGS
@given(q=configs, seed=configs, dx=st.floats(-1.5, 1.5))
def test_ik_respects_joint_limits(q: np.ndarray, seed: np.ndarray, dx: float) -> None:
    X = KIN.fk(q)
    X[0, 3] += dx  # often unreachable: the solver must still stay inside the limits
    res = KIN.ik(X, seed, max_iter=30)
    assert np.all(res.q >= KIN.lower) and np.all(res.q <= KIN.upper)
    if not res.success:
        assert res.pos_error > 1e-5 or res.rot_error > 1e-4


def test_ik_unreachable_target_fails_cleanly() -> None:
    res = KIN.ik(make_pose([2.0, 0.0, 0.5], rpy=[np.pi, 0, 0]), np.array(Q_READY))
    assert not res.success and res.pos_error > 0.5
    assert KIN.within_limits(res.q)


def test_ik_seed_outside_limits_is_clamped() -> None:
    q = np.array(Q_READY)
    seed = q.copy()
    seed[3] = 0.5  # above joint 4's upper limit
    res = KIN.ik(KIN.fk(q), seed)
    assert res.success and KIN.within_limits(res.q)


def test_posture_term_moves_in_the_nullspace_only() -> None:
    q = np.array(Q_READY)
    posture = q + np.array([0.3, 0.0, 0.3, 0.0, -0.3, 0.0, 0.0])
    X = KIN.fk(q)
    res = KIN.ik(X, q, q_posture=posture, posture_gain=0.5)
    assert res.success and res.iterations >= 1
    assert np.linalg.norm(res.q - posture) < np.linalg.norm(q - posture) - 1e-3
    assert res.pos_error <= 1e-5 and res.rot_error <= 1e-4


@SETTINGS
@given(q=configs)
def test_jacobian_matches_finite_differences(q: np.ndarray) -> None:
    h = 1e-6
    X0 = KIN_BASE.fk(q, "panda_grasptarget")
    J_fd = np.empty((6, 7))
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = h
        Xp, Xm = KIN_BASE.fk(q + dq, "panda_grasptarget"), KIN_BASE.fk(q - dq, "panda_grasptarget")
        J_fd[:3, j] = (Xp[:3, 3] - Xm[:3, 3]) / (2 * h)
        J_fd[3:, j] = pin.log3(Xp[:3, :3] @ Xm[:3, :3].T) / (2 * h)
    J = KIN_BASE.jacobian(q, "panda_grasptarget", "world_aligned")
    np.testing.assert_allclose(J, J_fd, atol=1e-6)
    R = X0[:3, :3]
    J_local = KIN_BASE.jacobian(q, "panda_grasptarget", "local")
    np.testing.assert_allclose(J_local, np.vstack((R.T @ J_fd[:3], R.T @ J_fd[3:])), atol=1e-6)


def test_add_frame_tool_pose_and_ik() -> None:
    kin = PandaKinematics()
    X_HG = make_pose([0.01, 0.0, 0.12], rpy=[0.0, 0.0, 0.4])
    kin.add_frame("gear_centre", "panda_hand", X_HG)
    rng = np.random.default_rng(5)
    for q in rng.uniform(kin.lower, kin.upper, size=(10, 7)):
        np.testing.assert_allclose(kin.fk(q, "gear_centre"), kin.fk(q, "panda_hand") @ X_HG, atol=1e-12)
    q = np.array(Q_READY) + 0.1
    res = kin.ik(kin.fk(q, "gear_centre"), np.array(Q_READY), "gear_centre")
    assert res.success
    np.testing.assert_allclose(kin.fk(res.q, "gear_centre")[:3, 3], kin.fk(q, "gear_centre")[:3, 3], atol=1e-5)
    with pytest.raises(MotionError, match="already exists"):
        kin.add_frame("gear_centre")
    with pytest.raises(MotionError, match="unknown frame"):
        kin.add_frame("x", "no_such_frame")


@pytest.mark.parametrize(
    "call",
    [
        lambda: KIN.fk(np.zeros(6)),
        lambda: KIN.fk(np.full(7, np.nan)),
        lambda: KIN.fk(np.zeros(7), "nope"),
        lambda: KIN.jacobian(np.zeros(7), "panda_hand", "world"),  # type: ignore[arg-type]
        lambda: KIN.ik(np.eye(3), np.zeros(7)),
        lambda: PandaKinematics(X_WB=np.eye(3)),
    ],
)
def test_invalid_input_raises_motion_error(call) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(MotionError):
        call()


def test_fk_returns_the_callers_copy_and_follows_q_and_the_frame() -> None:
    kin = PandaKinematics()
    q = np.array(Q_READY, dtype=float)
    X = kin.fk(q)
    X[0, 3] = 99.0  # the caller's copy: the next answer is untouched
    again = kin.fk(q.copy())
    assert again[0, 3] != 99.0 and np.array_equal(again, kin.fk(q))
    q2 = q.copy()
    q2[0] += 1e-6
    assert not np.array_equal(kin.fk(q2), again)
    kin.add_frame("tcp_test", "panda_hand", make_pose([0, 0, 0.1]))
    tcp = kin.fk(q2, "tcp_test")
    assert tcp[:3, 3] == pytest.approx(kin.fk(q2)[:3, 3] + kin.fk(q2)[:3, 2] * 0.1)


def test_fk_cache_gives_the_computed_pose_and_never_a_stale_or_shared_one(monkeypatch: pytest.MonkeyPatch) -> None:
    kin = PandaKinematics()
    q = np.array(Q_READY)
    first = kin.fk(q, "panda_hand")
    calls: list[int] = []
    real = pin.forwardKinematics
    monkeypatch.setattr(pin, "forwardKinematics", lambda *a: (calls.append(1), real(*a))[1])
    again = kin.fk(q.copy(), "panda_hand")  # the same angles: no new Pinocchio call, an equal new array
    assert not calls and np.array_equal(again, first) and again is not first
    again[0, 3] += 1.0  # a caller writing into its pose does not reach the cache
    assert np.array_equal(kin.fk(q, "panda_hand"), first)
    q2 = q.copy()
    q2[3] += 1e-12  # any change of the angles is computed anew
    assert not np.array_equal(kin.fk(q2, "panda_hand"), first) and len(calls) == 1
    kin.fk(q2, "panda_link8")  # each frame keeps its own
    assert len(calls) == 2
    kin.add_frame("cached_tool", "panda_hand", np.eye(4))  # a new frame clears the cache
    kin.fk(q2, "panda_hand")
    assert len(calls) == 3
    with pytest.raises(MotionError):  # a bad q is refused, also after a good one was cached
        kin.fk(np.full(7, np.nan))
    with pytest.raises(MotionError):
        kin.fk(q.reshape(7, 1))
