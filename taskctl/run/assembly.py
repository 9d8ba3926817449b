"""One whole assembly: a run config -> backend + task tree -> the tick loop -> a summary.

A run config (``configs/gear_assembly.yaml``) names its task tree file, the backend and its
settings, the motion limits, the seed and the time budget. ``--set key=value`` overrides a
run-config key (``seed=3``, ``backend.scene.platform.yaw_range_deg=3``) or, when the first
part names a node of the tree, a parameter of that node (``Align.method=spiral``).

``base: FILE`` (relative to the config) starts from another run config and overlays this
file's keys on it, mapping by mapping (``configs/faults/*.yaml`` are the base run plus a
``faults:`` section). ``faults:`` injects run-time faults (:mod:`taskctl.run.injection`);
``safety:`` sets the limits enforced below the behaviours every control cycle
(:mod:`taskctl.run.safety`, on by default).

SIGTERM or SIGHUP during a run (:mod:`taskctl.run.signals`) stops the tree before its next tick;
the runner halts the arm and closes the tick log, and :func:`run_assembly` raises
:class:`~taskctl.core.errors.Interrupted` carrying the summary (status ``INTERRUPTED``).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable, Sequence
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import py_trees

from hw import registry
from hw.capabilities import CellImperfections, CollisionLimits
from hw.interface import State
from taskctl.bt.loader import load_tree
from taskctl.core import config, keys, yaml_io
from taskctl.core.config import nonnegative, positive
from taskctl.core.errors import ConfigError, Interrupted
from taskctl.core.timing import WallSplit
from taskctl.motion.robot import MotionConfig, RobotMotion
from taskctl.run import injection, signals
from taskctl.run.injection import FaultsConfig
from taskctl.run.loop import AT_REST_SPEED, Console, run_tree
from taskctl.run.provenance import built_methods, provenance
from taskctl.run.safety import SafetyConfig, SafetyMonitor, wrap_step
from taskctl.ticklog.writer import TickLog

log = logging.getLogger("taskctl.run.assembly")

#: s: the longest simulated time a run may ask for (an assembly takes some 10-30 s).
MAX_SIM_TIME = 3600.0


@dataclass(frozen=True, kw_only=True)
class RunConfig:
    task: str  # task tree file, relative to the run config
    seed: int = nonnegative(0)  # drives the scene (platform pose) and the behaviours' random draws
    max_sim_time: float = positive(60.0)  # s of simulated time before the run fails (<= MAX_SIM_TIME)
    rate_hz: float | None = positive(None)  # tree ticks per simulated second (default: the control rate)
    motion: MotionConfig = field(default_factory=MotionConfig)
    backend: dict[str, Any] = field(default_factory=lambda: {"type": "pybullet"})
    faults: FaultsConfig | None = None  # run-time fault injection (tests, `taskctl eval faults`)
    safety: SafetyConfig = field(default_factory=SafetyConfig)

    def validate(self) -> None:
        if self.max_sim_time > MAX_SIM_TIME:
            raise ValueError(f"max_sim_time: {self.max_sim_time:g} s is more than {MAX_SIM_TIME:g} s")
        if self.rate_hz is not None and 1.0 / self.rate_hz > self.max_sim_time:
            raise ValueError(f"rate_hz: {self.rate_hz:g} Hz ticks less than once in max_sim_time "
                             f"({self.max_sim_time:g} s); use the control rate (leave it out) or a divisor of it")


@dataclass(frozen=True)
class Loaded:
    cfg: RunConfig
    path: Path
    task_path: Path
    tree_overrides: tuple[str, ...]
    raw: dict[str, Any]
    overrides: tuple[str, ...] = ()  # the run-config side of --set (and --seed), for the provenance
    marks: yaml_io.Marks = field(default_factory=dict)  # each key's file:line:col (base files included)


def load_run_config(path: str | Path, overrides: Sequence[str] = (), seed: int | None = None) -> Loaded:
    p = Path(path)
    raw, task_dir, marks = yaml_io.load_layered(p)
    if "tree" in raw and "task" not in raw:
        raise ConfigError(f"{p}: this is a task file (key `tree:`); `taskctl run` takes a run config that names one "
                          "with `task:`, such as configs/gear_assembly.yaml (`taskctl tree` prints a task file)")
    run_keys = {f.name for f in dataclasses.fields(RunConfig)}
    mine: list[str] = []
    tree_side: list[str] = []
    for item in overrides:
        head = item.split("=", 1)[0].split(".", 1)[0].strip()
        base = next((head[: -len(s)] for s in yaml_io.UNIT_SUFFIXES if head.endswith(s)), head)
        if "=" in item and "." not in item.partition("=")[0] and head not in run_keys and base not in run_keys:
            raise ConfigError(f"--set {item!r}: unknown config key {head!r}{config.did_you_mean(head, run_keys)} "
                              f"(config keys: {', '.join(sorted(run_keys))}; a tree override is NODE.key=value)")
        (mine if head in run_keys or base in run_keys else tree_side).append(item)
    if seed is not None:
        mine.append(f"seed={seed}")
    data = yaml_io.apply_overrides(raw, mine)
    cfg = config.build_located(RunConfig, data, marks=marks, file=p)
    task = task_dir / cfg.task
    if not task.is_file():
        raise ConfigError(f"{yaml_io.locate(marks, ('task',), p)}: task: {cfg.task!r} not found (looked for {task})")
    if cfg.faults is not None:  # a fault's trigger must name a node of this tree: checked now, not at install
        injection.validate(cfg.faults, {n.name for n in load_tree(task, tuple(tree_side)).iterate()}, str(p))
    return Loaded(cfg, p, task, tuple(tree_side), data, tuple(mine), marks)


def backend_settings(loaded: Loaded, gui: bool = False) -> dict[str, Any]:
    """The backend mapping with the run's seed as the scene seed (unless the config set one)."""
    settings = yaml_io.apply_overrides(dict(loaded.cfg.backend), [])
    scene = settings.setdefault("scene", {})
    if not isinstance(scene, dict):
        raise ConfigError(f"{loaded.path}: backend.scene: expected a mapping")
    scene.setdefault("seed", loaded.cfg.seed)
    if gui:
        settings["gui"] = True
    return settings


def _align_record() -> dict[str, Any] | None:
    """The last Align run's attribution (who found the hole, policy steps, local searches)."""
    bb = py_trees.blackboard.Blackboard
    return dict(bb.get(keys.ALIGN_ATTRIBUTION)) if bb.exists(keys.ALIGN_ATTRIBUTION) else None


def run_assembly(loaded: Loaded, *, gui: bool = False, log_path: Path | None = None,
                 display: Callable[[str], None] | None = None, models: dict[str, Any] | None = None,
                 system_hook: Callable[[Any], None] | None = None, console: Console | None = None,
                 timing: WallSplit | None = None) -> dict[str, Any]:
    """Run the task once; return the summary (see ``taskctl run --help``).

    ``console`` gets each tick's status changes (the compact console of ``taskctl run``).
    ``system_hook`` is called with the ACTIVE system before anything wraps its ``step``.
    ``timing`` gets the wall time of the run's parts (:mod:`taskctl.core.timing`): ``setup`` (the
    system's configure and activate; the tree's parts as :func:`~taskctl.run.loop.run_tree`
    says), ``safety`` (the monitor's checks every control cycle) and ``faults`` (the fault
    injector and the recovery counter).

    Raises :class:`Interrupted` (with the summary) when SIGTERM or SIGHUP stopped the run.
    """
    with signals.stop_on_signal() as stop:
        summary = _run(loaded, gui, log_path, display, models, system_hook, stop, console, timing)
    if stop.signum is not None:
        how = signals.name(stop.signum)
        if summary["reason"] == "stopped":  # else the tree had finished before the signal came
            summary.update(status="INTERRUPTED", reason=f"interrupted by {how}")
        rest = "at rest" if summary["at_rest"] else f"not yet at rest ({summary['final_joint_speed']} rad/s)"
        raise Interrupted(stop.signum, f"interrupted by {how}: the run was stopped and the arm halted, {rest}",
                          summary=summary)
    return summary


def _round(x: float | None) -> float | None:
    return None if x is None else round(x, 3)


def _run(loaded: Loaded, gui: bool, log_path: Path | None, display: Callable[[str], None] | None,
         models: dict[str, Any] | None, system_hook: Callable[[Any], None] | None,
         stop: signals.StopFlag, console: Console | None = None, timing: WallSplit | None = None) -> dict[str, Any]:
    cfg = loaded.cfg
    # a run starts from an empty blackboard: nothing from an earlier run or an evaluation's cell in
    # this process (eval paper's workers: a cell's grasp left /grasp/* keys that changed the next
    # pipeline run's grasp, 2.9 s -> 4.5 s, and what followed)
    py_trees.blackboard.Blackboard.clear()
    root = load_tree(loaded.task_path, loaded.tree_overrides)
    settings = backend_settings(loaded, gui)
    if cfg.faults is not None:
        settings = injection.apply_to_backend(cfg.faults, settings, str(loaded.path))
    try:
        system = registry.create(settings, str(loaded.path))
    except ConfigError as exc:  # a backend's own key: say where the run config (or its base) wrote it
        text, head = str(exc), f"{loaded.path}: "
        if not text.startswith(head) or not config.error_path(exc):
            raise
        place = yaml_io.locate(loaded.marks, ("backend", *config.error_path(exc)), loaded.path)
        raise ConfigError(place + ": " + text[len(head):]) from None
    prov = provenance(config_path=loaded.path, task_path=loaded.task_path, config_overrides=loaded.overrides,
                      tree_overrides=loaded.tree_overrides, root=root, backend=settings, system=system,
                      faults=config.to_dict(cfg.faults) if cfg.faults is not None else None)
    wall0 = time.perf_counter()
    try:
        with timing.part("setup") if timing is not None else nullcontext():
            system.configure()
            if isinstance(system, CollisionLimits):  # the robot's own reflex at the run's force limit
                system.set_collision_limits(cfg.safety.force_limit)
            system.activate()
        if system_hook is not None:
            system_hook(system)
        robot = RobotMotion(system, cfg.motion)
        models = models if models is not None else {}
        injector = injection.install(cfg.faults, system, root, models, str(loaded.path)) if cfg.faults else None
        counter = injection.RecoveryCounter(root)
        monitor = SafetyMonitor(cfg.safety, system, robot.tcp_pose) if cfg.safety.enabled else None
        hooks = [(h, "faults") for h in (injector and injector.on_step, counter.observe) if h]
        hooks += [(monitor.check, "safety")] if monitor is not None else []
        wrap_step(system, [timing.timed(h, part) if timing is not None else h for h, part in hooks])
        tick_log = TickLog(log_path, seed=cfg.seed, config=config.to_dict(cfg)) if log_path else None
        ended: dict[str, Any] = {}

        def outcome() -> dict[str, Any]:
            """What the run achieved, taken once as it ends (after a halt has settled): the
            summary and the log's end line (the page's outcome card) say the same."""
            truth = system.truth
            res: dict[str, Any] = {"lateral_error_mm": None, "seated": None, "meshed": None}
            if truth is not None:
                res = {"lateral_error_mm": round(truth.lateral_error() * 1e3, 4), "seated": bool(truth.seated()),
                       "meshed": bool(truth.meshed())}
            speed = float(np.max(np.abs(system.arm.read().velocity))) if system.state is State.ACTIVE else 0.0
            ended.update({
                "result": res,
                "wall_time_s": round(time.perf_counter() - wall0, 3),
                "recoveries": counter.count,
                "recovery_events": list(counter.events),
                "peak_force_n": round(monitor.peak_force, 3) if monitor is not None else None,
                "peak_contact_force_n": _round(monitor.peak_contact_force if monitor is not None else None),
                "faults": cfg.faults.active() if cfg.faults is not None else [],
                "fault_events": list(injector.events) if injector is not None else [],
                "final_joint_speed": round(speed, 5),  # rad/s, the fastest joint when the run ended
                "at_rest": speed < AT_REST_SPEED,
            })
            return ended

        result = run_tree(root, system, rate_hz=cfg.rate_hz, max_sim_time=cfg.max_sim_time, tick_log=tick_log,
                          display=display, setup_kwargs={"robot": robot, "models": models}, console=console,
                          events={"fault": injector.events if injector is not None else [], "recovery": counter.events},
                          stop_event=stop, seed=cfg.seed, timing=timing, outcome=outcome,
                          header={"run_config": str(loaded.path), "task": str(loaded.task_path), "provenance": prov})
        prov["methods"] = built_methods(root)  # from the nodes as they were set up: what ran
        got = ended or outcome()
        return {
            "status": result.status.name,
            "reason": result.reason,
            "seed": cfg.seed,
            "sim_time_s": round(result.sim_time, 4),
            "wall_time_s": got["wall_time_s"],
            "stages": [{"name": s.name, "status": s.status, "sim_time_s": round(s.sim_time_s, 4),
                        "start_s": s.start_s, "end_s": s.end_s} for s in result.stages],
            "result": got["result"],
            "align": _align_record(),
            "world": system.imperfections() if isinstance(system, CellImperfections) else
            {"world": prov["world"]["world"]},
            **{k: got[k] for k in ("recoveries", "recovery_events", "peak_force_n", "peak_contact_force_n", "faults",
                                   "fault_events", "final_joint_speed", "at_rest")},
            "provenance": prov,
            # the robot driver's own record of the run (the franka backend: libfranka faults, tracking,
            # the simulated robot's missed command packets), where the backend keeps one
            "driver_record": system.driver_record() if hasattr(system, "driver_record") else None,
        }
    finally:
        system.shutdown()
