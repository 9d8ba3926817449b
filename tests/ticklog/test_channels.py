"""The tick log's sensor channels, frames, actions and events, on the one-joint test backend.

What the runner records must not change what the robot does: the same tree moves the arm
the same with and without a tick log.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import py_trees
import pytest
from py_trees.common import Status

from behaviors.registry import load_all
from hw.readings import Wrench
from taskctl.core.errors import SafetyError
from taskctl.run.loop import run_tree
from taskctl.ticklog.channels import Recorder, RobotChannels
from taskctl.ticklog.view import load_log
from taskctl.ticklog.writer import TickLog
from tests.backend import MapWrench, TinySystem, active_system

R, S = Status.RUNNING, Status.SUCCESS


@pytest.fixture(autouse=True)
def clean_blackboard() -> None:
    py_trees.blackboard.Blackboard.clear()


class Driver(py_trees.behaviour.Behaviour):
    """Moves the joint for ``ticks`` ticks, takes one picture on tick 3, reports a fault on tick 5."""

    def __init__(self, name: str, ticks: int, events: list[str] | None = None, raise_at: int | None = None) -> None:
        super().__init__(name)
        self.n, self.ticks, self.events, self.raise_at = 0, ticks, events, raise_at

    def setup(self, **kwargs: Any) -> None:
        self.system: TinySystem = kwargs["system"]

    def update(self) -> Status:
        self.n += 1
        arm = self.system.arm
        arm.command(arm.read().position + 0.002, np.full(1, 0.2))
        if self.n == 3:
            self.system.camera.capture()
            self.system.camera.capture()  # a second frame of the same tick: logged too
        if self.n == 5 and self.events is not None:
            self.events.append("wrench spike injected")
            self.system.ft.faults.install(MapWrench(lambda w: Wrench(w.force + (0.0, 0.0, 45.0), w.torque,
                                                                     w.frame, w.stamp)))
        if self.raise_at is not None and self.n >= self.raise_at:
            raise SafetyError("contact force 45.0 N above the limit 30 N")
        self.feedback_message = f"tick {self.n}"
        return S if self.n >= self.ticks else R


def lines(path: Path) -> list[dict[str, Any]]:
    return [json.loads(x) for x in path.read_text(encoding="ascii").split("\n") if x]


def test_samples_at_the_rate_and_at_status_changes_and_the_run_is_unchanged(tmp_path: Path) -> None:
    commands = []
    for log_path in (None, tmp_path / "t.jsonl"):
        py_trees.blackboard.Blackboard.clear()
        system = active_system(control_period=0.004)  # 250 Hz ticks, samples every 5 ticks
        root = py_trees.composites.Sequence("Task", memory=True, children=[Driver("A", 12), Driver("B", 3)])
        tick_log = TickLog(log_path) if log_path else None
        result = run_tree(root, system, max_sim_time=1.0, tick_log=tick_log)
        assert result.success
        commands.append(list(system.arm.commands))  # type: ignore[attr-defined]
    assert commands[0] == commands[1], "recording changed what the robot was told"
    recs = lines(tmp_path / "t.jsonl")
    head = recs[0]
    assert head["sample_rate_hz"] == 50.0 and set(head["channels"]) == {"wrench", "gripper"}
    assert head["channels"]["wrench"]["fields"] == ["fx", "fy", "fz", "tx", "ty", "tz"]
    samples = [r for r in recs if r.get("event") == "sample"]
    times = [s["t"] for s in samples]
    change_times = {r["t"] for r in recs if "event" not in r}
    assert change_times <= set(times), "a sample at every status change"
    assert {0.0, 0.02, 0.04} <= set(times) and times == sorted(times)
    assert samples[0]["wrench"] == [0.0, 0.0, -2.0, 0.01, 0.0, 0.0] and len(samples[0]["gripper"]) == 1
    images = [r for r in recs if r.get("event") == "image"]
    assert [i["node"] for i in images] == ["A", "A", "B", "B"], "every frame a leaf read"
    img = images[0]
    assert img["node"] == "A" and img["path"] == "Task/A" and img["t"] == pytest.approx(0.008)
    assert (img["width"], img["height"], img["scale"]) == (16, 12, 1.0) and img["detection"] is None
    assert img["jpeg"].startswith("/9j/")  # base64 of a JPEG's FFD8 marker


def test_events_and_a_safety_stop_are_logged_with_the_force_that_tripped(tmp_path: Path) -> None:
    events: list[str] = []
    system = active_system(control_period=0.01)
    root = py_trees.composites.Sequence("Task", memory=True, children=[Driver("Approach", 50, events, raise_at=6)])
    log_path = tmp_path / "t.jsonl"
    result = run_tree(root, system, max_sim_time=1.0, tick_log=TickLog(log_path), events={"fault": events})
    assert result.reason.startswith("safety: contact force 45.0 N")
    log = load_log(log_path)
    (fault,) = log.of_kind("fault")
    (trip,) = log.of_kind("safety")
    assert fault["message"] == "wrench spike injected" and fault["t"] == pytest.approx(0.04)  # tick 5
    assert trip["message"].startswith("contact force 45.0 N") and trip["t"] == pytest.approx(0.05)
    at_trip = [s for s in log.samples if s["t"] == pytest.approx(trip["t"])]
    assert at_trip and at_trip[0]["wrench"][2] == pytest.approx(43.0), "the tripping force is in the samples"


def test_policy_and_detector_taps_pass_through_once_and_are_removed() -> None:
    registry = load_all()
    align = registry["Align"].create("Align", registry["Align"].params())
    calls: list[Any] = []

    class Policy:
        obs_shape = (4, 4, 3)

        def predict(self, obs: Any) -> Any:
            calls.append(obs)
            return np.array([0.001, -0.0005])

    policy = Policy()
    align.policy = policy  # type: ignore[attr-defined]
    root = py_trees.composites.Sequence("Task", memory=True, children=[align])
    rec = Recorder(active_system(), root)
    rec.install()
    out = align.policy.predict("obs")  # type: ignore[attr-defined]
    assert calls == ["obs"] and list(out) == [0.001, -0.0005]
    assert align.policy.obs_shape == (4, 4, 3)  # type: ignore[attr-defined]
    assert rec.drain().actions == [[0.001, -0.0005]]
    rec.remove()
    assert align.policy is policy  # type: ignore[attr-defined]
    assert "capture" not in vars(rec.system.camera)


def test_robot_channels_without_a_robot_report_wrench_and_gripper_only() -> None:
    src = RobotChannels(active_system(), None)
    assert [c.name for c in src.channels] == ["wrench", "gripper"]
    assert set(src.sample()) == {"wrench", "gripper"}
