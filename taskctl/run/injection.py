"""Run-time faults, injected from a run config's ``faults:`` section (tests and benchmarks).

Each fault models one thing that goes wrong in a real cell; the behaviour that meets it must
turn it into FAILURE with a feedback message, and the task tree's recovery takes over:

=================  ==========================================================  =============
key                what it does                                                 met by
=================  ==========================================================  =============
``wrench``         NaN readings or a force spike (+z, N) for ``duration`` s     Approach, ...
``camera_drop``    the next ``frames`` captures return no frame                 Detect
``depth_holes``    ``fraction`` of the depth image zeroed in round holes        Detect
``detection_bias`` the detected box shifted by ``shift_px`` (the first N)       Detect
``calibration``    render with X_HC perturbed; the controller keeps the nominal Detect, Align
``grasp``          the gear held off-centre (``offset``) / slipping (``slip``)   Align
``platform``       the platform yawed / the peg moved from what Detect assumes  Approach, Align
=================  ==========================================================  =============

Timing: a fault with ``at: NODE`` starts its clock when a tree node of that name first runs
and acts from ``delay`` s after that for ``duration`` s (simulated time). Nothing here costs
anything when ``faults:`` is absent: :func:`install` installs only what a fault needs.

Every fault goes in through the hardware contract's one mechanism: the wrench and frame
faults are :class:`hw.interface.WrenchFault` / :class:`hw.interface.FrameFault` s installed in
``ft.faults`` / ``camera.faults`` (every backend has them); the calibration error needs a
camera that advertises :class:`hw.capabilities.TrueMount`, the grasp faults a simulator that
advertises :class:`hw.capabilities.HeldPart`, the platform fault one whose scene takes
``scene.platform.yaw`` / ``peg_offset`` (the pybullet backend). One small class per fault;
:data:`INSTALLERS` maps a ``faults:`` key to the function that installs it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import py_trees
from numpy.typing import NDArray
from py_trees.common import Status

from behaviors.detect import load_detector
from hw import interface
from hw.capabilities import HeldPart, TrueMount
from hw.interface import RobotSystem
from hw.readings import RGBDFrame, Wrench
from taskctl.bt.nodes import node_info
from taskctl.core.config import bounded, nonnegative, positive
from taskctl.core.errors import ConfigError

Behaviour = py_trees.behaviour.Behaviour


@dataclass(frozen=True, kw_only=True)
class WrenchFault:
    mode: Literal["nan", "spike"] = "nan"
    at: str = "ApproachUntilForce"  # node whose first RUNNING starts the clock
    delay: float = nonnegative(0.2)  # s after that
    duration: float = nonnegative(0.02)  # s the readings stay bad
    spike: float = bounded(28.0, le=200.0, why="an injected reading within the F/T range")  # N added to force z (mode spike): above the leaves' f_max, below the safety limit


@dataclass(frozen=True, kw_only=True)
class CameraDropFault:
    at: str = "Detect"
    frames: int = positive(1)  # captures dropped from then on


@dataclass(frozen=True, kw_only=True)
class DepthHolesFault:
    at: str = "Detect"
    frames: int = positive(1)  # captures affected
    fraction: float = positive(0.3)  # of the image, in round holes (no return: depth 0)
    radius: float = positive(12.0)  # px, hole radius


@dataclass(frozen=True, kw_only=True)
class DetectionBiasFault:
    shift_px: tuple[float, float] = (6.0, 0.0)  # px the box moves (x right, y down)
    detections: int = nonnegative(0)  # biased detections; 0 = all of them


@dataclass(frozen=True, kw_only=True)
class CalibrationFault:
    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m, true mount minus the nominal one (C frame)
    rotation: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rad, roll/pitch/yaw of the true mount (C frame)


@dataclass(frozen=True, kw_only=True)
class GraspFault:
    offset: tuple[float, float] = (0.0, 0.0)  # m, gear off the tool axis right after the grasp (hand x/y)
    slip: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m the gear slips in the hand (hand frame)
    slip_at: str = "ApproachUntilForce"
    slip_delay: float = nonnegative(0.3)  # s
    slip_duration: float = nonnegative(0.2)  # s over which it slips
    attempts: int = positive(1)  # grasps that go wrong (a regrasp after that is clean)


@dataclass(frozen=True, kw_only=True)
class PlatformFault:
    yaw_error: float = 0.0  # rad: the platform turned this far from the yaw Detect assumes
    peg_offset_error: tuple[float, float] = (0.0, 0.0)  # m: the peg this far from where the task believes (P)


@dataclass(frozen=True, kw_only=True)
class FaultsConfig:
    """The ``faults:`` section of a run config; every fault is off unless given."""

    seed: int = 0  # random draws of the faults (hole positions)
    wrench: WrenchFault | None = None
    camera_drop: CameraDropFault | None = None
    depth_holes: DepthHolesFault | None = None
    detection_bias: DetectionBiasFault | None = None
    calibration: CalibrationFault | None = None
    grasp: GraspFault | None = None
    platform: PlatformFault | None = None

    def active(self) -> list[str]:
        return [f.name for f in dataclasses.fields(self) if f.name != "seed" and getattr(self, f.name) is not None]


def validate(cfg: FaultsConfig, node_names: Collection[str], source: str) -> None:
    """Load-time checks the field markers cannot make: every ``at`` / ``slip_at`` names a node
    of the task tree (else the fault would never fire), ``seed`` >= 0, ``depth_holes.fraction`` <= 1."""
    if cfg.seed < 0:
        raise ConfigError(f"{source}: faults.seed: must be >= 0, got {cfg.seed}")
    for name in cfg.active():
        params = getattr(cfg, name)
        for f in dataclasses.fields(params):
            node = getattr(params, f.name)
            if (f.name == "at" or f.name.endswith("_at")) and node not in node_names:
                raise ConfigError(f"{source}: faults.{name}.{f.name}: no tree node is named {node!r}, so the fault "
                                  f"would never fire; names: {', '.join(sorted(node_names))}")
    if cfg.depth_holes is not None and cfg.depth_holes.fraction > 1:
        raise ConfigError(f"{source}: faults.depth_holes.fraction: {cfg.depth_holes.fraction:g} is more than the "
                          "whole image; give a fraction in (0, 1]")


def apply_to_backend(cfg: FaultsConfig, settings: dict[str, Any], source: str) -> dict[str, Any]:
    """The backend mapping with the platform fault applied to the physical scene."""
    if cfg.platform is None:
        return settings
    scene = settings.setdefault("scene", {})
    plat = scene.setdefault("platform", {}) if isinstance(scene, dict) else None
    if not isinstance(plat, dict):
        raise ConfigError(f"{source}: faults.platform needs backend.scene.platform to be a mapping")
    yaw = float(plat.pop("yaw_deg", 0.0)) * np.pi / 180 if "yaw_deg" in plat else float(plat.pop("yaw", 0.0))
    plat["yaw"] = yaw + cfg.platform.yaw_error
    off = plat.pop("peg_offset_mm", None)
    base = np.asarray(off, float) * 1e-3 if off is not None else np.asarray(plat.pop("peg_offset", (-0.025, 0.0)), float)
    plat["peg_offset"] = (base + np.asarray(cfg.platform.peg_offset_error)).tolist()
    return settings


class _Trigger:
    """The clock of one fault: starts when a node called ``at`` first runs."""

    def __init__(self, root: Behaviour, at: str, delay: float, duration: float, source: str) -> None:
        self.nodes = [n for n in root.iterate() if n.name == at]
        if not self.nodes:
            names = sorted({n.name for n in root.iterate()})
            raise ConfigError(f"{source}: at: no tree node is named {at!r}; names: {', '.join(names)}")
        self.at, self.delay, self.duration = at, delay, duration
        self.t0: float | None = None

    def update(self, now: float) -> None:
        if self.t0 is None and any(n.status == Status.RUNNING for n in self.nodes):
            self.t0 = now

    @property
    def fired(self) -> bool:
        return self.t0 is not None

    def active(self, now: float) -> bool:
        if self.t0 is None:
            return False
        start = self.t0 + self.delay
        return start - 1e-9 <= now <= start + self.duration + 1e-9

    def fraction(self, now: float) -> float:
        """How much of the fault's window has passed, 0..1 (0 before it starts)."""
        if self.t0 is None:
            return 0.0
        if self.duration <= 0:
            return 1.0 if now >= self.t0 + self.delay else 0.0
        return float(np.clip((now - self.t0 - self.delay) / self.duration, 0.0, 1.0))


class BiasedDetector:
    """A detector whose boxes come out shifted by ``shift_px`` (the first ``count``, 0 = all)."""

    def __init__(self, inner: Any, shift_px: tuple[float, float], count: int,
                 events: list[str] | None = None) -> None:
        self.inner, self.shift, self.count, self.calls = inner, shift_px, count, 0
        self.events = events if events is not None else []

    def predict(self, rgb: NDArray[np.uint8]) -> Any:
        det = self.inner.predict(rgb)
        if det is None or (self.count and self.calls >= self.count):
            return det
        self.calls += 1
        dx, dy = self.shift
        self.events.append(f"detection bias fault: box {self.calls} shifted by ({dx:g}, {dy:g}) px")
        x0, y0, x1, y1 = det.box
        return dataclasses.replace(det, box=(x0 + dx, y0 + dy, x1 + dx, y1 + dy))

    def __getattr__(self, name: str) -> Any:  # input_shape, ... of the wrapped detector
        if name == "inner":  # not set yet (copying, unpickling)
            raise AttributeError(name)
        return getattr(self.inner, name)


def _rpy(r: tuple[float, float, float]) -> NDArray[np.float64]:
    cr, sr, cp, sp, cy, sy = np.cos(r[0]), np.sin(r[0]), np.cos(r[1]), np.sin(r[1]), np.cos(r[2]), np.sin(r[2])
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


@dataclass
class FaultInjector:
    """Installed faults of one run; :meth:`on_step` runs after every control period."""

    cfg: FaultsConfig
    system: RobotSystem
    triggers: dict[str, _Trigger] = field(default_factory=dict)
    events: list[str] = field(default_factory=list)  # what was injected, for the summary
    hooks: list[Callable[[float], None]] = field(default_factory=list)  # per period, after the triggers

    def on_step(self) -> None:
        now = self.system.now()
        for t in self.triggers.values():
            t.update(now)
        for hook in self.hooks:
            hook(now)


@dataclass
class _Context:
    """What an installer needs: the run's system, tree and models, and the faults' generator."""

    inj: FaultInjector
    root: Behaviour
    models: dict[str, Any]
    source: str
    rng: np.random.Generator

    @property
    def system(self) -> RobotSystem:
        return self.inj.system

    def trigger(self, name: str, at: str, delay: float, duration: float) -> _Trigger:
        self.inj.triggers[name] = _Trigger(self.root, at, delay, duration, f"{self.source}: faults.{name}")
        return self.inj.triggers[name]


class _BadWrench(interface.WrenchFault):
    """NaN readings, or a force spike along +z, while the trigger's window is open."""

    def __init__(self, cfg: WrenchFault, trigger: _Trigger, system: RobotSystem, events: list[str]) -> None:
        self.cfg, self.trigger, self.system, self.events = cfg, trigger, system, events
        self.firing = False

    def corrupt(self, w: Wrench) -> Wrench:
        now = self.system.now()
        active = self.trigger.active(now)
        if active and not self.firing:  # the first corrupted reading of this window: say so once
            what = "NaN" if self.cfg.mode == "nan" else f"a +{self.cfg.spike:g} N spike along z"
            self.events.append(f"wrench fault: the F/T sensor reads {what} for {self.cfg.duration * 1e3:.0f} ms "
                               f"from {now:.3f} s ({self.trigger.at} + {self.cfg.delay:g} s)")
        self.firing = active
        if not active:
            return w
        if self.cfg.mode == "nan":
            return Wrench(np.full(3, np.nan), np.full(3, np.nan), w.frame, w.stamp)
        return Wrench(w.force + (0.0, 0.0, self.cfg.spike), w.torque, w.frame, w.stamp)


class _DroppedFrames(interface.FrameFault):
    """The first ``frames`` captures after the trigger fired return no frame."""

    def __init__(self, frames: int, trigger: _Trigger, inj: FaultInjector) -> None:
        self.frames, self.trigger, self.inj, self.dropped = frames, trigger, inj, 0

    def drops(self) -> bool:
        if not self.trigger.fired or self.dropped >= self.frames:
            return False
        self.dropped += 1
        self.inj.events.append(f"camera frame dropped at {self.inj.system.now():.3f} s")
        return True


class _DepthHoles(interface.FrameFault):
    """Round holes (no return) in the depth of the first ``frames`` captures after the trigger fired."""

    def __init__(self, cfg: DepthHolesFault, trigger: _Trigger, ctx: _Context) -> None:
        self.cfg, self.trigger, self.inj, self.rng, self.holed = cfg, trigger, ctx.inj, ctx.rng, 0

    def corrupt(self, frame: RGBDFrame) -> RGBDFrame:
        if not self.trigger.fired or self.holed >= self.cfg.frames:
            return frame
        self.holed += 1
        frame = dataclasses.replace(frame, depth=_holes(frame.depth, self.cfg.fraction, self.cfg.radius, self.rng))
        self.inj.events.append(f"depth holes ({self.cfg.fraction:.0%}) at {self.inj.system.now():.3f} s")
        return frame


class _UnknownPose(interface.FrameFault):
    """A miscalibrated cell does not know where its camera truly was: frames carry no ``X_WC``."""

    def corrupt(self, frame: RGBDFrame) -> RGBDFrame:
        return dataclasses.replace(frame, X_WC=None)


class _GraspFaults:
    """Per control period: shift the gear of a new grasp off-centre, then let it slip."""

    def __init__(self, cfg: GraspFault, hand: HeldPart, trigger: _Trigger, inj: FaultInjector) -> None:
        self.cfg, self.hand, self.trigger, self.inj = cfg, hand, trigger, inj
        self.state = _GraspState()

    def __call__(self, now: float) -> None:
        gf, state, events = self.cfg, self.state, self.inj.events
        held = self.hand.grasp_pose() is not None
        if held and not state.was_holding:  # a new grasp
            state.grasps += 1
            state.slipped = np.zeros(3)
            self.trigger.t0 = None
            if state.grasps <= gf.attempts and any(gf.offset):
                self.hand.shift_grasp(np.array([gf.offset[0], gf.offset[1], 0.0]))
                events.append(f"grasp {state.grasps} off-centre by {np.round(np.asarray(gf.offset) * 1e3, 2).tolist()} mm")
        state.was_holding = held
        if held and state.grasps <= gf.attempts and any(gf.slip) and self.trigger.fired:
            target = np.asarray(gf.slip) * self.trigger.fraction(now)
            step = target - state.slipped
            if np.any(np.abs(step) > 0):
                self.hand.shift_grasp(step)
                if not np.any(state.slipped):
                    events.append(f"the gear slips {np.round(np.asarray(gf.slip) * 1e3, 2).tolist()} mm "
                                  f"in the hand from {now:.3f} s")
                state.slipped = target


def _install_wrench(ctx: _Context, wf: WrenchFault) -> None:
    trigger = ctx.trigger("wrench", wf.at, wf.delay, wf.duration)
    ctx.system.ft.faults.install(_BadWrench(wf, trigger, ctx.system, ctx.inj.events))


def _install_camera_drop(ctx: _Context, cf: CameraDropFault) -> None:
    trigger = ctx.trigger("camera_drop", cf.at, 0.0, 0.0)
    ctx.system.camera.faults.install(_DroppedFrames(cf.frames, trigger, ctx.inj))


def _install_depth_holes(ctx: _Context, dh: DepthHolesFault) -> None:
    trigger = ctx.trigger("depth_holes", dh.at, 0.0, 0.0)
    ctx.system.camera.faults.install(_DepthHoles(dh, trigger, ctx))


def _install_detection_bias(ctx: _Context, db: DetectionBiasFault) -> None:
    for node in ctx.root.iterate():
        info = node_info(node)
        if info is not None and info.type == "Detect":
            inner = load_detector(info.params.weights, ctx.models)
            if isinstance(inner, BiasedDetector):  # preloaded by an earlier run: this run's events
                inner.events = ctx.inj.events
            else:
                ctx.models[f"detector:{info.params.weights}"] = BiasedDetector(inner, db.shift_px, db.detections,
                                                                                ctx.inj.events)


def _install_calibration(ctx: _Context, cf: CalibrationFault) -> None:
    cam = ctx.system.camera
    if not isinstance(cam, TrueMount):
        raise ConfigError(f"{ctx.source}: faults.calibration: the camera {type(cam).__name__} cannot render from "
                          "another mount (it does not advertise hw.capabilities.TrueMount); remove "
                          "faults.calibration or use backend pybullet")
    E = np.eye(4)
    E[:3, :3] = _rpy(cf.rotation)
    E[:3, 3] = cf.translation
    cam.set_true_mount(cam.render_mount() @ E)  # on top of the cell's own mount; the controller keeps the nominal X_HC
    cam.faults.install(_UnknownPose())
    ctx.inj.events.append(f"calibration fault: the camera sits {np.round(np.asarray(cf.translation) * 1e3, 2).tolist()} mm, "
                          f"{np.round(np.degrees(cf.rotation), 2).tolist()} deg off its nominal mount (from the start)")


def _install_grasp(ctx: _Context, gf: GraspFault) -> None:
    system = ctx.system
    if not isinstance(system, HeldPart):
        raise ConfigError(f"{ctx.source}: faults.grasp: backend {type(system).__name__} cannot move the held part "
                          "(it does not advertise hw.capabilities.HeldPart); remove faults.grasp or use "
                          "backend pybullet")
    trigger = ctx.trigger("grasp", gf.slip_at, gf.slip_delay, gf.slip_duration)
    ctx.inj.hooks.append(_GraspFaults(gf, system, trigger, ctx.inj))


def _applied_to_backend(ctx: _Context, pf: PlatformFault) -> None:
    """The platform fault changed the scene before the system was built (:func:`apply_to_backend`):
    here it is only recorded."""
    ctx.inj.events.append(f"platform fault: the platform is turned {np.degrees(pf.yaw_error):+.2f} deg and the peg "
                          f"{np.round(np.asarray(pf.peg_offset_error) * 1e3, 2).tolist()} mm from where the task "
                          "believes (from the start)")


#: ``faults:`` key -> its installer (run in the config's field order).
INSTALLERS: dict[str, Callable[[_Context, Any], None]] = {
    "wrench": _install_wrench, "camera_drop": _install_camera_drop, "depth_holes": _install_depth_holes,
    "detection_bias": _install_detection_bias, "calibration": _install_calibration, "grasp": _install_grasp,
    "platform": _applied_to_backend,
}


def install(cfg: FaultsConfig, system: RobotSystem, root: Behaviour, models: dict[str, Any],
            source: str = "faults") -> FaultInjector:
    """Install ``cfg``'s faults on an ACTIVE ``system`` (and preload biased models)."""
    inj = FaultInjector(cfg, system)
    ctx = _Context(inj, root, models, source, np.random.default_rng([cfg.seed, 5]))
    for name in cfg.active():
        INSTALLERS[name](ctx, getattr(cfg, name))
    return inj


@dataclass
class _GraspState:
    grasps: int = 0
    was_holding: bool = False
    slipped: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))


def _holes(depth: NDArray[np.float32], fraction: float, radius: float, rng: np.random.Generator) -> NDArray[np.float32]:
    """``depth`` with round holes (0 = no return) covering about ``fraction`` of it."""
    h, w = depth.shape
    out = depth.copy()
    n = max(1, int(round(fraction * h * w / (np.pi * radius**2))))
    yy, xx = np.mgrid[0:h, 0:w]
    for cx, cy in zip(rng.uniform(0, w, n), rng.uniform(0, h, n), strict=True):
        out[(xx - cx) ** 2 + (yy - cy) ** 2 <= radius**2] = 0.0
    return out


def describe(cfg: FaultsConfig | None) -> str:
    return ", ".join(cfg.active()) if cfg is not None and cfg.active() else "none"


__all__ = ["BiasedDetector", "FaultInjector", "FaultsConfig", "apply_to_backend", "describe", "install"]


class RecoveryCounter:
    """Counts the recoveries a tree makes: a child of a Retry or a Selector that FAILED while
    its parent went on (RUNNING or SUCCESS) -- a retry restart or a fallback to the next child.

    Call :meth:`observe` after every tick (the run wraps it into ``system.step``).
    """

    def __init__(self, root: Behaviour) -> None:
        self.watched: list[tuple[Behaviour, Behaviour]] = []
        for node in root.iterate():
            if isinstance(node, py_trees.decorators.Retry | py_trees.composites.Selector):
                self.watched += [(node, c) for c in node.children]
        self.last = {id(c): Status.INVALID for _, c in self.watched}
        self.events: list[str] = []

    @property
    def count(self) -> int:
        return len(self.events)

    def observe(self) -> None:
        for parent, child in self.watched:
            s = child.status
            if s == Status.FAILURE and self.last[id(child)] != Status.FAILURE and parent.status != Status.FAILURE:
                why = _failure_message(child)
                kind = "retry" if isinstance(parent, py_trees.decorators.Retry) else "fallback"
                self.events.append(f"{kind} {parent.name}: {child.name} failed" + (f" ({why})" if why else ""))
            self.last[id(child)] = s


def _failure_message(node: Behaviour) -> str:
    """The deepest feedback message along the chain of FAILED nodes below ``node``."""
    why = node.feedback_message if node.status == Status.FAILURE else ""
    while node.children:
        failed = [c for c in node.children if c.status == Status.FAILURE]
        if not failed:
            break
        node = failed[-1]
        why = node.feedback_message or why
    return why
