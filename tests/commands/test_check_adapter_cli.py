"""`taskctl check-adapter CONFIG`: each check printed, exit 0 on a conforming backend (pybullet and
MuJoCo), 1 when a check fails, 2 on a bad config."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from hw.pybullet import PybulletSystem
from taskctl.cli import main
from tests.paths import CONFIGS

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.mark.parametrize("config", ["gear_assembly.yaml", "gear_assembly_mujoco.yaml"])
def test_both_engines_pass_every_check(config: str, capsys: pytest.CaptureFixture[str]) -> None:
    if "mujoco" in config:
        pytest.importorskip("mujoco")
    assert main(["check-adapter", str(CONFIGS / config), "--set", "backend.world=ideal"]) == 0
    out = capsys.readouterr().out
    assert "  ok   arm tracks a small joint target" in out and "  ok   SceneRender:" in out
    assert out.rstrip().endswith("checks passed") and "FAIL" not in out


def test_a_failed_check_is_printed_and_exits_1(monkeypatch: pytest.MonkeyPatch,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    # a camera whose frames have no depth anywhere breaks the contract
    monkeypatch.setattr(PybulletSystem, "_render", lambda self, X, K, seg, light: (
        np.zeros((K.height, K.width, 3), np.uint8), np.zeros((K.height, K.width), np.float32), None))
    assert main(["check-adapter", str(CONFIGS / "gear_assembly.yaml")]) == 1
    out = capsys.readouterr().out
    assert "  FAIL depth is float32 (H, W) metres" in out


def test_a_bad_config_is_one_line_and_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text((CONFIGS / "gear_assembly.yaml").read_text().replace("type: pybullet", "type: bullet")
                   .replace("task: tasks/", f"task: {CONFIGS / 'tasks'}/"))
    assert main(["check-adapter", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "backend.type: unknown backend 'bullet'" in err and "mujoco" in err and len(err.strip().splitlines()) == 1
