"""Align's phases and the small state objects each phase keeps (see :mod:`behaviors.align`).

Pure bookkeeping, no I/O: the behaviour reads the sensors once per tick, hands the reading
to the phase in force, and commands the servo with what the phase decided. Positions are
x/y in metres (world frame), forces in newtons, times in simulated seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from numpy.typing import NDArray

from hw.readings import Wrench
from taskctl.motion.touch import Touch
from taskctl.policy.actions import StepSchedule
from taskctl.policy.spiral import SpiralSearch

Point = tuple[float, float]


class Phase(Enum):
    """Where an Align run stands; each tick runs the handler of the phase in force."""

    REST = "rest"  # the push settles; at the end the resting height is taken
    SPIRAL = "spiral"  # the baseline: an Archimedean spiral about the contact point
    POLICY = "policy"  # policy steps: move, settle, take a picture, ask for the next offset
    LOCAL_SPIRAL = "local spiral"  # the policy stopped moving: a small spiral where it stopped
    YIELD = "yield"  # caught on the peg's edge: the search pauses, the tool yields sideways
    PROBE = "probe"  # dropped: four sideways probes check that the peg is inside the bore
    CENTRE = "centre"  # probed: the bore moves to midway between the contacts
    # the probes met nothing (the gear slid off the peg's edge): lift clear of the peg top, move
    # back against the step that slid it off, set down, and the policy resumes (the safety net's)
    RECOVER = "recover"


#: The phases in which the search runs (and the peg's edge can catch the bore).
SEARCH_PHASES = (Phase.SPIRAL, Phase.POLICY, Phase.LOCAL_SPIRAL)

#: The phase set: where each phase may go next. A drop (the tool height falls ``drop_depth``
#: below the contact) goes to PROBE from any phase but the probes' own and the recovery's lift;
#: a run begins at REST (``initialise``).
TRANSITIONS: dict[Phase, frozenset[Phase]] = {
    Phase.REST: frozenset({Phase.SPIRAL, Phase.POLICY, Phase.PROBE}),
    Phase.SPIRAL: frozenset({Phase.YIELD, Phase.PROBE}),
    Phase.POLICY: frozenset({Phase.LOCAL_SPIRAL, Phase.YIELD, Phase.PROBE}),
    Phase.LOCAL_SPIRAL: frozenset({Phase.POLICY, Phase.YIELD, Phase.PROBE}),
    Phase.YIELD: frozenset({*SEARCH_PHASES, Phase.PROBE}),
    Phase.PROBE: frozenset({Phase.CENTRE, Phase.RECOVER}),
    Phase.CENTRE: frozenset(),
    Phase.RECOVER: frozenset({Phase.POLICY, Phase.PROBE}),
}


@dataclass(frozen=True)
class Reading:
    """One tick's sensing: the wrench's force (N), the tool height (m) and derived values."""

    force: NDArray[np.float64]  # (3,) bias-removed, + z = pushed up
    z: float  # tool height (m)
    depth: float  # m below the contact height
    f_lat: float  # N, lateral force magnitude
    now: float  # s
    torque: NDArray[np.float64] | None = None  # (3,) bias-removed, N m (a feeling policy reads it)


@dataclass
class LowForce:
    """How long a force has read below a threshold: a debounce, so that one tick's contact
    chatter (a slide's first instants, stick to slip) is not taken for a lost contact."""

    since: float | None = None  # s: below the threshold since then (None: it is not)

    def lasting(self, force: float, threshold: float, now: float, duration: float) -> bool:
        """Whether ``force`` has read below ``threshold`` at every reading for ``duration`` s."""
        if force >= threshold:
            self.since = None
            return False
        if self.since is None:
            self.since = now
        return now - self.since >= duration - 1e-9


@dataclass
class Run:
    """What an Align run reports at its end: the x/y path, the step count, its start time."""

    t0: float
    z_contact: float  # m: the height at which the gear first rested on the peg
    path: list[Point]
    steps: int = 0
    z_rest: float | None = None  # m: the resting height under the push (taken at the end of REST)
    local_searches: int = 0  # local spirals begun (the policy stopped moving)
    yields: int = 0  # times the bore caught the peg's edge and the tool yielded
    found_by: str | None = None  # the search phase in force at the drop (see Align.attribution)
    found_while_yielding: bool = False  # the drop came while yielding to the peg's edge
    recoveries: int = 0  # times the gear slid off the peg's edge and was set back on it
    revisits_avoided: int = 0  # policy steps that took a DQN's next-best action (AlignParams.avoid_revisits)
    scheduled: int = 0  # policy steps whose offset the step schedule shrank (AlignParams.step_decay)
    push: LowForce = field(default_factory=LowForce)  # how long the push has read too light

    def attribution(self, spiral: bool) -> dict[str, object]:
        """Who found the hole, and what it took (for the evaluations' per-trial records).

        ``spiral``: the run was the spiral method, whose ``steps`` count millimetres of spiral
        (``spiral_mm``), not policy steps.
        """
        return {"found_by": self.found_by, "found_while_yielding": self.found_while_yielding,
                "policy_steps": 0 if spiral else self.steps, "spiral_mm": self.steps if spiral else 0,
                "local_searches": self.local_searches, "yields": self.yields, "recoveries": self.recoveries,
                "revisits_avoided": self.revisits_avoided, "scheduled_steps": self.scheduled,
                "decoded_by": self.decodings_acted()}

    def decodings_acted(self) -> list[str]:
        """The hand-written decodings that changed at least one of the network's actions."""
        return [name for name, n in (("schedule", self.scheduled), ("revisits", self.revisits_avoided)) if n > 0]

    def record(self, pt: Point) -> None:
        """Append ``pt`` to the path unless it is within 10 um of the last point."""
        if math.dist(pt, self.path[-1]) > 1e-5:
            self.path.append(pt)


@dataclass
class SpiralRun:
    """A spiral travelled at constant speed from ``t_start``; a pause shifts its clock."""

    search: SpiralSearch
    t_start: float

    def length(self, now: float) -> float:
        """Arc length (m) travelled at ``now``."""
        return (now - self.t_start) * self.search.speed

    def pause(self, duration: float) -> None:
        """The search stood still for ``duration`` s: resume where it paused."""
        self.t_start += duration


@dataclass
class PolicyWalk:
    """The policy's steps: the points it moved from (since the last local spiral), the time
    the arm came to rest, and how many local spirals have run."""

    visited: list[Point] = field(default_factory=list)
    t_settled: float | None = None
    local_runs: int = 0
    stalls: int = 0  # arrivals and returns to a visited point since the last local spiral
    local: SpiralRun | None = None  # the local spiral, while one runs (Phase.LOCAL_SPIRAL)
    touch: Touch | None = None  # a feeling policy's step: the touch under way (lift, move, press, rest)
    reading: Wrench | None = None  # the last touch's own reading (tared, averaged), when it took one
    step_schedule: StepSchedule | None = None  # AlignParams.step_decay's schedule, made at the first offset
    moved_from: Point | None = None  # where the latest policy step (or local spiral) began
    commanded: list[Point] = field(default_factory=list)  # the servo targets of the policy's steps (avoid_revisits)
    # where the policy's best action would have sent the gear back to, when avoid_revisits took
    # another: for the local search that is a return (a stall), as it would have been without the rule
    wanted_back: Point | None = None
    # the policy's last step as commanded (after any schedule): a policy with a step history reads
    # it beside the wrench; None at the walk's first step and after a local spiral (a fresh start)
    last_step: Point | None = None

    @property
    def gain(self) -> float:
        """The schedule's factor on the policy's offsets now."""
        return self.step_schedule.gain if self.step_schedule is not None else 1.0

    def schedule_of(self, decay: float, floor: float) -> StepSchedule:
        """The step-size schedule (:class:`StepSchedule`), made at its first use."""
        if self.step_schedule is None:
            self.step_schedule = StepSchedule(decay, floor)
        return self.step_schedule

    def schedule(self, offset: Point, decay: float, floor: float) -> Point:
        """The policy's ``offset`` through the step-size schedule."""
        return self.schedule_of(decay, floor)(offset)

    def at_rest(self, settled: bool, now: float, settle: float) -> bool:
        """Whether the arm has been settled for ``settle`` s (a moving arm restarts the wait)."""
        if not settled:
            self.t_settled = None
            return False
        if self.t_settled is None:
            self.t_settled = now
        return now - self.t_settled >= settle

    def touching(self) -> bool:
        """A touch is under way (in free air, coming down or not yet at rest): the contact
        checks do not apply."""
        return self.touch is not None and self.touch.moving

    def cycle_centre(self, here: Point, first: int | None) -> tuple[Point, int]:
        """Centre of the cycle from ``visited[first]`` on (just ``here`` without a cycle), its length."""
        cycle = self.visited[first:] if first is not None else [here]
        return (float(np.mean([c[0] for c in cycle])), float(np.mean([c[1] for c in cycle]))), len(cycle)


@dataclass
class Yielding:
    """Caught on the peg's edge: yield to the lateral force until ``until``, then resume
    ``resume`` (the paused search phase) and shift ``clock`` (its spiral, if any) by the
    pause; ``depth0`` is the depth when the window began."""

    until: float
    paused_at: float
    depth0: float
    resume: Phase
    clock: SpiralRun | None

    def extend_if_sinking(self, now: float, depth: float, still_sinking: float, window: float) -> None:
        """At the window's end, while the gear still sinks, open another window: the bore is
        entering over the peg, and moving on now would drag the half-engaged gear sideways."""
        if now >= self.until and depth - self.depth0 > still_sinking:
            self.until, self.depth0 = now + window, depth


def edge_force(force: NDArray[np.float64], f_lat: float, deadband: float) -> Point:
    """The part of the lateral force above friction's level (``deadband`` N), to yield to."""
    scale = max(0.0, f_lat - deadband) / f_lat if f_lat > 0 else 0.0
    return float(force[0]) * scale, float(force[1]) * scale


def slide_back_point(dropped_at: Point, moved_from: Point | None, back: float) -> Point | None:
    """Where to set the gear down again after it slid off the peg's edge at ``dropped_at``,
    moving from ``moved_from``: ``back`` m against that move. The peg top bore the gear up to
    its edge, about the held gear's tip radius plus the peg's from the axis, so a move that
    slid off outwards left the axis about that far behind it. None when the move is too short
    to give a direction (under 0.2 mm)."""
    if moved_from is None:
        return None
    dx, dy = dropped_at[0] - moved_from[0], dropped_at[1] - moved_from[1]
    n = math.hypot(dx, dy)
    if n < 2e-4:
        return None
    return dropped_at[0] - back * dx / n, dropped_at[1] - back * dy / n


@dataclass
class Probing:
    """After the drop: sideways probes of ``move`` m from ``origin``, +x, -x, +y, -y.

    In the bore the peg stops each probe within the 0.15 mm radial play; beside the peg
    (the gear slid off its edge) one direction is free. The contacts give the peg's axis.
    """

    origin: Point
    move: float
    probes: list[Point] = field(default_factory=list)
    touched: list[Point] = field(default_factory=list)

    def __post_init__(self) -> None:
        m = self.move
        self.probes = [(m, 0.0), (-m, 0.0), (0.0, m), (0.0, -m)]

    def target(self) -> Point:
        """Where the current probe moves the bore to."""
        return self.origin[0] + self.probes[0][0], self.origin[1] + self.probes[0][1]

    def resisted(self, force: NDArray[np.float64], f_jam: float) -> bool:
        """Whether the peg pushes back against the current probe by more than ``f_jam`` N."""
        u = np.asarray(self.probes[0]) / self.move
        return bool(-(float(force[0]) * u[0] + float(force[1]) * u[1]) > f_jam)

    def touch(self, here: Point) -> Point | None:
        """The current probe met the peg at ``here``: on to the next; after the last, the
        peg's axis (midway between the opposite contacts), else None."""
        self.probes.pop(0)
        self.touched.append(here)
        if self.probes:
            return None
        t = self.touched
        return (t[0][0] + t[1][0]) / 2, (t[2][1] + t[3][1]) / 2
