"""The lifecycle and the command checks are enforced once, in hw.interface's base classes.

Every test runs on two backends: the pybullet cell and :class:`TinySystem`, a one-joint
backend with no checks of its own. The same refusals on both show that the enforcement
lives in the base class; the tiny backend's call counters show that a refused call never
reaches the backend's hooks.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from hw.interface import ReturnType, RobotSystem, State
from hw.pybullet import BackendConfig, PybulletSystem
from hw.readings import Wrench
from taskctl.core.errors import LifecycleError
from tests.backend import MapWrench, TinySystem

BACKENDS: dict[str, Callable[[], RobotSystem]] = {
    "pybullet": lambda: PybulletSystem(BackendConfig(world="ideal")),  # exact readings: the lifecycle alone
    "tiny": TinySystem,
}


@pytest.fixture(params=sorted(BACKENDS))
def make(request: pytest.FixtureRequest) -> Iterator[Callable[[], RobotSystem]]:
    """A factory of fresh UNCONFIGURED systems of one backend; everything made is shut down."""
    made: list[RobotSystem] = []

    def factory() -> RobotSystem:
        made.append(BACKENDS[request.param]())
        return made[-1]

    yield factory
    for s in made:
        s.shutdown()


def refused(fn: Callable[[], object], *words: str) -> str:
    """Call ``fn``, expect a LifecycleError whose message contains every one of ``words``."""
    with pytest.raises(LifecycleError) as info:
        fn()
    msg = str(info.value)
    for w in words:
        assert w in msg, f"{w!r} missing from {msg!r}"
    return msg


def commands(s: RobotSystem) -> list[Callable[[], object]]:
    q = s.arm.read().position if s.state is not State.UNCONFIGURED and s.state is not State.FINALIZED else np.zeros(s.arm.dof)
    return [lambda: s.arm.command(q), s.arm.hold, lambda: s.gripper.move(0.02), lambda: s.gripper.grasp(0.0, 10.0),
            s.gripper.release, s.step]


def reads(s: RobotSystem) -> list[Callable[[], object]]:
    return [s.arm.read, s.ft.read, s.ft.read_raw, s.ft.zero, s.camera.capture, s.gripper.width, s.gripper.is_moving]


def test_starts_unconfigured_and_walks_the_whole_lifecycle(make: Callable[[], RobotSystem]) -> None:
    s = make()
    assert s.state is State.UNCONFIGURED
    assert s.now() == 0.0  # the clock may be read before configure
    s.configure()
    assert s.state is State.INACTIVE
    s.activate()
    assert s.state is State.ACTIVE
    assert s.step() is ReturnType.OK
    assert s.now() == pytest.approx(s.control_period)
    s.deactivate()
    assert s.state is State.INACTIVE
    s.cleanup()
    assert s.state is State.UNCONFIGURED
    s.configure()  # a cleaned-up system can be configured again
    assert s.state is State.INACTIVE
    s.shutdown()
    assert s.state is State.FINALIZED


def test_nothing_but_configure_before_configure(make: Callable[[], RobotSystem]) -> None:
    s = make()
    refused(s.activate, "activate()", "UNCONFIGURED", "allowed from INACTIVE")
    refused(s.step, "step()", "UNCONFIGURED", "call configure() first")
    refused(s.deactivate, "deactivate()", "UNCONFIGURED")
    refused(s.cleanup, "cleanup()", "UNCONFIGURED")
    assert s.state is State.UNCONFIGURED
    # Devices exist once configured; after cleanup (back to UNCONFIGURED) they refuse reads.
    s.configure()
    s.cleanup()
    for fn in reads(s):
        refused(fn, "UNCONFIGURED", "INACTIVE or ACTIVE", "configure() first")
    for fn in commands(s):
        refused(fn, "UNCONFIGURED", "needs state ACTIVE", "call configure() first")


def test_reads_allowed_and_commands_refused_while_inactive(make: Callable[[], RobotSystem]) -> None:
    s = make()
    s.configure()
    for fn in reads(s):
        fn()  # no error
    t0 = s.now()
    msgs = [refused(fn, "INACTIVE", "needs state ACTIVE", "call activate() first") for fn in commands(s)]
    assert s.now() == t0  # a refused step() did not advance the clock
    assert f"{type(s.arm).__name__}.command()" in msgs[0] and f"{type(s).__name__}.step()" in msgs[-1]
    if isinstance(s, TinySystem):
        assert s.arm.calls == 0 and s.gripper.calls == 0 and s.steps == 0  # type: ignore[attr-defined]
    # deactivate() brings the same refusals back
    s.activate()
    assert s.arm.hold() is ReturnType.OK
    s.deactivate()
    for fn in commands(s):
        refused(fn, "INACTIVE")


def test_everything_refused_after_shutdown_and_shutdown_is_idempotent(make: Callable[[], RobotSystem]) -> None:
    s = make()
    s.configure()
    s.activate()
    arm_cmds, arm_reads = commands(s), reads(s)
    s.shutdown()  # from ACTIVE: deactivates first
    assert s.state is State.FINALIZED
    s.shutdown()
    s.shutdown()
    assert s.state is State.FINALIZED
    for fn in arm_reads + arm_cmds:
        msg = refused(fn, "FINALIZED", "shut down")
        assert "activate()" not in msg and "configure()" not in msg  # neither would help
    refused(s.now, "now()", "FINALIZED")
    for transition in (s.configure, s.activate, s.deactivate, s.cleanup):
        refused(transition, "is not allowed in state FINALIZED")
    if isinstance(s, TinySystem):
        assert s.hooks == ["configure", "activate", "deactivate", "shutdown"]  # each hook once, in order
    # shutdown straight from UNCONFIGURED is fine too, and never configures anything
    fresh = make()
    fresh.shutdown()
    fresh.shutdown()
    assert fresh.state is State.FINALIZED
    refused(fresh.configure, "FINALIZED")


def test_illegal_transitions_name_the_method_the_state_and_the_allowed_states(make: Callable[[], RobotSystem]) -> None:
    s = make()
    s.configure()
    name = type(s).__name__
    msg = refused(s.configure, f"{name}.configure()", "not allowed in state INACTIVE", "allowed from UNCONFIGURED")
    assert "\n" not in msg
    refused(s.deactivate, f"{name}.deactivate()", "state INACTIVE", "allowed from ACTIVE")
    s.activate()
    refused(s.activate, f"{name}.activate()", "state ACTIVE", "allowed from INACTIVE")
    refused(s.cleanup, f"{name}.cleanup()", "state ACTIVE", "allowed from INACTIVE")
    refused(s.configure, "state ACTIVE")
    assert s.state is State.ACTIVE  # a refused transition changes nothing
    assert s.step() is ReturnType.OK


def test_arm_command_refuses_bad_targets_and_holds_the_previous_one(make: Callable[[], RobotSystem]) -> None:
    s = make()
    s.configure()
    s.activate()
    arm, lim = s.arm, s.arm.limits
    n = arm.dof
    q0 = arm.read().position
    assert arm.command(q0) is ReturnType.OK
    calls = getattr(arm, "calls", None)
    bad_q: dict[str, Any] = {
        "above the upper limit": lim.upper + 1e-3,
        "below the lower limit": np.where(np.arange(n) == 0, lim.lower - 0.05, q0),
        "NaN": np.where(np.arange(n) == n - 1, np.nan, q0),
        "inf": np.full(n, np.inf),
        "too long": np.zeros(n + 1),
        "too short": np.zeros(max(n - 1, 0)),
        "2-D": q0.reshape(1, n),
        "scalar": np.float64(0.0),
    }
    for what, q in bad_q.items():
        assert arm.command(q) is ReturnType.ERROR, what
    for what, v in {"NaN velocity": np.full(n, np.nan), "wrong-shape velocity": np.zeros(n + 2)}.items():
        assert arm.command(q0, v) is ReturnType.ERROR, what
    if calls is not None:
        assert arm.calls == calls  # type: ignore[attr-defined]  # none reached the backend
    # the previous target is held: the arm stays at q0
    for _ in range(10):
        assert s.step() is ReturnType.OK
    assert np.allclose(arm.read().position, q0, atol=2e-3)
    # targets exactly at the limits are accepted (within the 1e-9 slack)
    assert arm.command(np.clip(q0, lim.lower, lim.upper)) is ReturnType.OK
    assert arm.command(lim.upper.copy()) is ReturnType.OK
    assert arm.command(q0) is ReturnType.OK


def test_gripper_refuses_out_of_range_widths_forces_and_speeds(make: Callable[[], RobotSystem]) -> None:
    s = make()
    s.configure()
    s.activate()
    g = s.gripper
    for bad in (lambda: g.move(-0.001), lambda: g.move(g.max_width + 0.001), lambda: g.move(0.02, speed=0.0),
                lambda: g.move(float("nan")), lambda: g.grasp(0.0, 0.0), lambda: g.grasp(0.0, -5.0),
                lambda: g.grasp(0.1, 10.0), lambda: g.grasp(0.0, 10.0, speed=-1.0)):
        assert bad() is ReturnType.ERROR
    assert g.move(0.05) is ReturnType.OK
    assert g.grasp(0.0, 10.0) is ReturnType.OK


def test_ft_zero_never_stores_a_nan_bias(make: Callable[[], RobotSystem]) -> None:
    s = make()
    s.configure()
    s.activate()
    ft = s.ft
    s.step()
    good = ft.zero()
    bias_f, bias_t = ft.bias
    assert np.array_equal(bias_f, good.force) and np.all(np.isfinite(bias_f))
    assert np.allclose(ft.read().force, 0.0, atol=1e-6)

    def set_fault(force_nan: bool, torque_nan: bool) -> None:
        for old in list(s.ft.faults):
            s.ft.faults.remove(old)
        s.ft.faults.install(MapWrench(lambda w: Wrench(w.force * np.nan if force_nan else w.force,
                                                       w.torque * np.nan if torque_nan else w.torque,
                                                       w.frame, w.stamp)))

    for force_nan, torque_nan in ((True, False), (False, True), (True, True)):
        set_fault(force_nan, torque_nan)
        w = ft.zero()
        assert not (np.all(np.isfinite(w.force)) and np.all(np.isfinite(w.torque)))  # it returns the faulty reading
        f, t = ft.bias
        assert np.array_equal(f, bias_f) and np.array_equal(t, bias_t)  # ... but keeps the old bias
    set_fault(False, False)
    w = ft.read()
    assert np.all(np.isfinite(w.force)) and np.allclose(w.force, ft.read_raw().force - bias_f)
    assert w.frame == ft.frame
