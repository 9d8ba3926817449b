"""What a person reads speaks one unit per quantity: mm for lengths, mm/s, N, deg; SI stays inside."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from behaviors.align import AlignParams
from hw.kinematic import KinematicSystem
from taskctl.cli import main
from taskctl.core import config
from taskctl.core.errors import ConfigError, MotionError
from taskctl.motion.robot import RobotMotion, tool_down
from taskctl.run.safety import SafetyConfig, SafetyMonitor
from tests.paths import CONFIGS

#: a list of numbers in a message: it must say its unit right after it
LIST = re.compile(r"\[(-?\d+(?:\.\d+)?(?:, -?\d+(?:\.\d+)?)+)\]( ?\S+)?")


def test_every_status_line_of_a_run_gives_lists_of_numbers_in_mm(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "t.jsonl"
    assert main(["run", str(CONFIGS / "kinematic_smoke.yaml"), "--quiet", "--log", str(log)]) == 0
    capsys.readouterr()
    feedback = [str(d.get("feedback") or "") for d in map(json.loads, log.read_text().splitlines())]
    # SetBlackboard echoes a key's value as the task file wrote it ("/perception/peg_position = [...]")
    lists = [(m.group(0), f) for f in feedback if not f.startswith("/") for m in LIST.finditer(f)]
    assert any("viewing pose" in f for _, f in lists)  # Return states its target
    for found, line in lists:
        assert found.endswith(" mm"), f"{line!r}: {found!r} has no unit or not mm"
    assert "to the viewing pose [550.0, 100.0, 360.0] mm" in feedback


def test_config_and_motion_errors_give_lengths_in_mm_and_angles_in_deg() -> None:
    with pytest.raises(ValueError, match=re.escape("workspace_min_mm [1000.0, 0.0, 0.0] must be below "
                                                   "workspace_max_mm [850.0, 500.0, 800.0]")):
        SafetyConfig(workspace_min=(1.0, 0.0, 0.0)).validate()
    with pytest.raises(ConfigError, match=re.escape("touch_z_speed_mm: 100 mm/s is above 50 mm/s")):
        config.build(AlignParams, {"touch_z_speed_mm": 100}, source="t.yaml")
    s = KinematicSystem()
    s.configure()
    s.activate()
    robot = RobotMotion(s)
    with pytest.raises(MotionError, match=re.escape("unreachable pose: tool at [1500.0, 0.0, 360.0] mm")):
        robot.solve(tool_down(np.array([1.5, 0.0, 0.36]), 0.0))
    lim = s.arm.limits
    q = np.array(s.arm.read().position)
    q[3] = lim.upper[3] + 0.1  # beyond the tolerance of 0.02 rad (the kinematic arm itself stops at its limits)
    said = SafetyMonitor(SafetyConfig(), s, robot.tcp_pose)._joint_violation(q, np.zeros(7))  # noqa: SLF001
    assert said == (f"joint 4 at {math.degrees(q[3]):.1f} deg outside its limits "
                    f"[{math.degrees(lim.lower[3]):.1f}, {math.degrees(lim.upper[3]):.1f}] deg")
    s.shutdown()


def test_a_start_outside_the_joint_limits_is_stated_in_deg() -> None:
    from hw.kinematic.system import KinematicConfig
    from taskctl.core.errors import HardwareError

    q = (0.0, 0.0, 0.0, 0.5, 0.0, 1.5, 0.0)  # joint 4 must stay below -4 deg
    with pytest.raises(HardwareError, match=re.escape("backend.q_start_deg [0.0, 0.0, 0.0, 28.6, 0.0, 85.9, 0.0] is "
                                                      "outside the joint limits")):
        KinematicSystem(KinematicConfig(q_start=q)).configure()


def test_a_bad_chamfer_is_stated_in_mm() -> None:
    from taskctl.core.errors import ConfigError

    hull = pytest.importorskip("hw.pybullet.peg")
    with pytest.raises(ConfigError, match=re.escape("scene.parts.peg_chamfer_mm: 6 mm must be above 0 and below "
                                                    "the peg's radius (4.85 mm) and height (16 mm)")):
        hull.chamfered_peg_vertices(4.85e-3, 16e-3, 6e-3)
