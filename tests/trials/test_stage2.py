"""The measured-path summary of a stage-2 trial (the honest traveling score), and its stop condition."""

from __future__ import annotations

from typing import Any

import numpy as np
import py_trees

from taskctl.trials.stage2 import ToolPath, Watch, measured_path_summary, slid_off


def test_measured_path_counts_every_sample_and_thins_the_stored_path() -> None:
    # 3 mm straight in, then a 1 mm square detour at 0.01 mm resolution back to the target
    line = [(0.003 - 1e-5 * i, 0.0) for i in range(301)]
    detour = [(0.0, 1e-5 * i) for i in range(101)] + [(1e-5 * i, 0.001) for i in range(101)]
    detour += [(0.001, 0.001 - 1e-5 * i) for i in range(101)] + [(0.001 - 1e-5 * i, 0.0) for i in range(101)]
    s = measured_path_summary(line + detour, np.array([0.0, 0.0, 0.1]))
    assert abs(s["measured_length_mm"] - 7.0) < 1e-6  # 3 mm + 4 x 1 mm
    assert abs(s["measured_ats"] - 7.0 / 3.0) < 1e-4  # rounded to 4 places
    pts = np.asarray(s["measured_path_mm"])
    assert pts[0].tolist() == [3.0, 0.0] and np.allclose(pts[-1], [0.0, 0.0])
    assert len(pts) < 100  # thinned to 0.1 mm spacing; the length is of the full path
    assert measured_path_summary([(0.0, 0.0)], np.zeros(3))["measured_ats"] is None


def test_the_path_runs_to_the_last_drop_a_recovered_slide_off_included() -> None:
    path = ToolPath()
    path.points = [(float(i), 0.0) for i in range(9)]
    # slid off at 2 (its probes 2-3), set back (4-5), the policy again (6), the real drop at 7
    path.phases = ["policy", "policy", "probe", "probe", "recover", "recover", "policy", "probe", "centre"]
    assert path.until_drop() == path.points[:8]
    path.phases = ["policy", "policy", "probe", "centre"]
    assert path.until_drop() == path.points[:3]
    path.phases = ["policy"] * 9  # no drop: all of it
    assert path.until_drop() == path.points


class _Truth:
    """A scripted ground truth: the peg top at z = 0.1 m on the axis, the gear where it is put."""

    def __init__(self) -> None:
        self.xy, self.z = (0.0, 0.0), 0.101

    def peg_top(self) -> np.ndarray:
        return np.array([0.0, 0.0, 0.1])

    def gear_pose(self) -> np.ndarray:
        X = np.eye(4)
        X[:3, 3] = (*self.xy, self.z)
        return X

    def lateral_error(self) -> float:
        return float(np.hypot(*self.xy))


def test_slid_off_only_beside_the_peg_below_its_top() -> None:
    t: Any = _Truth()
    t.xy, t.z = (0.012, 0.0), 0.1002  # resting on the peg top, far out
    assert slid_off(t) is None
    t.xy, t.z = (0.0001, 0.0), 0.095  # in the bore, down on the peg: not slid off
    assert slid_off(t) is None
    t.xy, t.z = (0.013, 0.0), 0.0975  # beside the peg, 2.5 mm below its top
    reason = slid_off(t)
    assert reason is not None and "13.0 mm from the axis" in reason and "2.5 mm below" in reason


def test_watch_fails_with_the_reason_once_the_condition_holds() -> None:
    t: Any = _Truth()
    w = Watch(slid_off, t)
    w.tick_once()
    assert w.status == py_trees.common.Status.RUNNING and w.reason is None
    t.xy, t.z = (0.013, 0.0), 0.097
    w.tick_once()
    assert w.status == py_trees.common.Status.FAILURE and w.feedback_message == w.reason
    assert w.reason is not None and w.reason.startswith("stopped: the gear slid off")
