"""Adapter conformance check, as SB3's ``check_env`` is for environments.

``check_adapter(make)`` takes a factory that returns a fresh, UNCONFIGURED
:class:`~hw.interface.RobotSystem`, walks it through its whole lifecycle and checks that it
keeps the contract the behaviours rely on; then, on a second fresh system, that its public
reads honour the fault hooks (``ft.faults``, ``camera.faults``) and that every optional
capability it advertises (:mod:`hw.capabilities`, on the system or a device) keeps its
contract. It returns the list of checks that passed and raises :class:`AdapterCheckError`
listing every one that failed. Run it on a new adapter before running a task tree on it::

    from hw.check import check_adapter
    check_adapter(lambda: MyRobot(...))
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from hw.capabilities import (
    DomainRandomisation,
    HeldPart,
    Light,
    SceneRender,
    SceneStaging,
    SeededNoise,
    SimTiming,
    Snapshots,
    TrueMount,
)
from hw.interface import FrameFault, GroundTruth, ReturnType, RobotSystem, State, WrenchFault
from hw.readings import RGBDFrame, Wrench
from taskctl.core.errors import HardwareError, LifecycleError

#: N: after zero(), the mean of 10 readings at rest per axis (a sensor's noise and drift allowed)
ZERO_TOL = 0.25


class AdapterCheckError(HardwareError):
    """The adapter broke the hardware contract; the message lists each failed check."""


class _Report:
    """The checks that passed and those that failed (with what was seen)."""

    def __init__(self) -> None:
        self.passed: list[str] = []
        self.failed: list[str] = []

    def check(self, name: str, ok: bool, detail: str = "") -> None:
        (self.passed if ok else self.failed).append(name if ok or not detail else f"{name}: {detail}")


def _refuses(fn: Callable[[], object]) -> bool:
    try:
        fn()
    except LifecycleError:
        return True
    return False


def _rigid(X: NDArray[np.float64]) -> bool:
    R = X[:3, :3]
    return X.shape == (4, 4) and bool(np.allclose(R @ R.T, np.eye(3), atol=1e-6)) and abs(float(np.linalg.det(R)) - 1) < 1e-6


def check_adapter(make: Callable[[], RobotSystem], steps: int = 25) -> list[str]:
    r = _Report()
    for walk in (lambda s: _lifecycle(r, s, steps), lambda s: _extras(r, s)):
        system = make()
        try:
            walk(system)
        except Exception as exc:  # a crash is a failed check, reported with the rest
            r.failed.append(f"adapter raised {type(exc).__name__}: {exc}")
        finally:
            if system.state is not State.FINALIZED:
                system.shutdown()
        if r.failed:
            break
    if not r.failed:
        _every_state(r, make)
    if r.failed:
        raise AdapterCheckError(f"{type(system).__name__} failed {len(r.failed)} check(s): " + "; ".join(r.failed))
    return r.passed


# -- the lifecycle walk ------------------------------------------------------------------------


def _every_state(r: _Report, make: Callable[[], RobotSystem]) -> None:
    """``now()`` and ``shutdown()`` from every state a fresh system can be in: the base class
    allows ``now()`` from UNCONFIGURED on and ``shutdown()`` always, so an adapter's ``_now``
    and ``_on_shutdown`` must not assume that ``configure()`` ran (a driver not yet connected)."""
    for state in (State.UNCONFIGURED, State.INACTIVE, State.ACTIVE):
        system = make()
        try:
            if state is not State.UNCONFIGURED:
                system.configure()
            if state is State.ACTIVE:
                system.activate()
            t = system.now()
            r.check(f"now() in {state.name} is a finite time", isinstance(t, float | int) and math.isfinite(t),
                    repr(t))
            system.shutdown()
            r.check(f"shutdown() from {state.name} -> FINALIZED", system.state is State.FINALIZED)
            r.check(f"now() refused after shutdown() from {state.name}", _refuses(system.now))
        except Exception as exc:  # a crash is a failed check, reported with the rest
            r.failed.append(f"in {state.name}: adapter raised {type(exc).__name__}: {exc}")
        finally:
            if system.state is not State.FINALIZED:
                try:
                    system.shutdown()
                except Exception as exc:  # noqa: BLE001 (reported: the adapter's own shutdown failed)
                    r.failed.append(f"shutdown() from {state.name} raised {type(exc).__name__}: {exc}")


def _lifecycle(r: _Report, system: RobotSystem, steps: int) -> None:
    r.check("starts UNCONFIGURED", system.state is State.UNCONFIGURED, f"state is {system.state}")
    r.check("activate() refused before configure()", _refuses(system.activate))
    system.configure()
    r.check("configure() -> INACTIVE", system.state is State.INACTIVE)
    _inactive_reads(r, system)
    system.activate()
    r.check("activate() -> ACTIVE", system.state is State.ACTIVE)
    _control_cycle(r, system, steps)
    system.deactivate()
    r.check("deactivate() -> INACTIVE, commands refused", system.state is State.INACTIVE
            and _refuses(lambda: system.arm.hold()))
    system.shutdown()
    system.shutdown()
    r.check("shutdown() is idempotent -> FINALIZED", system.state is State.FINALIZED)
    r.check("reads refused after shutdown", _refuses(system.arm.read))


def _inactive_reads(r: _Report, system: RobotSystem) -> None:
    arm, gripper, ft, camera = system.arm, system.gripper, system.ft, system.camera
    js = arm.read()
    n = arm.dof
    r.check("arm dof matches joint_names", n == len(arm.joint_names) and n > 0)
    r.check("joint state shapes", js.position.shape == (n,) and js.velocity.shape == (n,),
            f"{js.position.shape}, {js.velocity.shape}")
    lim = arm.limits
    arrays = (lim.lower, lim.upper, lim.velocity, lim.acceleration, lim.jerk, lim.effort)
    r.check("joint limits shapes", all(a.shape == (n,) for a in arrays))
    r.check("joint limits ordered and positive", bool(np.all(lim.lower < lim.upper) and np.all(lim.velocity > 0)
                                                      and np.all(lim.acceleration > 0) and np.all(lim.jerk > 0)))
    r.check("start state within joint limits",
            bool(np.all(js.position >= lim.lower - 1e-6) and np.all(js.position <= lim.upper + 1e-6)))
    r.check("commands refused while INACTIVE", _refuses(lambda: arm.command(js.position)) and _refuses(system.step)
            and _refuses(lambda: gripper.move(0.01)))
    w = ft.read()
    r.check("wrench readable while INACTIVE", w.force.shape == (3,) and w.torque.shape == (3,) and bool(w.frame))
    frame = camera.capture()
    K = camera.intrinsics
    r.check("camera frame readable while INACTIVE", frame is not None)
    if frame is not None:
        r.check("rgb is uint8 (H, W, 3) at the intrinsics' size",
                frame.rgb.dtype == np.uint8 and frame.rgb.shape == (K.height, K.width, 3),
                f"{frame.rgb.dtype} {frame.rgb.shape}")
        r.check("depth is float32 (H, W) metres, 0 or within [near, far]",
                frame.depth.dtype == np.float32 and frame.depth.shape == (K.height, K.width)
                and bool(np.all((frame.depth == 0) | ((frame.depth >= K.near * 0.999) & (frame.depth <= K.far))))
                and bool(np.any(frame.depth > 0)))
    _sized_capture(r, system)
    r.check("camera mount X_HC is a rigid transform", _rigid(camera.X_HC))
    r.check("gripper width within [0, max_width]", 0.0 <= gripper.width() <= gripper.max_width + 1e-6)


def _sized_capture(r: _Report, system: RobotSystem) -> None:
    """capture(size=...) is a hint: the frame comes at the asked size (intrinsics scaled) or the camera's own,
    its image always at its own intrinsics' size; a size that is not one is refused."""
    camera = system.camera
    K = camera.intrinsics
    want = (max(1, K.height // 2), max(1, K.width // 2))
    frame = camera.capture(size=want)
    ok = frame is not None
    detail = "no frame"
    if frame is not None:
        Kf = frame.intrinsics
        got = (Kf.height, Kf.width)
        S = K.scaled(Kf.width, Kf.height)
        ok = (got in (want, (K.height, K.width)) and frame.rgb.shape == (*got, 3) and frame.depth.shape == got
              and bool(np.allclose((Kf.fx, Kf.fy, Kf.cx, Kf.cy), (S.fx, S.fy, S.cx, S.cy), rtol=1e-9)))
        detail = f"asked {want}, got {frame.rgb.shape} with intrinsics {got}, fx {Kf.fx:g} (scaled: {S.fx:g})"
    refused = True
    for bad in ((0, 4), (4,), (2.5, 4)):
        try:
            camera.capture(size=bad)  # type: ignore[arg-type]
            refused = False
        except HardwareError:
            pass
    r.check("capture(size=...) gives the asked or the camera's own size with intrinsics to match, refuses a bad size",
            ok and refused, detail if not ok else "a bad size was accepted")


def _control_cycle(r: _Report, system: RobotSystem, steps: int) -> None:
    arm, gripper, ft = system.arm, system.gripper, system.ft
    n, lim = arm.dof, arm.limits
    t0 = system.now()
    r.check("step() returns OK", system.step() is ReturnType.OK)
    r.check("step() advances the clock by one control period",
            abs(system.now() - t0 - system.control_period) < 1e-9, f"dt = {system.now() - t0}")
    q0 = arm.read().position
    r.check("command outside joint limits -> ERROR", arm.command(lim.upper + 0.1) is ReturnType.ERROR)
    r.check("non-finite command -> ERROR", arm.command(np.full(n, np.nan)) is ReturnType.ERROR)
    r.check("wrong-shape command -> ERROR", arm.command(np.zeros(n + 1)) is ReturnType.ERROR)
    target = q0.copy()
    target[-1] = np.clip(q0[-1] + 0.02, lim.lower[-1], lim.upper[-1])
    ok = all(arm.command(target) is ReturnType.OK and system.step() is ReturnType.OK for _ in range(steps))
    q1 = arm.read().position
    r.check("arm tracks a small joint target", ok and abs(q1[-1] - target[-1]) < abs(q0[-1] - target[-1]) * 0.5,
            f"moved {q1[-1] - q0[-1]:+.4f} of {target[-1] - q0[-1]:+.4f} rad")
    r.check("hold() returns OK", arm.hold() is ReturnType.OK)
    ft.zero()
    # a real sensor is noisy: the mean of 10 readings at rest, not one, must be near zero
    forces = []
    for _ in range(10):
        system.step()
        forces.append(ft.read().force)
    mean = np.mean(forces, axis=0)
    r.check("zero() removes the bias", bool(np.all(np.abs(mean) < ZERO_TOL)),
            f"mean of 10 readings after zero() {mean.round(4)} N (within {ZERO_TOL} N expected)")
    r.check("gripper move in range -> OK", gripper.move(gripper.max_width / 2) is ReturnType.OK)
    r.check("gripper move out of range -> ERROR", gripper.move(gripper.max_width * 2) is ReturnType.ERROR)


# -- fault hooks and capabilities, on a second system ------------------------------------------


class _Push(WrenchFault):
    def corrupt(self, w: Wrench) -> Wrench:
        return Wrench(w.force + (1.0, 0.0, 0.0), w.torque, w.frame, w.stamp)


class _Drop(FrameFault):
    def drops(self) -> bool:
        return True


class _Blind(FrameFault):
    def corrupt(self, frame: RGBDFrame) -> RGBDFrame:
        return RGBDFrame(frame.rgb, np.zeros_like(frame.depth), frame.intrinsics, frame.stamp, frame.X_WC)


def _extras(r: _Report, system: RobotSystem) -> None:
    system.configure()
    _fault_hooks(r, system)
    system.activate()
    for owner in (system, system.camera):
        for kind, check in _CAPABILITY_CHECKS:
            if isinstance(owner, kind):
                check(r, system)
    if system.truth is not None:
        _ground_truth(r, system.truth)
    system.shutdown()


def _fault_hooks(r: _Report, system: RobotSystem) -> None:
    ft, camera = system.ft, system.camera
    w0, push = ft.read_raw(), _Push()
    ft.faults.install(push)
    w1, z = ft.read_raw(), ft.zero()
    ft.faults.remove(push)
    w2 = ft.read_raw()
    r.check("fault hooks: read_raw() and zero() see an installed WrenchFault, not a removed one",
            bool(np.allclose(w1.force - w0.force, (1.0, 0.0, 0.0), atol=ZERO_TOL)
                 and np.allclose(z.force, w1.force, atol=ZERO_TOL) and np.allclose(w2.force, w0.force, atol=ZERO_TOL)),
            f"{w0.force} -> {w1.force} -> {w2.force}")
    drop, blind = _Drop(), _Blind()
    camera.faults.install(drop)
    dropped = camera.capture()
    camera.faults.remove(drop)
    camera.faults.install(blind)
    blinded = camera.capture()
    camera.faults.remove(blind)
    clean = camera.capture()
    r.check("fault hooks: capture() drops and changes frames as installed FrameFaults say, then is clean",
            dropped is None and blinded is not None and not np.any(blinded.depth)
            and clean is not None and bool(np.any(clean.depth)))


def _snapshots(r: _Report, system: RobotSystem) -> None:
    assert isinstance(system, Snapshots)
    arm = system.arm
    snap, t0, q0 = system.save_state(), system.now(), arm.read().position
    target = q0.copy()
    target[-1] = np.clip(q0[-1] - 0.02, arm.limits.lower[-1], arm.limits.upper[-1])
    for _ in range(5):
        arm.command(target)
        system.step()
    system.restore_state(snap)
    r.check("Snapshots: restore_state() returns the clock and the joints to the snapshot",
            system.now() == t0 and bool(np.allclose(arm.read().position, q0, atol=1e-9)),
            f"t {system.now()} vs {t0}")


def _held_part(r: _Report, system: RobotSystem) -> None:
    assert isinstance(system, HeldPart)
    before = system.grasp_pose()
    if before is None:  # nothing held: shifting is a no-op
        system.shift_grasp(np.array([1e-3, 0.0, 0.0]))
        r.check("HeldPart: grasp_pose() is None with nothing held, and shift_grasp() leaves it so",
                system.grasp_pose() is None)
        return
    system.shift_grasp(np.array([1e-3, 0.0, 0.0]))
    after = system.grasp_pose()
    r.check("HeldPart: shift_grasp() moves the held part's grasp pose", after is not None and _rigid(before)
            and bool(np.allclose(after[:3, 3] - before[:3, 3], (1e-3, 0.0, 0.0), atol=1e-9)))


def _looking_down(height: float = 0.5) -> NDArray[np.float64]:
    """A camera 0.5 m above the world origin looking straight down (optical z = -world z)."""
    X = np.diag([1.0, -1.0, -1.0, 1.0])
    X[:3, 3] = (0.5, 0.0, height)
    return X


def _scene_render(r: _Report, system: RobotSystem) -> None:
    assert isinstance(system, SceneRender)
    K = system.camera.intrinsics
    rgb, depth, seg = system.render(_looking_down(), K, segmentation=True)
    plain = system.render(_looking_down(), K)[2]
    mask = system.platform_mask(seg) if seg is not None else None
    r.check("SceneRender: render() gives uint8 RGB, float32 depth and an int32 segmentation at K's size",
            rgb.dtype == np.uint8 and rgb.shape == (K.height, K.width, 3) and depth.dtype == np.float32
            and depth.shape == (K.height, K.width) and seg is not None and seg.dtype == np.int32
            and seg.shape == depth.shape and plain is None and mask is not None and mask.dtype == np.bool_
            and mask.shape == depth.shape)


def _scene_staging(r: _Report, system: RobotSystem) -> None:
    assert isinstance(system, SceneStaging)
    q = system.arm.read().position.copy()
    q[-1] = np.clip(q[-1] + 0.05, system.arm.limits.lower[-1], system.arm.limits.upper[-1])
    system.set_arm(q)
    js = system.arm.read()
    geometry = system.platform_geometry()
    X_WP = np.eye(4)
    X_WP[:3, 3] = (*geometry.centre, geometry.size[2])
    system.place_platform(None)
    system.place_platform(X_WP)
    system.place_held_part(_looking_down(0.3))
    r.check("SceneStaging: set_arm() puts the joints at q, at rest; the platform has a size",
            bool(np.allclose(js.position, q, atol=1e-9) and np.allclose(js.velocity, 0.0, atol=1e-9))
            and min(geometry.size) > 0)


def _domain_randomisation(r: _Report, system: RobotSystem) -> None:
    assert isinstance(system, DomainRandomisation)
    rng = np.random.default_rng(0)
    system.prepare_randomisation(rng, 2)
    system.scatter_distractors(rng, _looking_down(), system.camera.intrinsics, None, 2)
    lights = [system.randomise_look(rng, nominal) for nominal in (False, True)]
    r.check("DomainRandomisation: randomise_look() gives a light with finite coefficients",
            all(isinstance(li, Light) and np.all(np.isfinite([*li.direction, li.ambient, li.diffuse, li.specular]))
                for li in lights))


def _sim_timing(r: _Report, system: RobotSystem) -> None:
    assert isinstance(system, SimTiming)
    w0 = system.wall_times()
    system.step()
    w1 = system.wall_times()
    r.check("SimTiming: wall_times() has its keys and counts the steps",
            set(SimTiming.WALL_KEYS) <= set(w0) and w1["steps"] > w0["steps"], f"{w0} -> {w1}")


def _true_mount(r: _Report, system: RobotSystem) -> None:
    camera = system.camera
    assert isinstance(camera, TrueMount)
    nominal = camera.X_HC.copy()
    before = camera.capture()
    shift = np.eye(4)
    shift[2, 3] = -0.01  # the true mount 10 mm behind the nominal one, along the optical axis
    camera.set_true_mount(nominal @ shift)
    off = camera.capture()
    camera.set_true_mount(None)
    after = camera.capture()
    r.check("TrueMount: frames follow the true mount while X_HC stays nominal",
            before is not None and off is not None and after is not None and np.array_equal(camera.X_HC, nominal)
            and _depth_change(off, before) > 0.005 and _depth_change(after, before) < 0.001)


def _depth_change(a: RGBDFrame, b: RGBDFrame) -> float:
    """Median |depth difference| (m) where both frames see something (a sensor's noise allowed)."""
    valid = (a.depth > 0) & (b.depth > 0)
    return float(np.median(np.abs(a.depth[valid] - b.depth[valid]))) if valid.any() else 0.0


def _seeded_noise(r: _Report, system: RobotSystem) -> None:
    camera = system.camera
    assert isinstance(camera, SeededNoise)
    frames = []
    for _ in range(2):
        camera.seed_noise(7)
        frames.append(camera.capture())
    a, b = frames
    r.check("SeededNoise: the same seed gives the same frame", a is not None and b is not None
            and np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth))


def _ground_truth(r: _Report, truth: object) -> None:
    ok = isinstance(truth, GroundTruth)
    if ok:
        assert isinstance(truth, GroundTruth)
        ok = _rigid(truth.gear_pose()) and truth.peg_top().shape == (3,) and truth.mesh_pitch() > 0
    r.check("GroundTruth: gear_pose() rigid, peg_top() a point, mesh_pitch() > 0", ok)


#: What check_adapter checks of each capability (system-level ones, then the camera's).
_CAPABILITY_CHECKS: tuple[tuple[type, Callable[[_Report, RobotSystem], None]], ...] = (
    (Snapshots, _snapshots), (HeldPart, _held_part), (SceneRender, _scene_render), (SceneStaging, _scene_staging),
    (DomainRandomisation, _domain_randomisation), (SimTiming, _sim_timing), (TrueMount, _true_mount),
    (SeededNoise, _seeded_noise),
)
