"""Small numpy SE(3) helpers: 4x4 homogeneous poses, rotations, quaternions ([x, y, z, w]).

Names follow the monogram convention: ``X_AB`` is the pose of frame B in frame A, so
``X_AC = X_AB @ X_BC``. Units: m, rad.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

Mat = NDArray[np.float64]


def rotx(angle: float) -> Mat:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def roty(angle: float) -> Mat:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotz(angle: float) -> Mat:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> Mat:
    """Fixed-axis x-y-z (URDF ``rpy``): R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return rotz(yaw) @ roty(pitch) @ rotx(roll)


def quat_to_matrix(quat_xyzw: ArrayLike) -> Mat:
    """Rotation matrix of a quaternion [x, y, z, w] (normalised first)."""
    x, y, z, w = np.asarray(quat_xyzw, dtype=float) / np.linalg.norm(quat_xyzw)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(R: ArrayLike) -> Mat:
    """Quaternion [x, y, z, w] with w >= 0 of a rotation matrix (Shepperd's method)."""
    m = np.asarray(R, dtype=float)
    tr = np.trace(m)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    quat = np.array(q)
    quat /= np.linalg.norm(quat)
    return -quat if quat[3] < 0 else quat


def make_pose(
    position: ArrayLike = (0.0, 0.0, 0.0),
    rotation: ArrayLike | None = None,
    *,
    rpy: Sequence[float] | None = None,
    quat_xyzw: ArrayLike | None = None,
) -> Mat:
    """A 4x4 pose from a position (m) and at most one of: a 3x3 matrix, rpy (rad), quaternion."""
    given = sum(x is not None for x in (rotation, rpy, quat_xyzw))
    if given > 1:
        raise ValueError("make_pose: give at most one of rotation, rpy, quat_xyzw")
    X = np.eye(4)
    X[:3, 3] = np.asarray(position, dtype=float)
    if rotation is not None:
        X[:3, :3] = np.asarray(rotation, dtype=float)
    elif rpy is not None:
        X[:3, :3] = rpy_to_matrix(*rpy)
    elif quat_xyzw is not None:
        X[:3, :3] = quat_to_matrix(quat_xyzw)
    return X


def inverse(X_AB: ArrayLike) -> Mat:
    """X_BA from X_AB, using R^T (no general matrix inverse)."""
    X = np.asarray(X_AB, dtype=float)
    out = np.eye(4)
    R_T = X[:3, :3].T
    out[:3, :3] = R_T
    out[:3, 3] = -R_T @ X[:3, 3]
    return out


def rotation_angle(R_AB: ArrayLike) -> float:
    """The angle (rad, in [0, pi]) of a rotation matrix."""
    c = (np.trace(np.asarray(R_AB, dtype=float)) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))
