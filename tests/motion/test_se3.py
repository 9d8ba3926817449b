"""The small SE(3) helpers: quaternions, rpy, inverse."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from hypothesis import given, settings
from hypothesis import strategies as st

from taskctl.motion.se3 import (
    inverse,
    make_pose,
    matrix_to_quat,
    quat_to_matrix,
    rotation_angle,
    rotz,
    rpy_to_matrix,
)

angles = st.floats(-np.pi, np.pi)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(r=angles, p=st.floats(-1.5, 1.5), y=angles)
def test_rpy_and_quaternions_agree_with_pinocchio(r: float, p: float, y: float) -> None:
    R = rpy_to_matrix(r, p, y)
    np.testing.assert_allclose(R, pin.rpy.rpyToMatrix(r, p, y), atol=1e-12)
    quat = matrix_to_quat(R)
    assert quat[3] >= 0 and abs(np.linalg.norm(quat) - 1) < 1e-12
    np.testing.assert_allclose(quat_to_matrix(quat), R, atol=1e-12)
    ref = pin.SE3ToXYZQUAT(pin.SE3(R, np.zeros(3)))[3:]
    np.testing.assert_allclose(quat, ref if ref[3] >= 0 else -ref, atol=1e-9)


def test_pose_inverse_and_rotz() -> None:
    X = make_pose([0.3, -0.1, 0.2], quat_xyzw=[0.1, 0.2, 0.3, 0.9])
    np.testing.assert_allclose(inverse(X) @ X, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(rotz(0.3) @ rotz(-0.3), np.eye(3), atol=1e-15)
    assert abs(rotation_angle(rotz(0.7)) - 0.7) < 1e-12
    np.testing.assert_allclose(make_pose([1, 2, 3], rotz(0.5))[:3, :3], rotz(0.5))
