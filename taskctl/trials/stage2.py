"""Stage-2 trials in the physics sim: one cell grasped once, each trial from a saved state.

Used by ``taskctl eval align``, the paper's experiments and the sim env for fine-tuning.
Starts are drawn over the grid's x/y extent, but only where the gear can rest on the peg's
top (within ``reach`` of its axis): farther out the 20-tooth gear misses the peg entirely
and there is no stage 2 to evaluate (the corners of a 30 x 35 mm grid are up to 23 mm out).
"""

from __future__ import annotations

import math
import time
import zlib
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass
from typing import Any

import numpy as np
import py_trees

from behaviors.align import Align, AlignParams
from behaviors.approach import ApproachParams, ApproachUntilForce
from behaviors.detect import Detect
from behaviors.grasp import Grasp, GraspParams
from behaviors.move import Return
from hw import registry
from hw.capabilities import CellImperfections, SeededNoise, Snapshots, missing_capability
from hw.interface import GroundTruth, RobotSystem
from taskctl.bt.loader import load_tree
from taskctl.core import keys, yaml_io
from taskctl.core.clock import SimTimeout
from taskctl.core.config import build
from taskctl.core.errors import RunError
from taskctl.motion.robot import RobotMotion
from taskctl.run.assembly import load_run_config
from taskctl.run.loop import run_tree

#: s: the stage-2 time budget of one trial, the paper's (every evaluation's default, one place)
BUDGET_S = 50.0
GRID_X_MM = (-17.0, 17.0)
GRID_Y_MM = (-15.0, 14.0)


def draw_start(rng: np.random.Generator, reach_mm: float = 15.0) -> tuple[float, float]:
    """One start offset (mm) uniform over the grid region, 0.5 to ``reach_mm`` from the axis."""
    while True:
        x, y = float(rng.uniform(*GRID_X_MM)), float(rng.uniform(*GRID_Y_MM))
        if math.hypot(x, y) <= reach_mm and math.hypot(x, y) >= 0.5:
            return x, y


def cell_seed(seed: int, index: int, label: str = "") -> int:
    """The seed of trial ``index``'s cell: the scene seed its whole cell is built from (platform
    pose, fixture and calibration errors, noise streams), the same for every method and row of
    one evaluation (common random numbers). ``label`` (a perturbation's key, ``"pipeline"``)
    gives another family of cells. ``eval align`` and ``eval paper`` both draw through here."""
    words = [seed, index, 0xCE11] + ([zlib.crc32(label.encode())] if label else [])
    return int(np.random.SeedSequence(words).generate_state(1, dtype=np.uint32)[0]) & 0x7FFFFFFF  # a scene seed's range


def draw_starts(n: int, seed: int, reach_mm: float = 15.0) -> np.ndarray:
    """``n`` start offsets (mm) uniform over the grid region, within ``reach_mm`` of the axis."""
    rng = np.random.default_rng(seed)
    return np.array([draw_start(rng, reach_mm) for _ in range(n)]).reshape(n, 2)


class ToolPath(py_trees.behaviour.Behaviour):
    """Records the tool's MEASURED x/y (FK of the joint state) every tick; never finishes.

    Run beside Align in a parallel, it gives the path the robot actually travelled at the
    control rate: the policy's moves, every local search, the probing, all of it. The
    traveling score on it is the honest one (set-points leave out what the servo did).
    """

    def __init__(self, name: str = "ToolPath", phase: Callable[[], str] | None = None) -> None:
        super().__init__(name)
        self.points: list[tuple[float, float]] = []
        self.phases: list[str] = []  # what ``phase`` said at each point (empty without one)
        self._phase = phase
        self._robot: RobotMotion | None = None

    def setup(self, **kwargs: Any) -> None:
        self._robot = kwargs["robot"]

    def initialise(self) -> None:
        self.points, self.phases = [], []

    def update(self) -> py_trees.common.Status:
        assert self._robot is not None
        X = self._robot.tcp_pose()
        self.points.append((float(X[0, 3]), float(X[1, 3])))
        if self._phase is not None:
            self.phases.append(self._phase())
        return py_trees.common.Status.RUNNING

    def until_drop(self) -> list[tuple[float, float]]:
        """The points from the start to the last drop (the first point of the last ``probe``
        phase: the drop is detected, and probing begins, in the tick that point was taken; a
        drop off the peg's edge that Align recovered from, its probes and the move back are
        travel like any other); all without phases."""
        begins = [i for i, ph in enumerate(self.phases) if ph == "probe" and (i == 0 or self.phases[i - 1] != "probe")]
        return self.points[: begins[-1] + 1] if begins else self.points

    def travel_by_phase(self) -> dict[str, float]:
        """Measured travel (mm) per phase: each segment is credited to the phase at its end."""
        out: dict[str, float] = {}
        pts = np.asarray(self.points)
        if len(pts) < 2 or not self.phases:
            return out
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        for name, d in zip(self.phases[1:], seg, strict=True):
            out[name] = out.get(name, 0.0) + float(d)
        return {k: round(v * 1e3, 4) for k, v in out.items()}


#: A trial's stop condition: reads the simulator's truth each tick; a reason ends the trial as a failure.
StopCondition = Callable[[GroundTruth], str | None]


def slid_off(truth: GroundTruth) -> str | None:
    """The gear has left the peg top: it is more than 2 mm below the peg's top face and more than
    1 mm from its axis, i.e. beside the peg, not in the bore. A run without Align's recovery
    (policy only, the spiral: :attr:`Align.recovers`) cannot go on from there, so its trial can
    end at once instead of running out its budget; :meth:`AlignTrials.trial` does not watch a
    run that recovers. Scoring only: it reads the simulator's truth, which no behaviour may."""
    below = float(truth.peg_top()[2] - truth.gear_pose()[2, 3])
    lateral = truth.lateral_error()
    if below > 2e-3 and lateral > 1e-3:
        return (f"stopped: the gear slid off the peg top ({lateral * 1e3:.1f} mm from the axis, "
                f"{below * 1e3:.1f} mm below its top)")
    return None


class Watch(py_trees.behaviour.Behaviour):
    """RUNNING until ``stop`` gives a reason, then FAILURE with it: beside Align in a parallel, it
    ends the trial. Evaluation-side: the condition may read the simulator's truth."""

    def __init__(self, stop: StopCondition, truth: GroundTruth, name: str = "Watch") -> None:
        super().__init__(name)
        self._stop, self._truth = stop, truth
        self.reason: str | None = None

    def update(self) -> py_trees.common.Status:
        self.reason = self._stop(self._truth)
        if self.reason is None:
            return py_trees.common.Status.RUNNING
        self.feedback_message = self.reason
        return py_trees.common.Status.FAILURE


def measured_path_summary(points: list[tuple[float, float]], target_xy: np.ndarray,
                          spacing_m: float = 1e-4) -> dict[str, Any]:
    """Length, straight distance and traveling score of a measured path (mm), and the path
    itself in mm relative to ``target_xy``, thinned to points ``spacing_m`` apart (the length
    is of the full path)."""
    if len(points) < 2:
        return {"measured_path_mm": [], "measured_length_mm": 0.0, "measured_ats": None}
    rel = np.asarray(points) - np.asarray(target_xy, dtype=float)[:2]
    length = float(np.linalg.norm(np.diff(rel, axis=0), axis=1).sum())
    straight = float(np.linalg.norm(rel[0]))
    kept = [rel[0]]
    for q in rel[1:]:
        if np.linalg.norm(q - kept[-1]) >= spacing_m:
            kept.append(q)
    if not np.array_equal(kept[-1], rel[-1]):
        kept.append(rel[-1])
    return {"measured_path_mm": (np.asarray(kept) * 1e3).round(4).tolist(),
            "measured_length_mm": round(length * 1e3, 4),
            "measured_ats": round(length / straight, 4) if straight > 1e-9 else None}


class AlignTrials:
    """One simulated cell, grasped once; :meth:`trial` runs one start from the saved state."""

    def __init__(self, method: str, policy: str | None, backend: dict[str, Any] | None = None,
                 align_overrides: dict[str, Any] | None = None, source: str = "eval align") -> None:

        self.method, self.policy = method, policy
        self.align_overrides = dict(align_overrides or {})
        system = registry.create(backend or {"type": "pybullet"}, source)
        if not isinstance(system, Snapshots):
            raise missing_capability(system, Snapshots, "eval align (every trial starts from the grasped state)")
        self.system: RobotSystem = system
        self.snapshots: Snapshots = system  # the same system: its state saved after the grasp
        #: the cell's world (hw.capabilities.CellImperfections): how imperfect the simulated cell is
        self.imperfect: CellImperfections | None = system if isinstance(system, CellImperfections) else None
        self.world = self.imperfect.world if self.imperfect is not None else "ideal"
        self.system.configure()
        self.system.activate()
        self.robot = RobotMotion(self.system)
        self.models: dict[str, Any] = {}
        res = run_tree(Grasp("Grasp", GraspParams()), self.system, max_sim_time=20,
                       setup_kwargs={"robot": self.robot})
        if not res.success:
            raise RunError(f"eval align: the gear could not be grasped ({res.reason})")
        self.snapshot = self.snapshots.save_state()

    def close(self) -> None:
        self.system.shutdown()

    def approach(self, start_mm: tuple[float, float]) -> str | None:
        """Restore the grasped state, put the gear over the TRUE peg + ``start_mm`` (mm) and
        descend until the contact force (the real ``ApproachUntilForce``).

        Returns None when in contact (the blackboard holds the contact keys), else why not.
        """

        sys = self.system
        self.snapshots.restore_state(self.snapshot)
        truth = sys.truth
        assert truth is not None
        bb = py_trees.blackboard.Blackboard
        bb.set(keys.PEG_POSITION, truth.peg_top() + (start_mm[0] * 1e-3, start_mm[1] * 1e-3, 0.0))
        bb.set(keys.TOOL_YAW, 0.0)
        approach = ApproachUntilForce("ApproachUntilForce", ApproachParams())
        res = run_tree(approach, sys, max_sim_time=20, setup_kwargs={"robot": self.robot}, settle_s=0.0)
        return None if res.success else f"approach failed: {approach.feedback_message}"

    def trial(self, start_mm: tuple[float, float], budget_s: float = BUDGET_S,
              cell_seed: int | None = None, stop: StopCondition | None = None) -> dict[str, Any]:
        """Approach from ``start_mm`` and align within ``budget_s`` simulated seconds.

        ``cell_seed``: in a realistic cell, a re-calibrated cell for this trial (its own
        hand-eye residual and sensor-noise streams, drawn from the seed); the record says which.
        ``stop`` (e.g. :func:`slid_off`; not applied to a run that recovers from a slide off the
        peg's edge): checked every tick; its reason ends the trial as a failure at once
        (``stopped`` in the record says why, None when nothing stopped it; the time counts the
        full budget, as every failure's does).
        """
        cell: dict[str, Any] = {}
        if self.imperfect is not None and cell_seed is not None:
            self.imperfect.redraw(cell_seed)
            cell = self.imperfect.imperfections()

        failed = self.approach(start_mm)
        if failed is not None:
            return {"start_mm": list(start_mm), "success": False, "time_s": budget_s, "path_mm": [],
                    "note": failed, "found_by": None, "policy_steps": 0, "local_searches": 0, "reported": False}
        res = align_in_contact(self.system, self.robot, self.models, self.method, self.policy, self.align_overrides,
                               budget_s, stop)
        return {"start_mm": [round(float(v), 4) for v in start_mm], **res, **({"cell": cell} if cell else {})}


def align_in_contact(system: RobotSystem, robot: RobotMotion, models: dict[str, Any], method: str,
                     policy: str | None, overrides: dict[str, Any], budget_s: float,
                     stop: StopCondition | None) -> dict[str, Any]:
    """Align from where the approach left the gear (resting on the peg top) within ``budget_s``
    simulated seconds: the trial's verdict (Align's word and the simulator's), time, set-point
    and measured paths, and who found the hole. The simulator's truth scores; no behaviour reads it."""
    truth = system.truth
    assert truth is not None
    peg = truth.peg_top()
    bb = py_trees.blackboard.Blackboard
    params = build(AlignParams, {"method": method, "policy": policy, **overrides}, source="eval align")
    align = Align("Align", params)
    recorder = ToolPath(phase=lambda: align.phase.value)
    # a run that lifts the gear back onto the peg top (Align.recovers) is not stopped for sliding off
    watch = Watch(stop, truth) if stop is not None and not align.recovers else None
    both = py_trees.composites.Parallel(
        "Align+ToolPath", policy=py_trees.common.ParallelPolicy.SuccessOnSelected([align]),
        children=[align, recorder, *([watch] if watch is not None else [])])
    root = SimTimeout("budget", both, duration=budget_s)
    t0 = system.now()
    res = run_tree(root, system, max_sim_time=budget_s + 1.0,
                   setup_kwargs={"robot": robot, "models": models}, settle_s=0.0)
    elapsed = system.now() - t0
    path = bb.get(keys.ALIGN_PATH) if bb.exists(keys.ALIGN_PATH) else np.zeros((0, 2))
    path_mm = ((np.asarray(path) - peg[:2]) * 1e3).round(4).tolist() if len(path) else []
    ok = bool(res.success and truth.on_peg())
    # reported: Align's own word (its measured drop); success: and the simulator agrees
    return {"success": ok, "reported": bool(res.success),
            "time_s": round(elapsed if ok else budget_s, 4), "path_mm": path_mm,
            "note": align.feedback_message if watch is None or watch.reason is None else watch.reason,
            **({"stopped": watch.reason if watch is not None else None} if stop is not None else {}),
            **measured_path_summary(recorder.until_drop(), peg),
            "travel_mm_by_phase": recorder.travel_by_phase(), **align.attribution()}


#: The run config whose task file and cell a held-out trial follows up to its approach.
PIPELINE_CONFIG = "configs/gear_assembly.yaml"
#: The same pipeline in each physics engine (``eval align --backend``).
PIPELINE_CONFIGS = {"pybullet": PIPELINE_CONFIG, "mujoco": "configs/gear_assembly_mujoco.yaml"}


@dataclass(frozen=True)
class Stage1:
    """What a held-out trial takes from the pipeline: its cell (the run config's backend) and
    the parameters of the leaves that bring the gear to the peg (the first Grasp of its task
    tree, the Return after it, the Detect and the ApproachUntilForce after that)."""

    backend: dict[str, Any]
    grasp: Any
    view: Any
    detect: Any
    approach: Any

    @classmethod
    def from_run_config(cls, path: str = PIPELINE_CONFIG) -> Stage1:
        loaded = load_run_config(path)
        leaves = iter(loaded_leaves(load_tree(loaded.task_path, loaded.tree_overrides)))
        found: list[Any] = []
        for kind in (Grasp, Return, Detect, ApproachUntilForce):
            leaf = next((b for b in leaves if type(b) is kind), None)
            if leaf is None:
                raise RunError(f"{loaded.task_path}: the task tree has no {kind.__name__} after the "
                               f"{found[-1].__class__.__name__ if found else 'start'}: a held-out trial follows "
                               "the pipeline's Grasp, Return, Detect and ApproachUntilForce")
            found.append(leaf)
        backend = yaml_io.apply_overrides(dict(loaded.cfg.backend), [])
        return cls(backend, *(leaf.p for leaf in found))


def loaded_leaves(root: py_trees.behaviour.Behaviour) -> list[py_trees.behaviour.Behaviour]:
    """The tree's leaves in pre-order (the order a sequence would run them)."""
    return [b for b in root.iterate() if not b.children]


def _merged(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in top.items():
        out[k] = _merged(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


@dataclass
class _Prepared:
    """A held-out trial's cell after stage 1: the system, saved just before the approach, and
    what stage 1 left on the blackboard (or why it failed)."""

    system: RobotSystem
    robot: RobotMotion
    snapshot: object
    blackboard: dict[str, Any]
    cell: dict[str, Any]
    failed: str | None


class CellTrials:
    """Held-out stage-2 trials: each in a cell of its own, built from the trial's cell seed.

    A trial's cell is the pipeline's cell built with the cell seed as its scene seed (so the
    platform's pose on the bench and its yaw within the scene's ranges, the peg's position on the
    platform, the hand-eye residual and the sensors' noise streams are all that seed's). In it the
    pipeline's own Grasp, Return and Detect run once, and the state is saved. Each trial in that
    cell (one per method or row: common random numbers) restores the state, restarts the noise
    streams from the cell seed, puts the gear over the TRUE peg axis plus the start offset at the
    height of the cell's own depth estimate, and approaches and aligns as the pipeline does. So a
    trial's record depends on its (cell seed, start, method, settings) alone, never on which
    trials ran before it. Nothing else carries between cells but the loaded models.
    """

    def __init__(self, stage1: Stage1 | None = None, *, world: str = "realistic",
                 backend: dict[str, Any] | None = None, source: str = "eval align", keep: int = 2) -> None:
        self.stage1 = stage1 or Stage1.from_run_config()
        self.backend = _merged(self.stage1.backend, {**(backend or {}), "world": world})
        self.world, self.source, self.keep = world, source, keep
        self.models: dict[str, Any] = {}
        self._cells: dict[int, _Prepared] = {}
        self.built_s = 0.0  # wall seconds spent building cells and running their stage 1

    def settings(self, seed: int) -> dict[str, Any]:
        """The backend settings of the cell of ``seed``."""
        return _merged(self.backend, {"scene": {"seed": int(seed)}})

    def close(self) -> None:
        while self._cells:
            self._cells.pop(next(iter(self._cells))).system.shutdown()

    def prepared(self, seed: int) -> _Prepared:
        """The cell of ``seed`` after its stage 1 (built now, or kept from an earlier trial)."""
        if seed in self._cells:
            self._cells[seed] = self._cells.pop(seed)  # most recently used last
            return self._cells[seed]
        while len(self._cells) >= self.keep:
            self._cells.pop(next(iter(self._cells))).system.shutdown()
        t0 = time.perf_counter()
        system = registry.create(self.settings(seed), self.source)
        try:
            system.configure()
            system.activate()
            if not isinstance(system, Snapshots):
                raise missing_capability(system, Snapshots, "a held-out trial (each row restores its cell after stage 1)")
            robot = RobotMotion(system)
            cell, failed = self._stage1(system, robot, seed)
            bb = py_trees.blackboard.Blackboard
            ready = _Prepared(system, robot, system.save_state(), dict(bb.storage), cell, failed)
        except BaseException:
            system.shutdown()
            raise
        self._cells[seed] = ready
        self.built_s += time.perf_counter() - t0
        return ready

    def trial(self, method: str, policy: str | None, align_overrides: dict[str, Any],
              start_mm: tuple[float, float], seed: int, budget_s: float = BUDGET_S,
              stop: StopCondition | None = None,
              per_trial: Callable[[RobotSystem], Any] | None = None) -> dict[str, Any]:
        """One trial of ``method`` in the cell of ``seed``. ``per_trial(system)``: a context
        manager installed around the approach and the alignment (a perturbation's per-trial part)."""
        ready = self.prepared(seed)
        head = {"start_mm": [round(float(v), 4) for v in start_mm]}
        failure = {"success": False, "reported": False, "time_s": budget_s, "path_mm": [], "found_by": None,
                   "policy_steps": 0, "local_searches": 0, "stage1_failed": True, "cell": ready.cell}
        if ready.failed is not None:
            return {**head, **failure, "note": ready.failed}
        system = ready.system
        assert isinstance(system, Snapshots)
        system.restore_state(ready.snapshot)
        for device in (system.camera, system.ft):  # the noise streams from the cell's seed, whatever ran before
            if isinstance(device, SeededNoise):
                device.seed_noise([int(seed), 17])
        bb = py_trees.blackboard.Blackboard
        bb.clear()
        for key, value in ready.blackboard.items():
            bb.set(key, value)
        truth = system.truth
        assert truth is not None
        peg, est = truth.peg_top(), np.asarray(bb.get(keys.PEG_POSITION), dtype=float)
        bb.set(keys.PEG_POSITION, np.array([peg[0] + start_mm[0] * 1e-3, peg[1] + start_mm[1] * 1e-3, est[2]]))
        with per_trial(system) if per_trial is not None else nullcontext():
            approach = ApproachUntilForce("ApproachUntilForce", self.stage1.approach)
            res = run_tree(approach, system, max_sim_time=20, setup_kwargs={"robot": ready.robot}, settle_s=0.0)
            if not res.success:
                return {**head, **failure, "note": f"approach failed: {approach.feedback_message}"}
            out = align_in_contact(system, ready.robot, self.models, method, policy, align_overrides, budget_s, stop)
        return {**head, **out, "cell": ready.cell}

    def _stage1(self, system: RobotSystem, robot: RobotMotion, seed: int) -> tuple[dict[str, Any], str | None]:
        """Grasp, back to the viewing pose, detect (the pipeline's leaves), from an empty blackboard."""
        bb = py_trees.blackboard.Blackboard
        bb.clear()
        bb.set(keys.SEED, int(seed))
        s1 = self.stage1
        detect = py_trees.decorators.Retry("Detect", Detect("Detect", s1.detect), num_failures=3)
        seq = py_trees.composites.Sequence("Stage1", memory=True, children=[
            Grasp("Grasp", s1.grasp), Return("Return", s1.view), detect])
        res = run_tree(seq, system, max_sim_time=40.0, setup_kwargs={"robot": robot, "models": self.models})
        truth = system.truth
        assert truth is not None
        peg = truth.peg_top()
        cell: dict[str, Any] = {"scene_seed": int(seed), "peg_top_m": [round(float(v), 6) for v in peg]}
        if isinstance(system, CellImperfections):
            cell.update(system.imperfections())
        if not res.success:
            return cell, f"stage 1 failed before the approach: {res.reason}"
        est = np.asarray(bb.get(keys.PEG_POSITION), dtype=float)
        cell["peg_estimate_error_mm"] = [round(float(v), 3) for v in (est - peg) * 1e3]
        return cell, None
