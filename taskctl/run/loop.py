"""Tick a task tree against a :class:`hw.interface.RobotSystem` in simulated (or robot) time.

The loop: tick the tree once, then ``system.step()`` for as many control periods as one tick
spans, until the root is SUCCESS or FAILURE or ``max_sim_time`` passes. Nothing depends on
wall time (wall time is only measured and reported), so a run with a seeded backend repeats.

Setup: every node's ``setup(**kwargs)`` receives ``system=<RobotSystem>``, ``clock=system.now``
and whatever ``setup_kwargs`` the caller adds (``models=...``, ``config=...``). Before each
tick the runner writes the clock to the blackboard key :data:`taskctl.core.keys.SIM_TIME` (and,
once before setup, a given ``seed`` to :data:`taskctl.core.keys.SEED`).

Recording: with a tick log, the runner also samples the sensor channels (:mod:`taskctl.ticklog.channels`:
wrench, tool pose, gripper width, the offset to the peg estimate) every ``1/sample_rate_hz``
simulated seconds and at every status change, logs the frames, detections and policy
actions the behaviours obtained, each new item of the ``events`` lists (fault injections,
recoveries) and a safety stop. All of it is read-only: the run moves as it would without.
``console`` is called with the status changes of each tick (the compact console).

Stopping: on Ctrl-C (``KeyboardInterrupt``), a :class:`~taskctl.core.errors.SafetyError` (from a
leaf or the system), a set ``stop_event``, the time limit, or any other error, the tree is
halted with ``root.stop(INVALID)`` (every running leaf's ``terminate`` stops its motion), the
arm holds its measured position for ``settle_s`` of control periods, and the log is closed
with its end line. Safety errors, stops and time-outs return FAILURE with a reason;
``KeyboardInterrupt`` and other errors are raised again after the clean-up (the CLI turns
them into exit 130 or one error line).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import py_trees
from py_trees.common import Status

from behaviors.align import Align
from behaviors.detect import Detect
from hw.interface import ReturnType, RobotSystem, State
from taskctl.bt.display import live_rows, tree_lines
from taskctl.bt.nodes import failure_reason
from taskctl.core import keys
from taskctl.core.errors import ConfigError, HardwareError, LifecycleError, SafetyError
from taskctl.core.timing import TimedModel, WallSplit
from taskctl.ticklog.channels import (
    SAMPLE_RATE_HZ,
    ChannelSource,
    Recorder,
    default_sources,
    detection_dict,
    thumbnail,
)
from taskctl.ticklog.writer import StageRecord, StatusChange, TickLog, TreeObserver, unique_names

Behaviour = py_trees.behaviour.Behaviour
log = logging.getLogger(__name__)

__all__ = ["Console", "RunResult", "StageRecord", "StatusChange", "run_tree", "setup_tree", "stage_nodes"]

#: What ``run_tree(console=...)`` calls with each tick's time and status changes.
Console = Callable[[float, Sequence[StatusChange]], None]


class StopEvent(Protocol):
    def is_set(self) -> bool: ...


@dataclass(frozen=True)
class RunResult:
    """The outcome of one run.

    ``status``: SUCCESS or FAILURE; ``reason``: empty on success, else what ended the run
    (``"<Leaf> failed[ k/n]: <its feedback>"``: the tree failed, in the words of its deepest failed leaf
    (:func:`taskctl.bt.nodes.failure_reason`); ``"timeout"``: ``max_sim_time`` passed; ``"stopped"``;
    ``"safety: <message>"``; ``"interrupted"``; ``"error: <message>"``). ``sim_time`` and
    ``wall_time`` in s (sim time includes the settling after a halt); ``ticks``: tree ticks.
    """

    status: Status
    reason: str
    sim_time: float
    wall_time: float
    ticks: int
    stages: list[StageRecord] = field(default_factory=list)

    @property
    def success(self) -> bool:
        return self.status == Status.SUCCESS


def stage_nodes(root: Behaviour) -> list[tuple[str, Behaviour]]:
    """The stages of a tree, with their (sibling-unique) names.

    The direct children of the top composite: the root if it is a composite, else the first
    composite below a chain of decorators (``timeout`` around the whole task); a tree with
    no composite is one stage, the root.
    """
    node = root
    while isinstance(node, py_trees.decorators.Decorator):
        node = node.decorated
    if not isinstance(node, py_trees.composites.Composite) or not node.children:
        return [(root.name, root)]
    return list(zip(unique_names(node.children), node.children, strict=True))


def setup_tree(root: Behaviour, system: RobotSystem, setup_kwargs: Mapping[str, Any] | None = None) -> None:
    """Call ``setup(system=..., clock=system.now, **setup_kwargs)`` on every node, leaves first."""
    kwargs: dict[str, Any] = {"system": system, "clock": system.now, **(setup_kwargs or {})}
    for node in root.iterate():
        node.setup(**kwargs)


class _Stages:
    """Accumulates per-stage RUNNING time and first/last times, tick by tick."""

    def __init__(self, root: Behaviour) -> None:
        self.nodes = stage_nodes(root)
        self.status = {n: Status.INVALID for n, _ in self.nodes}  # last status other than INVALID
        self.raw = {n: Status.INVALID for n, _ in self.nodes}  # status after the last tick
        self.running = {n: 0.0 for n, _ in self.nodes}
        self.start: dict[str, float | None] = {n: None for n, _ in self.nodes}
        self.end: dict[str, float | None] = {n: None for n, _ in self.nodes}
        self.t = 0.0  # time up to which RUNNING time is counted

    def observe(self, t: float) -> None:
        """Statuses right after the tick at ``t``."""
        self.advance(t)
        for name, node in self.nodes:
            s = node.status
            if s != Status.INVALID:
                if self.start[name] is None:
                    self.start[name] = t
                if s != Status.RUNNING and self.raw[name] != s:
                    self.end[name] = t
                self.status[name] = s
            self.raw[name] = s

    def advance(self, t: float) -> None:
        """Time ran on to ``t`` with the statuses of the last :meth:`observe`."""
        for name, _ in self.nodes:
            if self.raw[name] == Status.RUNNING:
                self.running[name] += t - self.t
        self.t = t

    def halt(self, t: float) -> None:
        """The tree was stopped at ``t``: running stages end here."""
        for name, _ in self.nodes:
            if self.raw[name] == Status.RUNNING:
                self.end[name] = t
                self.raw[name] = Status.INVALID

    def records(self) -> list[StageRecord]:
        def r(x: float | None) -> float | None:
            return None if x is None else round(x, 9)

        return [StageRecord(name=n, status=self.status[n].value, sim_time_s=round(self.running[n], 9),
                            start_s=r(self.start[n]), end_s=r(self.end[n])) for n, _ in self.nodes]


def _periods_per_tick(system: RobotSystem, rate_hz: float | None) -> int:
    control_hz = 1.0 / system.control_period
    if rate_hz is None:
        return 1
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ConfigError(f"rate_hz must be a positive number, got {rate_hz!r}")
    ratio = control_hz / rate_hz
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-6 * ratio:
        raise ConfigError(
            f"rate_hz {rate_hz:g} must divide the control rate {control_hz:g} Hz "
            f"(control_period {system.control_period:g} s), e.g. {control_hz:g} or {control_hz / 2:g}"
        )
    return n


def run_tree(
    root: Behaviour,
    system: RobotSystem,
    *,
    rate_hz: float | None = None,
    max_sim_time: float = 60.0,
    tick_log: TickLog | None = None,
    display: Callable[[str], None] | None = None,
    stop_event: StopEvent | None = None,
    setup_kwargs: Mapping[str, Any] | None = None,
    settle_s: float = 0.1,
    outcome: Callable[[], Mapping[str, Any]] | None = None,
    header: Mapping[str, Any] | None = None,
    seed: int | None = None,
    console: Console | None = None,
    channels: Sequence[ChannelSource] | None = None,
    events: Mapping[str, Sequence[Any]] | None = None,
    sample_rate_hz: float = SAMPLE_RATE_HZ,
    timing: WallSplit | None = None,
) -> RunResult:
    """Set up and tick ``root`` against an ACTIVE ``system`` until it finishes; see the module doc.

    ``rate_hz``: tree ticks per simulated second (default the control rate,
    ``1/system.control_period``; must divide it). ``max_sim_time``: s of simulated time
    before the run fails with reason ``"timeout"``. ``tick_log``: written and closed here.
    ``display``: called with the tree text (statuses, feedback) whenever a status changes.
    ``header``: extra fields for the log's start line. ``seed``: written to the blackboard
    key :data:`taskctl.core.keys.SEED` before setup, for behaviours that draw random numbers.
    ``console``: called with the tick's time and its status changes (old and new status).
    ``channels``: the sensor sources to sample into the log (default
    :func:`taskctl.ticklog.channels.default_sources`); ``events``: lists that grow during the run
    (``{"fault": injector.events, "recovery": counter.events}``), each new item logged as an
    event of that kind. ``sample_rate_hz``: channel samples per simulated second.
    ``outcome``: called once as the run ends (after a halt), its mapping written into the log's
    end line as ``outcome`` (what the run achieved: the page's outcome card).
    ``timing``: charge the wall time of the run's parts to it (:mod:`taskctl.core.timing`): ``setup``
    (the nodes' setup, model loading), ``tree`` (the ticks), ``inference`` (each Detect's
    detector and each Align's policy), ``log`` (the tick log) and ``sampler`` (its channels).
    """
    if system.state is not State.ACTIVE:
        raise LifecycleError(
            f"run_tree needs an ACTIVE system, but it is {system.state.name}; call configure() and activate()"
        )
    if not (math.isfinite(max_sim_time) and max_sim_time > 0):
        raise ConfigError(f"max_sim_time must be a positive number of seconds, got {max_sim_time!r}")
    if not (math.isfinite(sample_rate_hz) and sample_rate_hz > 0):
        raise ConfigError(f"sample_rate_hz must be a positive number, got {sample_rate_hz!r}")
    run = _TreeRun(root, system, _periods_per_tick(system, rate_hz), tick_log, display, seed, timing)
    run.console, run.events = console, events or {}
    if tick_log is not None:
        run.record = _Recording(system, run.observer.nodes, tick_log,
                                list(channels) if channels is not None else default_sources(system, setup_kwargs or {}),
                                events or {}, 1.0 / sample_rate_hz, run.part)
    pending: BaseException | None = None
    try:
        if tick_log is not None:
            with run.part("log"):
                tick_log.start(root, t0=run.t0, control_period=system.control_period,
                               periods_per_tick=run.n_steps, max_sim_time=max_sim_time, sample_rate_hz=sample_rate_hz,
                               channels={c.name: c.header() for src in run.record.sources for c in src.channels}
                               if run.record is not None else {},
                               mounts={k: v for src in run.record.sources for k, v in src.mounts().items()}
                               if run.record is not None else {}, **(header or {}))
        with run.part("setup"):
            setup_tree(root, system, setup_kwargs)
            if timing is not None:
                run.undo.append(_time_models(root, timing))
            if run.record is not None:
                run.record.recorder.install()
        run.loop(max_sim_time, stop_event)
    except SafetyError as exc:
        run.reason = f"safety: {exc}"
        if run.record is not None:
            run.record.log.event("safety", t=run.now(), message=str(exc))
    except KeyboardInterrupt as exc:
        run.reason, pending = "interrupted", exc
    except Exception as exc:  # halt the robot, then let the caller see the error
        run.reason, pending = f"error: {exc}", exc
    run.outcome = outcome
    result = run.finish(settle_s)
    if pending is not None:
        raise pending
    return result


class _TreeRun:
    """The state of one :func:`run_tree`: the clock, the observers and the outcome so far."""

    def __init__(self, root: Behaviour, system: RobotSystem, n_steps: int, tick_log: TickLog | None,
                 display: Callable[[str], None] | None, seed: int | None, timing: WallSplit | None = None) -> None:
        self.root, self.system, self.n_steps = root, system, n_steps
        self.part: Callable[[str], AbstractContextManager[None]] = timing.part if timing is not None else _untimed
        self.undo: list[Callable[[], None]] = []
        self.tick_log, self.display = tick_log, display
        self.wall0 = time.perf_counter()
        self.t0 = system.now()
        self.bb = py_trees.blackboard.Client(name="runner")
        self.bb.register_key(key=keys.SIM_TIME, access=py_trees.common.Access.WRITE)
        self.bb.set(keys.SIM_TIME, self.t0)
        if seed is not None:
            self.bb.register_key(key=keys.SEED, access=py_trees.common.Access.WRITE)
            self.bb.set(keys.SEED, int(seed))
        self.observer = TreeObserver(root)
        self.stages = _Stages(root)
        self.console: Console | None = None
        self.events: Mapping[str, Sequence[Any]] = {}
        self.console_seen: dict[str, int] = {}
        self.outcome: Callable[[], Mapping[str, Any]] | None = None
        self.record: _Recording | None = None
        self.ticks = 0
        self.status, self.reason = Status.FAILURE, ""
        self._last = 0.0

    def now(self) -> float:
        """s since the start; the last reading if the system can no longer tell."""
        try:
            self._last = self.system.now() - self.t0
        except LifecycleError:
            pass
        return self._last

    def emit(self, t: float, sample: bool = False) -> None:
        changed = self.observer.status_changes()
        if self.tick_log is not None:
            self.tick_log.blackboard(self.observer.blackboard_changes())
            for c in changed:
                self.tick_log.change(t=t, tick=self.ticks, path=c.path, node=c.node)
        if self.record is not None:
            self.record.after_tick(t, changed, force=sample)
        # a fault that fired, a recovery: one console line each; a fault is a cause, printed before
        # the status changes it brought about in the same tick, a recovery after them
        self._console_events(t, faults=True)
        if self.console is not None and changed:
            self.console(t, changed)
        self._console_events(t, faults=False)
        if self.display is not None and changed:
            self.display("\n".join(tree_lines(live_rows(self.root))))

    def _console_events(self, t: float, *, faults: bool) -> None:
        event = getattr(self.console, "event", None)
        for kind, items in self.events.items():
            if (kind == "fault") != faults:
                continue
            for item in items[self.console_seen.get(kind, 0):]:
                if event is not None:
                    event(t, kind, str(item))
            self.console_seen[kind] = len(items)

    def loop(self, max_sim_time: float, stop_event: StopEvent | None) -> None:
        """Tick, then step the system ``n_steps`` control periods, until the tree ends."""
        root, system = self.root, self.system
        while True:
            if stop_event is not None and stop_event.is_set():
                self.reason = "stopped"
                return
            t = self.now()
            self.bb.set(keys.SIM_TIME, system.now())
            self.ticks += 1
            with self.part("tree"):
                root.tick_once()
            self.stages.observe(t)
            with self.part("log"):
                self.emit(t)
            if root.status in (Status.SUCCESS, Status.FAILURE):
                self.status = root.status
                self.reason = "" if root.status == Status.SUCCESS else failure_reason(root)
                return
            for _ in range(self.n_steps):
                if system.step() is ReturnType.ERROR:
                    raise HardwareError(f"{type(system).__name__}.step() returned ERROR")
            self.stages.advance(self.now())
            if self.now() >= max_sim_time - 1e-9:
                self.reason = "timeout"
                return

    def finish(self, settle_s: float) -> RunResult:
        """Halt the robot unless the tree succeeded; close the log; the result."""
        try:
            if self.status != Status.SUCCESS:
                self.emit(self.now(), sample=True)  # what an interrupted tick changed, before the halt resets it
                _halt(self.root, self.system, settle_s, self.stages, self.now())
                self.emit(self.now(), sample=True)
        finally:
            if self.record is not None:
                self.record.recorder.remove()
            while self.undo:
                self.undo.pop()()
            result = RunResult(status=self.status, reason=self.reason, sim_time=round(self.now(), 9),
                               wall_time=time.perf_counter() - self.wall0, ticks=self.ticks,
                               stages=self.stages.records())
            log = self.tick_log
            if log is not None and not log.closed:
                log.end(status=result.status, reason=result.reason, sim_time=result.sim_time,
                        wall_time=result.wall_time, ticks=result.ticks, stages=result.stages,
                        outcome=self.outcome() if self.outcome is not None else None)
                log.close()
            self.bb.unregister(clear=False)
        return result


class _Recording:
    """The tick log's channels, frames, actions and events (see the module doc): read-only."""

    def __init__(self, system: RobotSystem, nodes: Sequence[tuple[str, Behaviour]], log: TickLog,
                 sources: list[ChannelSource], events: Mapping[str, Sequence[Any]], period: float,
                 part: Callable[[str], AbstractContextManager[None]]) -> None:
        self.log, self.sources, self.events, self.period, self.part = log, sources, events, period, part
        self.leaves = [(p, n) for p, n in nodes if not n.children]
        self.recorder = Recorder(system, nodes[0][1])
        self.seen = {k: 0 for k in events}
        self.next_t = 0.0

    def _ticked(self, changed: Sequence[StatusChange]) -> tuple[str, Behaviour] | None:
        """The first leaf (tree order) that ran this tick: RUNNING, or finished just now."""
        ended = {id(c.node) for c in changed if c.new in (Status.SUCCESS, Status.FAILURE)}
        return next(((p, n) for p, n in self.leaves if n.status == Status.RUNNING or id(n) in ended), None)

    def after_tick(self, t: float, changed: Sequence[StatusChange], force: bool) -> None:
        got = self.recorder.drain()
        if got.frames or got.actions:
            path, leaf = self._ticked(changed) or ("", None)
            name = leaf.name if leaf is not None else ""
            for i, frame in enumerate(got.frames if leaf is not None else ()):  # every frame a leaf read
                jpeg, scale = thumbnail(frame.rgb)
                h, w = frame.rgb.shape[:2]
                det = detection_dict(got.detections[i]) if i < len(got.detections) else None
                self.log.event("image", t=t, node=name, path=path, width=w, height=h, scale=round(scale, 6),
                               jpeg=jpeg, detection=det)
            for a in got.actions:
                self.log.event("action", t=t, node=name, path=path, value=a)
        for kind, items in self.events.items():
            for item in items[self.seen[kind]:]:
                self.log.event(kind, t=t, message=str(item))
            self.seen[kind] = len(items)
        if force or changed or t >= self.next_t - 1e-9:
            values: dict[str, Any] = {}
            with self.part("sampler"):
                for src in self.sources:
                    values.update(src.sample())
            self.log.event("sample", t=t, **values)
            self.next_t = (math.floor(t / self.period + 1e-6) + 1) * self.period
        if changed:
            self.log.flush()


#: rad/s: the fastest joint below this is at rest; a halt holds the arm until then, at most
#: MAX_SETTLE_S seconds of simulated time.
AT_REST_SPEED = 0.02
MAX_SETTLE_S = 1.0

_UNTIMED = nullcontext()


def _untimed(name: str) -> AbstractContextManager[None]:
    return _UNTIMED


def _time_models(root: Behaviour, split: WallSplit) -> Callable[[], None]:
    """Charge each Detect's detector and each Align's policy to ``inference``; the undo."""
    wrapped: list[tuple[Behaviour, str, Any]] = []
    for node in root.iterate():
        attr = "detector" if isinstance(node, Detect) else "policy" if isinstance(node, Align) else None
        inner = getattr(node, attr) if attr is not None else None
        if attr is not None and inner is not None:
            setattr(node, attr, TimedModel(inner, split, "inference"))
            wrapped.append((node, attr, inner))

    def undo() -> None:
        for node, attr, inner in reversed(wrapped):
            setattr(node, attr, inner)

    return undo


def _halt(root: Behaviour, system: RobotSystem, settle_s: float, stages: _Stages, t: float) -> None:
    """Stop the tree if any node still runs, hold the arm and let it come to rest.

    A finished (FAILURE) tree keeps its statuses for the log; its leaves have already
    terminated. Errors here are logged, not raised: the arm must be held regardless.
    """
    stages.advance(t)  # a step that raised still took its time
    if any(n.status == Status.RUNNING for n in root.iterate()):
        stages.observe(t)
        stages.halt(t)
        try:
            root.stop(Status.INVALID)
        except Exception as exc:  # a terminate() that fails must not keep the arm moving
            log.error("halting the tree: %s: %s", type(exc).__name__, exc)
    if system.state is not State.ACTIVE:
        return
    try:
        system.arm.hold()
        steps = 0
        # at least settle_s, then until the fastest joint is below AT_REST_SPEED (bounded: a
        # brake that does not stop the arm must not hold the run forever)
        while steps < max(1, round(settle_s / system.control_period)) or (
                steps * system.control_period < MAX_SETTLE_S
                and float(np.max(np.abs(system.arm.read().velocity))) >= AT_REST_SPEED):
            system.arm.hold()
            steps += 1
            try:
                system.step()
            except SafetyError:
                # the safety monitor runs after the step, and a hold from full speed makes the
                # wrist read the arm's own deceleration (tens of newtons): its response is the
                # hold already under way, so holding goes on until the arm is at rest
                pass
    except Exception as exc:
        log.error("holding the arm after a halt: %s: %s", type(exc).__name__, exc)
