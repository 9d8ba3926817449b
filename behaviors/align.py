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
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from py_trees.common import Status

from behaviors.base import RobotLeaf
from behaviors.registry import register
from taskctl import keys
from taskctl.config import positive
from taskctl.errors import MotionError
from taskctl.models import resolve
from taskctl.motion.servo import CartesianServo
from taskctl.policy.observation import preprocess
from taskctl.policy.spiral import SpiralSearch
from taskctl.policy.weights import AlignPolicy, load_policy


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
    micro_pitch: float = positive(0.0002)  # m
    micro_speed: float = positive(0.006)  # m/s
    spiral_pitch: float = positive(0.00025)  # m, the baseline's spiral
    spiral_radius: float = positive(0.018)  # m
    spiral_speed: float = positive(0.012)  # m/s
    max_offset: float = positive(0.006)  # m, clip on one policy step
    verify_move: float = positive(0.0006)  # m: after a drop, sideways probes (both ways) the peg must stop
    verify_speed: float = positive(0.003)  # m/s: slow, the bore meets a stiff peg (~250 N/mm)


def load_align_policy(path: str, models: dict[str, Any]) -> AlignPolicy:
    key = f"policy:{path}"
    if key not in models:
        models[key] = load_policy(resolve(path))
    return models[key]


@register("Align", params=AlignParams)
class Align(RobotLeaf):
    """Image -> policy (PPO, DQN) or spiral -> x/y offset with a light push, until the gear drops."""

    def __init__(self, name: str, params: AlignParams) -> None:
        super().__init__(name)
        self.p = params
        self.keys(read=(keys.PEG_TOP_Z, keys.CONTACT_HEIGHT),
                  write=(keys.ALIGN_PATH, keys.ALIGN_TIME, keys.ALIGN_STEPS, keys.PEG_POSITION))
        self.policy: AlignPolicy | None = None
        self.servo: CartesianServo | None = None

    def setup(self, **kwargs: Any) -> None:
        super().setup(**kwargs)
        if self.p.method != "spiral":
            self.policy = load_align_policy(self.p.policy or f"models/policies/{self.p.method}", self.models)

    def initialise(self) -> None:
        self.servo = self.arm.servo()
        self.servo.press(self.p.press_force)
        self._z_contact = next((float(self.bb.get(k)) for k in (keys.PEG_TOP_Z, keys.CONTACT_HEIGHT)
                                if self.bb.exists(k)), float(self.arm.tcp_pose()[2, 3]))
        self._t0 = self.now()
        self._steps = 0
        self._path: list[tuple[float, float]] = [(self.servo.x, self.servo.y)]
        self._visited: list[tuple[float, float]] = []
        self._comply_until: float | None = None
        self._comply_depth = 0.0
        self._z_base: float | None = None
        self._verify: tuple[float, float] | None = None
        self._micro: SpiralSearch | None = None
        self._micro_runs = 0
        self._touched: list[tuple[float, float]] = []
        self._centre: tuple[float, float] | None = None
        self._paused_at = 0.0
        self._t_settled: float | None = None
        if self.p.method == "spiral":
            self._spiral = SpiralSearch(self.p.spiral_pitch, self.p.spiral_radius, self.p.spiral_speed,
                                        centre=(self.servo.x, self.servo.y))
            self._mode, self._t_mode = "spiral", self.now()
        else:
            self._mode, self._t_mode = "move", self.now()

    def _record(self) -> None:
        assert self.servo is not None
        pt = (self.servo.x, self.servo.y)
        if math.dist(pt, self._path[-1]) > 1e-5:
            self._path.append(pt)

    def _finish(self, status: Status, message: str) -> Status:
        self._record()
        self.bb.set(keys.ALIGN_PATH, np.asarray(self._path))
        self.bb.set(keys.ALIGN_TIME, self.now() - self._t0)
        self.bb.set(keys.ALIGN_STEPS, self._steps)
        self.feedback_message = message
        return status

    def update(self) -> Status:
        servo = self.servo
        assert servo is not None
        w = self.sys.ft.read().force  # one reading and one FK per tick (this loop is hot)
        fz = float(w[2])
        if not np.all(np.isfinite(w)):
            self.arm.hold()
            return self._finish(Status.FAILURE, "the force sensor reads NaN; stopping")
        if fz > self.p.f_max:
            self.arm.hold()
            return self._finish(Status.FAILURE, f"force {fz:.1f} N above the safety limit {self.p.f_max:.1f} N")
        z_now = float(self.arm.tcp_pose()[2, 3])
        depth = self._z_contact - z_now
        f_lat = math.hypot(float(w[0]), float(w[1]))
        now = self.now()
        if self._verify is None and depth > self.p.drop_depth:
            # It dropped: into the bore, or off the peg's edge? Probe sideways in four directions:
            # the bore meets the peg within its 0.15 mm play each way; beside the peg one is free.
            self._record()
            self._verify = (servo.x, servo.y)
            m = self.p.verify_move
            self._probes = [(m, 0.0), (-m, 0.0), (0.0, m), (0.0, -m)]
            servo.stop_xy()
            servo.limits = dataclasses.replace(servo.limits, lin_speed=self.p.verify_speed)
            servo.offset_xy(*self._probes[0])
        if self._verify is not None:
            if self._centre is not None:  # probed: centre the bore on the peg, then done
                if servo.xy_settled:
                    self.arm.hold()
                    return self._finish(Status.SUCCESS, f"the gear dropped onto the peg after {self._steps} steps, "
                                                        f"{now - self._t0:.2f} s (centred by probing)")
                return self._servo_step(fz)
            u = np.asarray(self._probes[0]) / self.p.verify_move
            if -(float(w[0]) * u[0] + float(w[1]) * u[1]) > self.p.f_jam:  # the peg resists the probe
                self._probes.pop(0)
                self._touched.append((servo.x, servo.y))
                servo.stop_xy()
                if not self._probes:
                    # the peg's axis lies midway between the opposite contacts
                    t = self._touched
                    self._centre = ((t[0][0] + t[1][0]) / 2, (t[2][1] + t[3][1]) / 2)
                    servo.move_xy(*self._centre)
                else:
                    servo.move_xy(self._verify[0] + self._probes[0][0], self._verify[1] + self._probes[0][1])
            elif servo.xy_settled:
                self.arm.hold()
                return self._finish(Status.FAILURE, "the gear dropped, but not onto the peg (a sideways probe "
                                                    "met nothing): it slid off the peg's edge")
            return self._servo_step(fz)
        if self._z_base is None:  # the resting height, once the push has settled
            if now - self._t0 >= self.p.rest_time:
                self._z_base = z_now
            return self._servo_step(fz)
        sink = self._z_base - z_now
        # caught: the bore sank onto the peg's edge, or (in the slow local spiral, where sliding
        # friction stays under about 6 N) the peg's edge pushes back sideways
        caught = sink > self.p.sink_depth or (self._mode == "micro" and f_lat > self.p.f_catch)
        if self._comply_until is None and caught:
            self._comply_until, self._paused_at, self._comply_depth = now + self.p.comply_time, now, depth
            self._record()
        if self._comply_until is not None:
            if now >= self._comply_until and depth - self._comply_depth > self.p.still_sinking:
                # still going down: the bore is entering over the peg; moving on now would drag
                # the half-engaged gear sideways across the peg
                self._comply_until, self._comply_depth = now + self.p.comply_time, depth
            if now < self._comply_until:
                # yield to the part of the lateral force above friction's level (a deadband)
                scale = max(0.0, f_lat - self.p.f_deadband) / f_lat if f_lat > 0 else 0.0
                servo.comply_xy(float(w[0]) * scale, float(w[1]) * scale, self.p.comply_gain)
                self.feedback_message = f"caught on the peg's edge ({f_lat:.1f} N, {depth * 1e3:.2f} mm down): yielding"
            else:  # resume the search; its clock skips the pause; re-zero the resting height
                self._t_mode += now - self._paused_at
                self._comply_until = None
                self._z_base = min(self._z_base, z_now)
        if self._comply_until is None:
            result = self._plan_step()
            if result is not None:
                return result
        return self._servo_step(fz)

    def _servo_step(self, fz: float) -> Status:
        servo = self.servo
        assert servo is not None
        try:
            q, v = servo.update(fz)
        except MotionError as exc:
            self.arm.hold()
            return self._finish(Status.FAILURE, str(exc))
        self.arm.command(q, v)
        return Status.RUNNING

    def _plan_step(self) -> Status | None:
        servo = self.servo
        assert servo is not None
        now = self.now()
        if self._mode == "spiral":
            s = (now - self._t_mode) * self._spiral.speed
            if s >= self._spiral.total_length:
                return self._finish(Status.FAILURE, "spiral search exhausted without a drop")
            servo.move_xy(*self._spiral.offset_at_length(s))
            if len(self._path) == 0 or math.dist(self._path[-1], (servo.x, servo.y)) > 2e-4:
                self._record()
            self._steps = int(s / 1e-3)
            self.feedback_message = f"spiral, radius {math.dist(self._spiral.centre, (servo.x, servo.y)) * 1e3:.1f} mm"
            return None
        if self._mode == "micro":
            assert self._micro is not None
            s = (now - self._t_mode) * self._micro.speed
            if s >= self._micro.total_length:
                self._mode, self._t_settled = "move", None  # no drop: back to the policy
                servo.move_xy(*self._micro.centre)
                return None
            servo.move_xy(*self._micro.offset_at_length(s))
            self.feedback_message = f"local spiral around the policy's goal, {s * 1e3:.1f} mm travelled"
            return None
        # mode "move": wait for the move to finish and the arm to settle, then take a picture
        if not servo.xy_settled:
            self._t_settled = None
            return None
        if self._t_settled is None:
            self._t_settled = now
        if now - self._t_settled < self.p.settle:
            return None
        if self._steps >= self.p.max_steps:
            return self._finish(Status.FAILURE, f"no drop after {self._steps} policy steps")
        frame = self.sys.camera.capture()
        if frame is None:
            self.feedback_message = "the camera dropped a frame; retrying"
            return None
        assert self.policy is not None
        obs = preprocess(frame.rgb, self.policy.obs_shape[:2])
        dx, dy = (float(v) for v in np.clip(self.policy.predict(obs), -self.p.max_offset, self.p.max_offset))
        self._steps += 1
        here = (servo.x, servo.y)
        first = next((i for i, v in enumerate(self._visited) if math.dist(here, v) < 0.4e-3), None)
        if math.hypot(dx, dy) < self.p.arrive_tol or first is not None:
            # Arrived, or came back to a point it visited: the policy cycles around a goal it
            # cannot resolve on its 1 mm grid (A -> B -> A), so the goal lies within the cycle:
            # the local spiral is centred on the cycle's mean. Each further local spiral (the
            # last found nothing) grows by ``micro_growth``.
            cycle = self._visited[first:] if first is not None else [here]
            centre = (float(np.mean([c[0] for c in cycle])), float(np.mean([c[1] for c in cycle])))
            radius = min(self.p.micro_radius * self.p.micro_growth ** self._micro_runs, self.p.micro_radius_max)
            self._micro = SpiralSearch(self.p.micro_pitch, radius, self.p.micro_speed, centre=centre)
            if self.p.refine_estimate and self.bb.exists(keys.PEG_POSITION):
                z = float(np.asarray(self.bb.get(keys.PEG_POSITION))[2])
                self.bb.set(keys.PEG_POSITION, np.array([centre[0], centre[1], z]))
            self._micro_runs += 1
            self._mode, self._t_mode = "micro", now
            self._visited.clear()
            why = "arrived" if first is None else f"cycles over {len(cycle)} points"
            self.feedback_message = f"step {self._steps}: policy {why}, local spiral of {radius * 1e3:.1f} mm"
            return None
        self._visited.append(here)
        servo.offset_xy(dx, dy)
        self._record()
        self.feedback_message = f"step {self._steps}: offset ({dx * 1e3:+.1f}, {dy * 1e3:+.1f}) mm"
        return None
