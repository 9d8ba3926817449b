"""A run's MCAP, read back with the mcap reader: Foxglove's transforms for the tool, its camera and
the parts, and the tree's structure once."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import py_trees
import pytest
from mcap.reader import make_reader

from taskctl.cli import main
from taskctl.motion.se3 import quat_to_matrix
from tests.paths import CONFIGS

TASK = """
tree:
  sequence: Carry
  children:
    - Return: {view_mm: [550, 100, 360]}
    - SetBlackboard: {key: /grasp/gear_in_hand, value: true}
      name: Hold
    - SetBlackboard: {key: /perception/peg_position, value: [0.528, 0.100, 0.036]}
      name: PegEstimate
    - timeout: {seconds: 8}
      name: ApproachTimeout
      child:
        ApproachUntilForce: {f_z: 4.0, f_max: 25.0, speed_mm: 4}
    - SetBlackboard: {key: /grasp/gear_in_hand, value: false}
      name: LetGo
    - Retreat: {height_mm: 50}
"""


@pytest.fixture(autouse=True)
def clean_blackboard() -> None:
    py_trees.blackboard.Blackboard.clear()


def _matrix(tf: dict[str, Any]) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3] = quat_to_matrix([tf["rotation"][k] for k in "xyzw"])
    X[:3, 3] = [tf["translation"][k] for k in "xyz"]
    return X


def test_the_mcap_carries_frame_transforms_and_the_tree(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "task.yaml").write_text(TASK)
    cfg = tmp_path / "run.yaml"
    cfg.write_text(f"base: {CONFIGS / 'kinematic_smoke.yaml'}\ntask: task.yaml\n")
    log, out = tmp_path / "t.jsonl", tmp_path / "run.mcap"
    assert main(["run", str(cfg), "--quiet", "--log", str(log)]) == 0
    assert main(["view", str(log), "--mcap", str(out)]) == 0
    capsys.readouterr()
    got: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        schema_of = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        for _s, channel, message in reader.iter_messages():
            got.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data)))
    assert schema_of["/tf"] == "foxglove.FrameTransform" and schema_of["/tree/structure"] == "taskctl.TreeStructure"

    (tree,) = got["/tree/structure"]  # once
    root = tree[1]["root"]
    assert root["name"] == "Carry" and [c["name"] for c in root["children"]][:3] == ["Return", "Hold", "PegEstimate"]
    assert root["children"][3]["children"][0]["node_type"] == "ApproachUntilForce"

    tf = [m for _t, m in got["/tf"]]
    pairs = {(m["parent_frame_id"], m["child_frame_id"]) for m in tf}
    assert pairs == {("world", "tool"), ("tool", "camera"), ("world", "gear"), ("world", "peg")}
    (camera,) = [m for m in tf if m["child_frame_id"] == "camera"]  # a fixed mount, once, at the start
    X_TC = _matrix(camera)
    assert np.allclose(X_TC[:3, :3] @ X_TC[:3, :3].T, np.eye(3), atol=1e-5)
    tools = [m for m in tf if m["child_frame_id"] == "tool"]
    X_WC = _matrix(tools[0]) @ X_TC
    assert X_WC[2, 2] < -0.5  # the wrist camera looks down at the bench
    (peg,) = [m for m in tf if m["child_frame_id"] == "peg"]
    assert peg["translation"] == {"x": 0.528, "y": 0.1, "z": 0.036}

    lines = [json.loads(x) for x in log.read_text().splitlines()]
    t_hold, t_let_go = ([x["t"] for x in lines if x.get("node") == name and x.get("status") == "SUCCESS"][0]
                        for name in ("Hold", "LetGo"))
    gears = [(t, m) for t, m in got["/tf"] if m["child_frame_id"] == "gear"]
    assert t_hold * 1e9 - 1 <= gears[0][0] and gears[-1][0] < t_let_go * 1e9 + 1  # only while held
    tool_at = {t: m["translation"] for t, m in got["/tf"] if m["child_frame_id"] == "tool"}
    assert all(m["translation"] == tool_at[t] for t, m in gears)  # the held gear moves with the tool
    last_tool = [m["translation"] for _t, m in got["/tf"] if m["child_frame_id"] == "tool"][-1]
    assert last_tool["z"] > gears[-1][1]["translation"]["z"] + 0.04  # retreated; the gear stayed on the peg
