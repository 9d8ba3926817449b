"""Simulated time for behaviours: the clock a node reads, and a timeout on that clock.

A tree must behave the same however fast the machine is, so nothing here reads wall time.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import py_trees
from py_trees.common import Status

from taskctl.core import keys
from taskctl.core.errors import TreeError

Behaviour = py_trees.behaviour.Behaviour


def setup_clock(kwargs: Mapping[str, Any]) -> Callable[[], float]:
    """The simulated clock a node should read, chosen from its ``setup(**kwargs)``.

    In order: ``clock=`` (a callable returning seconds), ``system=`` (its ``now``), else the
    blackboard key :data:`taskctl.core.keys.SIM_TIME`, which the runner writes before every tick.
    Never wall time: a tree must behave the same however fast the machine is.
    """
    clock = kwargs.get("clock")
    if clock is not None:
        if not callable(clock):
            raise TreeError(f"setup(clock=...) must be a callable returning seconds, got {clock!r}")
        return clock  # type: ignore[no-any-return]
    system = kwargs.get("system")
    if system is not None:
        return system.now  # type: ignore[no-any-return]
    return _blackboard_clock


def _blackboard_clock() -> float:
    try:
        return float(py_trees.blackboard.Blackboard.get(keys.SIM_TIME))
    except KeyError:
        raise TreeError(
            f"no simulated clock: pass clock= or system= to setup(), or set blackboard key {keys.SIM_TIME}"
        ) from None


class SimTimeout(py_trees.decorators.Decorator):
    """:class:`py_trees.decorators.Timeout` on SIMULATED time.

    py_trees' Timeout reads ``time.monotonic()``, so a 20 s limit would mean 20 wall seconds
    of however many simulated ones the machine managed. This one reads the clock chosen by
    :func:`setup_clock` (``clock=``/``system=`` in ``setup`` kwargs, else the blackboard). When
    the child is still RUNNING ``duration`` seconds after this decorator was entered, the child
    is stopped (``INVALID``: its ``terminate`` stops motion) and this returns FAILURE.
    """

    def __init__(self, name: str, child: Behaviour, duration: float) -> None:
        super().__init__(name=name, child=child)
        self.duration = duration
        self.finish_time = 0.0
        self._clock: Callable[[], float] = _blackboard_clock

    def setup(self, **kwargs: Any) -> None:
        self._clock = setup_clock(kwargs)

    def initialise(self) -> None:
        self.finish_time = self._clock() + self.duration
        self.feedback_message = ""

    def update(self) -> Status:
        now = self._clock()
        running = self.decorated.status == Status.RUNNING
        # 1e-9 s slack: a clock that sums control periods in floats lands a hair short.
        if running and now >= self.finish_time - 1e-9:
            self.feedback_message = f"timed out after {self.duration:g} s"
            self.decorated.stop(Status.INVALID)
            return Status.FAILURE
        if running:
            self.feedback_message = f"{self.finish_time - now:.1f} s of {self.duration:g} s left"
        else:
            took = self.duration - (self.finish_time - now)
            word = "succeeded" if self.decorated.status == Status.SUCCESS else "failed"
            self.feedback_message = f"{word} after {took:.2f} s of {self.duration:g} s"
        return self.decorated.status
