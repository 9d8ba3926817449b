"""The alignment policies' actions: x/y offsets of the held gear, in metres.

- ``discrete`` (DQN): 8 actions, -1, +1, -5, +5 mm along x, then along y
  (:data:`DISCRETE_OFFSETS`);
- ``continuous`` (PPO): ``Box([-1, 1]^2)`` scaled to +-``max_step`` (5 mm).

The ``fine`` discrete table (12 actions: +-0.2, +-1, +-5 mm along x, then y) is the feeling
DQN's: from a 1 mm lattice it cannot end within the 0.15 mm play; on a 0.2 mm lattice every
point lies within 0.14 mm of a node.

Shared by the offline grid env, the sim env and the Align behaviour, so all three move the
gear by the same offsets.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

ActionMode = Literal["discrete", "continuous"]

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


def action_to_offset(action: Any, action_mode: str, max_step: float, table: str = "paper") -> tuple[float, float]:
    """(dx, dy) metres commanded by ``action``: an index into the discrete ``table``, or a
    continuous action clipped to [-1, 1] and scaled by ``max_step``."""
    if action_mode == "discrete":
        return discrete_offsets(table)[int(np.asarray(action).item())]
    a = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
    return float(a[0]) * max_step, float(a[1]) * max_step
