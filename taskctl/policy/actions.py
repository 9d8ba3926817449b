"""The alignment policies' actions: x/y offsets of the held gear, in metres.

- ``discrete`` (DQN): 8 actions, -1, +1, -5, +5 mm along x, then along y
  (:data:`DISCRETE_OFFSETS`);
- ``continuous`` (PPO): ``Box([-1, 1]^2)`` scaled to +-``max_step`` (5 mm), each axis either
  in proportion (``linear``) or as ``sign(a) a^2`` (``quadratic``: the same reach, with the
  network's resolution concentrated on the short steps the play needs; the action's ``curve``
  in the policy's manifest, part of what the network's output means, not a decoding).

The ``fine`` discrete table (12 actions: +-0.2, +-1, +-5 mm along x, then y) is the feeling
DQN's: from a 1 mm lattice it cannot end within the 0.15 mm play; on a 0.2 mm lattice every
point lies within 0.14 mm of a node.

Shared by the offline grid env, the sim env and the Align behaviour, so all three move the
gear by the same offsets. :class:`StepSchedule` is Align's step-size schedule on a policy's
offsets, shared with the offline evaluation that scores a policy as it is deployed.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import numpy as np

ActionMode = Literal["discrete", "continuous"]
ActionCurve = Literal["linear", "quadratic"]
#: The continuous action's curves (see the module doc).
CURVES: tuple[str, ...] = ("linear", "quadratic")

#: Discrete action table: index -> (dx, dy) in metres (the paper's {-1, +1, -5, +5} mm on x, y).
DISCRETE_OFFSETS: tuple[tuple[float, float], ...] = (
    (-0.001, 0.0),
    (+0.001, 0.0),
    (-0.005, 0.0),
    (+0.005, 0.0),
    (0.0, -0.001),
    (0.0, +0.001),
    (0.0, -0.005),
    (0.0, +0.005),
)
#: The feeling DQN's table (see the module doc).
FINE_OFFSETS: tuple[tuple[float, float], ...] = tuple(
    (s * d, 0.0) for d in (0.0002, 0.001, 0.005) for s in (-1, 1)) + tuple(
    (0.0, s * d) for d in (0.0002, 0.001, 0.005) for s in (-1, 1))
#: A finer feeling table (16 actions: +-0.1, +-0.5, +-2, +-6 mm along x, then y): on its 0.1 mm
#: lattice about seven points lie within the 0.15 mm play of any hole instead of one or two.
FINE01_OFFSETS: tuple[tuple[float, float], ...] = tuple(
    (s * d, 0.0) for d in (0.0001, 0.0005, 0.002, 0.006) for s in (-1, 1)) + tuple(
    (0.0, s * d) for d in (0.0001, 0.0005, 0.002, 0.006) for s in (-1, 1))
TABLES = {"paper": DISCRETE_OFFSETS, "fine": FINE_OFFSETS, "fine01": FINE01_OFFSETS}
#: The tables a feeling policy (a touch record) may train with.
FEELING_TABLES = ("fine", "fine01")


def discrete_offsets(table: str) -> tuple[tuple[float, float], ...]:
    """The discrete action table named ``table`` (``paper``, ``fine`` or ``fine01``)."""
    if table not in TABLES:
        raise ValueError(f"unknown action table {table!r}; expected one of {', '.join(TABLES)}")
    return TABLES[table]


#: Largest continuous step per axis, metres (PPO's actions in [-1, 1] are scaled by it).
DEFAULT_MAX_STEP = 0.005


def continuous_offsets(actions: Any, max_step: float, curve: str = "linear") -> np.ndarray:
    """(N, 2) metres for continuous ``actions`` (N, 2), clipped to [-1, 1], through ``curve``
    and scaled by ``max_step``."""
    a = np.clip(np.asarray(actions, dtype=np.float64).reshape(-1, 2), -1.0, 1.0)
    if curve == "quadratic":
        a = np.sign(a) * a * a
    elif curve != "linear":
        raise ValueError(f"unknown action curve {curve!r}; expected one of {', '.join(CURVES)}")
    return a * max_step


def action_to_offset(action: Any, action_mode: str, max_step: float, table: str = "paper",
                     curve: str = "linear") -> tuple[float, float]:
    """(dx, dy) metres commanded by ``action``: an index into the discrete ``table``, or a
    continuous action clipped to [-1, 1], through ``curve`` and scaled by ``max_step``."""
    if action_mode == "discrete":
        return discrete_offsets(table)[int(np.asarray(action).item())]
    dx, dy = continuous_offsets(action, max_step, curve)[0]
    return float(dx), float(dy)


#: The step-size schedule's default floor on the factor (Align's ``step_min_gain``).
DEFAULT_STEP_FLOOR = 0.125


class StepSchedule:
    """The step-size schedule on a policy's offsets: each time the policy reverses (its offset
    points against the previous one) the factor on its offsets shrinks by ``decay``, down to
    ``floor``; ``decay`` 1 = off. One per episode (Align's ``step_decay``, ``step_min_gain``)."""

    def __init__(self, decay: float = 1.0, floor: float = DEFAULT_STEP_FLOOR) -> None:
        if not (0.0 < decay <= 1.0 and 0.0 < floor <= 1.0):
            raise ValueError(f"step schedule: decay and floor must lie in (0, 1] (1 = off), got {decay:g} and {floor:g}")
        self.decay, self.floor = float(decay), float(floor)
        self.gain = 1.0
        self.last: tuple[float, float] | None = None  # the policy's previous offset, before the factor

    def _gain_after(self, offset: tuple[float, float]) -> float:
        prev = self.last
        if self.decay < 1.0 and prev is not None and offset[0] * prev[0] + offset[1] * prev[1] < 0.0:
            return max(self.floor, self.gain * self.decay)
        return self.gain

    def peek(self, offset: tuple[float, float]) -> tuple[float, float]:
        """What :meth:`__call__` would return for ``offset``, leaving the schedule as it is."""
        g = self._gain_after(offset)
        return offset[0] * g, offset[1] * g

    def __call__(self, offset: tuple[float, float]) -> tuple[float, float]:
        """``offset`` (m) times the factor, after this offset's reversal (if it is one) shrank it."""
        self.gain = self._gain_after(offset)
        self.last = (float(offset[0]), float(offset[1]))
        return offset[0] * self.gain, offset[1] * self.gain


#: m: a discrete policy's scheduled move "returns" when it lands this near a point it was at
#: (its moves are multiples of 0.06 mm at the schedule's floor: far above this)
REVISIT_TOL = 2e-5


def pick_unvisited(ranked: np.ndarray, here: tuple[float, float], visited: Sequence[tuple[float, float]],
                   schedule: StepSchedule, within: float = REVISIT_TOL) -> int:
    """Align's ``avoid_revisits`` rule: the index of the first of a discrete policy's offsets
    ``ranked`` (K, 2) m, best value first, whose move through ``schedule`` lands farther than
    ``within`` from every point of ``visited`` (the points the walk was at, ``here`` included);
    0 (the policy's best) when each of them returns. A greedy policy without memory that comes
    back to a point sees what it saw there and repeats its cycle; its next-best action goes on
    from there instead."""
    pts = np.asarray([*visited, here], dtype=np.float64).reshape(-1, 2)
    for k, off in enumerate(np.asarray(ranked, dtype=np.float64).reshape(-1, 2)):
        dx, dy = schedule.peek((float(off[0]), float(off[1])))
        land = np.array([here[0] + dx, here[1] + dy])
        if float(np.min(np.hypot(*(pts - land).T))) > within:
            return k
    return 0
