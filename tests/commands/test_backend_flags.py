"""``--backend pybullet|mujoco`` of the evaluations and benches reaches the system they build
(the record's backend, the built cell's settings); a config of the other engine is one line, exit 2.
``eval align`` and ``bench insertion``: tests/evaluation and tests/hw/test_mujoco.py."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")  # as hw.mujoco sets it: before MuJoCo is first imported
pytest.importorskip("mujoco")  # the `mujoco` extra (`make test` installs it)

from taskctl.cli import main  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def _one_error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_eval_detector_renders_its_scenes_in_mujoco(tmp_path: Path) -> None:
    out = tmp_path / "d.json"
    assert main(["eval", "detector", "--backend", "mujoco", "--scenes", "1", "--seed", "3", "--json", str(out),
                 "--no-progress"]) == 0
    res = json.loads(out.read_text())
    assert res["backend"] == "mujoco" and res["detection_rate"] == 1.0 and res["peg_error_mm"]["max"] < 6.0


def test_eval_faults_runs_each_fault_over_the_mujoco_run_config(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    base = tmp_path / "short.yaml"  # the MuJoCo run, stopped after a few ticks
    base.write_text(f"base: {ROOT / 'configs/gear_assembly_mujoco.yaml'}\nmax_sim_time: 0.02\n")
    out = tmp_path / "f.json"
    assert main(["eval", "faults", "--backend", "mujoco", "--base", str(base), "--only", "nan_wrench", "--seeds", "1",
                 "--faults", str(ROOT / "configs/faults"), "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["backend"] == "mujoco" and res["rebased"]
    assert [(f["fault"], f["details"][0]["backend"]) for f in res["faults"]] == [("none", "mujoco"),
                                                                               ("nan_wrench", "mujoco")]
    capsys.readouterr()
    assert main(["eval", "faults", "--backend", "mujoco", "--base", str(ROOT / "configs/gear_assembly.yaml"),
                 "--json", str(tmp_path / "g.json")]) == 2
    assert "its backend.type is pybullet, not --backend mujoco" in _one_error_line(capsys)
    assert not (tmp_path / "g.json").exists()


def test_eval_paper_builds_its_cells_and_runs_in_mujoco(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from taskctl.evaluation.paper.executors import _cells, close_cells

    out = tmp_path / "p"
    assert main(["eval", "paper", "--backend", "mujoco", "--out", str(out), "--starts", "1", "--methods", "spiral",
                 "--pipeline-seeds", "1", "--max-trials", "0", "--no-progress"]) == 0
    header = json.loads((out / "trials.jsonl").read_text().splitlines()[0])
    assert json.dumps(header).count('"engine": "mujoco"') == 1
    assert '"configs/gear_assembly_mujoco.yaml"' in json.dumps(header)  # the pipeline's whole runs
    assert "--backend mujoco" in (out / "report.md").read_text() or "--backend mujoco" in capsys.readouterr().out
    try:  # a trial's cell: the MuJoCo run config's backend, the trial's seed
        settings = _cells(None, "ideal", "mujoco").settings(5)
        assert settings["type"] == "mujoco" and settings["scene"]["seed"] == 5
    finally:
        close_cells()
    assert main(["eval", "paper", "--backend", "ray", "--executor", "local", "--out", str(tmp_path / "q")]) == 2
    assert "two executors" in _one_error_line(capsys)


def test_bench_motion_refuses_a_config_of_the_other_engine(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "motion", "--backend", "mujoco", "--config", str(ROOT / "configs/gear_assembly.yaml"),
                 "--json", str(tmp_path / "m.json")]) == 2
    assert "its backend.type is pybullet, not --backend mujoco" in _one_error_line(capsys)
    assert not (tmp_path / "m.json").exists()
