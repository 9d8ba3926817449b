"""Where a run's wall time goes: wall seconds by part, each part charged only for itself.

A :class:`WallSplit` is handed to the code that owns a seam (the runner times the tree's
ticks and the tick log, the assembly the safety checks, ``taskctl bench motion`` the system's
step and the camera); each times its part with :meth:`WallSplit.part` or wraps a callable
with :meth:`WallSplit.timed`. A part entered while another runs (a capture inside a tree
tick, the channel sampler inside the tick log) is charged to itself alone and paused in the
outer one, so the parts add up to the wall time spent inside any of them, as a profiler's
own-time column does. Nothing is timed where no split is given.

Timing never changes what runs: a timed callable is called once with the same arguments and
its result returned unchanged.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])


class WallSplit:
    """Own wall seconds and calls per named part (see the module doc)."""

    def __init__(self, clock: Callable[[], float] = time.perf_counter) -> None:
        self.clock = clock
        self.seconds: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self._stack: list[str] = []
        self._since = 0.0

    def enter(self, name: str) -> None:
        now = self.clock()
        if self._stack:
            outer = self._stack[-1]
            self.seconds[outer] += now - self._since
        self.seconds.setdefault(name, 0.0)
        self.calls[name] = self.calls.get(name, 0) + 1
        self._stack.append(name)
        self._since = now

    def exit(self) -> None:
        now = self.clock()
        name = self._stack.pop()
        self.seconds[name] += now - self._since
        self._since = now

    @contextmanager
    def part(self, name: str) -> Iterator[None]:
        self.enter(name)
        try:
            yield
        finally:
            self.exit()

    def timed(self, fn: F, name: str) -> F:
        """``fn`` with each call charged to part ``name``."""

        def timed(*args: Any, **kwargs: Any) -> Any:
            self.enter(name)
            try:
                return fn(*args, **kwargs)
            finally:
                self.exit()

        return timed  # type: ignore[return-value]

    def total(self) -> float:
        return sum(self.seconds.values())


class TimedModel:
    """A model whose ``predict`` is charged to ``part`` (other attributes pass through)."""

    def __init__(self, inner: Any, split: WallSplit, part: str) -> None:
        self.inner, self.predict = inner, split.timed(inner.predict, part)

    def __getattr__(self, name: str) -> Any:  # obs_shape, input_shape, ... of the wrapped model
        if name == "inner":  # not set yet (copying, unpickling)
            raise AttributeError(name)
        return getattr(self.inner, name)


__all__ = ["TimedModel", "WallSplit"]
