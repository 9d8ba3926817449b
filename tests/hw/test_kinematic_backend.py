"""The second backend: it passes the adapter conformance check and completes a tree."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hw import registry
from hw.check import check_adapter
from hw.kinematic import KinematicSystem
from taskctl.cli import main
from tests.hw.test_check_adapter import ALL_CHECKS, FAULT_CHECKS, PYBULLET_CHECKS, STATE_CHECKS
from tests.paths import CONFIGS


def test_registered_and_conformant() -> None:
    assert "kinematic" in registry.names()
    assert isinstance(registry.create({"type": "kinematic"}, "test"), KinematicSystem)
    passed = check_adapter(lambda: registry.create({"type": "kinematic"}, "test"))
    assert passed == ALL_CHECKS + FAULT_CHECKS + [PYBULLET_CHECKS[0], PYBULLET_CHECKS[6]] + STATE_CHECKS  # Snapshots, TrueMount


def test_contact_model_feels_the_peg_top_not_through_the_bore() -> None:
    s = KinematicSystem()
    c = s.cfg.scene
    peg = (c.platform_centre[0] + c.peg_offset[0], c.platform_centre[1] + c.peg_offset[1])
    top = c.platform_top + c.peg_height
    assert s.surface_height(__import__("numpy").array([peg[0] + 0.003, peg[1]])) == pytest.approx(top)
    # centred: the 4.85 mm peg fits the 5 mm bore, the face goes down to the mounted gear's teeth
    assert s.surface_height(__import__("numpy").array(peg)) == pytest.approx(c.teeth_top)
    assert s.surface_height(__import__("numpy").array([0.2, -0.4])) == 0.0


def test_smoke_tree_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    summary, log = tmp_path / "s.json", tmp_path / "t.jsonl"
    code = main(["run", str(CONFIGS / "kinematic_smoke.yaml"), "--quiet", "--summary", str(summary), "--log", str(log)])
    assert code == 0, capsys.readouterr().out
    s = json.loads(summary.read_text())
    assert s["status"] == "SUCCESS" and s["at_rest"]
    assert [st["name"] for st in s["stages"]] == ["Return", "PegEstimate", "ApproachTimeout", "Retreat"]
    heights = [json.loads(x).get("blackboard", {}).get("/approach/contact_height") for x in log.read_text().splitlines()]
    contact = [h for h in heights if h is not None]
    assert contact and contact[-1] == pytest.approx(0.036, abs=0.5e-3)  # the peg top, felt by the F/T
    assert 4.0 <= s["peak_force_n"] < 30.0
