"""The generic leaves (behaviors.common) and the behaviour registry's rules."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import py_trees
import pytest
from py_trees.common import Status

from behaviors.common import (
    CheckBlackboard,
    CheckBlackboardParams,
    SetBlackboard,
    SetBlackboardParams,
    Wait,
    WaitParams,
)
from behaviors.registry import REGISTRY, register
from taskctl.core import keys
from tests.backend import active_system

R, S, F = Status.RUNNING, Status.SUCCESS, Status.FAILURE


def test_wait_counts_simulated_seconds() -> None:
    system = active_system(control_period=0.1)
    wait = Wait("Wait", WaitParams(seconds=0.3))
    wait.setup(system=system)
    out = []
    for _ in range(5):
        wait.tick_once()
        out.append(wait.status)
        system.step()
    assert out == [R, R, R, S, R]  # S at t = 0.3; then a fresh wait starts


def test_set_and_check_blackboard() -> None:
    set_ = SetBlackboard("Set", SetBlackboardParams(key=keys.PEG_POSITION, value=[0.5, 0.1, 0.02]))
    near = CheckBlackboard("Near", CheckBlackboardParams(key=keys.PEG_POSITION, expected=[0.5, 0.1, 0.0201],
                                                        tolerance=1e-3))
    far = CheckBlackboard("Far", CheckBlackboardParams(key=keys.PEG_POSITION, expected=[0.5, 0.1, 0.03]))
    missing = CheckBlackboard("Missing", CheckBlackboardParams(key=keys.GEAR_IN_HAND, expected=True))
    missing.tick_once()
    assert missing.status == F and "not set" in missing.feedback_message
    set_.tick_once()
    near.tick_once()
    far.tick_once()
    assert (set_.status, near.status, far.status) == (S, S, F)

    w = py_trees.blackboard.Client(name="w")
    w.register_key(key=keys.GEAR_IN_HAND, access=py_trees.common.Access.WRITE)
    w.set(keys.GEAR_IN_HAND, np.bool_(True))
    missing.tick_once()
    assert missing.status == S  # numpy bool equals YAML true
    w.set(keys.GEAR_IN_HAND, 1)
    missing.tick_once()
    assert missing.status == F  # 1 is not true


def test_registry_rules() -> None:
    @dataclass(frozen=True, kw_only=True)
    class P:
        x: float = 1.0

    class Leaf(py_trees.behaviour.Behaviour):
        """First line is the doc.

        Not this one."""

        def __init__(self, name: str, params: P) -> None:
            super().__init__(name)

        def update(self) -> Status:
            return S

    try:
        register("TestOnlyLeaf", params=P)(Leaf)
        spec = REGISTRY["TestOnlyLeaf"]
        assert spec.doc == "First line is the doc." and spec.params is P
        assert isinstance(spec.create("n", P()), Leaf)
        with pytest.raises(ValueError, match="already registered"):
            register("Wait")(Leaf)
        with pytest.raises(ValueError, match="must be a dataclass"):
            register("Other", params=dict)
        with pytest.raises(ValueError, match="not a py_trees Behaviour"):
            register("Other")(int)  # type: ignore[type-var]
    finally:
        REGISTRY.pop("TestOnlyLeaf", None)
