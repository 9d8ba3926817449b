"""The safety monitor below the behaviours: force, workspace, joint limits; a spike above
the limit halts a whole run with the robot at rest and the log closed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hw.kinematic import KinematicSystem
from hw.readings import Wrench
from taskctl.cli import main
from taskctl.core.errors import SafetyError
from taskctl.motion.robot import RobotMotion, tool_down
from taskctl.run.safety import SafetyConfig, SafetyMonitor
from tests.backend import MapWrench
from tests.paths import CONFIGS


def _active() -> tuple[KinematicSystem, RobotMotion]:
    s = KinematicSystem()
    s.configure()
    s.activate()
    return s, RobotMotion(s)


def test_force_above_the_limit_halts_and_latches() -> None:
    s, robot = _active()
    mon = SafetyMonitor(SafetyConfig(), s, robot.tcp_pose)
    mon.check()  # free air: fine
    # put the tool 2 mm into the peg top (40 N on the 20 N/mm contact)
    q = robot.solve(tool_down((0.528, 0.10, 0.034), 0.0))
    assert robot.system.arm.command(q).name == "OK"
    s.step()
    with pytest.raises(SafetyError, match=r"wrist force reading 40\.0 N above the limit 30 N"):
        mon.check()
    assert np.all(s.arm.read().velocity == 0)  # held
    mon.check()  # latched: the halt's settling steps do not raise again
    assert mon.peak_force == pytest.approx(40.0, rel=1e-3)
    s.shutdown()


def test_workspace_and_velocity_limits() -> None:
    s, robot = _active()
    with pytest.raises(SafetyError, match="outside the workspace"):
        SafetyMonitor(SafetyConfig(workspace_min=(0.4, -0.5, 0.005)), s, robot.tcp_pose).check()
    mon = SafetyMonitor(SafetyConfig(velocity_factor=0.5), s, robot.tcp_pose)
    q = s.arm.read().position
    v = np.zeros(7)
    v[0] = 0.8 * s.arm.limits.velocity[0]
    s.arm.command(q, v)
    s.step()
    with pytest.raises(SafetyError, match="joint 1 at 99.7 deg/s above 62.3 deg/s"):
        mon.check()
    s.shutdown()


def test_nan_sensor_for_too_long_halts() -> None:
    s, robot = _active()
    mon = SafetyMonitor(SafetyConfig(max_invalid=3), s, robot.tcp_pose)
    s.ft.faults.install(MapWrench(lambda w: Wrench(np.full(3, np.nan), np.zeros(3), "x", 0.0)))
    mon.check()
    mon.check()
    with pytest.raises(SafetyError, match="NaN for 3 control cycles"):
        mon.check()
    s.shutdown()


def test_wrench_spike_halts_the_whole_run_at_rest(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    summary, log = tmp_path / "s.json", tmp_path / "t.jsonl"
    code = main(["run", str(CONFIGS / "faults" / "wrench_spike_unsafe.yaml"), "--quiet", "--seed", "1",
                 "--summary", str(summary), "--log", str(log)])
    capsys.readouterr()
    assert code == 1
    s = json.loads(summary.read_text())
    assert s["status"] == "FAILURE" and s["reason"].startswith("safety: wrist force reading "), s["reason"]
    assert "(physical contact force " in s["reason"]  # the sensor's spike and the physical contact, told apart
    assert s["fault_events"] and s["fault_events"][0].startswith("wrench fault: the F/T sensor reads a +45 N spike")
    assert s["at_rest"] and s["final_joint_speed"] < 0.02
    assert s["peak_force_n"] > 30.0
    stages = {st["name"]: st["status"] for st in s["stages"]}
    assert stages["DetectPlatform"] == "SUCCESS" and stages["AlignOrSearch"] == "INVALID"  # stopped in the approach
    lines = [json.loads(x) for x in log.read_text().splitlines()]
    assert lines[-1]["event"] == "end" and lines[-1]["reason"].startswith("safety:")
