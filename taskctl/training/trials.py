"""Stage-2 trials in the physics sim: one cell grasped once, each trial from a saved state.

Used by ``taskctl eval align``, the paper's experiments and the sim env for fine-tuning.
Starts are drawn over the grid's x/y extent, but only where the gear can rest on the peg's
top (within ``reach`` of its axis): farther out the 20-tooth gear misses the peg entirely
and there is no stage 2 to evaluate (the corners of a 30 x 35 mm grid are up to 23 mm out).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import py_trees

from behaviors.align import Align, AlignParams
from behaviors.approach import ApproachParams, ApproachUntilForce
from behaviors.grasp import Grasp, GraspParams
from hw import registry
from hw.capabilities import Snapshots, missing_capability
from hw.interface import RobotSystem
from taskctl import keys
from taskctl.clock import SimTimeout
from taskctl.config import build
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


def draw_starts(n: int, seed: int, reach_mm: float = 15.0) -> np.ndarray:
    """``n`` start offsets (mm) uniform over the grid region, within ``reach_mm`` of the axis."""
    rng = np.random.default_rng(seed)
    return np.array([draw_start(rng, reach_mm) for _ in range(n)]).reshape(n, 2)


class AlignTrials:
    """One simulated cell, grasped once; :meth:`trial` runs one start from the saved state."""

    def __init__(self, method: str, policy: str | None, backend: dict[str, Any] | None = None,
                 align_overrides: dict[str, Any] | None = None) -> None:

        self.method, self.policy = method, policy
        self.align_overrides = dict(align_overrides or {})
        system = registry.create(backend or {"type": "pybullet"}, "eval align")
        if not isinstance(system, Snapshots):
            raise missing_capability(system, Snapshots, "eval align (every trial starts from the grasped state)")
        self.system: RobotSystem = system
        self.snapshots: Snapshots = system  # the same system: its state saved after the grasp
        self.system.configure()
        self.system.activate()
        self.robot = RobotMotion(self.system)
        self.models: dict[str, Any] = {}
        res = run_tree(Grasp("Grasp", GraspParams()), self.system, max_sim_time=20,
                       setup_kwargs={"robot": self.robot})
        if not res.success:
            raise RuntimeError(f"eval align: the gear could not be grasped ({res.reason})")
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

    def trial(self, start_mm: tuple[float, float], budget_s: float = BUDGET_S) -> dict[str, Any]:
        """Approach from ``start_mm`` and align within ``budget_s`` simulated seconds."""

        sys = self.system
        failed = self.approach(start_mm)
        if failed is not None:
            return {"start_mm": list(start_mm), "success": False, "time_s": budget_s, "path_mm": [],
                    "note": failed}
        truth = sys.truth
        assert truth is not None
        peg = truth.peg_top()
        bb = py_trees.blackboard.Blackboard
        params = build(AlignParams, {"method": self.method, "policy": self.policy, **self.align_overrides},
                       source="eval align")
        align = Align("Align", params)
        root = SimTimeout("budget", align, duration=budget_s)
        t0 = sys.now()
        res = run_tree(root, sys, max_sim_time=budget_s + 1.0,
                       setup_kwargs={"robot": self.robot, "models": self.models}, settle_s=0.0)
        elapsed = sys.now() - t0
        path = bb.get(keys.ALIGN_PATH) if bb.exists(keys.ALIGN_PATH) else np.zeros((0, 2))
        path_mm = ((np.asarray(path) - peg[:2]) * 1e3).round(4).tolist() if len(path) else []
        ok = bool(res.success and truth.on_peg())
        return {"start_mm": [round(float(v), 4) for v in start_mm], "success": ok,
                "time_s": round(elapsed if ok else budget_s, 4), "path_mm": path_mm,
                "note": align.feedback_message}
