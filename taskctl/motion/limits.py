"""Speed scaling of the Panda's limits (the limits themselves are in :mod:`hw.panda`)."""

from __future__ import annotations

import numpy as np

from hw.readings import JointLimits
from taskctl.core.errors import MotionError


def scaled(limits: JointLimits, speed_scale: float) -> JointLimits:
    """Slow a motion down uniformly: velocity x s, acceleration x s^2, jerk x s^3.

    Scaling all three this way stretches a time-optimal rest-to-rest profile by 1/s in
    time without changing its path. Position and effort limits are unchanged.
    """
    s = float(speed_scale)
    if not (np.isfinite(s) and 0.0 < s <= 1.0):
        raise MotionError(f"speed_scale must be in (0, 1], got {speed_scale!r}")
    return JointLimits(
        lower=limits.lower.copy(), upper=limits.upper.copy(), velocity=limits.velocity * s,
        acceleration=limits.acceleration * s**2, jerk=limits.jerk * s**3, effort=limits.effort.copy(),
    )
