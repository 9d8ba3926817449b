"""Generic leaves every task file may use: Wait, Succeed, Fail, SetBlackboard, CheckBlackboard.

They touch no hardware. ``Wait`` counts simulated seconds on the clock handed to ``setup``
(see :func:`taskctl.bt.loader.setup_clock`), never wall time, so a run is the same on a slow machine.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import py_trees
from py_trees.common import Access, Status

from behaviors.registry import NoParams, register
from taskctl.core.clock import setup_clock
from taskctl.core.config import nonnegative, param


@dataclass(frozen=True, kw_only=True)
class WaitParams:
    seconds: float = nonnegative(unit="s", doc="simulated time to wait")


@register("Wait", params=WaitParams)
class Wait(py_trees.behaviour.Behaviour):
    """RUNNING for `seconds` of simulated time, then SUCCESS."""

    def __init__(self, name: str, params: WaitParams) -> None:
        super().__init__(name)
        self.params = params
        self._clock: Callable[[], float] | None = None
        self._start = 0.0

    def setup(self, **kwargs: Any) -> None:
        self._clock = setup_clock(kwargs)

    def initialise(self) -> None:
        self._start = self._now()

    def update(self) -> Status:
        elapsed = self._now() - self._start
        self.feedback_message = f"waited {elapsed:.3f} of {self.params.seconds:.3f} s"
        # 1e-9 s slack: a clock that accumulates control periods in floats lands a hair short.
        return Status.SUCCESS if elapsed >= self.params.seconds - 1e-9 else Status.RUNNING

    def _now(self) -> float:
        if self._clock is None:
            self._clock = setup_clock({})
        return self._clock()


@register("Succeed")
class Succeed(py_trees.behaviour.Behaviour):
    """Always SUCCESS (a placeholder or the end of a fallback)."""

    def __init__(self, name: str, params: NoParams) -> None:
        super().__init__(name)
        self.params = params

    def update(self) -> Status:
        return Status.SUCCESS


@register("Fail")
class Fail(py_trees.behaviour.Behaviour):
    """Always FAILURE (forces a fallback branch, or marks a path that must not be taken)."""

    def __init__(self, name: str, params: NoParams) -> None:
        super().__init__(name)
        self.params = params

    def update(self) -> Status:
        return Status.FAILURE


@dataclass(frozen=True, kw_only=True)
class SetBlackboardParams:
    key: str = param(unit="key", doc="absolute blackboard key, e.g. /grasp/gear_in_hand (see taskctl.core.keys)")
    value: Any = param(unit="value", doc="the value written")

    def validate(self) -> None:
        if not self.key.strip("/"):
            raise ValueError("key must name a blackboard key, e.g. /grasp/gear_in_hand")


@register("SetBlackboard", params=SetBlackboardParams)
class SetBlackboard(py_trees.behaviour.Behaviour):
    """Write `value` to blackboard `key`, then SUCCESS."""

    def __init__(self, name: str, params: SetBlackboardParams) -> None:
        super().__init__(name)
        self.params = params
        self.blackboard = self.attach_blackboard_client(name)
        self.blackboard.register_key(key=params.key, access=Access.WRITE)

    def update(self) -> Status:
        self.blackboard.set(self.params.key, self.params.value, overwrite=True)
        self.feedback_message = f"{self.params.key} = {self.params.value!r}"
        return Status.SUCCESS


@dataclass(frozen=True, kw_only=True)
class CheckBlackboardParams:
    key: str = param(unit="key", doc="absolute blackboard key")
    expected: Any = param(unit="value", doc="the value the key must hold")
    tolerance: float = nonnegative(0.0, unit="value", doc="absolute, in the key's own unit, for numbers and "
                                                          "numeric arrays")

    def validate(self) -> None:
        if not self.key.strip("/"):
            raise ValueError("key must name a blackboard key, e.g. /grasp/gear_in_hand")


@register("CheckBlackboard", params=CheckBlackboardParams)
class CheckBlackboard(py_trees.behaviour.Behaviour):
    """SUCCESS if blackboard `key` equals `expected` (within `tolerance`), else FAILURE."""

    #: a guard condition: its FAILURE is an answer ("no"), not a fault; views show it neutrally
    condition = True

    def __init__(self, name: str, params: CheckBlackboardParams) -> None:
        super().__init__(name)
        self.params = params
        self.blackboard = self.attach_blackboard_client(name)
        self.blackboard.register_key(key=params.key, access=Access.READ)

    def update(self) -> Status:
        key = self.params.key
        if not self.blackboard.exists(key):
            self.feedback_message = f"{key} is not set"
            return Status.FAILURE
        value = self.blackboard.get(key)
        if _matches(value, self.params.expected, self.params.tolerance):
            self.feedback_message = f"{key} == {self.params.expected!r}"
            return Status.SUCCESS
        self.feedback_message = f"{key} is {value!r}, expected {self.params.expected!r}"
        return Status.FAILURE


def _matches(value: Any, expected: Any, tolerance: float) -> bool:
    """Equality for blackboard values: numbers and numeric arrays within ``tolerance``."""
    boolish = (bool, np.bool_)
    if isinstance(value, boolish) or isinstance(expected, boolish):
        return isinstance(value, boolish) and isinstance(expected, boolish) and bool(value) == bool(expected)
    numeric = (int, float, np.number, np.ndarray, list, tuple)
    if isinstance(value, numeric) and isinstance(expected, numeric):
        try:
            a = np.asarray(value, dtype=float)
            b = np.asarray(expected, dtype=float)
        except (TypeError, ValueError):
            return bool(value == expected)
        return a.shape == b.shape and bool(np.all(np.abs(a - b) <= tolerance))
    return bool(value == expected)
