"""Stage 2: align the held gear's bore with the peg it can no longer see.

The gear rests on the peg top under a light, force-regulated push. Each step the wrist
image goes to the alignment method, whose x/y offset the servo executes; the gear drops
when the bore comes over the peg, and the drop ends the behaviour.

Methods:
- ``ppo`` / ``dqn``: a policy trained on the offline grid (1 mm cells). When it stops
  moving (its offset is under ``arrive_tol``, or it comes back to a point it visited) the
  bore is within about a cell of the peg, finer than the grid can say; a small local spiral
  of ``micro_pitch`` (below the 0.3 mm diametral play), centred where the policy stopped or
  on the mean of the points it cycles over, then finds the hole; the policy resumes if that
  spiral ends without a drop, and the next local spiral is larger.
- a policy that feels (its manifest's ``obs_wrench``) reads the wrench beside the image, and
  each of its steps is a fresh touch (:class:`taskctl.motion.touch.Touch`: lift 0.3 mm, move,
  set down under the push, rest) as the grid was recorded, so the reading is the contact's,
  not the last slide's friction; it resolves the play itself, so it "arrives" or "cycles"
  only within ``fine_arrive_tol``.
- ``spiral``: the paper's baseline, an Archimedean spiral about the contact point with a
  pitch matched to the clearance, at constant speed.

The gear "drops" when the measured tool height falls ``drop_depth`` below the contact
height; four sideways probes then check that the peg really is inside the bore (off the
peg's edge one direction is free) and centre the bore between the contacts. When the bore
catches the peg's edge (it sinks ``sink_depth`` below its resting height, or in the local
spiral the lateral force passes ``f_catch``) the search pauses and the tool yields to the
lateral force for up to ``comply_time``: the edge pushes the bore towards the peg's axis, so
yielding centres it, as a laterally compliant arm would; it yields on while the gear keeps
sinking, and if it does not drop, the search resumes where it paused.

When the probes meet nothing, a policy method's safety net (``local_search``; ``recoveries``
times a run) lifts the gear clear of the peg top and sets it down ``slide_back`` against the
step that slid it off (the peg top bears the gear out to about its tip radius plus the peg's),
and the policy resumes; a hole found after that is credited to the safety net, not the policy.

The run is a state machine over :class:`~behaviors._align_phases.Phase` (REST, then SPIRAL
or POLICY / LOCAL_SPIRAL, YIELD pausing either, PROBE and CENTRE after the drop, RECOVER
between a slide off the peg's edge and the policy's next step); each
phase keeps its state in a small object of :mod:`behaviors._align_phases`.

Decisions from outside: built with ``agent_obs_shape``, Align loads no policy; when a policy
step is due it takes the picture and waits: :attr:`Align.awaiting` holds the image, that
tick commands nothing (the caller holds the world still), and :meth:`Align.act` answers.
The next tick repeats the waiting one on fresh readings and a fresh picture and executes
the answer. The fine-tuning env (:mod:`taskctl.training.sim_env`) drives Align this way.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from py_trees.common import Status

from behaviors._align_phases import (
    SEARCH_PHASES,
    Phase,
    Point,
    PolicyWalk,
    Probing,
    Reading,
    Run,
    SpiralRun,
    Yielding,
    edge_force,
    slide_back_point,
)
from behaviors.base import RobotLeaf
from behaviors.registry import register
from taskctl.core import keys
from taskctl.core.config import MAX_GUARDED_SPEED, positive
from taskctl.core.errors import ConfigError, MotionError
from taskctl.models import resolve
from taskctl.motion.servo import CartesianServo
from taskctl.motion.touch import Touch, TouchParams, TouchPhase
from taskctl.policy.actions import DEFAULT_STEP_FLOOR, pick_unvisited
from taskctl.policy.observation import preprocess, wrench_features
from taskctl.policy.spiral import SpiralSearch

if TYPE_CHECKING:
    from taskctl.policy.weights import AlignPolicy


@dataclass(frozen=True, kw_only=True)
class AlignParams:
    method: Literal["ppo", "dqn", "spiral"] = "ppo"
    policy: str | None = None  # policy folder; default models/policies/<method>
    press_force: float = positive(3.0)  # N, the light downward push while aligning
    f_max: float = positive(25.0)  # N, safety limit
    drop_depth: float = positive(0.0012)  # m below the contact height: the gear is on the peg
    sink_depth: float = positive(0.00008)  # m below the resting height: the bore caught the peg's edge
    rest_time: float = positive(0.06)  # s for the push to settle before the resting height is taken
    f_deadband: float = positive(1.5)  # N of lateral force (friction) not yielded to
    f_jam: float = positive(4.0)  # N lateral: the bore caught the peg's edge
    f_catch: float = positive(10.0)  # N lateral in the local spiral: caught on the peg's edge
    # N: the contact force under the push falls below this: the bore is over the hole and the
    # gear begins to fall, so the sideways move stops and yields (moving on, the falling bore
    # strikes the peg's side at the exact clearance: 31 N, a safety stop, on realistic seed 18)
    f_lost: float = positive(1.0)
    comply_gain: float = positive(2.5e-4)  # m/(N s), yielding to the lateral force
    comply_time: float = positive(0.4)  # s of yielding before the search resumes
    still_sinking: float = positive(0.0001)  # m deeper than when the yielding began: yield on
    settle: float = 0.02  # s at rest before each image
    max_steps: int = positive(60)  # policy steps before giving up
    arrive_tol: float = positive(0.0006)  # m: a policy offset smaller than this = "here"
    micro_radius: float = positive(0.0012)  # m, local spiral after the policy arrives
    micro_growth: float = positive(1.5)  # each further local spiral's radius, times the last one's
    micro_radius_max: float = positive(0.003)  # m
    # the centre of each local spiral becomes the peg estimate's x/y (for a fallback's
    # re-approach): seen from just above the peg, it suffers less from a camera calibration
    # error than the detection from the viewing pose
    refine_estimate: bool = True
    # False = policy-only, the paper's system: every policy offset is executed until a drop or
    # max_steps; no local spiral when the policy stops or cycles (the compliance to the peg's
    # edge and the probes after a drop stay: they are the arm's and the check's, not a search)
    local_search: bool = True
    # m: a feeling policy (it resolves the play itself) has arrived, or come back to a point,
    # only within this; the image-only policies use arrive_tol and 0.4 mm
    fine_arrive_tol: float = positive(0.00005)
    # the local search begins at the policy's Nth arrival or return to a visited point since the
    # last one (1: at the first); a feeling policy's touches differ enough that it often breaks a
    # cycle by itself: a larger value gives it that chance before the safety net takes over
    local_patience: int = positive(1)
    # the step-size schedule: each reversal of the policy's direction multiplies its later offsets
    # by this (1 = off), down to step_min_gain; near the hole a policy that overshoots by about its
    # own step (0.3-0.8 mm around the axis for 60 steps: the realistic policy-only failures) converges
    step_decay: float = positive(1.0)
    step_min_gain: float = positive(DEFAULT_STEP_FLOOR)
    # a DQN's step whose best action would return the gear to a point it was sent to before
    # (within 0.02 mm) takes its best action that does not (taskctl.policy.actions.pick_unvisited):
    # a greedy policy without memory that comes back sees what it saw and repeats its cycle.
    # Its own values choose; counted per run as revisits_avoided. For the local search (assisted)
    # such a step still counts as a return to a visited point. False = the greedy policy
    avoid_revisits: bool = False  # a DQN sent back to a point takes its best action that goes on
    # the policy's deployment decodings, as its manifest's `decoding` gives them: "schedule" (its
    # step_decay / step_min_gain), "revisits" (avoid_revisits). Empty = the network's own actions
    # (what the low-level keys above say); a decoding named here and set above as well is refused
    decode: tuple[Literal["schedule", "revisits"], ...] = ()
    # the lift and the set-down to 0.1 mm above the resting height; the press that meets the peg
    # keeps the servo's 3 mm/s, as the record was taken. 10 mm/s: a touch 0.51 -> 0.42 s, the
    # same readings (seed 31's first 30 starts, policy only: 30 / 30 either way, 6.27 -> 5.38 s)
    touch_z_speed: float = 0.01  # m/s: a feeling policy's touches in free air (0 = the record's 3 mm/s)
    micro_pitch: float = positive(0.0002)  # m
    micro_speed: float = positive(0.006, le=MAX_GUARDED_SPEED, why="a guarded speed")  # m/s
    spiral_pitch: float = positive(0.00025)  # m, the baseline's spiral
    spiral_radius: float = positive(0.018)  # m
    spiral_speed: float = positive(0.012, le=MAX_GUARDED_SPEED, why="a guarded speed")  # m/s
    max_offset: float = positive(0.006)  # m, clip on one policy step
    verify_move: float = positive(0.0006)  # m: after a drop, sideways probes (both ways) the peg must stop
    verify_speed: float = positive(0.003, le=MAX_GUARDED_SPEED, why="a guarded speed")  # m/s: slow, the bore meets a stiff peg (~250 N/mm)
    # the safety net (local_search only, a policy method): when the probes after a drop meet
    # nothing, the gear slid off the peg's edge; it is lifted clear of the peg top, set down
    # slide_back m back against the step that slid it off, and the policy resumes, up to
    # `recoveries` times a run (0 = off: the run fails there, as policy-only runs always do).
    # 15 mm: the peg top bears the gear until about the held gear's tip radius plus the peg's
    # from the axis (11 + 4.85 mm; measured: it slid off 16.2 mm out), less a margin
    slide_back: float = positive(0.015)  # m: the set-down after a slide off, back along its step
    recoveries: int = 1  # slide-off recoveries a run (>= 0; 0 = off)
    recover_lift: float = positive(0.001)  # m above the resting height for the move back

    def validate(self) -> None:
        if not (math.isfinite(self.touch_z_speed) and 0.0 <= self.touch_z_speed <= 0.05):
            raise ValueError(f"touch_z_speed must be within [0, 0.05] m/s (0 = the record's), got {self.touch_z_speed:g}")
        if self.recoveries < 0:
            raise ValueError(f"recoveries must be >= 0 (0 = off), got {self.recoveries}")
        if len(set(self.decode)) != len(self.decode):
            raise ValueError(f"decode names a decoding twice: {list(self.decode)}")
        if "schedule" in self.decode and (self.step_decay != 1.0 or self.step_min_gain != DEFAULT_STEP_FLOOR):
            raise ValueError("decode: [schedule] takes the step schedule from the policy's manifest; "
                             "give either it or step_decay / step_min_gain, not both")
        if "revisits" in self.decode and self.avoid_revisits:
            raise ValueError("decode: [revisits] and avoid_revisits: true say the same thing; give one")
        if self.step_decay > 1.0 or self.step_min_gain > 1.0:
            raise ValueError(f"step_decay and step_min_gain must be <= 1 (1 = no schedule), got "
                             f"{self.step_decay:g} and {self.step_min_gain:g}")


@dataclass(frozen=True)
class Decoding:
    """What stands between the network's action and the servo: the step schedule (a factor on
    the offsets, shrunk at each reversal; 1 = off) and the DQN revisit rule. All off: the
    network's own action (the PPO's mean, the DQN's argmax) is what the arm executes."""

    step_decay: float = 1.0
    step_min_gain: float = DEFAULT_STEP_FLOOR
    avoid_revisits: bool = False

    @property
    def schedule(self) -> bool:
        return self.step_decay < 1.0

    def record(self) -> dict[str, Any]:
        """``{"schedule": {...} | None, "revisits": bool}``: for the JSON of an evaluation and a run's provenance."""
        return {"schedule": ({"step_decay": self.step_decay, "step_min_gain": self.step_min_gain}
                             if self.schedule else None), "revisits": self.avoid_revisits}

    def names(self) -> list[str]:
        return [n for n, on in (("schedule", self.schedule), ("revisits", self.avoid_revisits)) if on]


def load_align_policy(path: str, models: dict[str, Any]) -> AlignPolicy:
    key = f"policy:{path}"
    if key not in models:
        from taskctl.policy.weights import load_policy  # the network (torch) when a tree loads one

        models[key] = load_policy(resolve(path))
    return models[key]


Handler = Callable[[Reading], Status | None]

#: s the tool holds still between the slide off the peg's edge and the recovery's lift
RECOVER_HOLD = 0.05


@register("Align", params=AlignParams)
class Align(RobotLeaf):
    """Image -> policy (PPO, DQN) or spiral -> x/y offset with a light push, until the gear drops.

    ``agent_obs_shape`` (H, W, 3): the policy is outside (see the module doc: :attr:`awaiting`,
    :meth:`act`); no policy is loaded and ``params.policy`` is not used.
    """

    def __init__(self, name: str, params: AlignParams, *,
                 agent_obs_shape: tuple[int, int, int] | None = None, agent_touch: TouchParams | None = None) -> None:
        super().__init__(name)
        self.p = params
        self.keys(read=(keys.PEG_TOP_Z, keys.CONTACT_HEIGHT),
                  write=(keys.ALIGN_PATH, keys.ALIGN_TIME, keys.ALIGN_STEPS, keys.ALIGN_ATTRIBUTION,
                         keys.PEG_POSITION))
        self.agent_obs_shape = agent_obs_shape
        self.agent_touch = agent_touch  # the outside agent feels: it steps by touches and reads the wrench
        self.policy: AlignPolicy | None = None
        self.decoding = Decoding(params.step_decay, params.step_min_gain, params.avoid_revisits)
        self.servo: CartesianServo | None = None
        self.phase = Phase.REST
        self._run: Run | None = None
        self._search: SpiralRun | PolicyWalk | None = None  # the method's search, for the whole run
        self._yield: Yielding | None = None  # in Phase.YIELD
        self._probe: Probing | None = None  # in Phase.PROBE and Phase.CENTRE
        self._recover: Touch | None = None  # in Phase.RECOVER: the move back onto the peg top
        self._recover_to: Point = (0.0, 0.0)  # where it sets the gear down
        self._recover_at = 0.0  # s: the hold before the lift ends
        self._free_limits: Any = None  # the servo's limits before the probes slowed it
        self._awaiting: np.ndarray | dict[str, np.ndarray] | None = None
        self._answer: Point | None = None
        self._handlers: dict[Phase, Handler] = {
            Phase.REST: self._rest, Phase.SPIRAL: self._search_tick, Phase.POLICY: self._search_tick,
            Phase.LOCAL_SPIRAL: self._search_tick, Phase.YIELD: self._yield_tick,
            Phase.PROBE: self._probe_tick, Phase.CENTRE: self._centre_tick, Phase.RECOVER: self._recover_tick}
        self._plans: dict[Phase, Handler] = {
            Phase.SPIRAL: self._spiral_plan, Phase.POLICY: self._policy_plan, Phase.LOCAL_SPIRAL: self._local_plan}

    def setup(self, **kwargs: Any) -> None:
        super().setup(**kwargs)
        if self.p.method != "spiral" and self.agent_obs_shape is None:
            folder = self.p.policy or f"models/policies/{self.p.method}"
            self.policy = load_align_policy(folder, self.models)
            if self.policy.algo != self.p.method:
                raise ConfigError(f"Align {self.name!r}: method: {self.p.method} but the policy folder {folder} "
                                  f"holds a {self.policy.algo} policy (its manifest's algo); set method: "
                                  f"{self.policy.algo}, or policy: a {self.p.method} folder")
        self.decoding = self._decoding()
        if self.decoding.avoid_revisits and (self.policy is None or self.policy.algo != "dqn"):
            what = ("an outside agent's steps" if self.agent_obs_shape is not None else
                    "the spiral" if self.policy is None else f"a {self.policy.algo} policy")
            raise ConfigError(f"Align {self.name!r}: avoid_revisits ranks a DQN's actions by their values; "
                              f"it does not apply to {what} (method: dqn, or avoid_revisits: false)")

    def _decoding(self) -> Decoding:
        """The decodings between the network and the servo: ``decode``'s, from the policy's
        manifest, or the low-level keys as given."""
        p = self.p
        decay, floor, revisits = p.step_decay, p.step_min_gain, p.avoid_revisits
        if p.decode:
            if self.policy is None:
                raise ConfigError(f"Align {self.name!r}: decode {list(p.decode)} reads a policy's manifest; "
                                  f"{'the spiral has' if p.method == 'spiral' else 'an outside agent has'} none")
            given = self.policy.manifest.get("decoding") or {}
            missing = [d for d in p.decode if not given.get(d)]
            if missing:
                raise ConfigError(f"Align {self.name!r}: decode {missing}: the policy's manifest "
                                  f"({p.policy or p.method}) has no such decoding (it has: {sorted(given) or 'none'})")
            if "schedule" in p.decode:
                decay = float(given["schedule"]["step_decay"])
                floor = float(given["schedule"]["step_min_gain"])
            revisits = revisits or "revisits" in p.decode
        return Decoding(step_decay=decay, step_min_gain=floor, avoid_revisits=revisits)

    # -- decisions from outside ------------------------------------------------------------
    @property
    def awaiting(self) -> np.ndarray | dict[str, np.ndarray] | None:
        """The observation a policy step waits on (the image, uint8, or for an agent that feels
        ``{"image", "wrench"}``); None when not waiting."""
        return self._awaiting

    def act(self, offset: Point) -> None:
        """Answer the waiting policy step with ``offset`` (m, x/y; clipped to ``max_offset``):
        the next tick executes it."""
        self._answer = (float(offset[0]), float(offset[1]))
        self._awaiting = None

    # -- lifecycle -----------------------------------------------------------------------------
    def initialise(self) -> None:
        servo = self.servo = self.arm.servo()
        servo.press(self.p.press_force)
        z_contact = next((float(self.bb.get(k)) for k in (keys.PEG_TOP_Z, keys.CONTACT_HEIGHT)
                          if self.bb.exists(k)), float(self.arm.tcp_pose()[2, 3]))
        now = self.now()
        self._run = Run(t0=now, z_contact=z_contact, path=[(servo.x, servo.y)])
        if self.p.method == "spiral":
            self._search = SpiralRun(SpiralSearch(self.p.spiral_pitch, self.p.spiral_radius, self.p.spiral_speed,
                                                  centre=(servo.x, servo.y)), now)
        else:
            self._search = PolicyWalk()
        self.phase, self._yield, self._probe, self._recover = Phase.REST, None, None, None
        self._awaiting = self._answer = None

    def terminate(self, new_status: Status) -> None:
        super().terminate(new_status)
        self._awaiting = self._answer = None

    @property
    def recovers(self) -> bool:
        """Whether a slide off the peg's edge is recovered from (the safety net's, see
        ``AlignParams.recoveries``), rather than the end of the run."""
        return self.p.local_search and self.p.method != "spiral" and self.p.recoveries > 0

    @property
    def feels(self) -> bool:
        """Whether the policy reads the wrench (and steps by touches)."""
        return self.touch_params is not None

    @property
    def touch_params(self) -> TouchParams | None:
        """The touch a feeling policy steps by (its manifest's, or the outside agent's); else None."""
        if self.policy is None:
            params = self.agent_touch
        else:
            t = self.policy.touch if self.policy.wrench_dim > 0 else None
            params = None if t is None else TouchParams.from_record(t)
        if params is None or self.p.touch_z_speed == 0.0:
            return params
        return dataclasses.replace(params, z_speed=self.p.touch_z_speed)

    def update(self) -> Status:
        wrench = self.sys.ft.read()  # one reading and one FK per tick (this loop is hot)
        force = wrench.force
        fz = float(force[2])
        if not np.all(np.isfinite(force)):
            self.arm.hold()
            return self._finish(Status.FAILURE, "the force sensor reads NaN; stopping")
        if fz > self.p.f_max:
            self.arm.hold()
            return self._finish(Status.FAILURE, f"force {fz:.1f} N above the safety limit {self.p.f_max:.1f} N")
        z = float(self.arm.tcp_pose()[2, 3])
        r = Reading(force, z, self.run.z_contact - z, math.hypot(float(force[0]), float(force[1])), self.now(),
                    wrench.torque)
        if self.phase not in (Phase.PROBE, Phase.CENTRE) and r.depth > self.p.drop_depth and not self._lifting():
            self._credit()
            self._begin_probing()
        # a handler returns None to command the servo this tick, else the tick's status
        status = self._handlers[self.phase](r)
        return self._servo_step(fz) if status is None else status

    def attribution(self) -> dict[str, object]:
        """This run's record of who found the hole (see :meth:`Run.attribution`)."""
        return {**self.run.attribution(spiral=self.p.method == "spiral"), "decoding": self.decoding.record()}

    # -- typed access to the run's state -----------------------------------------------------
    @property
    def _servo(self) -> CartesianServo:
        assert self.servo is not None, "Align: initialise() was not called"
        return self.servo

    @property
    def run(self) -> Run:
        """This run's path, step count and reference heights (from ``initialise``)."""
        assert self._run is not None, "Align: initialise() was not called"
        return self._run

    @property
    def _walk(self) -> PolicyWalk:
        assert isinstance(self._search, PolicyWalk)
        return self._search

    def _clock(self) -> SpiralRun | None:
        """The spiral whose clock runs in this search phase (none in policy steps)."""
        if self.phase is Phase.SPIRAL:
            assert isinstance(self._search, SpiralRun)
            return self._search
        return self._walk.local if self.phase is Phase.LOCAL_SPIRAL else None

    def _here(self) -> Point:
        return self._servo.x, self._servo.y

    def _finish(self, status: Status, message: str) -> Status:
        run = self.run
        run.record(self._here())
        self.bb.set(keys.ALIGN_PATH, np.asarray(run.path))
        self.bb.set(keys.ALIGN_TIME, self.now() - run.t0)
        self.bb.set(keys.ALIGN_STEPS, run.steps)
        self.bb.set(keys.ALIGN_ATTRIBUTION, self.attribution())
        self.feedback_message = message
        return status

    def _servo_step(self, fz: float) -> Status:
        try:
            q, v = self._servo.update(fz)
        except MotionError as exc:
            self.arm.hold()
            return self._finish(Status.FAILURE, str(exc))
        self.arm.command(q, v)
        return Status.RUNNING

    # -- REST ------------------------------------------------------------------------------------
    def _rest(self, r: Reading) -> Status | None:
        """The push settles; then the resting height is taken and the search begins."""
        if r.now - self.run.t0 >= self.p.rest_time:
            self.run.z_rest = r.z
            self.phase = Phase.SPIRAL if self.p.method == "spiral" else Phase.POLICY
            touch = self.touch_params
            if self.phase is Phase.POLICY and touch is not None and touch.uses_sensor:
                # the first reading as the record's were taken: a touch in place (tared, averaged)
                self._walk.touch = self._touch(self._servo.target_x, self._servo.target_y, touch)
        return None

    def _touch(self, x: float, y: float, params: TouchParams) -> Touch:
        assert self.run.z_rest is not None
        return Touch(self._servo, x, y, self.run.z_rest, params, self.sys.ft)

    # -- the search phases and YIELD --------------------------------------------------------
    def _search_tick(self, r: Reading) -> Status | None:
        """Pause the search when the peg's edge catches the bore, else plan its next move.

        Caught: the bore sank onto the peg's edge, the push lost its contact (the bore is over
        the hole), or (in the slow local spiral, where sliding friction stays under about 6 N)
        the peg's edge pushes back sideways.
        """
        z_rest = self.run.z_rest
        assert z_rest is not None
        if self.phase is Phase.POLICY and self._walk.touching():
            return self._plans[self.phase](r)  # lifted, moving or coming down: nothing to catch on
        local = self.phase is Phase.LOCAL_SPIRAL
        lost = float(r.force[2]) < self.p.f_lost  # the push found nothing to press on: over the hole
        if z_rest - r.z > self.p.sink_depth or (local and r.f_lat > self.p.f_catch) or lost:
            self._yield = Yielding(r.now + self.p.comply_time, r.now, r.depth, self.phase, self._clock())
            self.phase = Phase.YIELD
            self.run.yields += 1
            self.run.record(self._here())
            return self._yield_tick(r)
        return self._plans[self.phase](r)

    def _yield_tick(self, r: Reading) -> Status | None:
        """Yield to the lateral force above friction's; at the window's end resume the search
        (its clock skips the pause) on a re-zeroed resting height."""
        y = self._yield
        assert y is not None and y.resume in SEARCH_PHASES
        y.extend_if_sinking(r.now, r.depth, self.p.still_sinking, self.p.comply_time)
        if r.now < y.until:
            fx, fy = edge_force(r.force, r.f_lat, self.p.f_deadband)
            self._servo.comply_xy(fx, fy, self.p.comply_gain)
            self.feedback_message = f"caught on the peg's edge ({r.f_lat:.1f} N, {r.depth * 1e3:.2f} mm down): yielding"
            return None
        if y.clock is not None:
            y.clock.pause(r.now - y.paused_at)
        z_rest = self.run.z_rest
        assert z_rest is not None
        self.run.z_rest = min(z_rest, r.z)
        self.phase, self._yield = y.resume, None
        return self._plans[self.phase](r)

    def _spiral_plan(self, r: Reading) -> Status | None:
        """The baseline: follow the spiral at constant speed; exhausted without a drop = failure."""
        spiral = self._search
        assert isinstance(spiral, SpiralRun)
        s = spiral.length(r.now)
        if s >= spiral.search.total_length:
            return self._finish(Status.FAILURE, "spiral search exhausted without a drop")
        self._servo.move_xy(*spiral.search.offset_at_length(s))
        here = self._here()
        if math.dist(self.run.path[-1], here) > 2e-4:
            self.run.record(here)
        self.run.steps = int(s / 1e-3)
        self.feedback_message = f"spiral, radius {math.dist(spiral.search.centre, here) * 1e3:.1f} mm"
        return None

    def _local_plan(self, r: Reading) -> Status | None:
        """Follow the local spiral; when it ends without a drop, back to its centre and the policy."""
        walk = self._walk
        local = walk.local
        assert local is not None
        s = local.length(r.now)
        if s >= local.search.total_length:
            self.phase, walk.t_settled, walk.local = Phase.POLICY, None, None
            self._servo.move_xy(*local.search.centre)
            return None
        self._servo.move_xy(*local.search.offset_at_length(s))
        self.feedback_message = f"local spiral around the policy's goal, {s * 1e3:.1f} mm travelled"
        return None

    def _policy_plan(self, r: Reading) -> Status | None:
        """Once the arm has rested ``settle`` s: a picture, the policy's offset, the move."""
        walk, servo = self._walk, self._servo
        if walk.touch is not None:
            if not walk.touch.done:
                walk.touch.tick(float(r.force[2]), r.now)
                return None
            walk.reading, walk.touch = walk.touch.wrench, None
            self.run.record(self._here())
        if not walk.at_rest(servo.xy_settled, r.now, self.p.settle):
            return None
        if self.run.steps >= self.p.max_steps:
            return self._finish(Status.FAILURE, f"no drop after {self.run.steps} policy steps")
        frame = self.sys.camera.capture(size=self.policy.obs_shape if self.policy is not None else self.agent_obs_shape)
        if frame is None:
            self.feedback_message = "the camera dropped a frame; retrying"
            return None
        offset = self._decide(frame.rgb, r)
        if offset is None:  # waiting for an outside answer: this tick commands nothing
            return Status.RUNNING
        dx, dy = walk.schedule(offset, self.decoding.step_decay, self.decoding.step_min_gain)
        if walk.gain < 1.0 and math.hypot(*offset) > 0.0:
            self.run.scheduled += 1
        self.run.steps += 1
        here = self._here()
        feels = self.feels
        within = self.p.fine_arrive_tol if feels else 0.4e-3
        first = walk.returned_to(here, within=within)
        back, walk.wanted_back = walk.wanted_back, None
        if first is None and back is not None:  # the rule kept the policy from returning: still a stall
            first = walk.returned_to(back, within=max(within, 1e-4))
        arrive = self.p.fine_arrive_tol if feels else self.p.arrive_tol
        if self.p.local_search and (math.hypot(dx, dy) < arrive or first is not None or back is not None):
            walk.stalls += 1
            if walk.stalls >= self.p.local_patience:
                self._begin_local_spiral(here, first, r.now)
                return None
        walk.visited.append(here)
        walk.moved_from = here
        touch = self.touch_params
        if touch is not None:
            assert self.run.z_rest is not None
            walk.touch = self._touch(servo.target_x + dx, servo.target_y + dy, touch)
        else:
            servo.offset_xy(dx, dy)
        self.run.record(self._here())
        self.feedback_message = f"step {self.run.steps}: offset ({dx * 1e3:+.1f}, {dy * 1e3:+.1f}) mm"
        return None

    def _decide(self, rgb: np.ndarray, r: Reading) -> Point | None:
        """The policy's offset (m, clipped) for this picture (and this reading, for a policy
        that feels); None while an outside answer is due."""
        shape = self.policy.obs_shape if self.policy is not None else self.agent_obs_shape
        assert shape is not None
        image = preprocess(rgb, (shape[0], shape[1]))
        obs: np.ndarray | dict[str, np.ndarray] = image
        if self.feels:
            w, self._walk.reading = self._walk.reading, None  # the last touch's own (averaged) reading, if any
            force, torque = (r.force, r.torque) if w is None else (w.force, w.torque)
            assert torque is not None
            obs = {"image": image, "wrench": wrench_features(force, torque)}
        if self.policy is not None and self.decoding.avoid_revisits:
            raw = self._unvisited(np.clip(self.policy.ranked_offsets(obs), -self.p.max_offset, self.p.max_offset))
        elif self.policy is not None:
            raw = self.policy.predict(obs)
        elif self._answer is not None:
            raw, self._answer = np.array(self._answer, dtype=np.float64), None
        else:
            self._awaiting = obs
            return None
        dx, dy = (float(v) for v in np.clip(raw, -self.p.max_offset, self.p.max_offset))
        return dx, dy

    def _unvisited(self, ranked: np.ndarray) -> np.ndarray:
        """``avoid_revisits``: of the DQN's offsets ``ranked`` (best first), the first whose move
        does not return to a point this walk was sent to; notes the step's target, and where the
        best one would have gone back to (a stall, for the local search) when it was passed over."""
        walk, servo = self._walk, self._servo
        here = (servo.target_x, servo.target_y)
        schedule = walk.schedule_of(self.decoding.step_decay, self.decoding.step_min_gain)
        k = pick_unvisited(ranked, here, walk.commanded, schedule)
        walk.commanded.append(here)
        if k > 0:
            self.run.revisits_avoided += 1
            gx, gy = schedule.peek((float(ranked[0][0]), float(ranked[0][1])))
            walk.wanted_back = (here[0] + gx, here[1] + gy)
        return ranked[k]

    def _begin_local_spiral(self, here: Point, first: int | None, now: float) -> None:
        """The policy arrived, or came back to a point it visited: it cycles around a goal it
        cannot resolve on its 1 mm grid (A -> B -> A), so the goal lies within the cycle and
        the local spiral is centred on the cycle's mean. Each further local spiral (the last
        found nothing) grows by ``micro_growth``."""
        walk = self._walk
        centre, n = walk.cycle_centre(here, first)
        radius = min(self.p.micro_radius * self.p.micro_growth ** walk.local_runs, self.p.micro_radius_max)
        walk.local = SpiralRun(SpiralSearch(self.p.micro_pitch, radius, self.p.micro_speed, centre=centre), now)
        walk.moved_from = centre
        if self.p.refine_estimate and self.bb.exists(keys.PEG_POSITION):
            z = float(np.asarray(self.bb.get(keys.PEG_POSITION))[2])
            self.bb.set(keys.PEG_POSITION, np.array([centre[0], centre[1], z]))
        walk.local_runs += 1
        walk.stalls = 0
        self.run.local_searches += 1
        walk.visited.clear()
        self.phase = Phase.LOCAL_SPIRAL
        why = "arrived" if first is None else f"cycles over {n} points"
        self.feedback_message = f"step {self.run.steps}: policy {why}, local spiral of {radius * 1e3:.1f} mm"

    # -- PROBE and CENTRE -----------------------------------------------------------------------
    def _credit(self) -> None:
        """Record which search found the hole: the phase in force at the drop (while yielding
        to the peg's edge, the search that was paused)."""
        run = self.run
        phase = self.phase
        if phase is Phase.YIELD and self._yield is not None:
            run.found_while_yielding, phase = True, self._yield.resume
        run.found_by = {Phase.POLICY: "policy", Phase.LOCAL_SPIRAL: "local_search",
                        Phase.SPIRAL: "spiral", Phase.RECOVER: "local_search"}.get(phase, phase.value)
        if run.recoveries and run.found_by == "policy":
            run.found_by = "local_search"  # the safety net put the gear back: not the policy's alone
        acted = run.decodings_acted()
        if run.found_by == "policy" and acted:  # the network's own only where no decoding changed an action
            run.found_by = "+".join(["policy", *acted])

    def _begin_probing(self) -> None:
        """It dropped: into the bore, or off the peg's edge? Probe sideways, slowly."""
        servo, here = self._servo, self._here()
        self.run.record(here)
        self._probe = Probing(here, self.p.verify_move)
        self._yield = None
        self.phase = Phase.PROBE
        servo.stop_xy()
        self._free_limits = servo.limits
        servo.limits = dataclasses.replace(servo.limits, lin_speed=self.p.verify_speed)
        servo.offset_xy(*self._probe.probes[0])

    def _probe_tick(self, r: Reading) -> Status | None:
        """The peg resists the probe: on to the next (after the last: centre). Free: slid off."""
        probe, servo = self._probe, self._servo
        assert probe is not None
        if probe.resisted(r.force, self.p.f_jam):
            centre = probe.touch(self._here())
            servo.stop_xy()
            if centre is None:
                servo.move_xy(*probe.target())
            else:
                servo.move_xy(*centre)
                self.phase = Phase.CENTRE
        elif servo.xy_settled:
            if self._begin_recovery(probe.origin):
                return None
            self.arm.hold()
            return self._finish(Status.FAILURE, "the gear dropped, but not onto the peg (a sideways probe "
                                                "met nothing): it slid off the peg's edge")
        return None

    def _centre_tick(self, r: Reading) -> Status | None:
        """Centring the bore on the peg; done once the move has settled."""
        if self._servo.xy_settled:
            self.arm.hold()
            return self._finish(Status.SUCCESS, f"the gear dropped onto the peg after {self.run.steps} steps, "
                                                f"{r.now - self.run.t0:.2f} s (centred by probing)")
        return None

    # -- RECOVER ----------------------------------------------------------------------------------
    def _begin_recovery(self, dropped_at: Point) -> bool:
        """Slid off the peg's edge: lift clear of the peg top, move ``slide_back`` against the
        step that slid it off, set down under the push (a touch); False when there is no
        recovery to try (off, used up, or no step to turn back from)."""
        if not self.recovers or self.run.recoveries >= self.p.recoveries or self.run.z_rest is None:
            return False
        back = slide_back_point(dropped_at, self._walk.moved_from, self.p.slide_back)
        if back is None:
            return False
        servo = self._servo
        servo.stop_xy()
        servo.limits = self._free_limits if self._free_limits is not None else servo.limits
        # stop the sink first: reversing it into the lift at once kicks the wrist sensor (34 N in
        # one cycle, a safety stop, measured on the report's start 40)
        servo.hold_height(float(servo.z))
        lift = self.run.z_rest + self.p.recover_lift - float(servo.z)
        self._recover, self._recover_to, self._recover_at = None, back, self.now() + RECOVER_HOLD
        self._probe = None
        self.run.recoveries += 1
        self.run.record(self._here())
        self.phase = Phase.RECOVER
        self.feedback_message = (f"slid off the peg's edge: lifting {lift * 1e3:.1f} mm and setting down "
                                 f"{self.p.slide_back * 1e3:.0f} mm back")
        return True

    def _lifting(self) -> bool:
        """The recovery's lift and move back, in free air beside the peg: no drop to detect."""
        return self.phase is Phase.RECOVER and (self._recover is None or self._recover.phase in (
            TouchPhase.LIFT, TouchPhase.MOVE, TouchPhase.DESCEND))

    def _recover_tick(self, r: Reading) -> Status | None:
        """Tick the move back; once down and at rest on the peg top, the policy resumes afresh
        (its step schedule and visited points begin again; its step count goes on)."""
        touch = self._recover
        if touch is None:
            if r.now < self._recover_at:
                return None
            assert self.run.z_rest is not None
            params = TouchParams(lift=self.p.recover_lift, press_force=self.p.press_force, rest_time=self.p.rest_time,
                                 z_speed=self.p.touch_z_speed or 0.01)
            touch = self._recover = Touch(self._servo, *self._recover_to, self.run.z_rest, params)
        if touch.tick(float(r.force[2]), r.now) is not TouchPhase.DONE:
            return None
        self._recover = None
        local_runs = self._walk.local_runs
        self._search = PolicyWalk(local_runs=local_runs)
        self.run.record(self._here())
        self.phase = Phase.POLICY
        own = self.touch_params
        if own is not None and own.uses_sensor:  # a feeling policy's first reading, as at the start
            self._walk.touch = self._touch(self._servo.target_x, self._servo.target_y, own)
        return None
