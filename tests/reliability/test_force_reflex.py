"""The force limit at the physics rate: a backend with ``ForceReflex`` holds the arm within the
physics step the contact force passes the limit, and the safety monitor trips on it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hw.capabilities import ForceReflex, ReflexReading
from hw.kinematic import KinematicSystem
from taskctl.cli import main
from taskctl.core.errors import SafetyError
from taskctl.motion.robot import RobotMotion
from taskctl.run.safety import SafetyConfig, SafetyMonitor
from tests.paths import CONFIGS


class _Reflexive(KinematicSystem, ForceReflex):
    """A kinematic cell whose reflex tripped between two control periods (the sensor reads nothing)."""

    limit = 0.0

    def _set_force_reflex(self, limit: float) -> None:
        self.limit = limit

    def _force_reflex(self) -> ReflexReading:
        return ReflexReading(period_peak=31.2, run_peak=31.9, tripped=True)


def test_the_monitor_arms_the_reflex_and_trips_on_it() -> None:
    s = _Reflexive()
    s.configure()
    s.activate()
    mon = SafetyMonitor(SafetyConfig(force_limit=30.0), s, RobotMotion(s).tcp_pose)
    assert s.limit == 30.0
    with pytest.raises(SafetyError, match=r"contact force 31\.2 N above the limit 30 N \(held within one physics step\)"):
        mon.check()
    assert mon.peak_contact_force == 31.9 and np.all(s.arm.read().velocity == 0)
    s.shutdown()


def test_a_real_contact_over_the_limit_is_held_at_the_physics_rate(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """The detection bias puts the gear's face on the peg top; with f_z above the safety limit the
    approach pushes on until the reflex holds it (the limit lowered to 15 N: a task's forces stay
    below the 30 N default by the loader's bound)."""
    summary = tmp_path / "s.json"
    code = main(["run", str(CONFIGS / "faults" / "detection_bias.yaml"), "--quiet", "--summary", str(summary),
                 "--set", "ApproachUntilForce.f_z=20", "--set", "ApproachUntilForce.f_max=25",
                 "--set", "safety.force_limit=15"])
    capsys.readouterr()
    s = json.loads(summary.read_text())
    assert code == 1 and "held within one physics step" in s["reason"], s["reason"]
    assert 15.0 < s["peak_contact_force_n"] <= 18.0 and s["at_rest"]
