"""``taskctl eval paper``: the paper's experiments, rerun in the physics sim.

What runs (all in the pybullet cell, the paper's "real world"):

- Stage 2 from the SAME ``--starts`` random start offsets (:func:`taskctl.training.trials.draw_starts`)
  for each method: spiral search, offline DQN / PPO (``models/policies/dqn|ppo``) and the
  policies fine-tuned in the sim (``models/policies/dqn_finetuned|ppo_finetuned``). Each
  trial is :meth:`AlignTrials.trial`: the grasped cell's snapshot restored, ApproachUntilForce
  from the start offset, then Align within the budget (50 s, the paper's). A method whose
  policy folder is missing is reported "not available" with the reason.
- The whole pipeline (``run_assembly`` on ``configs/gear_assembly.yaml``) over
  ``--pipeline-seeds`` seeds: success, sim time per stage (stage 1 = Return + Detect +
  ApproachUntilForce, stage 2 = Align + LowerTo + RotateToMesh), wall time.
- Optionally the same trials under perturbations of the cell (``--perturb NAME=VALUE``,
  repeatable; see :data:`~taskctl.evaluation.perturbations.PERTURBATIONS`) on the first ``--perturb-starts`` starts.

Determinism: a trial's outcome depends only on (method, start, trial seed): every trial starts
from the same simulation snapshot, the blackboard keys a trial reads are cleared first, the
backend's random generators and the perturbation's draws are seeded from the trial seed
(:func:`trial_seed`, shared by the methods: common random numbers), and torch runs on one
thread. So the result does not depend on the number of workers, nor on the order the
trials ran in.

Resumable: every finished run is appended at once to ``DIR/trials.jsonl`` (a header line with
the arguments first); a rerun with the same arguments skips what is there, a rerun with
different ones is an error unless ``--fresh``. Outputs: ``DIR/results.json``,
``DIR/report.md`` (our numbers beside the paper's) and PNG figures.

Modules: :mod:`.tasks` (the methods, :class:`PaperArgs`, the task list), :mod:`.executors`
(serial, process pool, Ray; the worker side), :mod:`.log` (the resumable trial log),
:mod:`.aggregate` (results.json), :mod:`.figures` (the PNGs), :mod:`.report` (report.md),
:mod:`.published` (the paper's numbers) and :mod:`.runner` (:func:`run_paper`, the whole run).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from taskctl.evaluation.paper.aggregate import aggregate
from taskctl.evaluation.paper.executors import run_task
from taskctl.evaluation.paper.figures import write_figures
from taskctl.evaluation.paper.log import open_log, record_key
from taskctl.evaluation.paper.published import PAPER
from taskctl.evaluation.paper.report import discussion, number, report_markdown
from taskctl.evaluation.paper.runner import run_paper
from taskctl.evaluation.paper.tasks import (
    LABELS,
    METHODS,
    PaperArgs,
    build_tasks,
    policy_id,
    trial_seed,
)
from taskctl.evaluation.perturbations import PERTURBATIONS, parse_perturbation

__all__ = ["LABELS", "METHODS", "PAPER", "PaperArgs", "aggregate", "build_tasks", "discussion", "open_log",
           "policy_id", "record_key", "report_markdown", "run_paper", "run_task", "trial_seed", "write_figures"]


# -- CLI -----------------------------------------------------------------------------------------


def add_parser(sub: Any) -> None:
    p = sub.add_parser("paper", help="the paper's experiments: all methods from the same starts, the whole pipeline",
                       description="Rerun the paper's experiments in the physics sim: success rate, run time (95 % "
                                   "intervals), traveling score for spiral search and the offline and fine-tuned "
                                   "DQN/PPO from the same random starts, the whole pipeline's time by stage, and "
                                   "optionally the same under perturbations. Resumable (DIR/trials.jsonl); writes "
                                   "DIR/results.json, DIR/report.md and PNG figures.")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--starts", type=int, default=100, help="random starts per method (default 100, the paper's)")
    p.add_argument("--seed", type=int, default=0, help="seed of the starts, the trial seeds and the pipeline seeds")
    p.add_argument("--workers", type=int, default=1, help="worker processes (local) or CPUs of a local Ray instance")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local: multiprocessing (spawn); ray: a Ray cluster (--ray-address) or a local instance")
    p.add_argument("--ray-address", default=None, help="Ray cluster address (default: start a local instance)")
    p.add_argument("--methods", nargs="+", choices=tuple(METHODS), default=list(METHODS))
    p.add_argument("--pipeline-seeds", type=int, default=20, help="whole-pipeline runs (0: none)")
    p.add_argument("--pipeline-config", default=PaperArgs.pipeline_config)
    p.add_argument("--pipeline-policy", default=None,
                   help="Align policy for the pipeline (default: models/policies/ppo_finetuned if present, else ppo)")
    p.add_argument("--budget-s", type=float, default=50.0, help="stage-2 time budget per trial (s, default 50)")
    p.add_argument("--perturb", action="append", default=[], metavar="NAME=VALUE",
                   help="repeatable; one of: " + "; ".join(f"{k}: {v}" for k, v in PERTURBATIONS.items()))
    p.add_argument("--perturb-starts", type=int, default=30, help="starts per method under each perturbation")
    p.add_argument("--max-trials", type=int, default=None, help="stop after this many new runs (resume later)")
    p.add_argument("--fresh", action="store_true", help="discard DIR/trials.jsonl and start over")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    pa = PaperArgs(starts=args.starts, seed=args.seed, methods=tuple(m for m in METHODS if m in args.methods),
                   pipeline_seeds=args.pipeline_seeds, pipeline_config=args.pipeline_config,
                   pipeline_policy=args.pipeline_policy, budget_s=args.budget_s,
                   perturb=tuple(parse_perturbation(p).key for p in args.perturb), perturb_starts=args.perturb_starts)
    res = run_paper(pa, args.out, workers=args.workers, backend=args.backend, ray_address=args.ray_address,
                    fresh=args.fresh, max_trials=args.max_trials, progress=not args.no_progress)
    for s in res["methods"].values():
        if s.get("n"):
            print(f"{s['label']:>15}: SR {s['success_rate'] * 100:5.1f} % of {s['n']}, time mean "
                  f"{s['time_s']['mean']:.2f} s, ATS12 {number(s['ats_12'])}, ATS {number(s['ats'])}")
        else:
            print(f"{s['label']:>15}: {s.get('reason', 'not run')}")
    pipe = res["pipeline"]
    if pipe.get("n"):
        print(f"{'pipeline':>15}: SR {pipe['success_rate'] * 100:.0f} % of {pipe['n']}, stages 1+2 "
              f"{pipe['assembly_s']['mean']:.2f} s, stage 1 {pipe['stage1_s']['mean']:.2f} s")
    r = res["runs"]
    print(f"{r['done']}/{r['total']} runs done ({r['this_call']} this call, {r['this_call_wall_s']:.0f} s); "
          f"report: {Path(args.out) / 'report.md'}")
    return 0
