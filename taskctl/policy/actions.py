"""The alignment policies' actions: x/y offsets of the held gear, in metres.

- ``discrete`` (DQN): 8 actions, -1, +1, -5, +5 mm along x, then along y
  (:data:`DISCRETE_OFFSETS`);
- ``continuous`` (PPO): ``Box([-1, 1]^2)`` scaled to +-``max_step`` (5 mm).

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
#: Largest continuous step per axis, metres (PPO's actions in [-1, 1] are scaled by it).
DEFAULT_MAX_STEP = 0.005


def action_to_offset(action: Any, action_mode: str, max_step: float) -> tuple[float, float]:
    """(dx, dy) metres commanded by ``action``: a :data:`DISCRETE_OFFSETS` index, or a
    continuous action clipped to [-1, 1] and scaled by ``max_step``."""
    if action_mode == "discrete":
        return DISCRETE_OFFSETS[int(np.asarray(action).item())]
    a = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
    return float(a[0]) * max_step, float(a[1]) * max_step
