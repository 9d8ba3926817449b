"""SimTimeout and Retry, ticked against scripted children and the one-joint test backend."""

from __future__ import annotations

import time

import py_trees
import pytest
from py_trees.behaviours import StatusQueue
from py_trees.common import Status

from taskctl.bt.nodes import DECORATORS, RetryParams, TimeoutParams
from taskctl.core import keys
from taskctl.core.clock import SimTimeout
from taskctl.core.errors import TreeError
from tests.backend import active_system

R, S, F = Status.RUNNING, Status.SUCCESS, Status.FAILURE


@pytest.fixture(autouse=True)
def clean_blackboard() -> None:
    py_trees.blackboard.Blackboard.clear()


class ManualClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def setup(root: py_trees.behaviour.Behaviour, **kwargs: object) -> None:
    for node in root.iterate():
        node.setup(**kwargs)


def test_sim_timeout_fails_a_running_child_at_the_simulated_deadline() -> None:
    child = StatusQueue("Approach", queue=[R], eventually=R)
    timeout = SimTimeout("Timeout", child, duration=0.5)
    clock = ManualClock()
    setup(timeout, clock=clock)
    seen, child_seen, feedback = [], [], []
    for k in range(8):
        clock.t = 0.1 * k
        timeout.tick_once()
        seen.append(timeout.status)
        child_seen.append(child.status)
        feedback.append(timeout.feedback_message)
    assert seen[:5] == [R] * 5  # t = 0.0 .. 0.4
    assert seen[5] == F  # t = 0.5: the deadline
    assert child_seen[5] == Status.INVALID  # stopped, so its terminate ran
    assert feedback[5] == "timed out after 0.5 s"
    assert seen[6:] == [R, R]  # re-entered: a fresh deadline from t = 0.6


def test_sim_timeout_ignores_wall_time() -> None:
    child = StatusQueue("Approach", queue=[R], eventually=R)
    timeout = SimTimeout("Timeout", child, duration=0.001)
    wall = py_trees.decorators.Timeout("WallTimeout", StatusQueue("W", queue=[R], eventually=R), duration=0.001)
    setup(timeout, clock=lambda: 42.0)  # the simulated clock stands still
    timeout.tick_once()
    wall.tick_once()
    time.sleep(0.01)  # 10 wall ms, 0 simulated
    timeout.tick_once()
    wall.tick_once()
    assert timeout.status == R
    assert wall.status == F  # py_trees' own Timeout would have fired


def test_sim_timeout_passes_the_child_result_through() -> None:
    timeout = SimTimeout("Timeout", StatusQueue("C", queue=[R, S], eventually=None), duration=1.0)
    setup(timeout, clock=lambda: 0.0)
    timeout.tick_once()
    timeout.tick_once()
    assert timeout.status == S and timeout.feedback_message == "succeeded after 0.00 s of 1 s"


def test_sim_timeout_clock_sources() -> None:
    system = active_system(control_period=0.25)
    t1 = SimTimeout("T", StatusQueue("C", queue=[R], eventually=R), duration=0.5)
    setup(t1, system=system)
    t1.tick_once()
    system.step()
    t1.tick_once()
    assert t1.status == R
    system.step()
    t1.tick_once()
    assert t1.status == F  # 0.5 s of the system's clock

    t2 = SimTimeout("T2", StatusQueue("C", queue=[R], eventually=R), duration=1.0)
    setup(t2)  # no clock kwargs: the blackboard
    with pytest.raises(TreeError, match="no simulated clock"):
        t2.tick_once()
    writer = py_trees.blackboard.Client(name="test")
    writer.register_key(key=keys.SIM_TIME, access=py_trees.common.Access.WRITE)
    t2.stop(Status.INVALID)
    writer.set(keys.SIM_TIME, 10.0)
    t2.tick_once()
    writer.set(keys.SIM_TIME, 11.0)
    t2.tick_once()
    assert t2.status == F


def make_retry(attempts: int, child: py_trees.behaviour.Behaviour) -> py_trees.behaviour.Behaviour:
    """A retry decorator built exactly as the loader builds ``retry: {attempts: N}``."""
    return DECORATORS["retry"].make("Retry", RetryParams(attempts=attempts), child)


def test_retry_gives_attempts_tries() -> None:
    retry = make_retry(3, StatusQueue("Insert", queue=[F, F, S], eventually=None))
    statuses = []
    for _ in range(3):
        retry.tick_once()
        statuses.append(retry.status)
    assert statuses == [R, R, S]
    assert retry.feedback_message == "succeeded at attempt 3/3"

    retry = make_retry(2, StatusQueue("Insert", queue=[F, F, S], eventually=None))
    statuses = []
    for _ in range(2):
        retry.tick_once()
        statuses.append(retry.status)
    assert statuses == [R, F]
    assert retry.feedback_message == "failed 2/2"  # taskctl's words, not py_trees' "final failure [status: ...]"


def test_retry_around_sim_timeout_retries_timed_out_attempts() -> None:
    clock = ManualClock()
    inner = DECORATORS["timeout"].make("Timeout", TimeoutParams(seconds=0.2), StatusQueue("A", queue=[R], eventually=R))
    retry = make_retry(2, inner)
    setup(retry, clock=clock)
    out = []
    for k in range(7):
        clock.t = 0.1 * k
        retry.tick_once()
        out.append(retry.status)
    # attempt 1 times out at t=0.2 (retry keeps RUNNING), attempt 2 starts at 0.3 and times out at 0.5
    assert out == [R, R, R, R, R, F, R]
    clock.t = 0.1
    retry.tick_once()
    retry.tick_once()  # attempt 1 of the new entry
    assert retry.feedback_message == "attempt 1/2"
