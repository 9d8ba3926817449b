"""Align's parameters, in the groups the behaviour's concerns fall into.

Each group is a frozen keyword-only dataclass declaring its fields' unit, range and meaning
(:func:`taskctl.core.config.param`); :class:`AlignParams` is all of them, with the flat keys a task
file gives under ``Align:`` (``press_force``, ``micro_radius_mm``, ...) and ``--set Align.KEY``.
The stall rule (:mod:`behaviors.align.stall`) is built from the safety net's group alone; the
task-file reference lists the keys group by group.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from taskctl.core.config import MAX_GUARDED_SPEED, nonnegative, param, positive
from taskctl.policy.actions import DEFAULT_STEP_FLOOR

#: The decodings a policy's manifest may give for its deployment (``decoding`` in manifest.json).
DecodingName = Literal["schedule", "revisits"]


@dataclass(frozen=True, kw_only=True)
class PolicyParams:
    """Policy: the method, its steps and the decodings between the network and the servo."""

    method: Literal["ppo", "dqn", "spiral"] = param(
        "ppo", unit="choice", doc="the alignment method: a policy (ppo, dqn) or the paper's spiral baseline")
    policy: str | None = param(
        None, unit="path", doc="the policy folder (manifest.json + weights); null: models/policies/<method>")
    settle: float = nonnegative(0.02, unit="s", doc="at rest before each picture a policy step takes")
    max_steps: int = positive(60, unit="count", doc="policy steps before the run fails")
    max_offset: float = positive(0.006, unit="m", doc="the clip on one policy step's x/y offset")
    decode: tuple[DecodingName, ...] = param(
        (), unit="choice", doc="the deployment decodings read from the policy's manifest (schedule, revisits); "
                               "empty: the network's own actions, as the two keys below and avoid_revisits say")
    step_decay: float = positive(
        1.0, le=1.0, why="1 = no schedule", unit="1",
        doc="the step-size schedule: each reversal of the policy's direction multiplies its later offsets by this")
    step_min_gain: float = positive(
        DEFAULT_STEP_FLOOR, le=1.0, why="1 = no schedule", unit="1",
        doc="the schedule's floor on that factor")
    avoid_revisits: bool = param(
        False, unit="flag", doc="a DQN step whose best action returns to a point it was sent to takes its best "
                                "action that does not (a greedy policy without memory repeats its cycle)")
    touch_z_speed: float = nonnegative(
        0.01, le=0.05, why="a touch's free-air speed", unit="m/s",
        doc="a feeling policy's lift and set-down in free air (0: the touch record's 3 mm/s)")

    def validate_policy(self) -> None:
        """Refuse a decoding given twice, or both by name and by its low-level keys."""
        if len(set(self.decode)) != len(self.decode):
            raise ValueError(f"decode names a decoding twice: {list(self.decode)}")
        if "schedule" in self.decode and (self.step_decay != 1.0 or self.step_min_gain != DEFAULT_STEP_FLOOR):
            raise ValueError("decode: [schedule] takes the step schedule from the policy's manifest; "
                             "give either it or step_decay / step_min_gain, not both")
        if "revisits" in self.decode and self.avoid_revisits:
            raise ValueError("decode: [revisits] and avoid_revisits: true say the same thing; give one")


@dataclass(frozen=True, kw_only=True)
class ContactParams:
    """Contact and compliance: the push on the peg top and yielding to the peg's edge."""

    press_force: float = positive(3.0, unit="N", doc="the light downward push while aligning")
    f_max: float = positive(25.0, unit="N", doc="the safety limit on the contact force: above it the run fails")
    rest_time: float = positive(0.06, unit="s", doc="for the push to settle before the resting height is taken")
    sink_depth: float = positive(
        0.00008, unit="m", doc="below the resting height: the bore caught the peg's edge, the search yields")
    f_lost: float = positive(
        1.0, unit="N", doc="the push's contact force below this: the bore is over the hole and the gear begins "
                           "to fall, so the sideways move yields (moving on, the bore strikes the peg's side)")
    lost_time: float = nonnegative(
        0.008, unit="s", doc="the push's force stays below f_lost this long before it counts as lost: a "
                             "contact's one-tick chatter as a slide begins (stick to slip) is not the hole")
    f_catch: float = positive(
        10.0, unit="N", doc="lateral, in the local spiral: caught on the peg's edge (sliding friction stays lower)")
    f_deadband: float = positive(1.5, unit="N", doc="lateral force (friction) not yielded to")
    comply_gain: float = positive(2.5e-4, unit="m/(N s)", doc="the tool's yield to the lateral force")
    comply_time: float = positive(0.4, unit="s", doc="of yielding before the search resumes")
    still_sinking: float = positive(
        0.0001, unit="m", doc="deeper than when the yielding began: the bore is entering, yield on")


@dataclass(frozen=True, kw_only=True)
class DropParams:
    """Drop check and probes: the gear dropped, and four sideways probes check it is on the peg."""

    drop_depth: float = positive(0.0012, unit="m", doc="below the contact height: the gear dropped")
    verify_move: float = positive(
        0.0006, unit="m", doc="each sideways probe after a drop (+x, -x, +y, -y); in the bore the peg stops it")
    verify_speed: float = positive(
        0.003, le=MAX_GUARDED_SPEED, why="a guarded speed", unit="m/s",
        doc="the probes' speed: slow, the bore meets a stiff peg (about 250 N/mm)")
    f_jam: float = positive(4.0, unit="N", doc="lateral: the peg resists a probe")


@dataclass(frozen=True, kw_only=True)
class LocalSearchParams:
    """Safety net: where a policy stops or cycles, a small local spiral finds the hole."""

    local_search: bool = param(
        True, unit="flag", doc="the safety net (local spiral, recoveries); false: the policy alone, the paper's "
                               "system (the compliance and the probes stay)")
    arrive_tol: float = positive(0.0006, unit="m", doc="an image-only policy's offset under this: it has arrived")
    revisit_tol: float = positive(
        0.0004, unit="m", doc="an image-only policy back within this of a point it visited: it cycles")
    fine_arrive_tol: float = positive(
        0.00005, unit="m", doc="a feeling policy (it resolves the play itself) has arrived, or come back to a "
                               "point, only within this")
    local_patience: int = positive(
        1, unit="count", doc="the local spiral begins at the policy's Nth arrival or return since the last one")
    micro_radius: float = positive(0.0012, unit="m", doc="the first local spiral's radius")
    micro_growth: float = positive(1.5, unit="1", doc="each further local spiral's radius, times the last one's")
    micro_radius_max: float = positive(0.003, unit="m", doc="the largest local spiral's radius")
    micro_pitch: float = positive(
        0.0002, unit="m", doc="the local spiral's pitch, under the 0.3 mm diametral play")
    micro_speed: float = positive(
        0.006, le=MAX_GUARDED_SPEED, why="a guarded speed", unit="m/s", doc="along the local spiral")
    refine_estimate: bool = param(
        True, unit="flag", doc="each local spiral's centre becomes the peg estimate's x/y for a fallback's "
                               "re-approach (seen from just above the peg: less camera calibration error)")
    refine_radius: float = positive(
        0.003, unit="m", doc="a local spiral's centre refines the estimate only this close to where the approach set "
                             "the gear down (the camera's estimate, whose p95 error is under 3.2 mm in either engine): "
                             "a policy that walked further off is no better an estimate than the camera")


@dataclass(frozen=True, kw_only=True)
class RecoveryParams:
    """Recovery: the gear slid off the peg's edge; lift, set it back down, the policy resumes."""

    recoveries: int = nonnegative(
        1, unit="count", doc="slide-off recoveries a run (local_search only, a policy method; 0: off, the run fails)")
    slide_back: float = positive(
        0.015, unit="m", doc="the set-down after a slide off, back along the step that slid it off (the peg top "
                             "bears the gear to about its tip radius plus the peg's, 11 + 4.85 mm, less a margin)")
    recover_lift: float = positive(0.001, unit="m", doc="above the resting height for the move back")


@dataclass(frozen=True, kw_only=True)
class SpiralParams:
    """Spiral baseline: the paper's Archimedean spiral about the contact point, at constant speed."""

    spiral_pitch: float = positive(0.00025, unit="m", doc="the spiral's pitch, matched to the clearance")
    spiral_radius: float = positive(0.018, unit="m", doc="the spiral's last radius: exhausted, the run fails")
    spiral_speed: float = positive(
        0.012, le=MAX_GUARDED_SPEED, why="a guarded speed", unit="m/s", doc="along the spiral")


@dataclass(frozen=True, kw_only=True)
class AlignParams(SpiralParams, RecoveryParams, LocalSearchParams, DropParams, ContactParams, PolicyParams):
    """All of Align's parameters: the groups above, as flat task-file keys."""

    def validate(self) -> None:
        self.validate_policy()


__all__ = ["AlignParams", "ContactParams", "DecodingName", "DropParams", "LocalSearchParams", "PolicyParams",
           "RecoveryParams", "SpiralParams"]
