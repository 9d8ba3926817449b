"""What an evaluation runs: the methods, the arguments that define it, and its list of tasks.

A task is a JSON-able dict (``kind`` ``trial`` or ``pipeline``, method, perturbation, index,
start, seed, policy id): it goes to a worker process as it is and comes back, with its result,
as a record of the trial log.
"""

from __future__ import annotations

import hashlib
import shlex
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from taskctl.evaluation.perturbations import parse_perturbation
from taskctl.models import resolve
from taskctl.training.trials import draw_starts

#: Method name -> (Align method, policy folder or None).
METHODS: dict[str, tuple[str, str | None]] = {
    "spiral": ("spiral", None),
    "dqn": ("dqn", "models/policies/dqn"),
    "ppo": ("ppo", "models/policies/ppo"),
    "dqn_finetuned": ("dqn", "models/policies/dqn_finetuned"),
    "ppo_finetuned": ("ppo", "models/policies/ppo_finetuned"),
}
LABELS = {"spiral": "Spiral search", "dqn": "Offline DQN", "ppo": "Offline PPO",
          "dqn_finetuned": "Fine-tuned DQN", "ppo_finetuned": "Fine-tuned PPO"}


def trial_seed(seed: int, index: int, perturb: str = "") -> int:
    """The seed of trial ``index`` (shared by all methods: common random numbers)."""
    ss = np.random.SeedSequence([seed, index, zlib.crc32(perturb.encode())])
    return int(ss.generate_state(1, dtype=np.uint32)[0])


def policy_id(method: str) -> tuple[str | None, str | None]:
    """(sha256 prefix of the method's weights or "" for spiral, None) or (None, why it is unavailable)."""

    folder = METHODS[method][1]
    if folder is None:
        return "", None
    path = resolve(folder)
    if not path.is_dir():
        return None, f"policy folder {folder} does not exist ({path})"
    weights = sorted(path.glob("*.safetensors"))
    if not (path / "manifest.json").is_file() or not weights:
        return None, f"policy folder {path} has no manifest.json and *.safetensors weights"
    h = hashlib.sha256()
    for w in weights:
        h.update(w.read_bytes())
    return h.hexdigest()[:16], None


@dataclass(frozen=True, kw_only=True)
class PaperArgs:
    """What defines an evaluation (the trial log's header); workers, backend, out do not."""

    starts: int = 100
    seed: int = 0
    methods: tuple[str, ...] = tuple(METHODS)
    pipeline_seeds: int = 20
    pipeline_config: str = "configs/gear_assembly.yaml"
    pipeline_policy: str | None = None  # None: the fine-tuned PPO when it exists, else the offline PPO
    budget_s: float = 50.0
    perturb: tuple[str, ...] = ()
    perturb_starts: int = 30
    world: str = "realistic"  # the cell's world (hw.pybullet.world): "realistic" or "ideal"

    def header(self) -> dict[str, Any]:
        return {"starts": self.starts, "seed": self.seed, "methods": list(self.methods),
                "pipeline_seeds": self.pipeline_seeds, "pipeline_config": self.pipeline_config,
                "pipeline_policy": self.pipeline_policy, "budget_s": self.budget_s,
                "perturb": list(self.perturb), "perturb_starts": self.perturb_starts, "world": self.world}

    def command(self, out: str | Path, workers: int, backend: str) -> str:
        """The ``taskctl eval paper`` command line that reproduces (or resumes) this evaluation."""
        parts = ["taskctl", "eval", "paper", "--out", str(out), "--starts", str(self.starts), "--seed",
                 str(self.seed), "--workers", str(workers), "--backend", backend, "--methods", *self.methods,
                 "--pipeline-seeds", str(self.pipeline_seeds)]
        if self.pipeline_config != PaperArgs.pipeline_config:
            parts += ["--pipeline-config", self.pipeline_config]
        if self.pipeline_policy:
            parts += ["--pipeline-policy", self.pipeline_policy]
        if self.budget_s != 50.0:
            parts += ["--budget-s", f"{self.budget_s:g}"]
        for p in self.perturb:
            parts += ["--perturb", p]
        if self.perturb:
            parts += ["--perturb-starts", str(self.perturb_starts)]
        if self.world != PaperArgs.world:
            parts += ["--world", self.world]
        return " ".join(shlex.quote(p) for p in parts)


def pipeline_policy(args: PaperArgs) -> str:
    """The Align policy of the pipeline runs: the one asked for, else the fine-tuned PPO if present."""
    if args.pipeline_policy:
        return args.pipeline_policy
    return "models/policies/ppo_finetuned" if policy_id("ppo_finetuned")[0] is not None else "models/policies/ppo"


def build_tasks(args: PaperArgs, available: Mapping[str, str]) -> list[dict[str, Any]]:
    """Every run of the evaluation: the policies' trials, the pipeline runs among them, the spiral's last."""

    starts = draw_starts(args.starts, args.seed)
    tasks: list[dict[str, Any]] = []
    perturbs = [("", args.starts)] + [(parse_perturbation(p).key, min(args.perturb_starts, args.starts))
                                      for p in args.perturb]
    # the policies first, the spiral (whose failures use the whole budget) last: an interrupted
    # run keeps the cheap, informative rows, and a resume finishes the rest
    for method in sorted(available, key=lambda m: (m == "spiral", list(METHODS).index(m))):
        for perturb, n in perturbs:
            for i in range(n):
                tasks.append({"kind": "trial", "method": method, "perturb": perturb, "index": i,
                              "start_mm": [round(float(v), 6) for v in starts[i]],
                              "seed": trial_seed(args.seed, i, perturb), "budget_s": args.budget_s,
                              "policy_id": available[method], "world": args.world})
    if args.pipeline_seeds:
        pol = pipeline_policy(args)
        for i in range(args.pipeline_seeds):
            tasks.insert(min(len(tasks), i * 4), {  # spread among the long trials
                "kind": "pipeline", "method": "pipeline", "perturb": "", "index": i, "start_mm": None,
                "seed": args.seed + i, "config": args.pipeline_config, "policy": pol, "policy_id": pol,
                "world": args.world})
    return tasks
