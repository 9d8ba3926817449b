"""Franka arm kinematics with Pinocchio: FK, frame Jacobians, tool frames and IK.

The Pinocchio model is built once from the robot description's URDF (:mod:`hw.robots`: the
Panda by default, or the FR3) and reduced to the 7 arm joints (the fingers are locked at
zero); it holds that robot's published joint limits. Frame names default to the
description's hand link (``panda_hand``, ``fr3_hand``). Every pose in and out is in the world frame W:
``X_WF = X_WB @ X_BF`` with ``X_WB`` the robot base (``panda_link0``) in the world. ``q`` is
the 7-vector of arm joint angles (rad).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from hw import robots
from taskctl.core.errors import MotionError
from taskctl.motion.se3 import inverse

Reference = Literal["world_aligned", "local"]
_REFERENCE = {"world_aligned": pin.LOCAL_WORLD_ALIGNED, "local": pin.LOCAL}
_EYE6 = np.eye(6)  # read only: the IK's damping term (one solve per control cycle when servoing)
_EYE6.flags.writeable = False


@dataclass(frozen=True)
class IKResult:
    """Outcome of :meth:`PandaKinematics.ik`: errors are the final position (m) and angle (rad)."""

    q: NDArray[np.float64]
    success: bool
    iterations: int
    pos_error: float
    rot_error: float


class PandaKinematics:
    """FK, Jacobians and IK of the Panda's 7 arm joints, in the world frame.

    ``model`` is constant after construction except for :meth:`add_frame`; ``data`` is the
    scratch space every call writes into (one instance is not thread safe).
    """

    dof = 7
    #: IK gives up after this many iterations without a 1 % gain in error.
    STALL_ITERATIONS = 20
    #: damping = 1e-4 + DAMPING_GAIN * |e|^2 (see :meth:`ik`)
    DAMPING_GAIN = 0.3

    def __init__(self, X_WB: ArrayLike | None = None, urdf_path: str | None = None,
                 robot: robots.RobotDescription = robots.PANDA) -> None:
        path = urdf_path or robot.urdf_path()
        full = pin.buildModelFromUrdf(path)
        locked = [full.getJointId(name) for name in robot.finger_joints]
        self.model: pin.Model = pin.buildReducedModel(full, locked, pin.neutral(full))
        names = tuple(self.model.names[1:])
        if names != robot.arm_joints:
            raise MotionError(f"{path}: expected arm joints {robot.arm_joints}, the reduced model has {names}")
        self.robot = robot
        #: the hand flange frame (the description's hand link): the default frame of every call
        self.hand = robot.hand_link
        limits = robot.limits() if urdf_path is None else dataclasses.replace(robot, _urdf=lambda: path).limits()
        self.model.lowerPositionLimit = limits.lower.copy()
        self.model.upperPositionLimit = limits.upper.copy()
        self.lower: NDArray[np.float64] = limits.lower.copy()
        self.upper: NDArray[np.float64] = limits.upper.copy()
        self.data: pin.Data = self.model.createData()
        self._frame_ids: dict[str, int] = {}  # frames are only ever added, so a name keeps its id
        self._fk_cache: dict[int, tuple[bytes, NDArray[np.float64]]] = {}  # frame id -> (q's bytes, X_WF)
        X = np.eye(4) if X_WB is None else np.asarray(X_WB, dtype=float)
        if X.shape != (4, 4) or not np.all(np.isfinite(X)):
            raise MotionError(f"X_WB must be a finite 4x4 pose, got shape {X.shape}")
        self.X_WB: NDArray[np.float64] = X.copy()
        self._X_BW = inverse(X)
        self._R_WB = X[:3, :3].copy()

    # -- frames ---------------------------------------------------------------------------
    def frame_id(self, frame: str | None) -> int:
        """The id of ``frame`` (None: the hand flange, :attr:`hand`)."""
        frame = self.hand if frame is None else frame
        fid = self._frame_ids.get(frame)  # every FK, Jacobian and IK call asks: looked up once per name
        if fid is None:
            if not self.model.existFrame(frame):
                raise MotionError(
                    f"unknown frame {frame!r}; known frames: {', '.join(f.name for f in self.model.frames)}"
                )
            fid = self._frame_ids[frame] = int(self.model.getFrameId(frame))
        return fid

    def add_frame(self, name: str, parent: str | None = None, X_PF: ArrayLike | None = None) -> int:
        """Add a tool frame F rigidly attached to frame ``parent`` at ``X_PF`` (e.g. a held gear's centre)."""
        if self.model.existFrame(name):
            raise MotionError(f"frame {name!r} already exists; pick another name")
        X = np.eye(4) if X_PF is None else np.asarray(X_PF, dtype=float)
        if X.shape != (4, 4) or not np.all(np.isfinite(X)):
            raise MotionError(f"add_frame({name!r}): X_PF must be a finite 4x4 pose")
        pid = self.frame_id(parent)
        P = self.model.frames[pid]
        placement = P.placement * pin.SE3(X[:3, :3], X[:3, 3])
        fid = self.model.addFrame(pin.Frame(name, P.parentJoint, pid, placement, pin.FrameType.OP_FRAME))
        self.data = self.model.createData()
        self._fk_cache.clear()
        return int(fid)

    # -- kinematics -----------------------------------------------------------------------
    def _q(self, q: ArrayLike) -> NDArray[np.float64]:
        arr = np.asarray(q, dtype=float)
        if arr.shape != (self.dof,) or not np.isfinite(arr).all():
            raise MotionError(f"q must be a finite {self.dof}-vector (rad), got {np.asarray(q).shape}")
        return arr

    def fk(self, q: ArrayLike, frame: str | None = None) -> NDArray[np.float64]:
        """X_WF: pose of ``frame`` (default the robot's hand frame) in the world (4x4), a new array each call.

        The last pose of each frame is kept with the joint angles it was computed for: the
        same angles (bit for bit) give a copy of it, not a new Pinocchio call. In a control
        loop the safety monitor, the tick log's channels and the behaviours all ask for the
        tool pose of the same measured joints between two steps."""
        fid = self.frame_id(frame)
        arr = np.asarray(q, dtype=float)
        key = arr.tobytes()
        hit = self._fk_cache.get(fid)
        if hit is not None and hit[0] == key and arr.shape == (self.dof,):
            return hit[1].copy()
        pin.forwardKinematics(self.model, self.data, self._q(arr))
        pin.updateFramePlacement(self.model, self.data, fid)
        X = self.X_WB @ self.data.oMf[fid].homogeneous
        self._fk_cache[fid] = (key, X.copy())
        return X

    def jacobian(self, q: ArrayLike, frame: str | None = None, reference: Reference = "world_aligned") -> NDArray[np.float64]:
        """(6, 7) frame Jacobian, rows [linear; angular].

        ``world_aligned``: Pinocchio's ``LOCAL_WORLD_ALIGNED`` (velocity of the frame origin,
        axes of W); ``local``: ``LOCAL`` (the frame's own axes).
        """
        if reference not in _REFERENCE:
            raise MotionError(f"reference must be one of {sorted(_REFERENCE)}, got {reference!r}")
        fid = self.frame_id(frame)
        J = pin.computeFrameJacobian(self.model, self.data, self._q(q), fid, _REFERENCE[reference])
        if reference == "world_aligned":
            J = np.vstack((self._R_WB @ J[:3], self._R_WB @ J[3:]))
        return np.asarray(J)

    def within_limits(self, q: ArrayLike, tol: float = 1e-9) -> bool:
        arr = np.asarray(q, dtype=float)
        return bool(np.all(arr >= self.lower - tol) and np.all(arr <= self.upper + tol))

    def ik(
        self,
        X_WT: ArrayLike,
        q_seed: ArrayLike,
        frame: str | None = None,
        *,
        tol_pos: float = 1e-5,
        tol_rot: float = 1e-4,
        max_iter: int = 100,
        q_posture: ArrayLike | None = None,
        posture_gain: float = 0.01,
        retry_wrist: bool = True,
    ) -> IKResult:
        """Joint angles that put ``frame`` at the world pose ``X_WT``.

        Damped least squares on the log6 error with the LOCAL Jacobian, damping
        ``1e-4 + 0.3 |e|^2`` (large far away, vanishing near the solution; the factor 0.3
        took the median from 10 to 7 iterations on the bench targets, success unchanged at
        100 %, against 1.0), joints clamped to
        their limits every iteration (a joint pinned at a limit and pushed outward drops out of
        that iteration's solve). ``q_posture`` adds one undamped-nullspace step
        ``posture_gain * (q_posture - q)`` in the first iteration only: once per call, i.e.
        once per control cycle when servoing (applied every iteration it grows unbounded).
        Seed from the current state or a ready pose; a random seed fails about half the time.

        ``retry_wrist``: when the solve fails, retry from the seed with the last joint turned
        by +-pi (within its limits). A target yawed about 180 deg from the seed otherwise drives
        joint 7 into its limit and stalls; the retry's answer can be far from the seed, so
        servo loops that must stay close pass ``False``. ``iterations`` counts all attempts.
        An attempt also ends after :attr:`STALL_ITERATIONS` iterations without a 1 % gain.
        """
        fid = self.frame_id(frame)
        X = np.asarray(X_WT, dtype=float)
        if X.shape != (4, 4) or not np.isfinite(X).all():
            raise MotionError(f"ik: target X_WT must be a finite 4x4 pose, got shape {X.shape}")
        X_BT_h = self._X_BW @ X
        X_BT = pin.SE3(X_BT_h[:3, :3], X_BT_h[:3, 3])
        seed = np.clip(self._q(q_seed), self.lower, self.upper)
        posture = None if q_posture is None else self._q(q_posture)
        result = self._dls(X_BT, seed, fid, tol_pos, tol_rot, max_iter, posture, posture_gain)
        if result.success or not retry_wrist:
            return result
        total = result.iterations
        for turn in (np.pi, -np.pi):
            alt = seed.copy()
            alt[-1] += turn
            if not self.lower[-1] <= alt[-1] <= self.upper[-1]:
                continue
            retry = self._dls(X_BT, alt, fid, tol_pos, tol_rot, max_iter, posture, posture_gain)
            total += retry.iterations
            if retry.success or retry.pos_error + retry.rot_error < result.pos_error + result.rot_error:
                result = retry
            if retry.success:
                break
        return IKResult(result.q, result.success, total, result.pos_error, result.rot_error)

    def _dls(self, X_BT: pin.SE3, q: NDArray[np.float64], fid: int, tol_pos: float, tol_rot: float,
             max_iter: int, posture: NDArray[np.float64] | None, posture_gain: float) -> IKResult:
        """One damped-least-squares solve from q (see :meth:`ik`); target in the base frame."""
        model, data = self.model, self.data
        eye6 = _EYE6
        pos_err = rot_err = best = float("inf")
        it = last_gain = 0
        while True:
            pin.computeJointJacobians(model, data, q)
            pin.updateFramePlacement(model, data, fid)
            X_FT = data.oMf[fid].actInv(X_BT)
            err = pin.log6(X_FT).vector
            e_rot = err[3:]
            pos_err = math.sqrt(float(X_FT.translation @ X_FT.translation))
            rot_err = math.sqrt(float(e_rot @ e_rot))
            converged = pos_err <= tol_pos and rot_err <= tol_rot
            if (converged and posture is None) or it >= max_iter:
                break
            if pos_err + rot_err < 0.99 * best:
                best, last_gain = pos_err + rot_err, it
            elif it - last_gain >= self.STALL_ITERATIONS:
                break  # stuck (typically a joint pinned at its limit): let the caller retry
            J = pin.getFrameJacobian(model, data, fid, pin.LOCAL)
            Je = pin.Jlog6(X_FT.inverse()) @ J
            damping = 1e-4 + self.DAMPING_GAIN * float(err @ err)
            dq = Je.T @ np.linalg.solve(Je @ Je.T + damping * eye6, err)
            # A joint pinned at a limit and pushed outward is taken out of the solve, so the
            # others make up for it instead of the clamp stalling the whole step.
            pinned = ((q <= self.lower) & (dq < 0)) | ((q >= self.upper) & (dq > 0))
            if pinned.any():
                Je[:, pinned] = 0.0
                dq = Je.T @ np.linalg.solve(Je @ Je.T + damping * eye6, err)
            if posture is not None:
                N = np.eye(self.dof) - np.linalg.pinv(J) @ J
                dq += N @ (posture_gain * (posture - q))
                posture = None
            q = np.minimum(np.maximum(q + dq, self.lower), self.upper)
            it += 1
        return IKResult(q=q, success=converged, iterations=it, pos_error=pos_err, rot_error=rot_err)
