"""Jerk-limited joint references with Ruckig: point-to-point, straight Cartesian lines, servoing.

Ruckig is used with point-to-point targets only: the pip wheel's intermediate waypoints call
a cloud service and this product must work offline. Ruckig reports a ``Result`` instead of
throwing: ``Working`` means running, ``Finished`` done, every error becomes a
:class:`~taskctl.core.errors.MotionError`. Inputs are validated here first so the message names
the bad value. Units: rad, rad/s, rad/s^2 in joint space; m, m/s, rad, rad/s in Cartesian.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
import pinocchio as pin
import ruckig
from numpy.typing import ArrayLike, NDArray

from hw.readings import JointLimits
from taskctl.core.errors import MotionError
from taskctl.motion.kinematics import PandaKinematics

Vec = NDArray[np.float64]


class JointReference(Protocol):
    """A joint-space reference sampled by time since its start (s)."""

    @property
    def duration(self) -> float: ...

    def state(self, t: float) -> tuple[Vec, Vec, Vec]:
        """(q, v, a) at time t, clamped to [0, duration]."""
        ...


def ruckig_finished(result: ruckig.Result, what: str) -> bool:
    """Map a Ruckig result: ``Working`` -> False (running), ``Finished`` -> True (done), else raise."""
    if result == ruckig.Result.Working:
        return False
    if result == ruckig.Result.Finished:
        return True
    raise MotionError(f"{what}: Ruckig failed with {result.name}; check the limits and the start/target state")


def ruckig_trajectory(inp: ruckig.InputParameter, what: str) -> ruckig.Trajectory:
    """Ruckig's offline trajectory for ``inp``; a rejected input or a failed result is a MotionError."""
    traj = ruckig.Trajectory(inp.degrees_of_freedom)
    try:
        result = ruckig.Ruckig(inp.degrees_of_freedom).calculate(inp, traj)
    except ruckig.RuckigError as exc:
        raise MotionError(f"{what}: Ruckig rejected the input: {exc}") from exc
    ruckig_finished(result, what)
    return traj


def _vector(name: str, value: ArrayLike | None, n: int, default: float = 0.0) -> Vec:
    if value is None:
        return np.full(n, default)
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n,) or not np.isfinite(arr).all():
        raise MotionError(f"{name} must be a finite {n}-vector, got {np.asarray(value).tolist()!r}")
    return arr


def _check_limits(limits: JointLimits) -> int:
    n = len(limits.lower)
    try:
        table = np.array([limits.lower, limits.upper, limits.velocity, limits.acceleration, limits.jerk],
                         dtype=float)
    except ValueError as exc:
        raise MotionError(f"limits: lower, upper, velocity, acceleration, jerk must all be {n}-vectors") from exc
    if table.shape != (5, n) or not np.isfinite(table).all():
        raise MotionError(f"limits: lower, upper, velocity, acceleration, jerk must be finite {n}-vectors")
    if (table[2:] <= 0).any():
        raise MotionError(
            f"limits: velocity, acceleration and jerk must be > 0 for every joint, got {table[2:].tolist()}"
        )
    if (table[0] > table[1]).any():
        raise MotionError("limits.lower must be <= limits.upper for every joint")
    return n


def _check_position(name: str, q: Vec, limits: JointLimits, tol: float = 1e-9) -> None:
    bad = (q < limits.lower - tol) | (q > limits.upper + tol)
    if bad.any():
        j = int(np.argmax(bad))
        raise MotionError(
            f"{name}[{j}] = {q[j]:.6f} rad is outside the joint limits "
            f"[{limits.lower[j]:.4f}, {limits.upper[j]:.4f}]"
        )


def _check_bound(name: str, x: Vec, bound: Vec, unit: str) -> None:
    bad = np.abs(x) > bound * (1 + 1e-9)
    if bad.any():
        j = int(np.argmax(bad))
        raise MotionError(f"{name}[{j}] = {x[j]:.6f} {unit} exceeds the limit {bound[j]:.4f} {unit}")


def _input(n: int, limits: JointLimits) -> ruckig.InputParameter:
    inp = ruckig.InputParameter(n)
    inp.max_velocity = limits.velocity.tolist()
    inp.max_acceleration = limits.acceleration.tolist()
    inp.max_jerk = limits.jerk.tolist()
    return inp


class JointTrajectory:
    """A time-optimal, jerk-limited point-to-point joint trajectory (offline ``Ruckig.calculate``)."""

    def __init__(self, trajectory: ruckig.Trajectory, q_goal: Vec) -> None:
        self._traj = trajectory
        self.q_goal = q_goal

    @classmethod
    def plan(
        cls,
        q0: ArrayLike,
        q1: ArrayLike,
        limits: JointLimits,
        v0: ArrayLike | None = None,
        a0: ArrayLike | None = None,
    ) -> JointTrajectory:
        """From (q0, v0, a0) to rest at q1 within ``limits``; v0 and a0 default to zero."""
        n = _check_limits(limits)
        q_start, q_goal = _vector("q0", q0, n), _vector("q1", q1, n)
        v, a = _vector("v0", v0, n), _vector("a0", a0, n)
        _check_position("q0", q_start, limits)
        _check_position("q1", q_goal, limits)
        _check_bound("v0", v, limits.velocity, "rad/s")
        _check_bound("a0", a, limits.acceleration, "rad/s^2")
        inp = _input(n, limits)
        inp.current_position = q_start.tolist()
        inp.current_velocity = v.tolist()
        inp.current_acceleration = a.tolist()
        inp.target_position = q_goal.tolist()
        inp.target_velocity = [0.0] * n
        inp.target_acceleration = [0.0] * n
        traj = ruckig_trajectory(inp, "JointTrajectory.plan")
        # Ruckig 0.19's position_extrema missed a braking overshoot (v0 towards a limit) in a
        # property test, so the bounds come from the extrema AND a dense sampling of the path.
        # (from rest the extrema were always right, so only a moving start pays for the sampling)
        lo = np.array([e.min for e in traj.position_extrema])
        hi = np.array([e.max for e in traj.position_extrema])
        if np.any(v != 0.0) or np.any(a != 0.0):
            ts = np.append(np.arange(0.0, traj.duration, 1e-3), traj.duration)
            qs = np.array([traj.at_time(float(t))[0] for t in ts])
            lo, hi = np.minimum(lo, qs.min(axis=0)), np.maximum(hi, qs.max(axis=0))
        for j in range(n):
            if lo[j] < limits.lower[j] - 1e-9 or hi[j] > limits.upper[j] + 1e-9:
                raise MotionError(
                    f"JointTrajectory.plan: joint {j} would reach [{lo[j]:.4f}, {hi[j]:.4f}] rad, "
                    f"outside its limits [{limits.lower[j]:.4f}, {limits.upper[j]:.4f}] "
                    "(braking from v0 overshoots); start slower or further from the limit"
                )
        return cls(traj, q_goal)

    @property
    def duration(self) -> float:
        return float(self._traj.duration)

    def at(self, t: float) -> tuple[Vec, Vec, Vec]:
        """(q, v, a) at time t (s), clamped to [0, duration]."""
        q, v, a = self._traj.at_time(min(max(float(t), 0.0), self._traj.duration))
        return np.asarray(q), np.asarray(v), np.asarray(a)

    state = at


def _hermite(t: float, times: Vec, q: NDArray[np.float64], v: NDArray[np.float64]) -> tuple[Vec, Vec, Vec]:
    """Cubic Hermite interpolation of knots (times, q, v): (q, v, a) at t, clamped."""
    if t <= times[0] or len(times) == 1:
        return q[0].copy(), v[0].copy(), np.zeros(q.shape[1])
    if t >= times[-1]:
        return q[-1].copy(), v[-1].copy(), np.zeros(q.shape[1])
    i = min(int(np.searchsorted(times, t, side="right")) - 1, len(times) - 2)
    h = times[i + 1] - times[i]
    s = (t - times[i]) / h
    q0, q1, m0, m1 = q[i], q[i + 1], v[i] * h, v[i + 1] * h
    s2, s3 = s * s, s * s * s
    pos = (2 * s3 - 3 * s2 + 1) * q0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * q1 + (s3 - s2) * m1
    vel = ((6 * s2 - 6 * s) * q0 + (3 * s2 - 4 * s + 1) * m0 + (-6 * s2 + 6 * s) * q1 + (3 * s2 - 2 * s) * m1) / h
    acc = ((12 * s - 6) * q0 + (6 * s - 4) * m0 + (-12 * s + 6) * q1 + (6 * s - 2) * m1) / (h * h)
    return pos, vel, acc


class CartesianLine:
    """A straight-line move of one frame: position along the segment, orientation by slerp.

    The path parameter s in [0, 1] follows a 1-DoF Ruckig profile whose limits come from
    the Cartesian limits. The joint path is solved at plan time at the control period
    ``dt`` (IK warm-started from the previous sample advanced by its velocity, so one
    iteration usually suffices; joint velocity ``J^+ xdot``, the minimum-norm solution) so
    :meth:`at` only interpolates (cubic Hermite). Cartesian limits do not bound joint
    velocity and acceleration, so the sampled path is checked against ``limits`` and the
    profile is slowed (uniformly, velocity / k, acceleration / k^2, jerk / k^3) until it fits.
    """

    #: IK tolerance of the path samples (m, rad): the path stays on the line to this.
    TOL_POS = 1e-8
    TOL_ROT = 1e-7
    #: The most a profile is slowed for joint limits before the move is refused.
    MAX_SLOWDOWN = 10.0
    #: s: the longest line planned (a slower one is a mistaken speed, not a move: 0.001 mm/s
    #: over 25 mm would be 7 h and millions of samples).
    MAX_DURATION = 120.0

    def __init__(self, times: Vec, q: NDArray[np.float64], v: NDArray[np.float64], X_WS: Vec,
                 X_WT: Vec, frame: str, slowdown: float) -> None:
        self.times = times
        self.q_path = q
        self.v_path = v
        self.X_WS = X_WS  # start pose of the frame (world)
        self.X_WT = X_WT  # goal pose of the frame (world)
        self.frame = frame
        self.slowdown = slowdown  # >= 1: how much the Cartesian profile was slowed for joint limits

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    @property
    def q_goal(self) -> Vec:
        return self.q_path[-1].copy()

    def at(self, t: float) -> tuple[Vec, Vec]:
        """(q, v) joint reference at time t (s), clamped to [0, duration]."""
        q, v, _ = _hermite(float(t), self.times, self.q_path, self.v_path)
        return q, v

    def state(self, t: float) -> tuple[Vec, Vec, Vec]:
        return _hermite(float(t), self.times, self.q_path, self.v_path)

    @classmethod
    def plan(
        cls,
        kin: PandaKinematics,
        q0: ArrayLike,
        X_WT_goal: ArrayLike,
        limits: JointLimits,
        *,
        frame: str | None = None,
        max_lin_speed: float = 0.1,
        max_lin_acc: float = 0.5,
        max_lin_jerk: float = 5.0,
        max_ang_speed: float = 0.5,
        max_ang_acc: float = 2.5,
        max_ang_jerk: float = 25.0,
        dt: float = 0.004,
    ) -> CartesianLine:
        """Plan the straight move of ``frame`` (default the hand) from its pose at q0 to ``X_WT_goal`` (world)."""
        frame = kin.hand if frame is None else frame
        n = _check_limits(limits)
        q_start = _vector("q0", q0, n)
        _check_position("q0", q_start, limits)
        X_goal = np.asarray(X_WT_goal, dtype=float)
        if X_goal.shape != (4, 4) or not np.all(np.isfinite(X_goal)):
            raise MotionError(f"CartesianLine.plan: X_WT_goal must be a finite 4x4 pose, got shape {X_goal.shape}")
        cart = dict(max_lin_speed=max_lin_speed, max_lin_acc=max_lin_acc, max_lin_jerk=max_lin_jerk,
                    max_ang_speed=max_ang_speed, max_ang_acc=max_ang_acc, max_ang_jerk=max_ang_jerk, dt=dt)
        for key, val in cart.items():
            if not (math.isfinite(val) and val > 0):
                raise MotionError(f"CartesianLine.plan: {key} must be > 0, got {val!r}")
        X_start = kin.fk(q_start, frame)
        p0, R0 = X_start[:3, 3], X_start[:3, :3]
        dp = X_goal[:3, 3] - p0
        w0 = np.asarray(pin.log3(R0.T @ X_goal[:3, :3]))  # rotation vector of the move, start frame
        length, angle = float(np.linalg.norm(dp)), float(np.linalg.norm(w0))
        if length < 1e-9 and angle < 1e-9:
            zero = np.zeros((1, n))
            return cls(np.zeros(1), q_start[None, :].copy(), zero, X_start, X_goal, frame, 1.0)

        def rate(lin: float, ang: float) -> float:  # path-parameter limit (1/s^k)
            return min(lin / length if length > 0 else math.inf, ang / angle if angle > 0 else math.inf)

        s_lim = np.array([rate(max_lin_speed, max_ang_speed), rate(max_lin_acc, max_ang_acc),
                          rate(max_lin_jerk, max_ang_jerk)])
        twist_dir = np.concatenate((dp, R0 @ w0))  # world twist per unit ds/dt
        target = f"{frame} -> position {np.round(X_goal[:3, 3] * 1000, 2).tolist()} mm"
        slowdown = 1.0
        for _ in range(4):
            times, q, v = cls._sample(kin, q_start, X_goal, frame, p0, R0, dp, w0, twist_dir,
                                      s_lim / np.array([slowdown, slowdown**2, slowdown**3]), dt, target)
            v_ratio = float(np.max(np.abs(v) / limits.velocity))
            a_ratio = 0.0
            if len(times) > 2:
                acc = np.diff(v, axis=0) / np.diff(times)[:, None]
                a_ratio = float(np.max(np.abs(acc) / limits.acceleration))
            need = max(v_ratio, math.sqrt(a_ratio))
            if need <= 1.0:
                break
            slowdown *= need * 1.02
            if slowdown > cls.MAX_SLOWDOWN:
                raise MotionError(
                    f"CartesianLine.plan: {target} needs joint speeds {slowdown:.1f}x the limits "
                    "(the line passes near a singularity); move in joint space or pick another line"
                )
        else:
            raise MotionError(f"CartesianLine.plan: {target}: could not fit the joint limits")
        # The knots must agree with their velocities (no IK branch switch between samples).
        gap = np.abs(np.diff(q, axis=0) - 0.5 * (v[1:] + v[:-1]) * np.diff(times)[:, None])
        if gap.size and float(gap.max()) > 1e-3:
            k = int(np.unravel_index(np.argmax(gap), gap.shape)[0])
            raise MotionError(
                f"CartesianLine.plan: {target}: the joint path jumps near t = {times[k]:.3f} s "
                "(IK changed branch, e.g. at a joint limit); pick another start or line"
            )
        return cls(times, q, v, X_start, X_goal, frame, slowdown)

    @staticmethod
    def _sample(kin: PandaKinematics, q_start: Vec, X_goal: Vec, frame: str, p0: Vec, R0: Vec, dp: Vec,
                w0: Vec, twist_dir: Vec, s_lim: Vec, dt: float, target: str) -> tuple[Vec, NDArray[np.float64], NDArray[np.float64]]:
        inp = ruckig.InputParameter(1)
        inp.current_position, inp.target_position = [0.0], [1.0]
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = [s_lim[0]], [s_lim[1]], [s_lim[2]]
        profile = ruckig_trajectory(inp, "CartesianLine path profile")
        duration = float(profile.duration)
        if duration > CartesianLine.MAX_DURATION:
            raise MotionError(f"CartesianLine.plan: {target} would take {duration:.0f} s at these speed limits "
                              f"(more than {CartesianLine.MAX_DURATION:g} s); raise the speed")
        count = int(math.ceil(duration / dt - 1e-9))
        times = np.minimum(np.arange(count + 1) * dt, duration)
        q = np.empty((count + 1, len(q_start)))
        v = np.empty_like(q)
        X = np.eye(4)
        q_seed = q_start
        for k, t in enumerate(times):
            (s,), (sd,), _ = profile.at_time(float(t))
            if k == count:
                X = X_goal.copy()
            else:
                X[:3, 3] = p0 + s * dp
                X[:3, :3] = R0 @ pin.exp3(s * w0)
            res = kin.ik(X, q_seed, frame, tol_pos=CartesianLine.TOL_POS, tol_rot=CartesianLine.TOL_ROT,
                         retry_wrist=False)
            if not res.success:
                raise MotionError(
                    f"CartesianLine.plan: {target} is not reachable along the line: IK failed at "
                    f"{s * 100:.0f} % of the way (error {res.pos_error * 1000:.3f} mm, {res.rot_error:.2e} rad)"
                )
            q[k] = res.q
            J = kin.jacobian(res.q, frame, "world_aligned")
            v[k] = J.T @ np.linalg.solve(J @ J.T, sd * twist_dir)
            if k < count:  # predict the next sample: IK then starts ~dt^2 away and needs 1 step
                q_seed = res.q + v[k] * (times[k + 1] - t)
        v[0] = 0.0
        v[-1] = 0.0
        return times, q, v


class ServoTarget:
    """Online Ruckig in joint space toward a target that may change every cycle (servoing).

    ``set_target`` replaces the goal; ``step`` advances one control period from the current
    reference state (q, v, a), so the reference stays jerk-limited whatever the target does.
    """

    def __init__(self, q0: ArrayLike, limits: JointLimits, dt: float = 0.004,
                 v0: ArrayLike | None = None, a0: ArrayLike | None = None) -> None:
        n = _check_limits(limits)
        if not (math.isfinite(dt) and dt > 0):
            raise MotionError(f"ServoTarget: dt must be > 0 s, got {dt!r}")
        q = _vector("q0", q0, n)
        _check_position("q0", q, limits)
        v, a = _vector("v0", v0, n), _vector("a0", a0, n)
        _check_bound("v0", v, limits.velocity, "rad/s")
        _check_bound("a0", a, limits.acceleration, "rad/s^2")
        self.limits = limits
        self._otg = ruckig.Ruckig(n, dt)
        self._inp = _input(n, limits)
        self._out = ruckig.OutputParameter(n)
        self._inp.current_position, self._inp.current_velocity = q.tolist(), v.tolist()
        self._inp.current_acceleration = a.tolist()
        self._inp.target_position = q.tolist()
        self._inp.target_velocity = [0.0] * n
        self._inp.target_acceleration = [0.0] * n
        self.target: Vec = q.copy()

    def set_target(self, q: ArrayLike) -> None:
        """New goal (rad), reached at rest; validated against the joint limits."""
        goal = _vector("ServoTarget target", q, len(self.target))
        _check_position("ServoTarget target", goal, self.limits)
        self.target = goal
        self._inp.target_position = goal.tolist()

    @property
    def state(self) -> tuple[Vec, Vec, Vec]:
        """The current reference (q, v, a)."""
        inp = self._inp
        return (np.asarray(inp.current_position), np.asarray(inp.current_velocity),
                np.asarray(inp.current_acceleration))

    def step(self, dt: float | None = None) -> tuple[Vec, Vec, bool]:
        """Advance by dt (default: the constructor's) -> (q, v, finished)."""
        if dt is not None and dt != self._otg.delta_time:
            if not (math.isfinite(dt) and dt > 0):
                raise MotionError(f"ServoTarget.step: dt must be > 0 s, got {dt!r}")
            self._otg.delta_time = dt
        try:
            result = self._otg.update(self._inp, self._out)
        except ruckig.RuckigError as exc:
            raise MotionError(f"ServoTarget.step: Ruckig rejected the input: {exc}") from exc
        finished = ruckig_finished(result, "ServoTarget.step")
        self._out.pass_to_input(self._inp)
        # Braking toward a target near a limit may overshoot it by a hair; Arm.command refuses that.
        q = np.clip(np.asarray(self._out.new_position), self.limits.lower, self.limits.upper)
        return q, np.asarray(self._out.new_velocity), finished
