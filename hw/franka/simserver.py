"""franky-sim in this process: the MuJoCo FR3 and the gear cell behind the libfranka protocol.

The server binds one loopback address only (127.0.0.1 unless the config names another
127.x.y.z, so that several simulated cells can serve on one machine): its TCP command ports
(1337 robot, 1338 gripper) are bound there by franky-sim, and its UDP state sockets, which
franky-sim 1.0.4 binds on 0.0.0.0, are bound on that address here. Its 1 kHz loop runs in one daemon thread of
this process (so a crash or a signal that ends the process leaves nothing behind), paced to
the wall clock times ``realtime_factor`` (a tick every 1 ms / factor at most; on a loaded
machine it runs slower, and the adapter's clock is the robot's, so nothing depends on the
pace). The physics step, the command processing and the state broadcast of one tick hold
:attr:`SimServer.lock`; the simulated sensors read the MuJoCo data under it.

Per tick it records what a real robot's controller would count: the wall time of the tick,
and whether a command packet of the running motion arrived for it (a real Franka counts a
missing packet against ``control_command_success_rate`` and stops with
``communication_constraints_violation`` when too many are missed; franky-sim reports a
success rate of 1 and never stops, so the counts here are the measurement).
"""

from __future__ import annotations

import logging
import socket
import struct
import threading
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hw.franka import scene as cell
from taskctl.core.errors import HardwareError

LOOPBACK = "127.0.0.1"
COMM_LIMIT = 20  # consecutive ticks without a command packet after which a real Franka stops
ROBOT_PORT, GRIPPER_PORT = 1337, 1338


@dataclass
class TickStats:
    """The server loop's record (wall s; ticks of 1 ms of simulated time)."""

    ticks: int = 0
    motion_ticks: int = 0  # ticks with a motion running
    missed: int = 0  # of those, ticks without a new command packet
    longest_miss_run: int = 0  # the most consecutive such ticks
    #: runs of COMM_LIMIT consecutive such ticks: where a real Franka stops with
    #: communication_constraints_violation (libfranka's system requirements: "after 20 consecutively
    #: dropped packets, your robot will stop")
    comm_violations: int = 0
    first_violation_tick: int | None = None
    tick_wall_max: float = 0.0  # s, the longest tick
    tick_wall_sum: float = 0.0
    _run: int = field(default=0, repr=False)

    def as_dict(self) -> dict[str, Any]:
        return {"ticks": self.ticks, "motion_ticks": self.motion_ticks, "missed_commands": self.missed,
                "longest_miss_run": self.longest_miss_run,
                "communication_constraint_violations": self.comm_violations,
                "first_violation_s": None if self.first_violation_tick is None else self.first_violation_tick * 1e-3,
                "command_success_rate": round(1 - self.missed / self.motion_ticks, 5) if self.motion_ticks else None,
                "tick_wall_mean_ms": round(self.tick_wall_sum / self.ticks * 1e3, 4) if self.ticks else None,
                "tick_wall_max_ms": round(self.tick_wall_max * 1e3, 3)}


def _loopback_classes() -> tuple[type, type]:
    """franky-sim's robot and gripper servers with their UDP sockets on their loopback address."""
    from franky_sim.franka_gripper_protocol import GripperCommandStatus
    from franky_sim.franka_gripper_server import FrankaGripperServer
    from franky_sim.franka_robot_server import FrankaRobotServer
    from franky_sim.franka_server import BaseCommand, NonBlockingReceiver

    def setup_udp(self: Any, network_udp_port: int) -> None:
        # franky-sim 1.0.4's FrankaServer._setup_udp_connection, bound on the loopback address
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind((self.hostname or LOOPBACK, 0))
        sock.setblocking(False)
        self._FrankaServer__client_udp_port = network_udp_port
        self._FrankaServer__udp_socket = sock
        self._FrankaServer__udp_receiver = NonBlockingReceiver(sock)
        self._FrankaServer__message_id = 0

    class LoopbackGripperServer(FrankaGripperServer):  # type: ignore[misc]
        """franky-sim's gripper server, answering every command it takes.

        franky-sim 1.0.4 forgets a running move or grasp when a new command or a stop replaces
        it, without a reply; libfranka's call for it then waits for that reply forever (and
        franky's next asynchronous gripper command waits for that call, so the controller hangs).
        Here the replaced command is answered ``kAborted``, as the protocol's status for it says,
        and so is one still running when the server closes."""

        _setup_udp_connection = setup_udp

        def abort_pending(self) -> None:
            me: Any = self  # franky-sim's attributes are untyped
            if me._pending_command_id is not None and me._pending_tcp_socket is not None:
                BaseCommand.send_response(me._pending_tcp_socket, me._pending_command_type,
                                          me._pending_command_id, GripperCommandStatus.kAborted,
                                          command_type_struct="H", status_type_struct="H")
                self.aborted += 1
            me._pending_command_id = me._pending_tcp_socket = me._pending_command_type = None

        def _start_motion(self, *args: Any, **kwargs: Any) -> None:
            self.abort_pending()
            super()._start_motion(*args, **kwargs)

        def stop(self, command_id: int, tcp_socket: socket.socket) -> None:
            self.abort_pending()
            super().stop(command_id, tcp_socket)

        aborted = 0  # commands answered kAborted (replaced, stopped, or running at close)

    class LoopbackRobotServer(FrankaRobotServer):  # type: ignore[misc]
        _setup_udp_connection = setup_udp

        def _bind_children(self, hostname: str) -> None:
            if self.robot.has_gripper:
                gripper = LoopbackGripperServer(self.robot, hostname)
                gripper.init()
                self._FrankaRobotServer__gripper_server = gripper

        @property
        def got_command(self) -> bool:
            return bool(self._FrankaRobotServer__has_new_command)

    return LoopbackRobotServer, LoopbackGripperServer


class _FlangeSensor:
    """The flange force/torque sensor's last ``window`` physics-tick readings (world axes; what the
    flange exerts on the hand), averaged when read, as a sensor driver's low-pass over the control
    period: the simulated arm's velocity loop shakes the hand at the 1 kHz tick (about 1 N)."""

    def __init__(self, model: Any, data: Any, window: int) -> None:
        import mujoco

        self.d = data
        sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, cell.FT_FORCE)
        tid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, cell.FT_TORQUE)
        self.site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, cell.FT_SITE)
        if min(sid, tid, self.site) < 0:
            raise HardwareError("the simulated cell has no wrist force/torque sensor (ft_force, ft_torque at ft_site)")
        self.f, self.t = int(model.sensor_adr[sid]), int(model.sensor_adr[tid])
        self.buf = np.zeros((max(1, window), 6))
        self.n = 0

    def sample(self) -> None:
        R = self.d.site_xmat[self.site].reshape(3, 3)
        row = self.buf[self.n % len(self.buf)]
        row[:3] = R @ self.d.sensordata[self.f:self.f + 3]
        row[3:] = R @ self.d.sensordata[self.t:self.t + 3]
        self.n += 1

    def mean(self) -> NDArray[np.float64]:
        k = min(self.n, len(self.buf))
        return self.buf[:k].mean(axis=0) if k else np.zeros(6)


class SimServer:
    """One franky-sim MuJoCo FR3 with the gear cell, served on ``host`` (a loopback address) from a thread of
    this process."""

    def __init__(self, cell_cfg: cell.MjSceneConfig, q_start: tuple[float, ...], X_HC: np.ndarray, fovy_deg: float,
                 realtime_factor: float = 1.0, gripper_width: float = 0.04, ft_window: int = 4,
                 host: str = LOOPBACK) -> None:
        from franky_sim.mujoco_simulator import MujocoSimulator

        logging.getLogger("franky_sim").setLevel(logging.WARNING)  # it logs every protocol message at INFO
        self.lock = threading.Lock()
        self.stats = TickStats()
        self.realtime_factor = realtime_factor
        self._stop = threading.Event()
        self._ticked = threading.Condition()
        self._wake_at: int | None = None  # a waiter's tick count (wait_ticks)
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self.sim = MujocoSimulator()
        self.sim.init()
        self.cell_cfg = cell_cfg
        self.built = cell.add_cell(self.sim.scene, cell_cfg)
        self.robot = self.sim.add_robot(initial_q=tuple(q_start), initial_hand_width=gripper_width)
        hand = self.sim.worldbody.find(".//body[@name='robot0_hand']")
        if hand is None:
            raise HardwareError("franky-sim's FR3 has no body robot0_hand: not the franky-sim 1.0.4 scene")
        cell.add_wrist_devices(self.sim.scene, hand, X_HC, fovy_deg)
        robot_server_cls, _ = _loopback_classes()
        self.host = host
        self.server = robot_server_cls(self.robot, [host])
        self._started = False
        try:
            self.server.init()
            self.sim.start()
            self._started = True
            self.grasp = cell.GraspWeld(self.sim.model, self.sim.data, self.robot)
            self.ft = _FlangeSensor(self.sim.model, self.sim.data, ft_window)
        except OSError as exc:
            self.close()
            raise HardwareError(f"franky-sim could not bind {host}:{ROBOT_PORT}/{GRIPPER_PORT} ({exc}); "
                                "is another simulated or real robot server running on this machine?") from None

    @property
    def model(self) -> Any:
        return self.sim.model

    @property
    def data(self) -> Any:
        return self.sim.data

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="franky-sim", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        period = 1e-3 / self.realtime_factor
        next_t = time.perf_counter()
        s = self.stats
        try:
            while not self._stop.is_set():
                t0 = time.perf_counter()
                with self.lock:
                    self.server.process_commands()
                    moving = self.server.current_motion_id > 0
                    got = self.server.got_command
                    self.grasp.update()
                    self.sim.step()
                    self.ft.sample()
                    self.server.send_state()
                dt = time.perf_counter() - t0
                s.ticks += 1
                if self._wake_at is not None and s.ticks >= self._wake_at:
                    with self._ticked:
                        self._wake_at = None
                        self._ticked.notify_all()
                s.tick_wall_sum += dt
                s.tick_wall_max = max(s.tick_wall_max, dt)
                if moving:
                    s.motion_ticks += 1
                    s._run = 0 if got else s._run + 1
                    s.missed += 0 if got else 1
                    s.longest_miss_run = max(s.longest_miss_run, s._run)
                    if s._run == COMM_LIMIT:
                        s.comm_violations += 1
                        if s.first_violation_tick is None:
                            s.first_violation_tick = s.ticks
                next_t = max(next_t + period, time.perf_counter() - period)
                wait = next_t - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
        except BaseException as exc:  # the client sees the robot stop answering; the adapter reports it
            self._error = exc

    def wait_ticks(self, ticks: int, timeout: float) -> None:
        """Block (the GIL released) until the server has run ``ticks`` ticks, at most ``timeout`` s. The
        controller waits so, not by polling: in one interpreter a poll every 0.2 ms takes the GIL from
        the server's loop each time (measured: the server reached 0.02 x real time that way at load 20)."""
        with self._ticked:
            if self.stats.ticks >= ticks:
                return
            self._wake_at = ticks
            self._ticked.wait(timeout)

    @property
    def error(self) -> BaseException | None:
        return self._error

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def close(self) -> None:
        """Stop the loop, join the thread, close every socket. Idempotent."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self._thread = None
        try:
            gripper = self.server.gripper_server
            if gripper is not None:
                gripper.abort_pending()  # libfranka's call for a command still running returns
            for srv in (self.server, gripper):
                tcp = srv._tcp_socket if srv is not None else None
                if tcp is not None:  # close with a reset: a libfranka call waiting for a reply gets an error
                    tcp.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            self.server.reset_state()  # the client's TCP and UDP sockets
            if gripper is not None:
                gripper.reset_state()
            self.server.cleanup()  # the listening sockets (the gripper's too)
        except AttributeError:
            pass
        if self.sim.is_initialized and not self.sim.is_cleaned_up:
            self.sim.cleanup()


def scene_xml(server: SimServer) -> str:
    """The MJCF the server compiled (for records and for checking the cell)."""
    return ET.tostring(server.sim.scene, encoding="unicode")
