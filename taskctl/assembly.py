"""One whole assembly: a run config -> backend + task tree -> the tick loop -> a summary.

A run config (``configs/gear_assembly.yaml``) names its task tree file, the backend and its
settings, the motion limits, the seed and the time budget. ``--set key=value`` overrides a
run-config key (``seed=3``, ``backend.scene.platform.yaw_range_deg=3``) or, when the first
part names a node of the tree, a parameter of that node (``Align.method=spiral``).

``base: FILE`` (relative to the config) starts from another run config and overlays this
file's keys on it, mapping by mapping (``configs/faults/*.yaml`` are the base run plus a
``faults:`` section). ``faults:`` injects run-time faults (:mod:`taskctl.faults`);
``safety:`` sets the limits enforced below the behaviours every control cycle
(:mod:`taskctl.safety`, on by default).

SIGTERM or SIGHUP during a run (:mod:`taskctl.signals`) stops the tree before its next tick;
the runner halts the arm and closes the tick log, and :func:`run_assembly` raises
:class:`~taskctl.errors.Interrupted` carrying the summary (status ``INTERRUPTED``).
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
from hw.capabilities import CellImperfections
from hw.interface import State
from taskctl import config, faults, keys, signals
from taskctl.config import nonnegative, positive
from taskctl.errors import ConfigError, Interrupted
from taskctl.faults import FaultsConfig
from taskctl.motion.robot import MotionConfig, RobotMotion
from taskctl.provenance import provenance
from taskctl.runner import AT_REST_SPEED, Console, run_tree
from taskctl.safety import SafetyConfig, SafetyMonitor, wrap_step
from taskctl.timing import WallSplit
from taskctl.tree import load_tree
from taskctl.treelog import TickLog

log = logging.getLogger("taskctl.assembly")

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


def _merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in top.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _load_raw(p: Path, stack: tuple[Path, ...] = ()) -> tuple[dict[str, Any], Path]:
    """The run config at ``p`` with its ``base:`` chain merged; the folder its ``task`` is relative to."""
    raw = config.load_yaml(p)
    if not isinstance(raw, dict):
        raise ConfigError(f"{p}: expected a mapping at the top level, got {type(raw).__name__}")
    if "base" not in raw:
        return raw, p.parent
    base = raw.pop("base")
    if not isinstance(base, str) or not base.strip():
        raise ConfigError(f"{p}: base: expected a run config file name relative to {p.name}, got {base!r}")
    bp = p.parent / base
    if not bp.is_file():
        raise ConfigError(f"{p}: base: {base!r} not found (looked for {bp})")
    if bp.resolve() in (*stack, p.resolve()):
        raise ConfigError(f"{p}: base: {base!r} includes itself; remove the cycle")
    braw, task_dir = _load_raw(bp, (*stack, p.resolve()))
    return _merge(braw, raw), p.parent if "task" in raw else task_dir


def load_run_config(path: str | Path, overrides: Sequence[str] = (), seed: int | None = None) -> Loaded:
    p = Path(path)
    raw, task_dir = _load_raw(p)
    run_keys = {f.name for f in dataclasses.fields(RunConfig)}
    mine: list[str] = []
    tree_side: list[str] = []
    for item in overrides:
        head = item.split("=", 1)[0].split(".", 1)[0].strip()
        base = next((head[: -len(s)] for s in config.UNIT_SUFFIXES if head.endswith(s)), head)
        if "=" in item and "." not in item.partition("=")[0] and head not in run_keys and base not in run_keys:
            raise ConfigError(f"--set {item!r}: unknown config key {head!r}{config.did_you_mean(head, run_keys)} "
                              f"(config keys: {', '.join(sorted(run_keys))}; a tree override is NODE.key=value)")
        (mine if head in run_keys or base in run_keys else tree_side).append(item)
    if seed is not None:
        mine.append(f"seed={seed}")
    data = config.apply_overrides(raw, mine)
    cfg = config.build(RunConfig, data, source=p)
    task = task_dir / cfg.task
    if not task.is_file():
        raise ConfigError(f"{p}: task: {cfg.task!r} not found (looked for {task})")
    if cfg.faults is not None:  # a fault's trigger must name a node of this tree: checked now, not at install
        faults.validate(cfg.faults, {n.name for n in load_tree(task, tuple(tree_side)).iterate()}, str(p))
    return Loaded(cfg, p, task, tuple(tree_side), data, tuple(mine))


def backend_settings(loaded: Loaded, gui: bool = False) -> dict[str, Any]:
    """The backend mapping with the run's seed as the scene seed (unless the config set one)."""
    settings = config.apply_overrides(dict(loaded.cfg.backend), [])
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
    ``timing`` gets the wall time of the run's parts (:mod:`taskctl.timing`): ``setup`` (the
    system's configure and activate; the tree's parts as :func:`~taskctl.runner.run_tree`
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
    prov = provenance(config_path=loaded.path, task_path=loaded.task_path, config_overrides=loaded.overrides,
                      tree_overrides=loaded.tree_overrides, root=root, backend=settings)
    if cfg.faults is not None:
        settings = faults.apply_to_backend(cfg.faults, settings, str(loaded.path))
    system = registry.create(settings, str(loaded.path))
    wall0 = time.perf_counter()
    try:
        with timing.part("setup") if timing is not None else nullcontext():
            system.configure()
            system.activate()
        if system_hook is not None:
            system_hook(system)
        robot = RobotMotion(system, cfg.motion)
        models = models if models is not None else {}
        injector = faults.install(cfg.faults, system, root, models, str(loaded.path)) if cfg.faults else None
        counter = faults.RecoveryCounter(root)
        monitor = SafetyMonitor(cfg.safety, system, robot.tcp_pose) if cfg.safety.enabled else None
        hooks = [(h, "faults") for h in (injector and injector.on_step, counter.observe) if h]
        hooks += [(monitor.check, "safety")] if monitor is not None else []
        wrap_step(system, [timing.timed(h, part) if timing is not None else h for h, part in hooks])
        tick_log = TickLog(log_path, seed=cfg.seed, config=config.to_dict(cfg)) if log_path else None
        result = run_tree(root, system, rate_hz=cfg.rate_hz, max_sim_time=cfg.max_sim_time, tick_log=tick_log,
                          display=display, setup_kwargs={"robot": robot, "models": models}, console=console,
                          events={"fault": injector.events if injector is not None else [], "recovery": counter.events},
                          stop_event=stop, seed=cfg.seed, timing=timing,
                          header={"run_config": str(loaded.path), "task": str(loaded.task_path), "provenance": prov})
        truth = system.truth
        outcome: dict[str, Any] = {"lateral_error_mm": None, "seated": None, "meshed": None}
        if truth is not None:
            outcome = {"lateral_error_mm": round(truth.lateral_error() * 1e3, 4), "seated": bool(truth.seated()),
                       "meshed": bool(truth.meshed())}
        speed = float(np.max(np.abs(system.arm.read().velocity))) if system.state is State.ACTIVE else 0.0
        return {
            "status": result.status.name,
            "reason": result.reason,
            "seed": cfg.seed,
            "sim_time_s": round(result.sim_time, 4),
            "wall_time_s": round(time.perf_counter() - wall0, 3),
            "stages": [{"name": s.name, "status": s.status, "sim_time_s": round(s.sim_time_s, 4),
                        "start_s": s.start_s, "end_s": s.end_s} for s in result.stages],
            "result": outcome,
            "align": _align_record(),
            "world": system.imperfections() if isinstance(system, CellImperfections) else {"world": "ideal"},
            "recoveries": counter.count,
            "recovery_events": counter.events,
            "peak_force_n": round(monitor.peak_force, 3) if monitor is not None else None,
            "peak_contact_force_n": _round(monitor.peak_contact_force if monitor is not None else None),
            "faults": cfg.faults.active() if cfg.faults is not None else [],
            "fault_events": injector.events if injector is not None else [],
            "final_joint_speed": round(speed, 5),  # rad/s, the fastest joint when the run ended
            "at_rest": speed < AT_REST_SPEED,
            "provenance": prov,
        }
    finally:
        system.shutdown()
