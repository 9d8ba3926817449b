"""What the run's sensors read, sampled by the runner for the tick log: channels, frames, actions.

A :class:`ChannelSource` names its channels (fields and units, for the log's header and the
viewers) and reads the system once per :meth:`~ChannelSource.sample`. The runner samples at
a fixed rate and at every status change; sampling is read-only: it never commands, and the
readings it takes are the kind every behaviour takes (a joint state, a wrench, a gripper
width, the blackboard), so a run with a tick log moves exactly as one without.

:class:`RobotChannels` is the source of a robot run: the bias-removed wrist wrench, the tool
pose (forward kinematics of the measured joints, through the run's
:class:`~taskctl.motion.robot.RobotMotion`), the gripper width and the lateral offset from the
tool to the peg estimate on the blackboard (:data:`taskctl.core.keys.PEG_POSITION`).

:class:`Recorder` keeps what the behaviours themselves obtained: the frames the camera gave
them, the detections and the policy actions. It taps ``camera.capture`` and the
``predict`` of each Detect's detector and each Align's policy with pass-through wrappers
(each call goes through once, its result unchanged; the tap only keeps a reference) and
removes them when the run ends.
"""

from __future__ import annotations

import base64
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import cv2
import numpy as np
import py_trees
from numpy.typing import NDArray

from behaviors.align import Align
from behaviors.detect import Detect
from hw.interface import RobotSystem
from hw.readings import RGBDFrame
from taskctl.core import keys
from taskctl.core.errors import HardwareError
from taskctl.motion.robot import RobotMotion
from taskctl.motion.se3 import matrix_to_quat

Behaviour = py_trees.behaviour.Behaviour

#: Default sampling rate of the channels (Hz of simulated time), besides every status change.
SAMPLE_RATE_HZ = 50.0
#: Width (px) of the frames kept in the log; JPEG quality.
THUMB_WIDTH = 160
JPEG_QUALITY = 80


@dataclass(frozen=True)
class Channel:
    """One channel: a name, its fields, their unit and what it measures (frames say which)."""

    name: str
    fields: tuple[str, ...]
    unit: str
    doc: str

    def header(self) -> dict[str, Any]:
        return {"fields": list(self.fields), "unit": self.unit, "doc": self.doc}


class ChannelSource(Protocol):
    """Channels read from a system; :meth:`sample` reads each sensor once."""

    channels: tuple[Channel, ...]

    def sample(self) -> dict[str, list[float] | None]: ...

    def mounts(self) -> dict[str, dict[str, Any]]:
        """Frames rigidly fixed to the robot, for viewers: ``{child: {"parent", "translation"
        (m), "rotation" (quaternion x, y, z, w)}}``, read once as the run starts."""
        ...


WRENCH = Channel("wrench", ("fx", "fy", "fz", "tx", "ty", "tz"), "N, N m",
                 "wrist wrench, bias removed (as the behaviours read it), world-aligned axes, on the tool")
TCP = Channel("tcp", ("x", "y", "z", "yaw"), "m, rad", "tool pose in W from the measured joints (tcp frame)")
GRIPPER = Channel("gripper", ("width",), "m", "distance between the fingers")
PEG_OFFSET = Channel("peg_offset", ("dx", "dy"), "m",
                     "peg estimate (blackboard /perception/peg_position) minus the tool's x/y, in W")


def _r(values: Sequence[float] | NDArray[np.float64], digits: int) -> list[float] | None:
    """Rounded floats, or None when any is not finite (a NaN reading stays visible as a gap)."""
    out = [float(v) for v in values]
    return [round(v, digits) for v in out] if all(math.isfinite(v) for v in out) else None


class RobotChannels:
    """Wrench, tool pose, gripper width and the lateral offset to the peg estimate.

    ``robot`` gives the tool pose; without one (a backend that is not a Panda) the pose and
    the offset are left out. Resolutions: 1 mN, 1 um, 1e-5 rad.
    """

    def __init__(self, system: RobotSystem, robot: RobotMotion | None) -> None:
        self.system, self.robot = system, robot
        self.channels = (WRENCH, GRIPPER) + ((TCP, PEG_OFFSET) if robot is not None else ())

    def sample(self) -> dict[str, list[float] | None]:
        out: dict[str, list[float] | None] = {}
        try:
            w = self.system.ft.read()
            out["wrench"] = _r([*w.force, *w.torque], 3)
            out["gripper"] = _r([self.system.gripper.width()], 6)
        except HardwareError:  # no longer readable (shut down): nothing to say
            return {}
        if self.robot is not None:
            X = self.robot.tcp_pose()
            p = X[:3, 3]
            out["tcp"] = _r([*p, math.atan2(X[1, 0], X[0, 0])], 6)
            peg = py_trees.blackboard.Blackboard.storage.get(keys.PEG_POSITION)
            if peg is not None:
                est = np.asarray(peg, dtype=float).ravel()
                out["peg_offset"] = _r(est[:2] - p[:2], 6) if est.size >= 2 else None
        return out

    def mounts(self) -> dict[str, dict[str, Any]]:
        """The camera's optical frame in the tool frame (``X_TC = X_TW X_WH X_HC``, the nominal
        mount ``X_HC`` the behaviours use; the tool frame is the ``tcp`` channel's)."""
        camera = getattr(self.system, "camera", None)
        if self.robot is None or camera is None:
            return {}
        try:
            X_TC = np.linalg.inv(self.robot.tcp_pose()) @ self.robot.hand_pose() @ np.asarray(camera.X_HC, dtype=float)
        except (HardwareError, AttributeError, ValueError, np.linalg.LinAlgError):
            return {}
        move, turn = _r(X_TC[:3, 3], 6), _r(matrix_to_quat(X_TC[:3, :3]), 6)
        if move is None or turn is None:
            return {}
        return {"camera": {"parent": "tool", "translation": move, "rotation": turn}}


def default_sources(system: RobotSystem, setup_kwargs: Mapping[str, Any]) -> list[ChannelSource]:
    """The run's sources: :class:`RobotChannels` with the ``robot=`` the behaviours get, if any."""
    robot = setup_kwargs.get("robot")
    return [RobotChannels(system, robot if isinstance(robot, RobotMotion) else None)]


def thumbnail(rgb: NDArray[np.uint8], width: int = THUMB_WIDTH) -> tuple[str, float]:
    """A JPEG of ``rgb`` at most ``width`` px wide, base64; and its scale (thumbnail px / image px)."""
    h, w = rgb.shape[:2]
    scale = min(1.0, width / max(w, 1))
    small = cv2.resize(rgb, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(small, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:  # pragma: no cover - cv2 encodes any uint8 RGB image
        raise ValueError("JPEG encoding failed")
    return base64.b64encode(buf.tobytes()).decode("ascii"), scale


class _Tap:
    """A pass-through ``predict``: calls the wrapped object once, keeps the result, returns it."""

    def __init__(self, inner: Any, keep: Callable[[Any], None]) -> None:
        self.inner, self.keep = inner, keep

    def predict(self, *args: Any, **kwargs: Any) -> Any:
        result = self.inner.predict(*args, **kwargs)
        self.keep(result)
        return result

    def __getattr__(self, name: str) -> Any:  # obs_shape, max_step, ... of the wrapped object
        return getattr(self.inner, name)


@dataclass
class Captured:
    """What the behaviours obtained during one tick (drained by the runner after it)."""

    frames: list[RGBDFrame] = field(default_factory=list)
    detections: list[Any] = field(default_factory=list)  # taskctl.perception.detector.Detection | None
    actions: list[list[float]] = field(default_factory=list)  # m, a policy's (dx, dy)


class Recorder:
    """Taps the camera and the leaves' detectors and policies (see the module doc)."""

    def __init__(self, system: RobotSystem, root: Behaviour) -> None:
        self.system, self.root = system, root
        self.now = Captured()
        self._undo: list[Callable[[], None]] = []

    def install(self) -> None:
        """Wrap after ``setup`` (the models are loaded there)."""
        cam = self.system.camera
        had = "capture" in vars(cam)
        inner = cam.capture

        def capture(size: Sequence[int] | None = None) -> RGBDFrame | None:
            frame = inner(size=size)
            if frame is not None:
                self.now.frames.append(frame)
            return frame

        cam.capture = capture  # type: ignore[method-assign]
        self._undo.append(lambda: setattr(cam, "capture", inner) if had else vars(cam).pop("capture", None))
        for node in self.root.iterate():
            if isinstance(node, Detect) and node.detector is not None:
                self._wrap(node, "detector", lambda d: self.now.detections.append(d))
            elif isinstance(node, Align) and node.policy is not None:
                self._wrap(node, "policy", lambda a: self.now.actions.append(_r(np.ravel(a)[:2], 6) or []))

    def _wrap(self, node: Behaviour, attr: str, keep: Callable[[Any], None]) -> None:
        inner = getattr(node, attr)
        setattr(node, attr, _Tap(inner, keep))
        self._undo.append(lambda: setattr(node, attr, inner))

    def drain(self) -> Captured:
        out, self.now = self.now, Captured()
        return out

    def remove(self) -> None:
        while self._undo:
            self._undo.pop()()


def detection_dict(det: Any) -> dict[str, Any] | None:
    """A detection (box in image px, confidence) as log data."""
    if det is None:
        return None
    return {"box": [round(float(v), 2) for v in det.box], "confidence": round(float(det.confidence), 4)}


__all__ = ["GRIPPER", "PEG_OFFSET", "SAMPLE_RATE_HZ", "TCP", "WRENCH", "Captured", "Channel", "ChannelSource",
           "Recorder", "RobotChannels", "default_sources", "detection_dict", "thumbnail"]
