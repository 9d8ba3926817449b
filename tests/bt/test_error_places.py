"""Errors in task files and run configs name file:line:col and the node's name path."""

from __future__ import annotations

from pathlib import Path

import py_trees
import pytest

from taskctl.cli import main
from tests.paths import CONFIGS


@pytest.fixture(autouse=True)
def clean_blackboard() -> None:
    py_trees.blackboard.Blackboard.clear()


def _one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_a_bad_parameter_deep_in_the_shipped_tree_names_its_line_and_name_path(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = (CONFIGS / "tasks" / "gear_assembly.yaml").read_text()
    line = next(i for i, t in enumerate(text.splitlines(), 1) if "LowerTo: {h_t_mm: 3.6}" in t)
    bad = tmp_path / "task.yaml"
    bad.write_text(text.replace("LowerTo: {h_t_mm: 3.6}", "LowerTo: {h_t_mm: 3.6, f_blok: 4}"))
    assert main(["tree", str(bad)]) == 2
    msg = _one_line(capsys)
    assert f"{bad}:{line}:" in msg and "Regrasp/GearAssembly/LowerTo: f_blok: unknown key" in msg
    assert "did you mean 'f_block'?" in msg


def test_tree_resolves_base_and_run_knows_a_task_file(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tree", str(CONFIGS / "faults" / "nan_wrench.yaml")]) == 0
    assert "ApproachUntilForce" in capsys.readouterr().out
    assert main(["run", str(CONFIGS / "tasks" / "gear_assembly.yaml"), "--quiet"]) == 2
    assert "this is a task file" in _one_line(capsys)


def test_a_base_key_overridden_in_another_unit_names_both_files(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    top = tmp_path / "top.yaml"
    top.write_text(f"base: {CONFIGS / 'gear_assembly.yaml'}\nmotion:\n  tcp_offset_ms: 3\n")
    assert main(["tree", str(top)]) == 2
    msg = _one_line(capsys)
    assert f"{top}:3:3: motion.tcp_offset_ms overrides motion.tcp_offset_mm of {CONFIGS / 'gear_assembly.yaml'}:" in msg


def test_run_config_errors_name_the_line_of_the_file_that_set_the_key(tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    top = tmp_path / "top.yaml"
    top.write_text(f"base: {CONFIGS / 'kinematic_smoke.yaml'}\nseed: 0\nsafety:\n  force_limt: 20\n")
    assert main(["run", str(top), "--quiet"]) == 2
    msg = _one_line(capsys)
    assert msg.startswith(f"taskctl: error: {top}:4:3: safety.force_limt: unknown key") and "force_limit" in msg
    top.write_text(f"base: {CONFIGS / 'kinematic_smoke.yaml'}\nbackend:\n  control_period_ms: -4\n")
    assert main(["run", str(top), "--quiet"]) == 2
    assert f"{top}:3:3: backend.control_period_ms" in _one_line(capsys)
