"""Align's search phases: REST, the spiral baseline, the policy's steps, the local spiral, and
YIELD, which pauses any of them while the peg's edge holds the bore."""

from __future__ import annotations

import math

import numpy as np
from py_trees.common import Status

from behaviors.align.machine import AlignBase
from behaviors.align.stall import Stall, StallRule
from behaviors.align.state import (
    SEARCH_PHASES,
    Phase,
    Point,
    Reading,
    SpiralRun,
    Yielding,
    edge_force,
)
from taskctl.core import keys
from taskctl.policy.actions import pick_unvisited
from taskctl.policy.observation import preprocess, with_history, wrench_features
from taskctl.policy.spiral import SpiralSearch

#: m the spiral baseline travels between two points of its recorded path
SPIRAL_PATH_STEP = 2e-4
#: m of spiral that count as one step of the spiral method's step count
SPIRAL_STEP_LENGTH = 1e-3


class SearchPhases(AlignBase):
    """REST, SPIRAL, POLICY, LOCAL_SPIRAL and YIELD (see :mod:`behaviors.align`)."""

    def _rest(self, r: Reading) -> Status | None:
        """The push settles; then the resting height is taken and the search begins."""
        if r.now - self.run.t0 >= self.p.rest_time:
            self.run.z_rest = r.z
            self._enter(Phase.SPIRAL if self.p.method == "spiral" else Phase.POLICY)
            touch = self.touch_params
            if self.phase is Phase.POLICY and touch is not None and touch.uses_sensor:
                # the first reading as the record's were taken: a touch in place (tared, averaged)
                self._walk.touch = self._touch(self._servo.target_x, self._servo.target_y, touch)
        return None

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
        lost = self._push_lost(r)  # the push found nothing to press on: over the hole
        if z_rest - r.z > self.p.sink_depth or (local and r.f_lat > self.p.f_catch) or lost:
            self._yield = Yielding(r.now + self.p.comply_time, r.now, r.depth, self.phase, self._clock())
            self._enter(Phase.YIELD)
            self.run.yields += 1
            self.run.record(self._here())
            return self._yield_tick(r)
        return self._plans[self.phase](r)

    def _push_lost(self, r: Reading) -> bool:
        """The push's force has stayed below ``f_lost`` for ``lost_time``: the bore is over the hole."""
        return self.run.push.lasting(float(r.force[2]), self.p.f_lost, r.now, self.p.lost_time)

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
        self._yield = None
        self._enter(y.resume)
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
        if math.dist(self.run.path[-1], here) > SPIRAL_PATH_STEP:
            self.run.record(here)
        self.run.steps = int(s / SPIRAL_STEP_LENGTH)
        self.feedback_message = f"spiral, radius {math.dist(spiral.search.centre, here) * 1e3:.1f} mm"
        return None

    def _local_plan(self, r: Reading) -> Status | None:
        """Follow the local spiral; when it ends without a drop, back to its centre and the policy."""
        walk = self._walk
        local = walk.local
        assert local is not None
        s = local.length(r.now)
        if s >= local.search.total_length:
            walk.t_settled, walk.local = None, None
            self._enter(Phase.POLICY)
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
        passed_over, walk.wanted_back = walk.wanted_back, None
        if self.p.local_search:
            stall = StallRule.of(self.p, self.feels).judge((dx, dy), here, walk.visited, passed_over)
            if stall is not None:
                walk.stalls += 1
                if walk.stalls >= self.p.local_patience:
                    self._begin_local_spiral(here, stall, r.now)
                    return None
        walk.visited.append(here)
        walk.moved_from = here
        walk.last_step = (dx, dy)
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
            wrench = wrench_features(force, torque)
            if self.reads_history:  # the policy reads its own last step too
                wrench = with_history(wrench, self._walk.last_step)
            obs = {"image": image, "wrench": wrench}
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

    def _begin_local_spiral(self, here: Point, stall: Stall, now: float) -> None:
        """The policy stalled (:mod:`behaviors.align.stall`): a cycle's goal lies within the
        cycle, so the local spiral is centred on the cycle's mean (where it arrived, without
        one). Each further local spiral (the last found nothing) grows by ``micro_growth``."""
        walk = self._walk
        centre, n = walk.cycle_centre(here, stall.first)
        radius = min(self.p.micro_radius * self.p.micro_growth ** walk.local_runs, self.p.micro_radius_max)
        walk.local = SpiralRun(SpiralSearch(self.p.micro_pitch, radius, self.p.micro_speed, centre=centre), now)
        walk.moved_from = centre
        near = math.dist(centre, self.run.path[0]) <= self.p.refine_radius  # path[0]: the approach's x/y
        if self.p.refine_estimate and near and self.bb.exists(keys.PEG_POSITION):
            z = float(np.asarray(self.bb.get(keys.PEG_POSITION))[2])
            self.bb.set(keys.PEG_POSITION, np.array([centre[0], centre[1], z]))
        walk.local_runs += 1
        walk.stalls = 0
        walk.last_step = None
        self.run.local_searches += 1
        walk.visited.clear()
        self._enter(Phase.LOCAL_SPIRAL)
        why = "arrived" if stall.first is None else f"cycles over {n} points"
        self.feedback_message = f"step {self.run.steps}: policy {why}, local spiral of {radius * 1e3:.1f} mm"


__all__ = ["SearchPhases"]
