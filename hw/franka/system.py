"""A real Franka (FR3 or original Panda) through franky-control / libfranka, or franky-sim's FR3.

- **Arm**: the product's joint servo targets ``(q, v)`` (one per control period) become one
  asynchronous franky ``JointVelocityMotion`` per period: the feed-forward ``v`` plus
  ``servo_gain * (q - q_measured)``, lasting ``command_timeout`` (a watchdog: when no new
  target comes the motion ends and libfranka brings the arm to rest). Each new motion
  preempts the last inside libfranka's 1 kHz loop; Ruckig there keeps the velocity signal
  within the robot's limits. (Not a ``JointMotion`` re-targeted every period: each preemption
  restarts its time-optimal profile, so it does not track and the arm runs away.)
  ``hold()`` commands zero velocity; ``deactivate()`` stops the motion.
- **Clock**: the robot's. ``step()`` sends the period's motion and waits until the robot
  state's ``time`` (the simulated cell: its server's ticks) has advanced by one control period; ``now()`` counts control periods. A
  period the controller spent longer than the robot did is recorded (``late_periods``).
- **Errors**: a libfranka control, network or command exception (a reflex: a collision
  threshold passed, a joint limit, a communication constraint violation) becomes a
  :class:`~taskctl.core.errors.SafetyError` from ``step()`` or ``command()``, which the runner
  turns into a safety stop; from then on the arm takes no commands (``hold()`` and ``step()``
  only wait: the robot has stopped itself) until the system is shut down.
- **Collision thresholds** (:meth:`set_collision_limits`, from the run's ``safety:``): the
  Cartesian force threshold is the run's force limit; joint torque thresholds from the config.
- **Gripper**: ``franky.Gripper`` (Franka Hand), asynchronous moves and grasps (:mod:`hw.franka.hand`).
- **F/T, camera**: :mod:`hw.franka.devices` (MuJoCo sensor and renderer in the simulated
  cell; the robot's wrench estimate or a RealSense on a real one).
- **Simulated cell** (``sim: true``): franky-sim's FR3 with the gear cell in its MuJoCo scene,
  served on a loopback address (127.0.0.1 by default) from a thread of this process (:mod:`hw.franka.simserver`), started in
  ``configure()`` and stopped in ``shutdown()``.
"""

from __future__ import annotations

import importlib.util
import ipaddress
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from hw import robots
from hw.capabilities import CollisionLimits
from hw.franka import devices
from hw.franka.hand import FrankaHand, franky_errors
from hw.franka.scene import MjSceneConfig, cell_truth
from hw.franka.simserver import SimServer
from hw.interface import Arm, ReturnType, RobotSystem
from hw.readings import JointState
from taskctl.core.config import positive
from taskctl.core.errors import ConfigError, HardwareError, SafetyError

INSTALL = "pip install -e '.[franka]'"
Realtime = Literal["enforce", "ignore"]


#: rad/s: the joint speeds franky's motion generator accepts (it refuses a velocity motion above
#: them: "Waypoint velocity ... exceeds maximum velocity"), below the FR3 datasheet's for joints
#: 1-4; each period's command stays under the smaller of the two (5 % margin)
MOTION_MAX_VELOCITY = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])


@contextmanager
def scheduling_kept(keep: bool) -> Iterator[None]:
    """The calling thread's scheduling policy as it was, after the block (``keep``).

    libfranka raises the thread that connects to SCHED_FIFO 99 whenever it may (as root), also
    under ``RealtimeConfig.Ignore``; every process that thread starts afterwards inherits it (a
    busy child at FIFO 99 on a 2-core machine starves the threads that would handle its signals).
    ``realtime: ignore`` asks for no real-time scheduling, so it gets none; ``enforce`` keeps
    libfranka's choice, as on a real-time kernel driving a real arm."""
    if not keep or not hasattr(os, "sched_getscheduler"):
        yield
        return
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        yield
    finally:
        if (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) != (policy, param.sched_priority):
            os.sched_setscheduler(0, policy, param)


@dataclass(frozen=True, kw_only=True)
class SimConfig:
    """franky-sim (``backend.sim``): the simulated cell on a loopback address (``host``)."""

    enabled: bool = False
    realtime_factor: float = positive(1.0)  # the server's pace: at most this x real time
    connect_timeout: float = positive(10.0)  # s to wait for the server to answer


@dataclass(frozen=True, kw_only=True)
class FrankaConfig:
    robot: str = "fr3"  # which arm (hw.robots): fr3 or panda (franky-sim simulates an fr3)
    host: str = "127.0.0.1"  # the robot's FCI address (the simulated cell: a loopback address, 127.x.y.z)
    realtime: Realtime = "enforce"  # libfranka's RealtimeConfig: "ignore" without a real-time kernel
    control_period: float = positive(0.004)  # s
    q_start: tuple[float, ...] = robots.FR3.q_ready  # rad: the simulated robot's start (a real one is where it is)
    servo_gain: float = positive(20.0)  # 1/s: velocity per rad of position error
    command_timeout: float = positive(0.04)  # s each velocity command lasts when no new one comes
    clock_timeout: float = positive(5.0)  # s without a state from the robot before the run stops (safety)
    gripper_timeout: float = positive(5.0)  # s (robot time) a gripper command may run before the run stops (safety)
    dynamics_factor: float = positive(1.0)  # franky's relative dynamics factor (the product scales its own limits)
    collision_torque: tuple[float, ...] = (20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0)  # N m per joint
    collision_cartesian_torque: float = positive(25.0)  # N m
    grasp_epsilon: float = positive(0.08)  # m: any width counts as grasped for franky (the behaviour checks the width)
    ft: devices.FtSource = "robot"
    camera: devices.CameraConfig = field(default_factory=devices.CameraConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    scene: MjSceneConfig = field(default_factory=MjSceneConfig)  # the shared cell (hw.cell), as backend mujoco's

    def validate(self) -> None:
        if self.robot not in robots.ROBOTS:
            raise ValueError(f"robot: {self.robot!r} is not one of {', '.join(sorted(robots.ROBOTS))}")
        if len(self.q_start) != 7 or len(self.collision_torque) != 7:
            raise ValueError("q_start and collision_torque: expected 7 values (one per joint)")
        if self.sim.enabled:
            if not _is_loopback(self.host):
                raise ValueError(f"host: the simulated cell serves on a loopback address (127.x.y.z) only, "
                                 f"got {self.host!r}")
            if self.robot != "fr3":
                raise ValueError(f"robot: franky-sim simulates an fr3, got {self.robot!r}")


def _is_loopback(host: str) -> bool:
    try:
        addr = ipaddress.ip_address(host)
    except ValueError:
        return False
    return addr.version == 4 and addr.is_loopback


def require_franky(source: str, sim: bool) -> None:
    """ConfigError with the install line when the ``franka`` extra (or the simulator) is missing."""
    need = ("franky", "franky_sim", "mujoco") if sim else ("franky",)
    missing = [m for m in need if importlib.util.find_spec(m) is None]
    if missing:
        raise ConfigError(f"{source}: backend.type: franka needs {', '.join(missing)} (the franka extra): {INSTALL}")


#: franky Robots whose control loop never ended (a real robot silent mid-motion): freeing one blocks
_UNFREED: list[Any] = []


class FrankaArm(Arm):
    def __init__(self, system: FrankaSystem, robot: robots.RobotDescription) -> None:
        super().__init__(system)
        self.robot = robot.name
        self.joint_names = robot.arm_joints
        self.limits = robot.limits()
        self._sys = system

    def _read(self) -> JointState:
        return self._sys._joint_state()

    def _command(self, q: NDArray[np.float64], v: NDArray[np.float64]) -> ReturnType:
        self._sys._target = (q.copy(), v.copy())
        return ReturnType.OK


class FrankaSystem(RobotSystem, CollisionLimits):
    """A Franka cell through franky; build with :func:`hw.registry.create` (``type: franka``)."""

    def __init__(self, cfg: FrankaConfig | None = None, source: str = "config") -> None:
        cfg = cfg or FrankaConfig()
        require_franky(source, cfg.sim.enabled)
        super().__init__(control_period=cfg.control_period)
        self.cfg = cfg
        self.description = robots.get(cfg.robot)
        self.server: Any = None
        self._robot: Any = None
        self._ticks = 0
        self._target: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self._fault: str | None = None
        self._server_stats: dict[str, Any] | None = None
        self._last_js: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self._t_robot = 0.0
        #: the controller's own record: periods it overran, the tracking error of the position
        #: targets one period later (rad, the largest joint), reflexes
        self.record: dict[str, Any] = {"late_periods": 0, "max_late_s": 0.0, "tracking_max_rad": 0.0,
                                       "tracking_sum_rad": 0.0, "tracking_n": 0, "faults": []}
        full = pin.buildModelFromUrdf(self.description.urdf_path())
        locked = [full.getJointId(n) for n in self.description.finger_joints]
        self._fk_model = pin.buildReducedModel(full, locked, pin.neutral(full))
        self._fk_data = self._fk_model.createData()
        self._fk_frame = self._fk_model.getFrameId(self.description.hand_link)

    # -- lifecycle ----------------------------------------------------------------------
    def _on_configure(self) -> None:
        with scheduling_kept(self.cfg.realtime == "ignore"):
            self._connect_all()

    def _connect_all(self) -> None:
        import franky

        cfg = self.cfg
        try:
            if cfg.sim.enabled:
                self.server = SimServer(cfg.scene, cfg.q_start, devices.mount(cfg.camera), cfg.camera.fovy_deg,
                                        cfg.sim.realtime_factor, ft_window=max(1, round(cfg.control_period / 1e-3)),
                                        host=cfg.host)
                self.server.start()
            rt = franky.RealtimeConfig.Enforce if cfg.realtime == "enforce" else franky.RealtimeConfig.Ignore
            self._robot = self._connect(lambda: franky.Robot(cfg.host, realtime_config=rt))
            self._robot.relative_dynamics_factor = cfg.dynamics_factor
            self._robot.recover_from_errors()
            gripper = self._connect(lambda: franky.Gripper(cfg.host))
        except franky_errors() as exc:
            self._close()
            raise HardwareError(f"backend.host {cfg.host}: libfranka could not connect ({exc})") from None
        except BaseException:
            self._close()
            raise
        self._t_robot = self._robot_time()
        self._ticks = 0
        self.arm = FrankaArm(self, self.description)
        self.gripper = FrankaHand(self, gripper, cfg.grasp_epsilon, cfg.gripper_timeout)
        clock = self._now
        if cfg.ft == "mujoco":
            if self.server is None:
                raise HardwareError("backend.ft: mujoco reads the simulated cell's sensor; set sim.enabled or ft: robot")
            self.ft = devices.SimFT(self, self.server, clock)
        else:
            self.ft = devices.RobotEstimateFT(self, lambda: np.asarray(self._robot.state.O_F_ext_hat_K), clock)
        if cfg.camera.source == "mujoco":
            if self.server is None:
                raise HardwareError("backend.camera.source: mujoco renders the simulated cell; set sim.enabled "
                                    "or source: realsense")
            self.camera = devices.SimCamera(self, self.server, cfg.camera, clock, self.hand_pose)
            self.camera.warm()  # the first render's stall, before any motion
        else:
            self.camera = devices.RealSenseCamera(self, cfg.camera, clock, self.hand_pose)
        self.truth = None if self.server is None else cell_truth(self.server.model, self.server.data,
                                                                   self.server.lock, self.server.built, cfg.scene)
        q = self._joint_state().position
        lim = self.arm.limits
        if np.any(q < lim.lower - 1e-6) or np.any(q > lim.upper + 1e-6):
            raise HardwareError(f"the {self.description.name} is at {np.round(np.degrees(q), 1).tolist()} deg, outside its "
                                "joint limits: move it inside by hand (guiding mode) before a run")

    def _connect(self, make: Any) -> Any:
        """Retry until the (simulated) robot answers, up to ``sim.connect_timeout`` s."""
        deadline = time.monotonic() + (self.cfg.sim.connect_timeout if self.cfg.sim.enabled else 0.0)
        while True:
            try:
                return make()
            except franky_errors():
                if time.monotonic() >= deadline:
                    raise
                time.sleep(0.1)

    def _on_activate(self) -> None:
        self._target = None
        self._fault = None

    def _on_deactivate(self) -> None:
        self._target = None
        self._stop_motion()

    def _on_cleanup(self) -> None:
        self._close()

    def _on_shutdown(self) -> None:
        self._close()

    def _stop_motion(self) -> None:
        """Bring the arm to rest: a zero-velocity motion (franky ramps to it within the robot's limits),
        joined for at most 2 s. Not libfranka's ``stop()``: its StopMove waits for the robot's reply
        without a bound (a silent robot would hang the shutdown). After a fault nothing is sent: the
        robot stopped itself and its connection may be gone."""
        import franky

        if self._robot is None or self._fault is not None:
            return
        ms = max(1, int(round(self.cfg.command_timeout * 1e3)))
        try:
            self._robot.move(franky.JointVelocityMotion(np.zeros(7), duration=franky.Duration(ms)), asynchronous=True)
            if not self._robot.join_motion(2.0):
                self.record["faults"].append({"t": round(self._now(), 4), "where": "stop",
                                              "error": "the arm's stopping motion did not end within 2 s"})
        except franky_errors():
            pass  # the robot refused (a reflex meanwhile): it has stopped itself

    def _close(self) -> None:
        hand = getattr(self, "gripper", None)
        if isinstance(hand, FrankaHand):
            # a running gripper call returns with the hand's reply (not when the hand is what went silent)
            hand.wait_idle(0.0 if self._fault is not None and "(gripper)" in self._fault else 3.0)
        self._stop_motion()
        cam = getattr(self, "camera", None)
        if cam is not None and hasattr(cam, "close"):
            try:
                cam.close()
            except Exception:
                pass
        # franky's Robot and Gripper close their libfranka connections when freed: drop every reference
        # now (the devices and the system reference each other, so the garbage collector would be late).
        # Freeing the Robot while its control loop runs sends libfranka's StopMove, which waits for the
        # reply without a bound: first let a loop that lost its robot end (libfranka's 1 s UDP timeout)
        # (libfranka 0.21.2 waits for a Move or StopMove reply without a bound, so a robot that went silent
        # mid-motion can hold its control loop there: the simulated cell's server then closes its connection
        # with a reset, which ends those waits with an error)
        if self._robot is not None and not self._control_ended(3.0) and self.server is not None:
            self._close_server()
            self._control_ended(3.0)
        if self._robot is not None and self._robot.is_in_control:  # a real robot gone silent: never block on it
            _UNFREED.append(self._robot)
            self.record["faults"].append({"t": round(self._now(), 4), "where": "shutdown",
                                          "error": "libfranka's control loop still waits for the robot; not freed"})
        self._robot = None
        if isinstance(hand, FrankaHand) and hand.free():
            hand = None
        self._close_server()
        if hand is not None and not (hand.wait_idle(2.0) and hand.free()):
            # a real hand that never answers: keep the connection (freeing it would block on the call)
            self.record["faults"].append({"t": round(self._now(), 4), "error": "gripper call still running at shutdown"})

    def _control_ended(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s (wall) for franky's control loop to end; whether it did."""
        deadline = time.monotonic() + timeout
        while self._robot.is_in_control and time.monotonic() < deadline:
            time.sleep(0.01)
        return not self._robot.is_in_control

    def _close_server(self) -> None:
        if self.server is not None:
            self.server.close()  # answers a gripper command still running (kAborted)
            self._server_stats = self.server.stats.as_dict()
            self.server = None

    # -- collision thresholds ----------------------------------------------------------------
    def _set_collision_limits(self, force: float) -> None:
        c = self.cfg
        torque = list(c.collision_torque)
        cart = [force] * 3 + [c.collision_cartesian_torque] * 3
        try:
            self._robot.set_collision_behavior(torque, torque, cart, cart)
        except franky_errors() as exc:
            raise HardwareError(f"libfranka refused the collision thresholds ({exc})") from None
        self.record["collision"] = {"joint_torque_nm": torque, "cartesian": cart}

    # -- state ----------------------------------------------------------------------------
    def _robot_time(self) -> float:
        """s on the robot's clock: the simulated robot's tick count in the simulated cell (read in this
        process: a libfranka state read concurrent with a starting motion was seen to hang), else the
        robot state's ``time``."""
        if self.server is not None:
            return self.server.stats.ticks * 1e-3
        try:
            return float(self._robot.state.time.to_sec())
        except franky_errors() as exc:  # the robot stopped answering
            raise self._fail(exc, "robot state") from None

    def _joint_state(self) -> JointState:
        """The measured joints; after a fault, the last reading (the robot has stopped itself)."""
        if self._fault is None or self._last_js is None:
            try:
                js = self._robot.current_joint_state
            except franky_errors() as exc:  # the robot stopped answering
                raise self._fail(exc, "joint state") from None
            self._last_js = (np.array(js.position, dtype=float), np.array(js.velocity, dtype=float))
        q, v = self._last_js
        return JointState(q.copy(), v.copy() if self._fault is None else np.zeros_like(v), self._now())

    def hand_pose(self, q: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """X_WH from the arm's measured joints (the robot base at the world origin)."""
        q = self._joint_state().position if q is None else q
        pin.framesForwardKinematics(self._fk_model, self._fk_data, q)
        return np.asarray(self._fk_data.oMf[self._fk_frame].homogeneous, dtype=np.float64)

    def _now(self) -> float:
        return self._ticks * self.control_period

    # -- control cycle ---------------------------------------------------------------------
    def _fail(self, exc: BaseException, where: str) -> SafetyError:
        """The robot stopped (a reflex, a lost connection, a call past its bound): the runner's safety stop.
        ``where``: the call that reported it (robot state, motion, gripper ...), for the record."""
        self._fault = f"libfranka ({where}): {exc}"
        stall = self.server.stats.tick_wall_max if self.server is not None else 0.0
        if stall > 1.0:  # libfranka's UDP timeout (1 s) ends the connection: say why the robot went silent
            self._fault += (f" (the simulated robot's server thread stalled {stall:.2f} s, over libfranka's 1 s "
                            "UDP timeout)")
        self.record["faults"].append({"t": round(self._now(), 4), "where": where, "error": str(exc),
                                      "type": type(exc).__name__})
        self._target = None
        return SafetyError(f"{self._fault}; the robot stopped itself (reflex or communication error)")

    def _step(self) -> ReturnType:
        import franky

        if self._fault is not None:  # stopped by a reflex or a lost connection: only the clock goes on
            time.sleep(self.control_period)
            self._ticks += 1
            return ReturnType.OK
        if self.server is not None and self.server.error is not None:
            raise self._fail(RuntimeError(f"franky-sim's server loop stopped: {self.server.error!r}"), "simulator")
        if self._target is not None:
            q_t, v_t = self._target
            q = self._joint_state().position
            dq = v_t + self.cfg.servo_gain * (q_t - q)
            limit = 0.95 * np.minimum(self.arm.limits.velocity, MOTION_MAX_VELOCITY)
            dq = np.clip(dq, -limit, limit)
            ms = max(1, int(round(self.cfg.command_timeout * 1e3)))
            try:
                self._robot.move(franky.JointVelocityMotion(dq, duration=franky.Duration(ms)), asynchronous=True)
            except franky_errors() as exc:
                raise self._fail(exc, "motion") from None
        self._wait_period()
        try:
            errors = str(self._robot.state.current_errors) if self._robot.has_errors else None
        except franky_errors() as exc:
            raise self._fail(exc, "robot state") from None
        if errors is not None:
            raise self._fail(RuntimeError(errors), "robot errors")
        if isinstance(self.gripper, FrankaHand):
            self.gripper.poll()
        if self._target is not None:
            err = float(np.max(np.abs(self._joint_state().position - self._target[0])))
            r = self.record
            r["tracking_max_rad"] = max(r["tracking_max_rad"], err)
            r["tracking_sum_rad"] += err
            r["tracking_n"] += 1
        self._ticks += 1
        return ReturnType.OK

    def _wait_period(self) -> None:
        """Until the robot's clock has passed this period's end (its state's ``time``)."""
        target = self._t_robot + self.control_period - 5e-4  # state times are whole ms
        t = self._robot_time()
        late = t - target
        if late > self.control_period:
            self.record["late_periods"] += 1
            self.record["max_late_s"] = max(self.record["max_late_s"], late)
        deadline = time.monotonic() + self.cfg.clock_timeout
        while t < target:
            if time.monotonic() > deadline:
                raise self._fail(RuntimeError(f"the robot's clock did not advance for {self.cfg.clock_timeout:g} s "
                                              "(no state from the robot)"), "clock")
            if self.server is not None:  # woken by the server's tick (polling would take the GIL from it)
                self.server.wait_ticks(int(np.ceil(target * 1e3)), max(0.0, deadline - time.monotonic()))
            else:
                time.sleep(2e-4)
            t = self._robot_time()
        self._t_robot = max(self._t_robot + self.control_period, t)

    def timing(self) -> dict[str, Any]:
        """The run's timing record: the controller's and (simulated cell) the server's."""
        r = dict(self.record)
        n = r.pop("tracking_n")
        r["tracking_mean_rad"] = r.pop("tracking_sum_rad") / n if n else None
        r["server"] = self.server.stats.as_dict() if self.server is not None else self._server_stats
        hand = getattr(self, "gripper", None)
        r["gripper"] = dict(hand.record) if isinstance(hand, FrankaHand) else None
        if self.server is not None:
            r["gripper_commands_aborted_by_server"] = self.server.server.gripper_server.aborted
        return r

    def driver_record(self) -> dict[str, Any]:
        """What the run's summary keeps of the driver (``driver_record``): :meth:`timing`."""
        r = self.timing()
        r["host"] = self.cfg.host
        return r
