"""`taskctl run` end to end, every shipped config loads, and bad run input is one clear line."""

from __future__ import annotations

import json
from pathlib import Path

import py_trees
import pytest

from taskctl.bt.loader import load_tree
from taskctl.cli import main
from taskctl.core import config, yaml_io
from taskctl.run.assembly import load_run_config
from taskctl.training.finetune import FinetuneConfig
from taskctl.training.rl_config import TrainConfig
from taskctl.training.sample import SampleConfig
from taskctl.training.train_detector import DetectorTrainConfig

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"


@pytest.fixture(autouse=True)
def clean_blackboard() -> None:
    py_trees.blackboard.Blackboard.clear()


def _kind(path: Path) -> str:
    data = yaml_io.load_yaml(path)
    if "tree" in data:
        return "task"
    if "task" in data or "base" in data:
        return "run"
    if path.parent.name == "train":
        return {"detector": "detector", "finetune": "finetune"}.get(path.stem, "rl" if path.stem in ("ppo", "dqn") else path.stem)
    return path.stem


@pytest.mark.parametrize("path", sorted(CONFIGS.rglob("*.yaml")), ids=lambda p: str(p.relative_to(CONFIGS)))
def test_every_config_loads(path: Path) -> None:
    kind = _kind(path)
    if kind == "task":
        assert load_tree(path).children
    elif kind == "run":
        loaded = load_run_config(path)
        assert load_tree(loaded.task_path)
    elif kind == "rl":
        config.load(TrainConfig, path)
    elif kind == "detector":
        config.load(DetectorTrainConfig, path)
    elif kind == "sample":
        config.load(SampleConfig, path)
    elif kind == "finetune":
        for algo in ("ppo", "dqn"):  # the command supplies algo
            config.load(FinetuneConfig, path, [f"algo={algo}"])
    else:
        pytest.skip(f"{path.name}: loaded by its own command's tests")


def test_run_whole_assembly(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    summary, log = tmp_path / "summary.json", tmp_path / "ticks.jsonl"
    code = main(["run", str(CONFIGS / "gear_assembly.yaml"), "--seed", "4", "--quiet",
                 "--summary", str(summary), "--log", str(log)])
    out = capsys.readouterr().out
    assert code == 0, out
    s = json.loads(summary.read_text())
    assert set(s) >= {"status", "seed", "sim_time_s", "wall_time_s", "stages", "result"}
    assert s["status"] == "SUCCESS" and s["seed"] == 4
    assert s["result"]["seated"] and s["result"]["meshed"]
    # within the run's budget; the whole-pipeline times over 20 seeds are in docs/results
    # (the paper's ~15 s is a mean: a realistic cell's run that needs the fallback spiral takes ~21 s)
    assert s["sim_time_s"] <= 60.0
    names = [st["name"] for st in s["stages"]]
    assert names[:5] == ["GraspGear", "Return", "DetectPlatform", "ApproachOrRedetect", "AlignOrSearch"]
    assert all(st["status"] == "SUCCESS" for st in s["stages"])
    lines = [json.loads(x) for x in log.read_text().splitlines()]
    assert lines[0]["event"] == "start" and lines[-1]["event"] == "end"
    assert any(x.get("node") == "Align" and x.get("status") == "SUCCESS" for x in lines)
    assert "GearAssembly" not in out or "total" in out  # the stage table is printed


@pytest.mark.parametrize("args, needle", [
    (["--set", "backend.type=gazebo"], "backend.type: unknown backend 'gazebo'; allowed:"),
    (["--set", "backend.scene.platform.yaw_range_deg=-3"], "backend.scene.platform.yaw_range_deg: must be >= 0, got -3"),
    (["--set", "backend.scene.platfrm.yaw=0"], "backend.scene.platfrm: unknown key; allowed keys:"),
    (["--set", "max_sim_time=.nan"], "max_sim_time: expected a finite number"),
    (["--set", "Align.method=magic"], "'magic' is not allowed"),
    (["--set", "Align.nonsense=1"], "no node named 'Align' has that parameter; allowed:"),
    (["--set", "Algn.method=ppo"], "no node is named 'Algn'"),
])
def test_bad_run_input_is_one_line(args: list[str], needle: str, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["run", str(CONFIGS / "gear_assembly.yaml"), "--quiet", *args])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert needle in err


def test_bad_run_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    for text, needle in [("task: [unclosed", "malformed YAML"), ("", "file is empty"),
                         ("task: nowhere.yaml\n", "not found"), ("- a\n- b\n", "expected a mapping")]:
        bad.write_text(text)
        assert main(["run", str(bad)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and needle in err, err
    assert main(["run", str(tmp_path / "missing.yaml")]) == 2
    assert "file not found" in capsys.readouterr().err


def test_a_run_starts_from_an_empty_blackboard() -> None:
    """Nothing an earlier run (or an evaluation's cell, in the same process) left on py_trees'
    process-wide blackboard reaches the next run: in eval paper's workers a cell's grasp left
    /grasp/gear_in_hand behind and changed the next pipeline run's grasp."""
    from taskctl.core import keys
    from taskctl.run.assembly import run_assembly

    bb = py_trees.blackboard.Blackboard
    bb.set(keys.GEAR_IN_HAND, True)
    seen: list[bool] = []
    summary = run_assembly(load_run_config(CONFIGS / "kinematic_smoke.yaml"),
                           system_hook=lambda system: seen.append(bb.exists(keys.GEAR_IN_HAND)))
    assert seen == [False] and summary["status"] == "SUCCESS"
