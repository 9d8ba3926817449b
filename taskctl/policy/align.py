"""One interface for the alignment methods, so one behaviour drives policies and spiral alike.

An :class:`AlignMethod` is reset with the current estimate of the gear's x/y offset from the
peg axis (metres, world frame; None when unknown), then asked for one relative move at a
time from the current wrist image: ``next_offset(obs) -> (dx, dy)`` metres, or None when the
method has nothing left to try (step budget spent, spiral finished). The caller moves the
gear by the offset, checks for the drop onto the peg (force/height), and asks again.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from taskctl.policy.spiral import SpiralSearch


@runtime_checkable
class AlignMethod(Protocol):
    """reset(estimate) then next_offset(obs) until it returns None."""

    def reset(self, start_offset_estimate: tuple[float, float] | None = None) -> None: ...

    def next_offset(self, obs: np.ndarray | None) -> tuple[float, float] | None: ...


class _Predicts(Protocol):
    def predict(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray: ...


class PolicyAlign:
    """A learned policy (:class:`~taskctl.policy.weights.AlignPolicy`) as an AlignMethod.

    The policy reads the offset from the image, so the estimate is not used. After
    ``max_steps`` moves (the training episode length) it returns None.
    """

    def __init__(self, policy: _Predicts, *, max_steps: int = 30, deterministic: bool = True) -> None:
        if max_steps < 1:
            raise ValueError("PolicyAlign: max_steps must be >= 1")
        self.policy = policy
        self.max_steps = int(max_steps)
        self.deterministic = deterministic
        self.steps = 0

    def reset(self, start_offset_estimate: tuple[float, float] | None = None) -> None:
        self.steps = 0

    def next_offset(self, obs: np.ndarray | None) -> tuple[float, float] | None:
        if self.steps >= self.max_steps:
            return None
        if obs is None:
            raise ValueError("PolicyAlign.next_offset needs the wrist image")
        self.steps += 1
        dx, dy = self.policy.predict(obs, deterministic=self.deterministic)
        return float(dx), float(dy)


class SpiralAlign:
    """Spiral search as an AlignMethod: ignores the image, returns the next spiral segment.

    The spiral is centred on the estimated peg position (``-start_offset_estimate`` from the
    pose at reset; the pose at reset itself when the estimate is None) and walked in
    segments of ``step`` m of arc length. ``segment_time`` is the time per segment at the
    spiral's speed.
    """

    def __init__(self, search: SpiralSearch, *, step: float = 0.001) -> None:
        if step <= 0:
            raise ValueError("SpiralAlign: step must be > 0")
        self.search = search
        self.step = float(step)
        self._points = np.zeros((0, 2))
        self._index = 0
        self._current = np.zeros(2)
        self.reset(None)

    @property
    def segment_time(self) -> float:
        """Seconds per ``step`` segment at the spiral's speed."""
        return self.step / self.search.speed

    def reset(self, start_offset_estimate: tuple[float, float] | None = None) -> None:
        ex, ey = start_offset_estimate if start_offset_estimate is not None else (0.0, 0.0)
        self._points = self.search.waypoints(self.step) + np.array([-ex, -ey]) - np.asarray(self.search.centre)
        self._current = np.zeros(2)
        self._index = 1 if np.allclose(self._points[0], 0.0, atol=1e-12) else 0

    def next_offset(self, obs: np.ndarray | None = None) -> tuple[float, float] | None:
        if self._index >= len(self._points):
            return None
        target = self._points[self._index]
        delta = target - self._current
        self._current = target.copy()
        self._index += 1
        return float(delta[0]), float(delta[1])
