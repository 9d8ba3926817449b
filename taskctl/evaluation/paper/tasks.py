"""What an evaluation runs: the methods, the arguments that define it, and its list of tasks.

A task is a JSON-able dict (``kind`` ``trial`` or ``pipeline``, method, perturbation, index,
start, seed, policy id; a trial's ``align`` overrides): it goes to a worker process as it is and
comes back, with its result, as a record of the trial log. A trial's ``method`` is its report
row: ``ppo`` is PPO assisted by Align's local search, ``ppo_policy_only`` PPO alone.
"""

from __future__ import annotations

import hashlib
import shlex
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from safetensors import safe_open

from behaviors.align import Align
from taskctl.bt.loader import load_tree
from taskctl.core.errors import ConfigError
from taskctl.core.io import MAX_WEIGHTS_BYTES, open_regular
from taskctl.evaluation import methods
from taskctl.evaluation.align import node_overrides
from taskctl.evaluation.perturbations import parse_perturbation
from taskctl.models import resolve
from taskctl.run.assembly import load_run_config
from taskctl.trials.stage2 import BUDGET_S, PIPELINE_CONFIGS, cell_seed, draw_starts


def _methods() -> dict[str, tuple[str, str | None]]:
    """Method name -> (Align method, policy folder or None): the spiral and every shipped policy
    (:mod:`taskctl.evaluation.methods`: the same names as eval align's)."""
    out: dict[str, tuple[str, str | None]] = {}
    for name in methods.names():
        m = methods.resolve_method(name)
        out[name] = (m.align, m.policy)
    return out


#: Method name -> (Align method, policy folder or None).
METHODS: dict[str, tuple[str, str | None]] = _methods()
LABELS = {"spiral": "Spiral search", "dqn": "Offline DQN", "ppo": "Offline PPO",
          "dqn_finetuned": "Fine-tuned DQN", "ppo_finetuned": "Fine-tuned PPO",
          "dqn_touch": "Feeling DQN (image + wrench)", "ppo_touch": "Feeling PPO (image + wrench)",
          "ppo_touch_history": "Feeling PPO with a step history (image + wrench + its last step)"}
#: A fine-tuned method -> the method whose weights it started from.
PARENT = {"dqn_finetuned": "dqn", "ppo_finetuned": "ppo"}
#: The suffix of a policy's policy-only row: the network's own actions alone (no decoding, no
#: local search), the paper's system; the row without a suffix is the policy with its manifest's
#: decodings and Align's local search (the deployed stage 2).
POLICY_ONLY = "_policy_only"
#: The suffix of a policy's decoded row: its network with its manifest's decodings (step
#: schedule, revisit rule), no local search: what the decodings add, beside the raw row.
DECODED = "_decoded"


def manifest_decodings(method: str) -> tuple[str, ...]:
    """The decodings a method's policy manifest offers (none for the spiral)."""
    return methods.resolve_method(method).manifest_decoding if METHODS[method][1] is not None else ()


def row_method(row: str) -> str:
    """The method of a report row (``ppo_policy_only``, ``ppo_decoded`` -> ``ppo``)."""
    return row.removesuffix(POLICY_ONLY).removesuffix(DECODED)


def is_policy_only(row: str) -> bool:
    """Whether a row runs without Align's local search (the raw and the decoded rows)."""
    return row.endswith(POLICY_ONLY) or row.endswith(DECODED)


def is_raw(row: str) -> bool:
    """Whether a row is the network alone (no decoding, no local search)."""
    return row.endswith(POLICY_ONLY)


def row_label(row: str) -> str:
    """``Offline PPO, policy only`` / ``..., policy + schedule`` / ``... + schedule + local search`` /
    ``Spiral search``."""
    m = row_method(row)
    if METHODS[m][1] is None:
        return LABELS[m]
    dec = "".join(f" + {d}" for d in manifest_decodings(m))
    if is_raw(row):
        return LABELS[m] + ", policy only"
    if row.endswith(DECODED):
        return LABELS[m] + ", policy" + dec
    return LABELS[m] + dec + " + local search"


def trial_seed(seed: int, index: int, perturb: str = "") -> int:
    """The seed of trial ``index``'s held-out cell (shared by all rows: common random numbers):
    eval align's :func:`~taskctl.trials.stage2.cell_seed`, so both give the same trial."""
    return cell_seed(seed, index, perturb)


def pipeline_seed(seed: int, index: int) -> int:
    """The run seed (and so the scene seed) of whole run ``index``: cells never trained on."""
    return cell_seed(seed, index, "pipeline")


def tensors_digest(path: Path) -> str:
    """sha256 prefix of the tensors in a safetensors file: names, dtypes, shapes and values in
    name order. Not of the file: its JSON header's order is not fixed, so equal weights can
    be different files."""
    h = hashlib.sha256()
    with safe_open(str(path), framework="numpy") as f:
        for name in sorted(f.keys()):
            t = np.ascontiguousarray(f.get_tensor(name))
            h.update(f"{name}:{t.dtype.str}:{t.shape};".encode())
            h.update(t.tobytes())
    return h.hexdigest()[:16]


def policy_id(method: str) -> tuple[str | None, str | None]:
    """(digest of the method's tensors or "" for spiral, None) or (None, why it is unavailable)."""

    folder = METHODS[method][1]
    if folder is None:
        return "", None
    path = resolve(folder)
    if not path.is_dir():
        return None, f"policy folder {folder} does not exist ({path})"
    weights = sorted(path.glob("*.safetensors"))
    if not (path / "manifest.json").is_file() or not weights:
        return None, f"policy folder {path} has no manifest.json and *.safetensors weights"
    for w in weights:  # a FIFO or a device as weights would block or never end in safe_open
        try:
            open_regular(w, MAX_WEIGHTS_BYTES, "policy weights file").close()
        except ConfigError as exc:
            return None, str(exc)
    return "+".join(tensors_digest(w) for w in weights), None


def kept_parent(available: Mapping[str, str]) -> dict[str, str]:
    """Fine-tuned method -> its parent, where both are available and their tensors are equal
    (the fine-tune found nothing better and kept the parent): it would rerun the parent's trials."""
    return {m: parent for m, parent in PARENT.items()
            if m in available and parent in available and available[m] == available[parent]}


#: ``taskctl eval paper --quick``: every row of the default evaluation on fewer starts, and fewer
#: whole-pipeline runs, for a check of a change: under 5 minutes with 2 workers on an idle 2-core
#: machine (projected from the committed full run's per-run wall times, docs/results/realistic, and
#: the held-out cells' build and stage-1 time measured in docs/results/heldout_7301; the test that
#: checks the sizes repeats the projection). The default stays the paper's 100 starts.
QUICK: dict[str, int] = {"starts": 12, "pipeline_seeds": 4, "perturb_starts": 6}
#: The wall-time budget the quick sizes are chosen for (s, 2 workers, idle machine).
QUICK_BUDGET_S = 300.0
QUICK_WORKERS = 2


@dataclass(frozen=True, kw_only=True)
class PaperArgs:
    """What defines an evaluation (the trial log's header); workers, backend, out do not."""

    starts: int = 100
    seed: int = 0
    methods: tuple[str, ...] = tuple(METHODS)
    pipeline_seeds: int = 20
    pipeline_config: str = "configs/gear_assembly.yaml"
    pipeline_policy: str | None = None  # None: the policy the task file's Align node names
    budget_s: float = BUDGET_S
    perturb: tuple[str, ...] = ()
    perturb_starts: int = 30
    world: str = "realistic"  # the cell's world (hw.pybullet.world): "realistic" or "ideal"
    policy_only: bool = True  # each policy also policy-only (no local search), beside the assisted row
    align_set: tuple[str, ...] = ()  # Align.KEY=VALUE overrides, for every trial and pipeline run
    engine: str = "pybullet"  # the physics engine of the trials' cells (training.trials.PIPELINE_CONFIGS)

    def header(self) -> dict[str, Any]:
        return {"starts": self.starts, "seed": self.seed, "methods": list(self.methods),
                "pipeline_seeds": self.pipeline_seeds, "pipeline_config": self.pipeline_config,
                "pipeline_policy": self.pipeline_policy, "budget_s": self.budget_s,
                "perturb": list(self.perturb), "perturb_starts": self.perturb_starts, "world": self.world,
                "policy_only": self.policy_only, "align_set": list(self.align_set)} | (
                    {"engine": self.engine} if self.engine != "pybullet" else {})  # pybullet's logs resume as before

    def rows(self) -> list[str]:
        """The report's rows in its order: for each policy its policy-only row (when asked for)
        first and the assisted one after it, the spiral last."""
        out: list[str] = []
        for m in sorted(self.methods, key=lambda m: (METHODS[m][1] is None, list(METHODS).index(m))):
            if self.policy_only and METHODS[m][1] is not None:
                out.append(m + POLICY_ONLY)
                if manifest_decodings(m):
                    out.append(m + DECODED)
            out.append(m)
        return out

    def align_overrides(self, row: str) -> dict[str, Any]:
        """The AlignParams overrides of a row's trials: the raw row none, the decoded and the
        assisted rows the manifest's decodings (``decode``), the raw and decoded rows no local
        search; then ``--set``."""
        out: dict[str, Any] = {}
        decode = manifest_decodings(row_method(row))
        if decode and not is_raw(row):
            out["decode"] = list(decode)
        if is_policy_only(row):
            out["local_search"] = False
        return {**out, **node_overrides(self.align_set)}

    def command(self, out: str | Path, workers: int, backend: str) -> str:
        """The ``taskctl eval paper`` command line that reproduces (or resumes) this evaluation."""
        parts = ["taskctl", "eval", "paper", "--out", str(out), "--starts", str(self.starts), "--seed",
                 str(self.seed), "--workers", str(workers), "--executor", backend, "--methods", *self.methods,
                 "--pipeline-seeds", str(self.pipeline_seeds)]
        if self.engine != "pybullet":
            parts += ["--backend", self.engine]
        if self.pipeline_config != PIPELINE_CONFIGS[self.engine]:
            parts += ["--pipeline-config", self.pipeline_config]
        if self.pipeline_policy:
            parts += ["--pipeline-policy", self.pipeline_policy]
        if self.budget_s != BUDGET_S:
            parts += ["--budget-s", f"{self.budget_s:g}"]
        for p in self.perturb:
            parts += ["--perturb", p]
        if self.perturb:
            parts += ["--perturb-starts", str(self.perturb_starts)]
        if self.world != PaperArgs.world:
            parts += ["--world", self.world]
        if not self.policy_only:
            parts += ["--no-policy-only"]
        for item in self.align_set:
            parts += ["--set", item]
        return " ".join(shlex.quote(p) for p in parts)


def pipeline_policy(args: PaperArgs) -> str:
    """The Align policy of the pipeline runs: the one asked for, else the task file's own (with
    the evaluation's ``--set Align.KEY=VALUE``, which the runs apply too)."""
    if args.pipeline_policy:
        return args.pipeline_policy
    return task_align_policy(args.pipeline_config, args.align_set)


def task_align_policy(config_path: str | Path, overrides: Sequence[str] = ()) -> str:
    """The policy folder the run config's tree (with ``overrides``) gives its first
    policy-driven Align node."""
    loaded = load_run_config(config_path, overrides)
    for node in load_tree(loaded.task_path, loaded.tree_overrides).iterate():
        if isinstance(node, Align) and node.p.method != "spiral":
            return node.p.policy or f"models/policies/{node.p.method}"
    raise ConfigError(f"{config_path}: the task tree has no policy-driven Align node "
                      f"(give the pipeline's policy with --pipeline-policy)")


def build_tasks(args: PaperArgs, available: Mapping[str, str]) -> list[dict[str, Any]]:
    """Every run of the evaluation: the policies' trials (rows of the methods in ``available``),
    the pipeline runs among them, the spiral's last."""

    starts = draw_starts(args.starts, args.seed)
    tasks: list[dict[str, Any]] = []
    perturbs = [("", args.starts)] + [(parse_perturbation(p).key, min(args.perturb_starts, args.starts))
                                      for p in args.perturb]
    # the policies first, the spiral (whose failures use the whole budget) last: an interrupted
    # run keeps the cheap, informative rows, and a resume finishes the rest
    for row in (r for r in args.rows() if row_method(r) in available):
        for perturb, n in perturbs:
            for i in range(n):
                tasks.append({"kind": "trial", "method": row, "perturb": perturb, "index": i,
                              "start_mm": [round(float(v), 6) for v in starts[i]],
                              "seed": trial_seed(args.seed, i, perturb), "budget_s": args.budget_s,
                              "policy_id": available[row_method(row)], "world": args.world, "engine": args.engine,
                              "align": args.align_overrides(row)})
    if args.pipeline_seeds:
        pol = pipeline_policy(args)
        for i in range(args.pipeline_seeds):
            tasks.insert(min(len(tasks), i * 4), {  # spread among the long trials
                "kind": "pipeline", "method": "pipeline", "perturb": "", "index": i, "start_mm": None,
                "seed": pipeline_seed(args.seed, i), "config": args.pipeline_config, "policy": pol, "policy_id": pol,
                "world": args.world, "align_set": list(args.align_set)})
    return tasks
