"""``taskctl eval paper``: the paper's experiments, rerun in the physics sim.

What runs (all in the pybullet cell, the paper's "real world"; ``--world realistic``, the
default, or ``ideal``):

- Stage 2 from the SAME ``--starts`` random start offsets (:func:`taskctl.trials.stage2.draw_starts`)
  for each row: the spiral search and, for each policy (offline DQN / PPO, ``models/policies/dqn|ppo``,
  and the sim fine-tunes ``dqn_finetuned|ppo_finetuned``), a policy-only row (its offsets alone,
  ``AlignParams.local_search`` false: the paper's system) beside the assisted one (Align's local
  search when the policy stops). A fine-tune whose tensors equal its parent's gets no rows (the
  report says it kept the parent); a method whose policy folder is missing is "not available".
  Each trial is :meth:`AlignTrials.trial`: the grasped cell's snapshot restored, the cell
  re-calibrated from the trial seed, ApproachUntilForce from the start offset, then Align within
  the budget (50 s, the paper's); a trial whose gear slid off the peg top ends at once
  (:func:`~taskctl.trials.stage2.slid_off`). ``--set Align.KEY=VALUE`` changes Align's
  parameters everywhere.
- The whole pipeline (``run_assembly`` on ``configs/gear_assembly.yaml``) over
  ``--pipeline-seeds`` seeds: success, sim time per stage (stage 1 = Return + Detect +
  ApproachUntilForce, stage 2 = Align + LowerTo + RotateToMesh), Align's attribution, wall time.
- Optionally the same trials under perturbations of the cell (``--perturb NAME=VALUE``,
  repeatable; see :data:`~taskctl.evaluation.perturbations.PERTURBATIONS`) on the first ``--perturb-starts`` starts.

Every row: SR with its Wilson 95 % interval, time statistics, the traveling score on the
measured tool path (and on the set-points, second), and for the assisted rows who found the
hole (policy or local search), local searches per trial and their share of the travel.

Determinism: a trial's outcome depends only on (row, start, trial seed): every trial starts
from the same simulation snapshot, the blackboard keys a trial reads are cleared first, the
backend's random generators, the cell's calibration and the perturbation's draws are seeded
from the trial seed (:func:`trial_seed`, shared by the rows: common random numbers), and torch
runs on one thread. So the result does not depend on the number of workers, nor on the order
the trials ran in.

Resumable: every finished run is appended at once to ``DIR/trials.jsonl`` (a header line with
the arguments, world and policy-only switch included, first); a rerun with the same arguments
skips what is there, a rerun with different ones is an error unless ``--fresh``. Outputs:
``DIR/results.json``, ``DIR/report.md`` (our numbers beside the paper's) and PNG figures;
``taskctl eval paper-summary`` puts several worlds' results side by side.

Modules: :mod:`.tasks` (the methods and rows, :class:`PaperArgs`, the task list), :mod:`.executors`
(serial, process pool, Ray; the worker side), :mod:`.log` (the resumable trial log),
:mod:`.aggregate` (results.json), :mod:`.figures` (the PNGs), :mod:`.report` (report.md),
:mod:`.summary` (the worlds side by side), :mod:`.published` (the paper's numbers) and
:mod:`.runner` (:func:`run_paper`, the whole run). The command line is ``taskctl/commands/eval.py``.
"""

from __future__ import annotations

from taskctl.evaluation.paper.aggregate import aggregate
from taskctl.evaluation.paper.executors import run_task
from taskctl.evaluation.paper.figures import write_figures
from taskctl.evaluation.paper.log import open_log, record_key
from taskctl.evaluation.paper.published import PAPER
from taskctl.evaluation.paper.report import discussion, report_markdown
from taskctl.evaluation.paper.runner import run_paper
from taskctl.evaluation.paper.tasks import (
           LABELS,
           METHODS,
           PaperArgs,
           build_tasks,
           policy_id,
           trial_seed,
)

__all__ = ["LABELS", "METHODS", "PAPER", "PaperArgs", "aggregate", "build_tasks", "discussion", "open_log",
           "policy_id", "record_key", "report_markdown", "run_paper", "run_task", "trial_seed", "write_figures"]
