"""The Franka adapter (hw/franka) through franky-control / libfranka against franky-sim.

Each test starts franky-sim in this process on 127.0.0.1 (the backend does) and must leave
no server behind: no franky-sim thread, no socket of this process, the ports free again.
Skipped without the ``franka`` extra (``pip install -e '.[franka]'``), which CI installs.
"""

from __future__ import annotations

import json
import os
import socket
import sys
import threading
from pathlib import Path

import pytest

pytest.importorskip("franky")
pytest.importorskip("franky_sim")
os.environ.setdefault("MUJOCO_GL", "egl")

from hw import registry, robots  # noqa: E402
from hw.check import check_adapter  # noqa: E402
from hw.franka.simserver import GRIPPER_PORT, LOOPBACK, ROBOT_PORT  # noqa: E402
from hw.interface import State  # noqa: E402
from taskctl.core.errors import ConfigError  # noqa: E402

pytestmark = pytest.mark.serial  # a live franky-sim server, timed: run alone (see the Makefile's test target)

ROOT = Path(__file__).resolve().parents[2]
SIM = {"type": "franka", "robot": "fr3", "realtime": "ignore", "ft": "mujoco", "camera": {"source": "mujoco"},
       "sim": {"enabled": True, "realtime_factor": 0.25}}  # as configs/franka_sim.yaml: paced, so the server keeps up


def _own_sockets() -> list[tuple[str, str]]:
    """(protocol, local address) of every inet socket this process holds (from /proc)."""
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            link = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    out = []
    for proto in ("tcp", "udp"):
        for line in Path(f"/proc/net/{proto}").read_text().splitlines()[1:]:
            f = line.split()
            if f[9] in inodes:
                ip_hex, port_hex = f[1].split(":")
                ip = socket.inet_ntoa(bytes.fromhex(ip_hex)[::-1])
                out.append((proto, f"{ip}:{int(port_hex, 16)}"))
    return out


def _no_server_left() -> None:
    assert not [t for t in threading.enumerate() if t.name == "franky-sim"], "a franky-sim thread is still running"
    assert not [s for s in _own_sockets() if s[1].endswith((f":{ROBOT_PORT}", f":{GRIPPER_PORT}"))], _own_sockets()
    for port in (ROBOT_PORT, GRIPPER_PORT):  # free to bind again
        with socket.socket() as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((LOOPBACK, port))


def test_the_fr3_description_and_its_kinematics() -> None:
    fr3 = robots.get("fr3")
    lim = fr3.limits()
    assert lim.lower[5] == pytest.approx(0.4398) and lim.upper[3] == pytest.approx(-0.1169)
    assert robots.get("panda").limits().lower[5] == pytest.approx(-0.0175)
    from taskctl.motion.kinematics import PandaKinematics

    kin = PandaKinematics(robot=fr3)
    assert kin.hand == "fr3_hand"
    X = kin.fk(fr3.q_ready)
    res = kin.ik(X, [0.1, -0.6, 0.1, -2.2, 0.1, 1.7, 0.7])
    assert res.success and abs(X[2, 2] + 1) < 1e-3  # the ready pose points the hand down
    with pytest.raises(Exception, match="known robots"):
        robots.get("ur5")


def test_check_adapter_against_franky_sim_and_nothing_left() -> None:
    policy = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    passed = check_adapter(lambda: registry.create(dict(SIM), "test"))
    assert "arm tracks a small joint target" in passed and "zero() removes the bias" in passed
    _no_server_left()
    # `realtime: ignore` leaves this thread's scheduling as it was: libfranka raised it to
    # SCHED_FIFO 99 (as root), and every process this test process started afterwards ran at
    # FIFO 99; two busy ones held both cores and the signals sent to them were never handled
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == policy


def test_a_crash_mid_run_leaves_no_server_and_binds_loopback_only() -> None:
    system = registry.create(dict(SIM), "test")
    system.configure()
    system.activate()
    try:
        held = _own_sockets()
        srv = system.server.server  # franky-sim's robot server and its gripper server
        served = {f"{LOOPBACK}:{ROBOT_PORT}", f"{LOOPBACK}:{GRIPPER_PORT}"}
        for s in (srv, srv.gripper_server):
            host, port = s._FrankaServer__udp_socket.getsockname()
            served.add(f"{host}:{port}")
        assert {("udp", a) for a in served if not a.endswith((f":{ROBOT_PORT}", f":{GRIPPER_PORT}"))} <= set(held)
        assert all(a.startswith(f"{LOOPBACK}:") for a in served), served
        # libfranka's own client sockets: its UDP state socket binds every address (0.0.0.0), as on a real cell
        others = {a for p, a in held if a not in served and not a.startswith(f"{LOOPBACK}:")}
        assert len(others) <= 2 and all(a.startswith("0.0.0.0:") for a in others), others
        assert system.arm.robot == "fr3"
        raise RuntimeError("a behaviour crashed")
    except RuntimeError:
        pass
    finally:
        system.shutdown()
    assert system.state is State.FINALIZED
    _no_server_left()


def test_a_lost_robot_is_a_safety_stop_not_a_traceback() -> None:
    """The robot stops answering mid-motion (the server's loop ends): step() raises SafetyError, which the
    runner turns into a safety stop; the halt that follows (hold, step) then works without the robot."""
    from taskctl.core.errors import SafetyError

    system = registry.create({**SIM, "clock_timeout": 1.0}, "test")
    system.configure()
    system.activate()
    try:
        q = system.arm.read().position
        system.arm.command(q)
        system.step()
        system.server._stop.set()  # the simulated robot goes silent
        with pytest.raises(SafetyError, match="libfranka|stopped"):
            for _ in range(600):  # its clock stops within one period; the 1 s watchdog or libfranka then reports it
                system.arm.command(q)
                system.step()
        assert system.arm.hold().name == "OK" and system.step().name == "OK"
        assert system.record["faults"]
    finally:
        system.shutdown()
    _no_server_left()


def test_gripper_commands_queue_and_a_silent_hand_is_a_safety_stop() -> None:
    """franky's asynchronous gripper call waits, without a bound, for the call before it: a command given
    while one runs is queued (the control loop goes on), and a hand that never answers stops the run
    after gripper_timeout (robot time), named; at shutdown the simulated hand answers the running call
    (kAborted), so franky's Gripper is freed and nothing is left behind."""
    import time

    from taskctl.core.errors import SafetyError

    system = registry.create({**SIM, "gripper_timeout": 0.4}, "test")
    system.configure()
    system.activate()
    try:
        g, q = system.gripper, system.arm.read().position
        g.move(0.05)  # from 40 mm
        t0 = time.monotonic()
        g.move(0.045)  # the first still runs
        assert time.monotonic() - t0 < 0.5 and g.is_moving() and g.record["queued"] == 1
        for _ in range(500):
            system.arm.command(q)
            system.step()
            if not g.is_moving():
                break
        assert not g.is_moving() and abs(g.width() - 0.045) < 2e-3, g.width()
        gs = system.server.server.gripper_server
        # franky-sim 1.0.4 drops a running command that a stop or a new command replaces, without a reply
        # (libfranka's call would wait forever): here it is answered kAborted
        import franky

        call = g._g.move_async(0.06, 0.02)
        t0 = time.monotonic()
        while gs._pending_command_id is None and time.monotonic() - t0 < 10:
            time.sleep(0.005)
        with system.server.lock:
            gs.stop(60000, gs._pending_tcp_socket)  # what franky-sim does when a stop or a new command arrives
        assert call.wait(5.0)
        with pytest.raises(franky.CommandException, match="aborted"):
            call.get()
        gs._check_motion_state = lambda: None  # the hand goes silent: it never replies
        g.move(0.04)
        with pytest.raises(SafetyError, match="gripper did not answer its move"):
            for _ in range(150):  # 0.6 s of robot time
                system.arm.command(q)
                system.step()
        assert system.record["faults"][-1]["where"] == "gripper"
    finally:
        system.shutdown()
    assert gs.aborted == 2 and system.gripper._g is None  # the stop's, then at close; franky's Gripper freed
    _no_server_left()


def test_bad_franka_settings_are_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(ConfigError, match=r"loopback address \(127.x.y.z\) only"):
        registry.create({**SIM, "host": "10.0.0.2"}, "cfg.yaml")
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: None if n == "franky" else real(n, *a))
    with pytest.raises(ConfigError, match=r"pip install -e '\.\[franka\]'") as err:
        registry.create(dict(SIM), "cfg.yaml")
    assert err.value.exit_code == 2 and "\n" not in str(err.value)


def _port_bound(port: int) -> bool:
    """Whether a server listens on 127.0.0.1:``port`` (closed connections in TIME_WAIT do not count)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((LOOPBACK, port))
        except OSError:
            return True
    return False


def test_sigterm_mid_run_leaves_no_server(tmp_path: Path) -> None:
    """taskctl run as its own process, SIGTERM once its simulated robot serves: exit 143, the ports free."""
    import signal
    import subprocess
    import time

    assert not _port_bound(ROBOT_PORT), "another franky-sim already serves on 127.0.0.1:1337"
    proc = subprocess.Popen([sys.executable, "-m", "taskctl.cli", "run", str(ROOT / "configs/franka_sim_short.yaml"),
                             "--out", str(tmp_path / "run")], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        deadline = time.monotonic() + 120
        while not _port_bound(ROBOT_PORT) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:] if proc.stderr else ""
        time.sleep(1.0)  # into the run
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == 143
    assert not _port_bound(ROBOT_PORT) and not _port_bound(GRIPPER_PORT)


@pytest.mark.slow
def test_grasp_return_approach_through_franky_sim(tmp_path: Path) -> None:
    """The short tree through libfranka: the gear is held, the arm returns, the face lands on the peg top."""
    import subprocess

    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "taskctl.cli", "run", str(ROOT / "configs/franka_sim_short.yaml"),
                           "--seed", "5", "--out", str(out)], capture_output=True, text=True, timeout=400,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    stages = {s["name"]: s["status"] for s in summary["stages"]}
    assert stages["GraspGear"] == stages["Return"] == stages["ApproachTimeout"] == "SUCCESS", stages
    assert summary["provenance"]["world"]["backend"] == "franka"
    assert summary["peak_force_n"] > 4.0  # the approach felt the peg top
    # provenance: the robot model, franky-control and franky-sim as installed, the libfranka the run mapped
    from importlib import metadata

    import franky

    driver = summary["provenance"]["driver"]
    bundled = sorted(p.name for p in (Path(franky.__file__).parents[1] / "franky_control.libs").glob("libfranka-*"))
    assert driver == {"robot": "fr3", "franky-control": metadata.version("franky-control"),
                      "franky-sim": metadata.version("franky-sim"), "libfranka": bundled[0].split(".so.")[-1],
                      "simulated": True}, driver
    rec = summary["driver_record"]  # the adapter's own record: no fault, every gripper call answered
    assert rec["faults"] == [] and rec["gripper"]["sent"] >= 2 and rec["tracking_max_rad"] < 0.1, rec
