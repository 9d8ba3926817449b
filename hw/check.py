"""Adapter conformance check, as SB3's ``check_env`` is for environments.

``check_adapter(make)`` takes a factory that returns a fresh, UNCONFIGURED
:class:`~hw.interface.RobotSystem`, walks it through its whole lifecycle and checks that it
keeps the contract the behaviours rely on. It returns the list of checks that passed and
raises :class:`AdapterCheckError` listing every one that failed. Run it on a new adapter
before running a task tree on it::

    from hw.check import check_adapter
    check_adapter(lambda: MyRobot(...))
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hw.interface import ReturnType, RobotSystem, State
from taskctl.errors import HardwareError, LifecycleError


class AdapterCheckError(HardwareError):
    """The adapter broke the hardware contract; the message lists each failed check."""


def check_adapter(make: Callable[[], RobotSystem], steps: int = 25) -> list[str]:
    passed: list[str] = []
    failed: list[str] = []

    def check(name: str, ok: bool, detail: str = "") -> None:
        (passed if ok else failed).append(name if ok or not detail else f"{name}: {detail}")

    def refuses(fn: Callable[[], object]) -> bool:
        try:
            fn()
        except LifecycleError:
            return True
        return False

    system = make()
    try:
        check("starts UNCONFIGURED", system.state is State.UNCONFIGURED, f"state is {system.state}")
        check("activate() refused before configure()", refuses(system.activate))
        system.configure()
        check("configure() -> INACTIVE", system.state is State.INACTIVE)
        arm, gripper, ft, camera = system.arm, system.gripper, system.ft, system.camera

        js = arm.read()
        n = arm.dof
        check("arm dof matches joint_names", n == len(arm.joint_names) and n > 0)
        check("joint state shapes", js.position.shape == (n,) and js.velocity.shape == (n,),
              f"{js.position.shape}, {js.velocity.shape}")
        lim = arm.limits
        shapes_ok = all(getattr(lim, k).shape == (n,) for k in ("lower", "upper", "velocity", "acceleration", "jerk", "effort"))
        check("joint limits shapes", shapes_ok)
        check("joint limits ordered and positive", bool(np.all(lim.lower < lim.upper) and np.all(lim.velocity > 0)
                                                        and np.all(lim.acceleration > 0) and np.all(lim.jerk > 0)))
        check("start state within joint limits", bool(np.all(js.position >= lim.lower - 1e-6) and np.all(js.position <= lim.upper + 1e-6)))
        check("commands refused while INACTIVE", refuses(lambda: arm.command(js.position)) and refuses(system.step)
              and refuses(lambda: gripper.move(0.01)))
        w = ft.read()
        check("wrench readable while INACTIVE", w.force.shape == (3,) and w.torque.shape == (3,) and bool(w.frame))
        frame = camera.capture()
        K = camera.intrinsics
        check("camera frame readable while INACTIVE", frame is not None)
        if frame is not None:
            check("rgb is uint8 (H, W, 3) at the intrinsics' size",
                  frame.rgb.dtype == np.uint8 and frame.rgb.shape == (K.height, K.width, 3), f"{frame.rgb.dtype} {frame.rgb.shape}")
            check("depth is float32 (H, W) metres, 0 or within [near, far]",
                  frame.depth.dtype == np.float32 and frame.depth.shape == (K.height, K.width)
                  and bool(np.all((frame.depth == 0) | ((frame.depth >= K.near * 0.999) & (frame.depth <= K.far))))
                  and bool(np.any(frame.depth > 0)))
        R = camera.X_HC[:3, :3]
        check("camera mount X_HC is a rigid transform", camera.X_HC.shape == (4, 4)
              and bool(np.allclose(R @ R.T, np.eye(3), atol=1e-6)) and abs(float(np.linalg.det(R)) - 1) < 1e-6)
        check("gripper width within [0, max_width]", 0.0 <= gripper.width() <= gripper.max_width + 1e-6)

        system.activate()
        check("activate() -> ACTIVE", system.state is State.ACTIVE)
        t0 = system.now()
        check("step() returns OK", system.step() is ReturnType.OK)
        check("step() advances the clock by one control period",
              abs(system.now() - t0 - system.control_period) < 1e-9, f"dt = {system.now() - t0}")
        q0 = arm.read().position
        check("command outside joint limits -> ERROR", arm.command(lim.upper + 0.1) is ReturnType.ERROR)
        check("non-finite command -> ERROR", arm.command(np.full(n, np.nan)) is ReturnType.ERROR)
        check("wrong-shape command -> ERROR", arm.command(np.zeros(n + 1)) is ReturnType.ERROR)
        target = q0.copy()
        target[-1] = np.clip(q0[-1] + 0.02, lim.lower[-1], lim.upper[-1])
        ok = all(arm.command(target) is ReturnType.OK and system.step() is ReturnType.OK for _ in range(steps))
        q1 = arm.read().position
        check("arm tracks a small joint target", ok and abs(q1[-1] - target[-1]) < abs(q0[-1] - target[-1]) * 0.5,
              f"moved {q1[-1] - q0[-1]:+.4f} of {target[-1] - q0[-1]:+.4f} rad")
        check("hold() returns OK", arm.hold() is ReturnType.OK)
        ft.zero()
        w = ft.read()
        check("zero() removes the bias", bool(np.all(np.abs(w.force) < 1e-6)), f"{w.force}")
        check("gripper move in range -> OK", gripper.move(gripper.max_width / 2) is ReturnType.OK)
        check("gripper move out of range -> ERROR", gripper.move(gripper.max_width * 2) is ReturnType.ERROR)
        system.deactivate()
        check("deactivate() -> INACTIVE, commands refused", system.state is State.INACTIVE and refuses(lambda: arm.hold()))
        system.shutdown()
        system.shutdown()
        check("shutdown() is idempotent -> FINALIZED", system.state is State.FINALIZED)
        check("reads refused after shutdown", refuses(arm.read))
    except Exception as exc:  # a crash is a failed check, reported with the rest
        failed.append(f"adapter raised {type(exc).__name__}: {exc}")
    finally:
        if system.state is not State.FINALIZED:
            system.shutdown()
    if failed:
        raise AdapterCheckError(f"{type(system).__name__} failed {len(failed)} check(s): " + "; ".join(failed))
    return passed
