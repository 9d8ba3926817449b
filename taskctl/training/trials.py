"""Stage-2 trials in the physics sim: one cell grasped once, each trial from a saved state.

Used by ``taskctl eval align``, the paper's experiments and the sim env for fine-tuning.
Starts are drawn over the grid's x/y extent, but only where the gear can rest on the peg's
top (within ``reach`` of its axis): farther out the 20-tooth gear misses the peg entirely
and there is no stage 2 to evaluate (the corners of a 30 x 35 mm grid are up to 23 mm out).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import py_trees

from behaviors.align import Align, AlignParams
from behaviors.approach import ApproachParams, ApproachUntilForce
from behaviors.grasp import Grasp, GraspParams
from hw import registry
from hw.capabilities import CellImperfections, Snapshots, missing_capability
from hw.interface import GroundTruth, RobotSystem
from taskctl import keys
from taskctl.clock import SimTimeout
from taskctl.config import build
from taskctl.errors import RunError
from taskctl.motion.robot import RobotMotion
from taskctl.runner import run_tree

BUDGET_S = 50.0
GRID_X_MM = (-17.0, 17.0)
GRID_Y_MM = (-15.0, 14.0)


def draw_start(rng: np.random.Generator, reach_mm: float = 15.0) -> tuple[float, float]:
    """One start offset (mm) uniform over the grid region, 0.5 to ``reach_mm`` from the axis."""
    while True:
        x, y = float(rng.uniform(*GRID_X_MM)), float(rng.uniform(*GRID_Y_MM))
        if math.hypot(x, y) <= reach_mm and math.hypot(x, y) >= 0.5:
            return x, y


def cell_seed(seed: int, index: int) -> int:
    """The seed of trial ``index``'s re-calibrated cell (the same for every method)."""
    return int(np.random.SeedSequence([seed, index, 0xCE11]).generate_state(1, dtype=np.uint32)[0])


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

        sys = self.system
        failed = self.approach(start_mm)
        if failed is not None:
            return {"start_mm": list(start_mm), "success": False, "time_s": budget_s, "path_mm": [],
                    "note": failed, "found_by": None, "policy_steps": 0, "local_searches": 0, "reported": False}
        truth = sys.truth
        assert truth is not None
        peg = truth.peg_top()
        bb = py_trees.blackboard.Blackboard
        params = build(AlignParams, {"method": self.method, "policy": self.policy, **self.align_overrides},
                       source="eval align")
        align = Align("Align", params)
        recorder = ToolPath(phase=lambda: align.phase.value)
        # a run that lifts the gear back onto the peg top (Align.recovers) is not stopped for sliding off
        watch = Watch(stop, truth) if stop is not None and not align.recovers else None
        both = py_trees.composites.Parallel(
            "Align+ToolPath", policy=py_trees.common.ParallelPolicy.SuccessOnSelected([align]),
            children=[align, recorder, *([watch] if watch is not None else [])])
        root = SimTimeout("budget", both, duration=budget_s)
        t0 = sys.now()
        res = run_tree(root, sys, max_sim_time=budget_s + 1.0,
                       setup_kwargs={"robot": self.robot, "models": self.models}, settle_s=0.0)
        elapsed = sys.now() - t0
        path = bb.get(keys.ALIGN_PATH) if bb.exists(keys.ALIGN_PATH) else np.zeros((0, 2))
        path_mm = ((np.asarray(path) - peg[:2]) * 1e3).round(4).tolist() if len(path) else []
        ok = bool(res.success and truth.on_peg())
        # reported: Align's own word (its measured drop); success: and the simulator agrees
        return {"start_mm": [round(float(v), 4) for v in start_mm], "success": ok, "reported": bool(res.success),
                "time_s": round(elapsed if ok else budget_s, 4), "path_mm": path_mm,
                "note": align.feedback_message if watch is None or watch.reason is None else watch.reason,
                **({"stopped": watch.reason if watch is not None else None} if stop is not None else {}), **measured_path_summary(recorder.until_drop(), peg),
                "travel_mm_by_phase": recorder.travel_by_phase(), **align.attribution(),
                **({"cell": cell} if cell else {})}
