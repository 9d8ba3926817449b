"""``taskctl eval align``: stage 2 from many starts, in the physics sim or the offline grid.

Physics sim (the paper's "real world"): the gear is grasped once and the simulation state
saved; each trial restores it, puts the gear over a start point (offset from the TRUE peg
axis, drawn uniformly over the grid region), descends until the contact force (the real
``ApproachUntilForce``) and runs the real ``Align`` behaviour within the paper's 50 s
budget. Success: the behaviour reports the drop and the simulator agrees the bore is on the
peg (its bore within the play of the axis, below the peg's top). Time: simulated seconds of the alignment. Path: the x/y set-points it visited, for the
traveling score T = L_traj / |P_target - P_start|.

Starts are drawn over the grid's x/y extent, but only where the gear can rest on the peg's
top (within ``reach`` of its axis): farther out the 20-tooth gear misses the peg entirely
and there is no stage 2 to evaluate (the corners of a 30 x 35 mm grid are up to 23 mm out).

Offline (``--offline``): the trained policy in the offline grid env from the same number
of uniformly drawn start cells (the paper's offline numbers).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import py_trees

from taskctl import keys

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
        from behaviors.grasp import Grasp, GraspParams
        from hw import registry
        from taskctl.motion.robot import RobotMotion
        from taskctl.runner import run_tree

        self.method, self.policy = method, policy
        self.align_overrides = dict(align_overrides or {})
        self.system = registry.create(backend or {"type": "pybullet"}, "eval align")
        self.system.configure()
        self.system.activate()
        self.robot = RobotMotion(self.system)
        self.models: dict[str, Any] = {}
        res = run_tree(Grasp("Grasp", GraspParams()), self.system, max_sim_time=20,
                       setup_kwargs={"robot": self.robot})
        if not res.success:
            raise RuntimeError(f"eval align: the gear could not be grasped ({res.reason})")
        self.snapshot = self.system.save_state()  # type: ignore[attr-defined]

    def close(self) -> None:
        self.system.shutdown()

    def approach(self, start_mm: tuple[float, float]) -> str | None:
        """Restore the grasped state, put the gear over the TRUE peg + ``start_mm`` (mm) and
        descend until the contact force (the real ``ApproachUntilForce``).

        Returns None when in contact (the blackboard holds the contact keys), else why not.
        """
        from behaviors.approach import ApproachParams, ApproachUntilForce
        from taskctl.runner import run_tree

        sys = self.system
        sys.restore_state(self.snapshot)  # type: ignore[attr-defined]
        truth = sys.truth
        assert truth is not None
        bb = py_trees.blackboard.Blackboard
        bb.set(keys.PEG_POSITION, truth.peg_top() + (start_mm[0] * 1e-3, start_mm[1] * 1e-3, 0.0))
        bb.set(keys.TOOL_YAW, 0.0)
        approach = ApproachUntilForce("ApproachUntilForce", ApproachParams())
        res = run_tree(approach, sys, max_sim_time=20, setup_kwargs={"robot": self.robot}, settle_s=0.0)
        return None if res.success else f"approach failed: {approach.feedback_message}"

    def trial(self, start_mm: tuple[float, float]) -> dict[str, Any]:
        from behaviors.align import Align, AlignParams
        from taskctl.config import build
        from taskctl.runner import run_tree
        from taskctl.tree import SimTimeout

        sys = self.system
        failed = self.approach(start_mm)
        if failed is not None:
            return {"start_mm": list(start_mm), "success": False, "time_s": BUDGET_S, "path_mm": [],
                    "note": failed}
        truth = sys.truth
        assert truth is not None
        peg = truth.peg_top()
        bb = py_trees.blackboard.Blackboard
        params = build(AlignParams, {"method": self.method, "policy": self.policy, **self.align_overrides},
                       source="eval align")
        align = Align("Align", params)
        root = SimTimeout("budget", align, duration=BUDGET_S)
        t0 = sys.now()
        res = run_tree(root, sys, max_sim_time=BUDGET_S + 1.0,
                       setup_kwargs={"robot": self.robot, "models": self.models}, settle_s=0.0)
        elapsed = sys.now() - t0
        path = bb.get(keys.ALIGN_PATH) if bb.exists(keys.ALIGN_PATH) else np.zeros((0, 2))
        path_mm = ((np.asarray(path) - peg[:2]) * 1e3).round(4).tolist() if len(path) else []
        ok = bool(res.success and truth.on_peg())  # type: ignore[attr-defined]
        return {"start_mm": [round(float(v), 4) for v in start_mm], "success": ok,
                "time_s": round(elapsed if ok else BUDGET_S, 4), "path_mm": path_mm,
                "note": align.feedback_message}


def summarise(method: str, trials: list[dict[str, Any]], extra: dict[str, Any] | None = None) -> dict[str, Any]:
    from taskctl.evaluation.metrics import Trial, ats, time_stats

    ts = [Trial(success=t["success"], path_xy=np.asarray(t["path_mm"]) if t["path_mm"] else np.zeros((0, 2)),
                time=t["time_s"]) for t in trials]
    good = [t for t in ts if t.success and len(t.path_xy) >= 2 and np.linalg.norm(t.path_xy[0]) > 1e-6]
    stats = time_stats([t["time_s"] for t in trials])
    return {"method": method, "starts": len(trials),
            "success_rate": round(sum(t["success"] for t in trials) / max(len(trials), 1), 4),
            "time_s": {k: (round(v, 4) if isinstance(v, float) else v) for k, v in stats.items()},
            "ats": None if not good else round(float(ats(good) or 0.0), 4), **(extra or {}), "trials": trials}


def eval_align_sim(method: str, starts: int, seed: int, policy: str | None = None,
                   progress: bool = True) -> dict[str, Any]:
    from tqdm import tqdm

    runner = AlignTrials(method, policy)
    try:
        wall0 = time.perf_counter()
        trials = [runner.trial(tuple(s)) for s in tqdm(draw_starts(starts, seed), desc=f"align {method}",
                                                       unit="trial", disable=not progress)]
        return summarise(method, trials, {"mode": "sim", "seed": seed, "wall_time_s": round(time.perf_counter() - wall0, 2)})
    finally:
        runner.close()


def eval_align_offline(method: str, starts: int, seed: int, policy: str | None, grid: str) -> dict[str, Any]:
    from taskctl.learning.evaluate import evaluate_offline
    from taskctl.learning.grid import load_grid
    from taskctl.learning.policy_io import load_policy
    from taskctl.models import resolve

    if method == "spiral":
        from taskctl.errors import ConfigError

        raise ConfigError("eval align --offline: the offline grid env evaluates policies (ppo, dqn), not spiral")
    g = load_grid(grid)
    pol = load_policy(resolve(policy or f"models/policies/{method}"))
    rng = np.random.default_rng(seed)
    cells = g.start_cells()
    pick = [cells[i] for i in rng.choice(len(cells), size=min(starts, len(cells)), replace=False)]
    res = evaluate_offline(pol, g, starts=pick)
    return {"method": method, "mode": "offline", "starts": len(pick), "seed": seed,
            "success_rate": res["success_rate"], "mean_steps": res["mean_steps"], "ats": res["ats"],
            "offline": {k: v for k, v in res.items() if k != "failed_starts"}}


def add_parser(sub: Any) -> None:
    p = sub.add_parser("align", help="stage 2 from many starts: success rate, time, traveling score",
                       description="Evaluate an alignment method (ppo, dqn, spiral) from random starts over the "
                                   "grid region, in the physics sim (default) or the offline grid env.")
    p.add_argument("--method", choices=("ppo", "dqn", "spiral"), required=True)
    p.add_argument("--policy", default=None, help="policy folder (default: the shipped one for the method)")
    p.add_argument("--starts", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--offline", action="store_true", help="evaluate in the offline grid env instead")
    p.add_argument("--grid", default="data/grid.npz", help="grid file for --offline")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from taskctl.errors import ConfigError
    from taskctl.io import write_json

    if args.starts < 1:
        raise ConfigError(f"--starts must be >= 1, got {args.starts}")
    if args.offline:
        res = eval_align_offline(args.method, args.starts, args.seed, args.policy, args.grid)
    else:
        res = eval_align_sim(args.method, args.starts, args.seed, args.policy, progress=not args.no_progress)
    t = res.get("time_s", {})
    print(f"{res['method']} ({res['mode']}): success {res['success_rate'] * 100:.1f} % of {res['starts']}, "
          + (f"time mean {t['mean']:.2f} s median {t['median']:.2f} s p95 {t['p95']:.2f} s, " if t else "")
          + f"ATS {res['ats'] if res['ats'] is None else round(res['ats'], 3)}")
    if args.json:
        write_json(args.json, res)
    return 0
