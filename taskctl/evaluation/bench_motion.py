"""Motion-library benchmark: FK accuracy against pybullet, IK success and speed, Ruckig and
Cartesian-line planning time. Timings are wall-clock medians on this machine (ms)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import ruckig
from numpy.typing import NDArray

from hw import panda
from taskctl.motion.kinematics import PandaKinematics
from taskctl.motion.se3 import make_pose, rotation_angle
from taskctl.motion.trajectory import CartesianLine, JointTrajectory

#: Workspace of the IK targets (hand flange, world = robot base): x, y, z ranges (m).
IK_BOX = ((0.3, 0.7), (-0.3, 0.3), (0.05, 0.4))
IK_REPEATS = 3  # solves per IK target; the fastest is kept
HAND_LINK = 8  # pybullet link index of panda_hand (a link's index is its joint's index)


def pybullet_hand_poses(qs: NDArray[np.float64]) -> NDArray[np.float64]:
    """X_WH of ``panda_hand`` from pybullet (DIRECT, own client) for each row of qs, shape (n, 4, 4)."""
    import pybullet as p


    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(panda.urdf_path(), useFixedBase=True, physicsClientId=cid)
        out = np.empty((len(qs), 4, 4))
        for i, q in enumerate(qs):
            for j, angle in enumerate(q):
                p.resetJointState(body, j, float(angle), physicsClientId=cid)
            state = p.getLinkState(body, HAND_LINK, computeForwardKinematics=True, physicsClientId=cid)
            out[i] = make_pose(state[4], quat_xyzw=state[5])
        return out
    finally:
        p.disconnect(physicsClientId=cid)


def gripper_down_targets(kin: PandaKinematics, n: int, rng: np.random.Generator,
                         max_tilt_deg: float = 20.0) -> tuple[NDArray[np.float64], list[NDArray[np.float64]]]:
    """n reachable hand poses inside :data:`IK_BOX` with the hand's z axis within
    ``max_tilt_deg`` of straight down: configurations are sampled (elbow up, wrist pitch
    set to keep the hand roughly level, joint 7 over its whole range) and kept when their
    FK fits, so every target has a known solution."""
    lo = np.array([-1.2, -1.0, -0.4, -3.0, -0.4, -0.25, kin.lower[6]])
    hi = np.array([1.2, 1.5, 0.4, -0.3, 0.4, 0.25, kin.upper[6]])
    cos_tilt = np.cos(np.radians(max_tilt_deg))
    qs: list[NDArray[np.float64]] = []
    targets: list[NDArray[np.float64]] = []
    while len(targets) < n:
        q = rng.uniform(lo, hi)
        q[5] += q[1] - q[3]  # joint 6 compensates shoulder and elbow pitch: hand roughly down
        q = np.clip(q, kin.lower, kin.upper)
        X = kin.fk(q)
        p, z_axis = X[:3, 3], X[:3, 2]
        inside = all(a <= x <= b for x, (a, b) in zip(p, IK_BOX, strict=True))
        if inside and -z_axis[2] >= cos_tilt:
            qs.append(q)
            targets.append(X)
    return np.array(qs), targets


def bench_kinematics(n: int = 1000, seed: int = 0) -> dict[str, Any]:
    """FK error vs pybullet, IK success / median / p99, Ruckig and CartesianLine plan times."""
    rng = np.random.default_rng(seed)
    kin = PandaKinematics()
    limits = panda.limits()
    q_ready = np.array(panda.Q_READY)

    qs = rng.uniform(kin.lower, kin.upper, size=(n, kin.dof))
    ref = pybullet_hand_poses(qs)
    fk_pos = fk_rot = 0.0
    for q, X_ref in zip(qs, ref, strict=True):
        X = kin.fk(q)
        fk_pos = max(fk_pos, float(np.linalg.norm(X[:3, 3] - X_ref[:3, 3])))
        fk_rot = max(fk_rot, rotation_angle(X[:3, :3].T @ X_ref[:3, :3]))

    _, targets = gripper_down_targets(kin, n, rng)
    ik_ms, ik_iters, ok = [], [], 0
    for X in targets:
        # the best of IK_REPEATS solves per target: the solver is deterministic, so the
        # spread between repeats is only other load on the machine (timeit's convention)
        best_ms = float("inf")
        for _ in range(IK_REPEATS):
            t0 = time.perf_counter()
            res = kin.ik(X, q_ready)
            best_ms = min(best_ms, (time.perf_counter() - t0) * 1e3)
        ik_ms.append(best_ms)
        ik_iters.append(res.iterations)
        ok += res.success

    # Ruckig's own computation (what a controller pays per replanning), and our whole plan():
    # input checks plus the dense limit check of the sampled path.
    calc_ms, plan_ms = [], []
    for _ in range(n):
        q0, q1 = rng.uniform(limits.lower, limits.upper, size=(2, kin.dof))
        inp = ruckig.InputParameter(kin.dof)
        inp.current_position, inp.target_position = q0.tolist(), q1.tolist()
        inp.max_velocity, inp.max_acceleration = limits.velocity.tolist(), limits.acceleration.tolist()
        inp.max_jerk = limits.jerk.tolist()
        otg, traj = ruckig.Ruckig(kin.dof), ruckig.Trajectory(kin.dof)
        t0 = time.perf_counter()
        otg.calculate(inp, traj)
        calc_ms.append((time.perf_counter() - t0) * 1e3)
        t0 = time.perf_counter()
        JointTrajectory.plan(q0, q1, limits)
        plan_ms.append((time.perf_counter() - t0) * 1e3)

    X_start = kin.fk(q_ready)
    X_goal = X_start.copy()
    X_goal[:3, 3] += (0.2, 0.0, 0.0)
    line_ms = []
    for _ in range(5):
        t0 = time.perf_counter()
        line = CartesianLine.plan(kin, q_ready, X_goal, limits)
        line_ms.append((time.perf_counter() - t0) * 1e3)

    return {
        "n": n,
        "seed": seed,
        "fk_max_error_m": fk_pos,
        "fk_max_error_rad": fk_rot,
        "ik_success_rate": ok / len(targets),
        "ik_median_ms": float(np.median(ik_ms)),
        "ik_p99_ms": float(np.percentile(ik_ms, 99)),
        "ik_median_iterations": float(np.median(ik_iters)),
        "ruckig_median_ms": float(np.median(calc_ms)),
        "joint_plan_median_ms": float(np.median(plan_ms)),
        "cartesian_line_20cm_ms": float(np.median(line_ms)),
        "cartesian_line_20cm_duration_s": line.duration,
        "cartesian_line_20cm_samples": len(line.times),
    }
