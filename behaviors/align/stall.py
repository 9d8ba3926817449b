"""When a policy has stopped making progress: the one rule the local search begins on.

A policy step stalls when the policy has *arrived* (its offset is shorter than ``arrive``) or
*cycles*: the point it is at now is within ``revisit`` of a point it moved from before, or the
revisit rule (a DQN's ``avoid_revisits``) passed over a best action that would have gone back to
a point it was sent to. A policy that cycles around a goal it cannot resolve (A -> B -> A) has
the goal inside the cycle, so the verdict names where the cycle begins.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from behaviors.align.params import LocalSearchParams
from behaviors.align.state import Point

#: m: the smallest radius within which a passed-over target counts as a return to a visited
#: point (the revisit rule's own radius, 0.02 mm, is finer than a feeling policy's tolerance)
PASSED_OVER_MIN = 1e-4


@dataclass(frozen=True)
class Stall:
    """A stalled step: ``first`` is the index of the visited point the cycle begins at (None:
    arrived, no cycle)."""

    first: int | None


@dataclass(frozen=True)
class StallRule:
    """The tolerances (m) a policy step is judged against (see the module doc)."""

    arrive: float  # an offset shorter than this: arrived
    revisit: float  # back within this of a visited point: a cycle
    passed_over: float  # the revisit rule's passed-over target within this of a visited point: a cycle

    @classmethod
    def of(cls, p: LocalSearchParams, feels: bool) -> StallRule:
        """A feeling policy resolves the play itself: it arrives or cycles only within
        ``fine_arrive_tol``; an image-only one within ``arrive_tol`` and ``revisit_tol``."""
        arrive, revisit = (p.fine_arrive_tol, p.fine_arrive_tol) if feels else (p.arrive_tol, p.revisit_tol)
        return cls(arrive=arrive, revisit=revisit, passed_over=max(revisit, PASSED_OVER_MIN))

    def judge(self, offset: Point, here: Point, visited: Sequence[Point], passed_over: Point | None) -> Stall | None:
        """The verdict on a step of ``offset`` from ``here``, having moved from ``visited``;
        ``passed_over``: where the revisit rule kept the policy from going back to, if it did."""
        first = _first_within(visited, here, self.revisit)
        if first is None and passed_over is not None:
            first = _first_within(visited, passed_over, self.passed_over)
        if math.hypot(*offset) < self.arrive or first is not None or passed_over is not None:
            return Stall(first)
        return None


def _first_within(visited: Sequence[Point], pt: Point, radius: float) -> int | None:
    """Index of the first of ``visited`` within ``radius`` of ``pt``, if any."""
    return next((i for i, v in enumerate(visited) if math.dist(pt, v) < radius), None)


__all__ = ["PASSED_OVER_MIN", "Stall", "StallRule"]
