"""The tick loop against the one-joint test backend: outcomes, halts, stages and the tick log."""

from __future__ import annotations

import json
import math
import textwrap
import threading
from pathlib import Path
from typing import Any

import numpy as np
import py_trees
import pytest
from py_trees.behaviours import StatusQueue
from py_trees.common import Status

from hw.interface import ReturnType
from taskctl.bt.loader import load_tree
from taskctl.core import keys
from taskctl.core.errors import ConfigError, LifecycleError, MotionError, SafetyError
from taskctl.run.loop import run_tree, stage_nodes
from taskctl.ticklog.writer import TickLog, jsonable, stage_table
from tests.backend import OneJointArm, TinySystem, active_system

R, S, F = Status.RUNNING, Status.SUCCESS, Status.FAILURE


@pytest.fixture(autouse=True)
def clean_blackboard() -> None:
    py_trees.blackboard.Blackboard.clear()


class Mover(py_trees.behaviour.Behaviour):
    """Drives the joint at ``velocity`` every tick; SUCCESS after ``finish_after`` ticks."""

    def __init__(self, name: str, velocity: float = 0.5, finish_after: int | None = None) -> None:
        super().__init__(name)
        self.velocity = velocity
        self.finish_after = finish_after
        self.ticks = 0
        self.terminated: list[Status] = []
        self.setup_kwargs: dict[str, Any] = {}

    def setup(self, **kwargs: Any) -> None:
        self.setup_kwargs = kwargs
        self.system: TinySystem = kwargs["system"]

    def update(self) -> Status:
        self.ticks += 1
        arm = self.system.arm
        q = arm.read().position
        assert arm.command(q + self.velocity * self.system.control_period, np.full(1, self.velocity)) is ReturnType.OK
        self.feedback_message = f"q = {q[0]:.4f}"
        return S if self.finish_after is not None and self.ticks >= self.finish_after else R

    def terminate(self, new_status: Status) -> None:
        self.terminated.append(new_status)


class Raiser(py_trees.behaviour.Behaviour):
    """RUNNING, then raises ``exc`` on tick ``at``."""

    def __init__(self, name: str, exc: BaseException, at: int) -> None:
        super().__init__(name)
        self.exc, self.at, self.ticks = exc, at, 0

    def update(self) -> Status:
        self.ticks += 1
        if self.ticks >= self.at:
            raise self.exc
        return R


class Localise(py_trees.behaviour.Behaviour):
    """Writes a numpy peg position to the blackboard."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.bb = self.attach_blackboard_client(name)
        self.bb.register_key(key=keys.PEG_POSITION, access=py_trees.common.Access.WRITE)

    def update(self) -> Status:
        self.bb.set(keys.PEG_POSITION, np.array([0.5, 0.1, 0.02]))
        return S


class FencedSystem(TinySystem):
    """The test backend with a workspace limit: |q| > 0.032 rad is a safety violation."""

    def _step(self) -> ReturnType:
        result = super()._step()
        if abs(self.arm.read().position[0]) > 0.032:
            raise SafetyError("joint j0 left the workspace (|q| > 0.032 rad); motion stopped")
        return result


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """The start line, the status lines and the end line (channel samples and events left out)."""
    lines = [json.loads(line) for line in path.read_text(encoding="utf-8").split("\n") if line]
    return [r for r in lines if r.get("event") in (None, "start", "end")]


def assert_at_rest(arm: OneJointArm) -> None:
    q_target, v = arm.commands[-1]
    assert v == 0.0 and arm.v[0] == 0.0, "the runner must leave the arm holding"
    assert q_target == pytest.approx(arm.q[0]), "held at the measured position"


def test_success_stages_log_and_display(tmp_path: Path) -> None:
    grasp = StatusQueue("Grasp", queue=[R, R, S], eventually=None)
    move = Mover("Move", finish_after=3)
    root = py_trees.composites.Sequence("Task", memory=True,
                                        children=[grasp, Localise("Localise"), move, py_trees.behaviours.Success("Done")])
    system = active_system(control_period=0.01)
    shown: list[str] = []
    log_path = tmp_path / "run" / "ticks.jsonl"
    result = run_tree(root, system, max_sim_time=5.0, tick_log=TickLog(log_path, seed=11, config={"a": 1}),
                      display=shown.append, setup_kwargs={"models": "M"})
    assert result.status == S and result.reason == "" and result.success
    assert result.ticks == 5 and math.isclose(result.sim_time, 0.04)
    assert system.steps == 4
    assert move.setup_kwargs["system"] is system and move.setup_kwargs["models"] == "M"
    assert move.setup_kwargs["clock"]() == system.now()
    stages = {s.name: s for s in result.stages}
    assert list(stages) == ["Grasp", "Localise", "Move", "Done"]
    assert stages["Grasp"].status == "SUCCESS" and stages["Grasp"].sim_time_s == pytest.approx(0.02)
    assert (stages["Grasp"].start_s, stages["Grasp"].end_s) == (0.0, pytest.approx(0.02))
    assert stages["Move"].sim_time_s == pytest.approx(0.02)
    assert (stages["Move"].start_s, stages["Move"].end_s) == (pytest.approx(0.02), pytest.approx(0.04))
    assert stages["Localise"].sim_time_s == 0.0

    assert log_path.is_file() and not log_path.with_name("ticks.jsonl.tmp").exists()
    lines = read_jsonl(log_path)
    head, changes, end = lines[0], lines[1:-1], lines[-1]
    assert head["event"] == "start" and head["seed"] == 11 and head["config"] == {"a": 1}
    assert head["tree"]["name"] == "Task" and [c["name"] for c in head["tree"]["children"]] == list(stages)
    assert head["tree"]["children"][2]["path"] == "Task/Move"
    grasp_lines = [c for c in changes if c["node"] == "Grasp"]
    assert [(c["tick"], c["t"], c["status"]) for c in grasp_lines] == [(1, 0.0, "RUNNING"), (3, 0.02, "SUCCESS")]
    assert grasp_lines[0]["path"] == "Task/Grasp" and grasp_lines[0]["type"] == "StatusQueue"
    move_lines = [c for c in changes if c["node"] == "Move"]
    assert [c["status"] for c in move_lines] == ["RUNNING", "SUCCESS"] and move_lines[-1]["feedback"].startswith("q = ")
    bb = [c["blackboard"] for c in changes if c["blackboard"]]
    assert bb == [{keys.PEG_POSITION: [0.5, 0.1, 0.02]}]
    assert end == {**end, "event": "end", "status": "SUCCESS", "reason": "", "ticks": 5, "sim_time": 0.04}
    assert [s["name"] for s in end["stages"]] == list(stages)
    # one display per tick that changed some status, the last showing the finished tree
    assert len(shown) == len({c["tick"] for c in changes})
    assert shown[-1].splitlines()[0] == "→ Task [✓ SUCCESS]" and "Move [✓ SUCCESS]  q = " in shown[-1]


def test_failure_keeps_statuses_and_holds_the_arm() -> None:
    root = py_trees.composites.Sequence("Task", memory=True, children=[
        Mover("Move", finish_after=2), StatusQueue("Check", queue=[R, F], eventually=None),
        py_trees.behaviours.Success("Never")])
    system = active_system()
    result = run_tree(root, system, max_sim_time=5.0)
    assert result.status == F and result.reason == "Check failed", result.reason
    assert [s.status for s in result.stages] == ["SUCCESS", "FAILURE", "INVALID"]
    assert result.stages[2].start_s is None and result.stages[2].end_s is None
    assert_at_rest(system.arm)  # type: ignore[arg-type]


def test_max_sim_time_halts_running_leaves(tmp_path: Path) -> None:
    move = Mover("Move")
    root = py_trees.composites.Sequence("Task", memory=True, children=[move])
    system = active_system(control_period=0.01)
    log_path = tmp_path / "t.jsonl"
    result = run_tree(root, system, max_sim_time=0.5, tick_log=TickLog(log_path), settle_s=0.1)
    assert result.status == F and result.reason == "timeout"
    assert result.ticks == 50
    assert move.terminated == [Status.INVALID]
    assert math.isclose(result.sim_time, 0.6)  # 0.5 s of task + 0.1 s holding still
    assert result.stages[0].status == "RUNNING" and result.stages[0].end_s == pytest.approx(0.5)
    assert result.stages[0].sim_time_s == pytest.approx(0.5)
    assert_at_rest(system.arm)  # type: ignore[arg-type]
    lines = read_jsonl(log_path)
    assert [(c["node"], c["status"]) for c in lines[-3:-1]] == [("Task", "INVALID"), ("Move", "INVALID")]
    assert lines[-1]["reason"] == "timeout"


def test_ctrl_c_halts_terminates_holds_closes_and_reraises(tmp_path: Path) -> None:
    move = Mover("Move")
    root = py_trees.composites.Parallel("Task", policy=py_trees.common.ParallelPolicy.SuccessOnAll(),
                                        children=[move, Raiser("Operator", KeyboardInterrupt(), at=4)])
    system = active_system(control_period=0.01)
    log_path = tmp_path / "t.jsonl"
    with pytest.raises(KeyboardInterrupt):
        run_tree(root, system, max_sim_time=5.0, tick_log=TickLog(log_path))
    assert move.terminated == [Status.INVALID]
    assert all(n.status == Status.INVALID for n in root.iterate())
    assert_at_rest(system.arm)  # type: ignore[arg-type]
    q_rest = system.arm.read().position.copy()
    system.step()
    assert np.array_equal(system.arm.read().position, q_rest)
    end = read_jsonl(log_path)[-1]
    assert end["event"] == "end" and end["status"] == "FAILURE" and end["reason"] == "interrupted"


def test_ctrl_c_on_the_first_tick_still_stops_the_running_leaf() -> None:
    move = Mover("Move")
    root = py_trees.composites.Parallel("Task", policy=py_trees.common.ParallelPolicy.SuccessOnAll(),
                                        children=[move, Raiser("Operator", KeyboardInterrupt(), at=1)])
    system = active_system()
    with pytest.raises(KeyboardInterrupt):
        run_tree(root, system, max_sim_time=5.0)
    assert move.terminated == [Status.INVALID]
    assert_at_rest(system.arm)  # type: ignore[arg-type]


def test_safety_error_from_a_leaf_is_a_failed_run() -> None:
    move = Mover("Move")
    root = py_trees.composites.Parallel("Task", policy=py_trees.common.ParallelPolicy.SuccessOnAll(),
                                        children=[move, Raiser("Guard", SafetyError("force 80 N > 60 N"), at=3)])
    system = active_system()
    result = run_tree(root, system, max_sim_time=5.0)
    assert result.status == F and result.reason == "safety: force 80 N > 60 N"
    assert move.terminated == [Status.INVALID]
    assert_at_rest(system.arm)  # type: ignore[arg-type]


def test_safety_error_from_the_system_is_a_failed_run(tmp_path: Path) -> None:
    system = FencedSystem(control_period=0.01)
    system.configure()
    system.activate()
    move = Mover("Move")
    root = py_trees.composites.Sequence("Task", memory=True, children=[move])
    result = run_tree(root, system, max_sim_time=5.0, tick_log=TickLog(tmp_path / "t.jsonl"))
    assert result.status == F and result.reason.startswith("safety: joint j0 left the workspace")
    assert result.ticks == 7  # 0.5 rad/s * 0.01 s: the 7th step passes 0.032 rad
    assert result.stages[0].sim_time_s == pytest.approx(0.07)  # the step that raised counts
    assert move.terminated == [Status.INVALID]
    assert system.arm.commands[-1][1] == 0.0  # held (the fence keeps raising while it settles)
    assert read_jsonl(tmp_path / "t.jsonl")[-1]["reason"] == result.reason


def test_other_errors_are_raised_after_the_clean_up(tmp_path: Path) -> None:
    move = Mover("Move")
    root = py_trees.composites.Parallel("Task", policy=py_trees.common.ParallelPolicy.SuccessOnAll(),
                                        children=[move, Raiser("Plan", MotionError("IK failed at x=0.9 m"), at=2)])
    system = active_system()
    with pytest.raises(MotionError, match="IK failed"):
        run_tree(root, system, max_sim_time=5.0, tick_log=TickLog(tmp_path / "t.jsonl"))
    assert move.terminated == [Status.INVALID]
    assert_at_rest(system.arm)  # type: ignore[arg-type]
    assert read_jsonl(tmp_path / "t.jsonl")[-1]["reason"] == "error: IK failed at x=0.9 m"


def test_stop_event() -> None:
    stop = threading.Event()

    class Stopper(py_trees.behaviour.Behaviour):
        def update(self) -> Status:
            stop.set()
            return R

    move = Mover("Move")
    root = py_trees.composites.Parallel("Task", policy=py_trees.common.ParallelPolicy.SuccessOnAll(),
                                        children=[move, Stopper("Stopper")])
    result = run_tree(root, active_system(), max_sim_time=5.0, stop_event=stop)
    assert result.status == F and result.reason == "stopped" and result.ticks == 1
    assert move.terminated == [Status.INVALID]


def write_task(tmp_path: Path) -> Path:
    p = tmp_path / "task.yaml"
    p.write_text(textwrap.dedent("""
        tree:
          sequence: Assembly
          children:
            - {Wait: {seconds: 0.1}, name: Grasp}
            - retry: {attempts: 2}
              child:
                timeout: {seconds: 0.05}
                child: {Wait: {seconds: 1.0}, name: Stuck}
            - {Wait: {seconds: 0.04}, name: Settle}
        """), encoding="utf-8")
    return p


def test_rate_hz_steps_several_periods_per_tick(tmp_path: Path) -> None:
    root = load_tree(write_task(tmp_path), ["Retry.attempts=1", "Stuck.seconds=0.02"])
    system = active_system(control_period=0.01)
    result = run_tree(root, system, rate_hz=50.0, max_sim_time=5.0)
    # Grasp ticks at 0, .02, ... .10 (6 ticks), Stuck .10 .. .12, Settle .12 .. .16
    assert result.status == S and math.isclose(result.sim_time, 0.16)
    assert system.steps == 16 and result.ticks == 9
    with pytest.raises(ConfigError, match="must divide the control rate 100 Hz"):
        run_tree(load_tree(write_task(tmp_path)), active_system(0.01), rate_hz=30.0)
    with pytest.raises(ConfigError, match="must divide"):
        run_tree(load_tree(write_task(tmp_path)), active_system(0.01), rate_hz=200.0)


def test_loaded_task_fails_after_its_retries_and_is_deterministic(tmp_path: Path) -> None:
    runs = []
    for k in range(2):
        py_trees.blackboard.Blackboard.clear()
        log_path = tmp_path / f"run{k}.jsonl"
        result = run_tree(load_tree(write_task(tmp_path)), active_system(0.01), max_sim_time=5.0,
                          tick_log=TickLog(log_path, seed=3))
        runs.append((result, read_jsonl(log_path)))
    (result, lines), (_, lines2) = runs
    assert result.status == F and result.reason == "Stuck failed 2/2: timed out after 0.05 s", result.reason
    stages = {s.name: s for s in result.stages}
    assert stages["Grasp"].status == "SUCCESS" and stages["Grasp"].sim_time_s == pytest.approx(0.1)
    # two attempts of 0.05 s each: timeout fires at 0.15 (retry re-enters at 0.16) and at 0.21
    assert stages["Retry"].status == "FAILURE" and stages["Retry"].end_s == pytest.approx(0.21)
    assert stages["Settle"].status == "INVALID"
    stuck = [(c["t"], c["status"]) for c in lines if c.get("node") == "Stuck"]
    assert stuck == [(0.1, "RUNNING"), (0.15, "INVALID"), (0.16, "RUNNING"), (0.21, "INVALID")]
    assert lines[1:-1] == lines2[1:-1]  # same changes at the same ticks, no wall-time influence


def test_stage_nodes_look_through_decorators(tmp_path: Path) -> None:
    p = tmp_path / "t.yaml"
    p.write_text("tree: {timeout: {seconds: 9}, child: {sequence: S, children: [Succeed, {Wait: {seconds: 1}}]}}\n")
    assert [n for n, _ in stage_nodes(load_tree(p))] == ["Succeed", "Wait"]
    single = py_trees.behaviours.Success("Only")
    assert stage_nodes(single) == [("Only", single)]
    dup = py_trees.composites.Sequence("S", memory=True, children=[py_trees.behaviours.Success("W"),
                                                                  py_trees.behaviours.Success("W")])
    assert [n for n, _ in stage_nodes(dup)] == ["W", "W#2"]


def test_needs_an_active_system() -> None:
    system = TinySystem()
    system.configure()
    with pytest.raises(LifecycleError, match="ACTIVE"):
        run_tree(py_trees.behaviours.Success("x"), system)


def test_tick_log_is_atomic_and_jsonable(tmp_path: Path) -> None:
    path = tmp_path / "x.jsonl"
    log = TickLog(path, flush_every=1)
    log.write({"a": np.float64(1.5), "img": np.zeros((10, 10)), "nan": float("nan"), "v": np.arange(3)})
    assert not path.exists() and (tmp_path / "x.jsonl.tmp").is_file()
    log.close()
    log.close()  # idempotent
    assert path.is_file() and not (tmp_path / "x.jsonl.tmp").exists()
    (rec,) = read_jsonl(path)
    assert rec == {"a": 1.5, "img": {"shape": [10, 10], "dtype": "float64", "min": 0.0, "max": 0.0, "mean": 0.0},
                   "nan": None, "v": [0, 1, 2]}
    assert jsonable(Status.SUCCESS) == "SUCCESS"


def test_jsonable_arrays_match_their_elements_json() -> None:
    """A small array's JSON is that of its elements, whichever dtype (NaN and inf as None)."""
    for a in (np.array([0.1, -2.5, 3.0]), np.arange(6).reshape(3, 2), np.array([True, False]),
              np.array([1.5, np.nan, np.inf], dtype=np.float32), np.array([[0.25, np.nan]]), np.zeros(0),
              np.float64(2.0) * np.ones(()), np.array([1, 2], dtype=np.uint8), np.array(["a", "b"])):
        got, want = jsonable(a), jsonable([jsonable(x) for x in a.tolist()]) if a.ndim else jsonable(a.item())
        assert got == want and json.dumps(got) == json.dumps(want), a
    assert jsonable(np.array([[1.0, np.nan]])) == [[1.0, None]]
    assert jsonable({"a": (1, np.array([2.0]))}) == {"a": [1, [2.0]]}


def test_stage_table_text() -> None:
    from taskctl.ticklog.writer import StageRecord

    table = stage_table([StageRecord("Grasp", "SUCCESS", 2.1, 0.0, 2.1),
                         StageRecord("Align", "RUNNING", 10.25, 2.1, 12.35),
                         StageRecord("Rotate", "INVALID", 0.0, None, None)])
    lines = table.splitlines()
    assert lines[0].split() == ["stage", "status", "sim", "s", "start", "s", "end", "s"]
    assert lines[2].split() == ["Grasp", "SUCCESS", "2.100", "0.000", "2.100"]
    # the one vocabulary of run, view and the stage table (issue 15): stopped while running, never run
    assert lines[3].split() == ["Align", "STOPPED", "10.250", "2.100", "12.350"]
    assert lines[4].split() == ["Rotate", "NOT", "RUN", "0.000", "-", "-"]
    assert lines[-1].split() == ["total", "12.350"]


def test_seed_reaches_the_blackboard_before_setup(tmp_path: Path) -> None:
    p = tmp_path / "t.yaml"
    p.write_text(f"tree: {{CheckBlackboard: {{key: {keys.SEED}, expected: 5}}}}\n")
    assert run_tree(load_tree(p), active_system(), seed=5).success
    py_trees.blackboard.Blackboard.clear()
    assert not run_tree(load_tree(p), active_system(), seed=6).success


def test_observer_reports_changed_keys_and_reuses_large_array_summaries() -> None:
    from taskctl.ticklog.writer import TreeObserver

    writer = py_trees.blackboard.Client(name="w")
    for key in (keys.CONTACT_HEIGHT, "/camera/depth"):
        writer.register_key(key=key, access=py_trees.common.Access.WRITE)
    observer = TreeObserver(py_trees.behaviours.Success("x"))
    writer.set(keys.CONTACT_HEIGHT, np.float64(0.125))
    depth = np.zeros((48, 64))
    writer.set("/camera/depth", depth)
    changes = observer.blackboard_changes()
    assert changes[keys.CONTACT_HEIGHT] == 0.125 and changes["/camera/depth"]["shape"] == [48, 64]
    assert observer.blackboard_changes() == {}
    writer.set("/camera/depth", np.ones((48, 64)))  # a new array: noticed
    assert observer.blackboard_changes()["/camera/depth"]["mean"] == 1.0
    writer.set(keys.CONTACT_HEIGHT, 0.125)  # same value, new object: not a change
    assert observer.blackboard_changes() == {}
    writer.unset(keys.CONTACT_HEIGHT)
    assert observer.blackboard_changes() == {keys.CONTACT_HEIGHT: None}


def test_a_system_shut_down_mid_run_still_ends_cleanly(tmp_path: Path) -> None:
    system = active_system(control_period=0.01)

    class EStop(py_trees.behaviour.Behaviour):
        def update(self) -> Status:
            system.step()
            system.shutdown()  # the cell powered down, then reports why
            raise SafetyError("emergency stop pressed")

    root = py_trees.composites.Sequence("Task", memory=True, children=[EStop("EStop")])
    result = run_tree(root, system, tick_log=TickLog(tmp_path / "t.jsonl"))
    assert result.status == F and result.reason == "safety: emergency stop pressed"
    assert result.sim_time == pytest.approx(0.0)  # the last time the system could tell
    assert read_jsonl(tmp_path / "t.jsonl")[-1]["reason"] == result.reason
