"""Thin hardware interfaces, after ros2_control's ``SystemInterface``.

A backend implements one :class:`RobotSystem` (lifecycle + control-cycle ``read``/``write``)
and exposes the devices a behaviour needs through narrow protocols: :class:`Arm`,
:class:`Gripper`, :class:`ForceTorqueSensor`, :class:`RGBDCamera`, :class:`Clock`.

Lifecycle (enforced once, here in the base class, never in the backends):

========== =================================================================
state      allowed
========== =================================================================
UNCONFIGURED  ``configure()`` only
INACTIVE      reads (joint state, wrench, images, gripper width); ``activate()``
ACTIVE        reads and commands (joint targets, gripper moves, ``step()``)
FINALIZED     nothing
========== =================================================================

Kinematics and trajectories live above the adapter (``taskctl.motion``), shared by every
backend: an adapter takes joint position targets and returns joint state, wrench and images.
Frames: ``W`` world (the bench), ``H`` the hand flange (``panda_hand``), ``C`` the camera
optical frame (z forward, x right, y down). Units: SI (m, s, N, N m, rad).

Fault hooks (every backend has them, the base classes apply them): ``ft.faults`` holds
:class:`WrenchFault` s (noise, bias, a spike, NaN) that every raw reading passes through;
``camera.faults`` holds :class:`FrameFault` s (a dropped frame, depth holes). Installing one
needs a configured system (INACTIVE or ACTIVE); removing one works in any state.

Optional capabilities (mostly a simulator's: snapshots, moving the held part, rendering,
posing the scene, a calibration error) are typed interfaces in :mod:`hw.capabilities`.

``system.truth`` (:class:`GroundTruth`) is the simulator's ground truth, ``None`` on real
hardware.
"""

from __future__ import annotations

import enum
import functools
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Generic, Protocol, TypeVar, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from hw.readings import CameraIntrinsics, JointLimits, JointState, RGBDFrame, Wrench, mean_wrench
from taskctl.core.errors import HardwareError, LifecycleError

F = TypeVar("F", bound=Callable[..., Any])
Mat = NDArray[np.float64]


class State(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FINALIZED = "finalized"


class ReturnType(enum.Enum):
    """What a control-cycle call returns instead of throwing (ros2_control's return_type)."""

    OK = "ok"
    ERROR = "error"


#: whether a class guarded by :func:`requires` is a :class:`RobotSystem` (else a device with ``.system``)
_IS_SYSTEM: dict[type, bool] = {}

def requires(*states: State) -> Callable[[F], F]:
    """Guard a public method of a :class:`RobotSystem` (or a device bound to one)."""

    def deco(fn: F) -> F:
        @functools.wraps(fn)
        def wrapper(self: Any, *args: Any, **kwargs: Any) -> Any:
            cls = type(self)
            is_system = _IS_SYSTEM.get(cls)
            if is_system is None:  # the ABC's isinstance once per class: this guards every read and command
                is_system = _IS_SYSTEM[cls] = isinstance(self, RobotSystem)
            system = self if is_system else self.system
            if system.state not in states:
                allowed = " or ".join(s.name for s in states)
                hint = {State.UNCONFIGURED: "call configure() first", State.INACTIVE: "call activate() first"}.get(
                    system.state, "it was shut down; create a new system")
                raise LifecycleError(
                    f"{type(self).__name__}.{fn.__name__}() needs state {allowed}, "
                    f"but the system is {system.state.name}; {hint}"
                )
            return fn(self, *args, **kwargs)

        return wrapper  # type: ignore[return-value]

    return deco


READ = (State.INACTIVE, State.ACTIVE)
COMMAND = (State.ACTIVE,)


# -- fault hooks ---------------------------------------------------------------------------------


class WrenchFault(ABC):
    """A corruption of the raw wrench (noise, a bias, a spike, NaN); see :class:`ForceTorqueSensor`."""

    @abstractmethod
    def corrupt(self, w: Wrench) -> Wrench:
        """The reading the sensor reports instead of ``w`` (called once per raw reading)."""


class FrameFault(ABC):
    """A corruption of the camera's frames; see :class:`RGBDCamera`. Both hooks default to none."""

    def drops(self) -> bool:
        """Whether this capture returns no frame (asked before the capture, in install order)."""
        return False

    def corrupt(self, frame: RGBDFrame) -> RGBDFrame:
        """The frame the camera returns instead of ``frame`` (depth holes, a forgotten pose)."""
        return frame


FaultT = TypeVar("FaultT", WrenchFault, FrameFault)


class FaultHooks(Generic[FaultT]):
    """The faults installed on one device, applied in install order by its public reads."""

    def __init__(self, system: RobotSystem) -> None:
        self.system = system
        self._installed: list[FaultT] = []

    @requires(*READ)
    def install(self, fault: FaultT) -> None:
        self._installed.append(fault)

    def remove(self, fault: FaultT) -> None:
        """Take ``fault`` out again (any state; nothing happens when it is not installed)."""
        if fault in self._installed:
            self._installed.remove(fault)

    def __iter__(self) -> Iterator[FaultT]:
        return iter(tuple(self._installed))

    def __len__(self) -> int:
        return len(self._installed)


class Device(ABC):
    """A device bound to a system; its public methods check the system's state."""

    def __init__(self, system: RobotSystem) -> None:
        self.system = system


class Arm(Device):
    """Joint state in; joint position targets (with velocity feed-forward) out.

    Required attributes (the backend sets them in ``__init__``): ``joint_names`` (one per
    joint), ``limits`` (:class:`JointLimits`, arrays of that length).
    """

    joint_names: tuple[str, ...]
    limits: JointLimits
    #: which arm this is, a name of :data:`hw.robots.ROBOTS` (the motion layer's kinematics follow it)
    robot: str = "panda"

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    @requires(*READ)
    def read(self) -> JointState:
        return self._read()

    @requires(*COMMAND)
    def command(self, position: NDArray[np.float64], velocity: NDArray[np.float64] | None = None) -> ReturnType:
        """Set the joint position target for the coming control period.

        Targets outside the joint limits, of the wrong shape or not finite are refused
        (``ReturnType.ERROR``, the previous target is held).
        """
        q = np.asarray(position, dtype=float)
        if q.shape != (self.dof,) or not np.isfinite(q).all():
            return ReturnType.ERROR
        if (q < self.limits.lower - 1e-9).any() or (q > self.limits.upper + 1e-9).any():
            return ReturnType.ERROR
        v = np.zeros(self.dof) if velocity is None else np.asarray(velocity, dtype=float)
        if v.shape != (self.dof,) or not np.isfinite(v).all():
            return ReturnType.ERROR
        v = np.clip(v, -self.limits.velocity, self.limits.velocity)
        return self._command(q, v)

    @requires(*COMMAND)
    def hold(self) -> ReturnType:
        """Stop: command the measured position with zero velocity."""
        return self._command(self._read().position, np.zeros(self.dof))

    @abstractmethod
    def _read(self) -> JointState: ...

    @abstractmethod
    def _command(self, q: NDArray[np.float64], v: NDArray[np.float64]) -> ReturnType: ...


class Gripper(Device):
    """A parallel gripper. Widths are the distance between the fingers (m).

    Required attribute (set in ``__init__``): ``max_width`` (m, fully open); ``move`` and
    ``grasp`` refuse widths outside ``[0, max_width]``.
    """

    max_width: float

    @requires(*READ)
    def width(self) -> float:
        return self._width()

    @requires(*COMMAND)
    def move(self, width: float, speed: float = 0.1) -> ReturnType:
        if not (0.0 <= width <= self.max_width) or not speed > 0:
            return ReturnType.ERROR
        return self._move(width, speed)

    @requires(*COMMAND)
    def grasp(self, width: float, force: float, speed: float = 0.05) -> ReturnType:
        """Close towards ``width`` until the fingers squeeze with ``force`` (N)."""
        if not (0.0 <= width <= self.max_width) or not force > 0 or not speed > 0:
            return ReturnType.ERROR
        return self._grasp(width, force, speed)

    @requires(*COMMAND)
    def release(self, width: float | None = None) -> ReturnType:
        return self._move(self.max_width if width is None else width, 0.1)

    @requires(*READ)
    def is_moving(self) -> bool:
        return self._is_moving()

    @abstractmethod
    def _width(self) -> float: ...

    @abstractmethod
    def _move(self, width: float, speed: float) -> ReturnType: ...

    @abstractmethod
    def _grasp(self, width: float, force: float, speed: float) -> ReturnType: ...

    @abstractmethod
    def _is_moving(self) -> bool: ...


class ForceTorqueSensor(Device):
    """A wrist force/torque sensor with bias removal.

    ``read()`` returns the bias-removed wrench. ``zero()`` stores the current raw reading
    as the bias (e.g. to remove the held gear's weight before an approach); ``zero_to(raw)``
    stores the mean of raw readings the caller took (one per control period, to average the
    sensor's noise out of the bias). Every raw reading (``read``, ``read_raw``, ``zero``)
    passes through the installed ``faults``.

    Required attribute (set in ``__init__``): ``frame``, the axes the wrench is given in
    (``"hand_world_aligned"``: world-aligned axes at the hand).
    """

    frame: str

    def __init__(self, system: RobotSystem) -> None:
        super().__init__(system)
        self._bias_f = np.zeros(3)
        self._bias_t = np.zeros(3)
        self.faults: FaultHooks[WrenchFault] = FaultHooks(system)

    @requires(*READ)
    def read(self) -> Wrench:
        w = self._faulty_raw()
        return Wrench(w.force - self._bias_f, w.torque - self._bias_t, w.frame, w.stamp)

    @requires(*READ)
    def read_raw(self) -> Wrench:
        return self._faulty_raw()

    @requires(*READ)
    def zero(self) -> Wrench:
        w = self._faulty_raw()
        self.zero_to([w])
        return w

    def zero_to(self, raw: Sequence[Wrench]) -> None:
        """Store the mean of ``raw`` (readings of :meth:`read_raw`) as the bias; a NaN among
        them leaves the bias as it was (never a NaN bias)."""
        if not raw:
            raise ValueError("zero_to: no readings")
        m = mean_wrench(raw)
        if np.all(np.isfinite(m.force)) and np.all(np.isfinite(m.torque)):
            self._bias_f, self._bias_t = m.force, m.torque

    @property
    def bias(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return self._bias_f.copy(), self._bias_t.copy()

    def _faulty_raw(self) -> Wrench:
        w = self._read_raw()
        for fault in self.faults:
            w = fault.corrupt(w)
        return w

    @abstractmethod
    def _read_raw(self) -> Wrench: ...


class RGBDCamera(Device):
    """A wrist RGB-D camera. Its pose comes from kinematics: ``X_WC = X_WH @ X_HC``.

    Every capture passes through the installed ``faults``: any of them may drop it (asked
    before the backend captures), then each may change the frame.

    A reader may say what resolution it needs (``capture(size=...)``, e.g. the policy's input
    shape): a camera that can produce it (a simulator rendering on demand, configured to
    honour it) renders at that size with its intrinsics scaled (:meth:`CameraIntrinsics.scaled`);
    any other camera returns its own frame. Readers therefore use the frame's own
    ``intrinsics`` and image shape, never ``camera.intrinsics``.

    Required attributes (set in ``__init__``): ``intrinsics`` (of the full frame) and
    ``X_HC`` (4x4, rigid).
    """

    intrinsics: CameraIntrinsics
    X_HC: NDArray[np.float64]  # 4x4 mount: camera optical frame in the hand frame

    def __init__(self, system: RobotSystem) -> None:
        super().__init__(system)
        self.faults: FaultHooks[FrameFault] = FaultHooks(system)

    @requires(*READ)
    def capture(self, size: Sequence[int] | None = None) -> RGBDFrame | None:
        """One frame, or ``None`` when the camera dropped it (a real camera can).

        ``size``: the resolution the reader needs, ``(height, width)`` px or an image shape
        ``(height, width, channels)``; a hint (see the class doc), ``None`` for the camera's own.
        """
        wanted = _image_size(size)
        if any(fault.drops() for fault in self.faults):
            return None
        frame = self._capture_at(wanted)
        if frame is None:
            return None
        for fault in self.faults:
            frame = fault.corrupt(frame)
        return frame

    def _capture_at(self, size: tuple[int, int] | None) -> RGBDFrame | None:
        """Hook for a camera that can capture at the reader's ``(height, width)``; default: its own frame."""
        return self._capture()

    @abstractmethod
    def _capture(self) -> RGBDFrame | None: ...


def _image_size(size: Sequence[int] | None) -> tuple[int, int] | None:
    """``(height, width)`` from a size or an image shape; HardwareError naming the allowed forms."""
    if size is None:
        return None
    dims = tuple(size)
    if len(dims) not in (2, 3) or not all(isinstance(d, int | np.integer) and not isinstance(d, bool) and d > 0
                                          for d in dims):
        raise HardwareError(f"capture(size={size!r}): expected (height, width) or (height, width, channels) "
                            "in positive whole pixels, or None for the camera's own resolution")
    return int(dims[0]), int(dims[1])


class Clock(Protocol):
    """Simulated or wall time (s)."""

    def now(self) -> float: ...


@runtime_checkable
class GroundTruth(Protocol):
    """Simulator-only ground truth, for evaluation and sampling; ``None`` on real hardware."""

    def gear_pose(self) -> NDArray[np.float64]: ...  # 4x4 X_W(held gear)
    def peg_top(self) -> NDArray[np.float64]: ...  # (3,) peg axis point at its top face, world
    def lateral_error(self) -> float: ...  # m, gear axis to peg axis
    def on_peg(self) -> bool: ...  # the bore is around the peg
    def seated(self) -> bool: ...
    def meshed(self) -> bool: ...
    def gear_yaw_error(self) -> float: ...  # rad from the nearest meshing phase
    def mesh_pitch(self) -> float: ...  # rad between two meshing phases (one tooth pitch of the held gear)


@dataclass
class RobotSystem(ABC):
    """One robot cell: lifecycle, the control cycle and its devices.

    The control cycle is ``step()``: send the latest commands, let one control period pass
    (in simulation: step the physics; on hardware: wait for the next cycle) and read.
    """

    control_period: float = 0.004  # s
    state: State = field(default=State.UNCONFIGURED, init=False)

    # Devices, created by the backend in _on_configure.
    arm: Arm = field(init=False)
    gripper: Gripper = field(init=False)
    ft: ForceTorqueSensor = field(init=False)
    camera: RGBDCamera = field(init=False)
    truth: GroundTruth | None = field(default=None, init=False)

    # -- lifecycle -----------------------------------------------------------------------
    def configure(self) -> None:
        self._transition((State.UNCONFIGURED,), State.INACTIVE, self._on_configure, "configure")

    def activate(self) -> None:
        self._transition((State.INACTIVE,), State.ACTIVE, self._on_activate, "activate")

    def deactivate(self) -> None:
        self._transition((State.ACTIVE,), State.INACTIVE, self._on_deactivate, "deactivate")

    def cleanup(self) -> None:
        self._transition((State.INACTIVE,), State.UNCONFIGURED, self._on_cleanup, "cleanup")

    def shutdown(self) -> None:
        """From any state: stop motion if active, release resources. Idempotent."""
        if self.state is State.FINALIZED:
            return
        if self.state is State.ACTIVE:
            self.deactivate()
        self._on_shutdown()
        self.state = State.FINALIZED

    def _transition(self, frm: tuple[State, ...], to: State, hook: Callable[[], None], name: str) -> None:
        if self.state not in frm:
            raise LifecycleError(
                f"{type(self).__name__}.{name}() is not allowed in state {self.state.name} "
                f"(allowed from {', '.join(s.name for s in frm)})"
            )
        hook()
        self.state = to

    # -- control cycle -------------------------------------------------------------------
    @requires(*COMMAND)
    def step(self) -> ReturnType:
        return self._step()

    @requires(*READ, State.UNCONFIGURED)
    def now(self) -> float:
        return self._now()

    # -- hooks for backends ----------------------------------------------------------------
    @abstractmethod
    def _on_configure(self) -> None: ...

    def _on_activate(self) -> None:
        """Default: hold the current position."""

    def _on_deactivate(self) -> None:
        """Default: nothing (backends stop motion here)."""

    def _on_cleanup(self) -> None:
        """Default: nothing."""

    def _on_shutdown(self) -> None:
        """Default: nothing."""

    @abstractmethod
    def _step(self) -> ReturnType: ...

    @abstractmethod
    def _now(self) -> float: ...
