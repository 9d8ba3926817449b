"""A short rehearsal in the physics sim that an offline training run must pass before it stops.

The offline record cannot tell a policy that aligns in the live cell from one that dithers
a fraction of a millimetre off the axis there (docs/results/train_speed/ has the figures). A
screen asks the cell itself, as the paper's fine-tune asked the robot: the candidate policy, exported to a
scratch folder, runs the real ``Align`` behaviour policy only (no local search, the task's
step schedule) from ``starts`` seeded starts in the realistic cell, each in its own
re-calibrated cell, and passes when Align *reports* the drop from at least ``min_success``
of them. The decision reads the controller's own word (its measured drop), never the
simulator's truth; how many of those drops the simulator confirms on the peg is recorded
beside it, for the audit. The screen ends at the first start that makes the pass impossible.

The starts and cells come from ``seed`` (:data:`SCREEN_SEED_BASE` + the training seed by
default), a range apart from the seeds of the reported evaluations, so a screen never scores a
policy on the starts it is later reported on.
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from taskctl.core.config import nonnegative, positive
from taskctl.trials.stage2 import BUDGET_S, AlignTrials, cell_seed, draw_starts

__all__ = ["SCREEN_SEED_BASE", "ScreenParams", "SimScreen"]

#: The screen's default seed is this + the training seed (apart from every reported set).
SCREEN_SEED_BASE = 20_000


@dataclass(frozen=True, kw_only=True)
class ScreenParams:
    """The sim rehearsal of :mod:`taskctl.training.screen` (``starts: 0`` = none)."""

    starts: int = nonnegative(0)  # seeded starts per screen (0 = no screen: the offline rule alone)
    seed: int | None = None  # starts and re-calibrated cells; None = SCREEN_SEED_BASE + the training seed
    min_success: float = positive(1.0)  # of the starts Align must report aligned
    budget_s: float = positive(BUDGET_S)  # simulated s per start (the paper's 50 s)
    # m (YAML reach_mm): starts uniform over the grid region within this of the axis (eval
    # align's 15 mm); nearer starts reach the near-axis fine approach, where the offline record's
    # passes fail in the live cell, in fewer policy steps
    reach: float = positive(0.015)

    def validate(self) -> None:
        if self.min_success > 1.0:
            raise ValueError(f"screen.min_success must be <= 1, got {self.min_success}")
        if not 0.001 <= self.reach <= 0.015:  # starts lie 0.5 mm or more from the axis; the gear rests on the peg to 15 mm
            raise ValueError(f"screen.reach_mm must lie within [1, 15] mm, got {self.reach * 1e3:g}")

    def allowed_failures(self) -> int:
        """How many of ``starts`` may fail and the screen still pass."""
        return int(math.floor((1.0 - self.min_success) * self.starts + 1e-9))


class SimScreen:
    """One grasped realistic cell, kept for the run; :meth:`__call__` screens one candidate.

    ``method``: ``ppo`` or ``dqn``; ``align``: AlignParams keys (the task's step schedule), on
    top of policy-only; ``backend``: the cell (default the pybullet cell, realistic by default).
    """

    def __init__(self, params: ScreenParams, *, method: str, seed: int, align: dict[str, Any] | None = None,
                 backend: dict[str, Any] | None = None) -> None:
        if params.starts < 1:
            raise ValueError("SimScreen: screen.starts must be >= 1")
        self.params, self.method, self.seed = params, method, seed
        self.align = {**(align or {}), "local_search": False}
        self.backend = dict(backend or {"type": "pybullet"})
        self.starts = draw_starts(params.starts, seed, reach_mm=params.reach * 1e3)
        self._trials: AlignTrials | None = None
        self._scratch = tempfile.TemporaryDirectory(prefix="taskctl-screen-")
        self._count = 0

    def close(self) -> None:
        if self._trials is not None:
            self._trials.close()
            self._trials = None
        self._scratch.cleanup()

    def __call__(self, export: Callable[[Path], Any]) -> dict[str, Any]:
        """Screen the policy that ``export(folder)`` writes; returns the record (``passed`` says)."""
        t0 = time.perf_counter()
        self._count += 1
        folder = Path(self._scratch.name) / f"candidate{self._count}"
        folder.mkdir()
        export(folder)
        if self._trials is None:
            self._trials = AlignTrials(self.method, str(folder), backend=self.backend, align_overrides=self.align)
        runner = self._trials
        runner.policy = str(folder)
        runner.models.clear()  # the last candidate's weights: loaded afresh from this folder
        allowed = self.params.allowed_failures()
        aligned = confirmed = failed = 0
        for i, start in enumerate(self.starts):
            rec = runner.trial((float(start[0]), float(start[1])), budget_s=self.params.budget_s,
                               cell_seed=cell_seed(self.seed, i))
            if rec.get("reported"):
                aligned += 1
                confirmed += bool(rec["success"])
            else:
                failed += 1
                if failed > allowed:
                    break
        ran = aligned + failed
        return {"passed": failed <= allowed, "starts": len(self.starts), "ran": ran,
                "aligned": aligned, "confirmed_on_peg": confirmed, "seed": self.seed, "reach_mm": round(self.params.reach * 1e3, 3),
                "world": runner.world,
                "wall_s": round(time.perf_counter() - t0, 3)}
