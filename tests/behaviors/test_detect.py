"""Detect in the physics sim, with the shipped detector: from the viewing pose it writes the
platform's top-face centre and the peg top within millimetres of the truth; with no platform
in view it fails and writes no estimate."""

from __future__ import annotations

import numpy as np
import py_trees

from behaviors.detect import Detect, DetectParams
from behaviors.move import Return, ReturnParams
from taskctl.core import keys
from tests.behaviors.cell import Cell

Blackboard = py_trees.blackboard.Blackboard


def platform_pixels(cell: Cell) -> int:
    """How many pixels of the wrist image see the platform or a part on it (the simulator's segmentation)."""
    camera = cell.system.camera
    X_WC = cell.system.hand_pose() @ camera.X_HC
    _, _, seg = cell.system.render(X_WC, camera.intrinsics, segmentation=True)
    assert seg is not None
    return int(np.isin(seg, cell.truth.cell.platform_bodies).sum())


def test_detect_finds_the_platform_and_the_peg_within_millimetres(cell: Cell) -> None:
    cell.start("viewing")
    assert platform_pixels(cell) > 1000
    x0 = cell.tcp()
    detect = Detect("Detect", DetectParams())
    res = cell.run(detect)
    assert res.success, detect.feedback_message
    platform = np.asarray(Blackboard.get(keys.PLATFORM_POSITION))
    peg = np.asarray(Blackboard.get(keys.PEG_POSITION))
    for estimate, truth in ((platform, cell.truth.cell.platform_centre), (peg, cell.truth.peg_top())):
        assert np.linalg.norm(estimate[:2] - truth[:2]) < 3e-3, (estimate, truth)  # well inside the peg's reach
        assert abs(estimate[2] - truth[2]) < 1.5e-3, (estimate, truth)
    assert np.linalg.norm(cell.tcp() - x0) < 1e-4  # it held still for the picture


def test_detect_with_no_platform_in_view_fails_and_writes_no_estimate(cell: Cell) -> None:
    cell.start("grasped")
    assert cell.run(Return("Return", ReturnParams(view=(0.30, 0.35, 0.36)))).success  # over the bare bench
    assert platform_pixels(cell) == 0
    detect = Detect("Detect", DetectParams())
    res = cell.run(detect)
    assert not res.success and res.reason.startswith("Detect failed: "), res.reason
    assert detect.feedback_message == "no platform detected in the camera frame"
    assert not Blackboard.exists(keys.PEG_POSITION) and not Blackboard.exists(keys.PLATFORM_POSITION)
