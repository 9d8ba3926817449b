"""Archimedean spiral search (the paper's heuristic baseline).

The spiral about a centre is ``r = pitch * theta / (2 pi)``: successive turns are ``pitch``
apart radially. It is traversed at constant linear speed along the curve, so the position
is a function of the arc length ``s = speed * t``; the arc length of the spiral is

    s(theta) = (b / 2) * (theta * sqrt(1 + theta^2) + asinh(theta)),   b = pitch / (2 pi)

and is inverted with Newton's method. Offsets are x/y in metres, relative to the centre.
"""

from __future__ import annotations

import math

import numpy as np


class SpiralSearch:
    """A spiral of ``pitch`` (m between turns) out to ``max_radius`` (m) at ``speed`` (m/s)."""

    def __init__(
        self,
        pitch: float,
        max_radius: float,
        speed: float,
        *,
        centre: tuple[float, float] = (0.0, 0.0),
        phase: float = 0.0,
    ) -> None:
        if not (pitch > 0 and max_radius > 0 and speed > 0):
            raise ValueError("SpiralSearch: pitch, max_radius and speed must be > 0")
        self.pitch = float(pitch)
        self.max_radius = float(max_radius)
        self.speed = float(speed)
        self.centre = (float(centre[0]), float(centre[1]))
        self.phase = float(phase)
        self.b = self.pitch / (2.0 * math.pi)
        self.theta_max = self.max_radius / self.b
        self.total_length = self.length_at_theta(self.theta_max)

    @property
    def duration(self) -> float:
        """Seconds to travel the whole spiral at ``speed``."""
        return self.total_length / self.speed

    def length_at_theta(self, theta: float) -> float:
        """Arc length (m) from the centre to angle ``theta`` (rad)."""
        return 0.5 * self.b * (theta * math.sqrt(1.0 + theta * theta) + math.asinh(theta))

    def theta_at_length(self, s: float) -> float:
        """Angle (rad) at arc length ``s`` (m), clamped to [0, theta_max]."""
        if s <= 0.0:
            return 0.0
        if s >= self.total_length:
            return self.theta_max
        theta = math.sqrt(2.0 * s / self.b)  # large-theta approximation, an upper bound
        for _ in range(50):
            f = self.length_at_theta(theta) - s
            step = f / (self.b * math.sqrt(1.0 + theta * theta))
            theta = max(theta - step, 0.0)
            if abs(step) < 1e-13:
                break
        return theta

    def offset_at_theta(self, theta: float) -> tuple[float, float]:
        """(x, y) m at angle ``theta``."""
        r = self.b * theta
        a = theta + self.phase
        return self.centre[0] + r * math.cos(a), self.centre[1] + r * math.sin(a)

    def offset_at_length(self, s: float) -> tuple[float, float]:
        """(x, y) m after travelling ``s`` m along the spiral (clamped to its end)."""
        return self.offset_at_theta(self.theta_at_length(s))

    def offset_at_time(self, t: float) -> tuple[float, float]:
        """(x, y) m at time ``t`` s after the start (constant speed; clamped to the end)."""
        return self.offset_at_length(self.speed * t)

    def done(self, t: float) -> bool:
        """Whether the spiral has been fully travelled at time ``t``."""
        return self.speed * t >= self.total_length

    def waypoints(self, step: float) -> np.ndarray:
        """(N, 2) points every ``step`` m of arc length, the centre first, the end last."""
        if step <= 0:
            raise ValueError("waypoints: step must be > 0")
        n = max(int(math.ceil(self.total_length / step - 1e-9)), 1)
        lengths = [min(i * step, self.total_length) for i in range(n + 1)]
        return np.array([self.offset_at_length(s) for s in lengths], dtype=np.float64)


def spiral_waypoints(
    pitch: float,
    max_radius: float,
    step: float,
    *,
    centre: tuple[float, float] = (0.0, 0.0),
    phase: float = 0.0,
) -> np.ndarray:
    """(N, 2) x/y points (m) on the spiral, ``step`` m apart along the curve."""
    return SpiralSearch(pitch, max_radius, 1.0, centre=centre, phase=phase).waypoints(step)
