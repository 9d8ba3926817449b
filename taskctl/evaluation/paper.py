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
  repeatable; see :data:`PERTURBATIONS`) on the first ``--perturb-starts`` starts.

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
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import math
import os
import shlex
import time
import zlib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hw.capabilities import SeededNoise
from taskctl import keys
from taskctl.assembly import load_run_config, run_assembly
from taskctl.errors import ConfigError
from taskctl.evaluation.align import summarise
from taskctl.evaluation.perturbations import PERTURBATIONS, Perturbation, parse_perturbation
from taskctl.io import atomic_write_bytes, atomic_write_text, write_json
from taskctl.metrics import ats, time_stats
from taskctl.models import resolve
from taskctl.training.trials import GRID_X_MM, GRID_Y_MM, AlignTrials, draw_starts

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
COLOURS = {"spiral": "tab:gray", "dqn": "tab:orange", "ppo": "tab:blue", "dqn_finetuned": "tab:red",
           "ppo_finetuned": "tab:green"}

#: The paper's reported numbers (Experiments section).
PAPER: dict[str, Any] = {
    "success_rate": {"spiral": 0.19, "dqn": 0.90, "ppo": 1.00, "dqn_finetuned": 1.00},
    "time_s": {"ppo_finetuned": 6.0, "dqn_finetuned": 14.0},  # stage 2, "approximately" / "on average"
    "ats_12": {"ppo_finetuned": 1.3, "dqn_finetuned": 2.0, "spiral": 29.9},  # spiral: its 4 successes of 12
    "pipeline_s": 15.0,  # the two-stage assembly with the fine-tuned PPO
    "stage1_s": 9.0,
    "starts": 100,
    "budget_s": 50.0,
}

STAGE1 = ("Return", "Detect", "ApproachUntilForce")
STAGE2 = ("Align", "LowerTo", "RotateToMesh")
PEG_RADIUS_MM = 4.85
TRAJ_STARTS = 12
#: Blackboard keys a trial reads or writes: cleared before each trial so none leaks from the last.
_TRIAL_KEYS = ("ALIGN_PATH", "ALIGN_TIME", "ALIGN_STEPS", "CONTACT_HEIGHT", "PEG_TOP_Z")

# -- tasks and the worker side -------------------------------------------------------------------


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


_CELLS: dict[tuple[str, str], Any] = {}  # per worker process: (method, backend key) -> AlignTrials
_MAX_CELLS = 6


def _cell(method: str, pert: Perturbation | None) -> Any:
    """This process's AlignTrials for the method (and scene perturbation), built once and kept."""

    backend = pert.backend() if pert is not None else {}
    key = (method, json.dumps(backend, sort_keys=True))
    if key in _CELLS:
        _CELLS[key] = _CELLS.pop(key)  # most recently used last
        return _CELLS[key]
    while len(_CELLS) >= _MAX_CELLS:
        _CELLS.pop(next(iter(_CELLS))).close()
    align_method, folder = METHODS[method]
    _CELLS[key] = AlignTrials(align_method, folder, backend={"type": "pybullet", **backend})
    return _CELLS[key]


def _one_thread() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import torch

    torch.set_num_threads(1)


def run_task(task: Mapping[str, Any]) -> dict[str, Any]:
    """Run one task (an align trial or a pipeline run) in this process; return its JSON record."""
    _one_thread()
    wall0 = time.perf_counter()
    if task["kind"] == "pipeline":
        result = _pipeline_run(task)
    else:
        result = _align_trial(task)
    result["wall_s"] = round(time.perf_counter() - wall0, 3)
    return {k: task[k] for k in ("kind", "method", "perturb", "index", "start_mm", "seed", "policy_id")} | {
        "result": result}


def _align_trial(task: Mapping[str, Any]) -> dict[str, Any]:
    import py_trees


    pert = parse_perturbation(task["perturb"]) if task["perturb"] else None
    cell = _cell(task["method"], pert)
    bb = py_trees.blackboard.Blackboard
    for name in _TRIAL_KEYS:
        k = getattr(keys, name)
        if bb.exists(k):
            bb.unset(k)
    seed = int(task["seed"])
    cam = cell.system.camera
    if isinstance(cam, SeededNoise):  # image noise (when configured) from the trial's seed, not the trial order
        cam.seed_noise([seed, 17])
    undo = pert.install(cell.system, np.random.default_rng([seed, 23])) if pert is not None else (lambda: None)
    try:
        res = cell.trial(tuple(task["start_mm"]), float(task["budget_s"]))
    finally:
        undo()
    res.pop("start_mm", None)
    return dict(res)


def _pipeline_run(task: Mapping[str, Any]) -> dict[str, Any]:

    overrides = [f"Align.policy={task['policy']}"] if task.get("policy") else []
    summary = run_assembly(load_run_config(task["config"], overrides, seed=int(task["seed"])))
    stages = {s["name"]: s["sim_time_s"] for s in summary["stages"]}
    s1 = sum(stages.get(n, 0.0) for n in STAGE1)
    s2 = sum(stages.get(n, 0.0) for n in STAGE2)
    ok = summary["status"] == "SUCCESS" and bool(summary["result"].get("meshed"))
    return {"success": ok, "status": summary["status"], "reason": summary["reason"],
            "sim_time_s": summary["sim_time_s"], "assembly_s": round(s1 + s2, 4), "stage1_s": round(s1, 4),
            "stage2_s": round(s2, 4), "stages": stages, "sim_wall_s": summary["wall_time_s"],
            "result": summary["result"]}


# -- executors --------------------------------------------------------------------------------


def _execute_serial(tasks: Sequence[dict[str, Any]]) -> Iterator[dict[str, Any]]:
    for t in tasks:
        yield run_task(t)


def _execute_pool(tasks: Sequence[dict[str, Any]], workers: int) -> Iterator[dict[str, Any]]:
    import multiprocessing as mp

    os.environ.setdefault("OMP_NUM_THREADS", "1")  # inherited by the spawned workers
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    ctx = mp.get_context("spawn")
    pool = ctx.Pool(workers)
    try:
        yield from pool.imap_unordered(run_task, tasks, chunksize=1)
        pool.close()
    finally:
        pool.terminate()
        pool.join()


def _execute_ray(tasks: Sequence[dict[str, Any]], workers: int, address: str | None) -> Iterator[dict[str, Any]]:
    try:
        import ray
    except ModuleNotFoundError:
        raise ConfigError("--backend ray needs Ray: pip install 'taskctl[ray]' (or pip install 'ray>=2.9')") from None
    started = not ray.is_initialized()
    if started:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:  # a local instance with one CPU per worker
            os.environ.setdefault("OMP_NUM_THREADS", "1")  # inherited by the local raylet's workers
            os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    remote = ray.remote(num_cpus=1)(run_task)
    pending = [remote.remote(t) for t in tasks]
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


# -- the trial log ------------------------------------------------------------------------------


def _record_key(rec: Mapping[str, Any]) -> tuple[str, str, str, int]:
    return (rec["kind"], rec["method"], rec["perturb"], int(rec["index"]))


def open_log(path: Path, header: dict[str, Any], fresh: bool) -> dict[tuple[str, str, str, int], dict[str, Any]]:
    """Records already in ``path`` (its header must equal ``header``); start the file when new or ``fresh``.

    A torn last line (a run killed while writing) is dropped from the file.
    """

    line0 = json.dumps({"header": header}, sort_keys=True) + "\n"
    if fresh or not path.exists():
        atomic_write_text(path, line0)
        return {}
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    try:
        old = json.loads(lines[0])["header"] if lines else None
    except (json.JSONDecodeError, KeyError, TypeError):
        old = None
    if old is None:
        raise ConfigError(f"{path}: not a trial log of `taskctl eval paper` (no header line); pass --fresh to start over")
    if old != header:
        diff = sorted(k for k in set(old) | set(header) if old.get(k) != header.get(k))
        raise ConfigError(f"{path} was written with other arguments ({', '.join(f'{k}: {old.get(k)!r} now {header.get(k)!r}' for k in diff)}); "
                          "rerun with the same arguments to resume, use another --out, or pass --fresh to discard it")
    done: dict[tuple[str, str, str, int], dict[str, Any]] = {}
    good = [lines[0]]
    for ln in lines[1:]:
        try:
            rec = json.loads(ln)
            done[_record_key(rec)] = rec
            good.append(ln if ln.endswith("\n") else ln + "\n")
        except (json.JSONDecodeError, KeyError, TypeError):
            break  # torn write: this and anything after it is rerun
    if len(good) != len(lines) or not lines[-1].endswith("\n"):
        atomic_write_text(path, "".join(good))
    return done


# -- the run --------------------------------------------------------------------------------------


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

    def header(self) -> dict[str, Any]:
        return {"starts": self.starts, "seed": self.seed, "methods": list(self.methods),
                "pipeline_seeds": self.pipeline_seeds, "pipeline_config": self.pipeline_config,
                "pipeline_policy": self.pipeline_policy, "budget_s": self.budget_s,
                "perturb": list(self.perturb), "perturb_starts": self.perturb_starts}

    def command(self, out: str | Path, workers: int, backend: str) -> str:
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
        return " ".join(shlex.quote(p) for p in parts)


def pipeline_policy(args: PaperArgs) -> str:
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
                              "policy_id": available[method]})
    if args.pipeline_seeds:
        pol = pipeline_policy(args)
        for i in range(args.pipeline_seeds):
            tasks.insert(min(len(tasks), i * 4), {  # spread among the long trials
                "kind": "pipeline", "method": "pipeline", "perturb": "", "index": i, "start_mm": None,
                "seed": args.seed + i, "config": args.pipeline_config, "policy": pol, "policy_id": pol})
    return tasks


def run_paper(args: PaperArgs, out: str | Path, *, workers: int = 1, backend: str = "local",
              ray_address: str | None = None, fresh: bool = False, max_trials: int | None = None,
              progress: bool = True, figures: bool = True) -> dict[str, Any]:
    """Run (or resume) the evaluation into ``out``; write results.json, report.md and the figures."""
    from tqdm import tqdm


    _check(args, workers, backend)
    outdir = Path(out)
    outdir.mkdir(parents=True, exist_ok=True)
    log_path = outdir / "trials.jsonl"
    available: dict[str, str] = {}
    unavailable: dict[str, str] = {}
    for m in args.methods:
        pid, why = policy_id(m)
        if pid is None:
            unavailable[m] = str(why)
        else:
            available[m] = pid
    # Methods whose weights are byte-identical to an earlier method's (e.g. a fine-tune that
    # found nothing better than its parent) give identical trials: run them once, report both.
    aliases: dict[str, str] = {}
    for m in list(available):
        twin = next((o for o in available if o != m and o not in aliases and available[o] == available[m]
                     and available[m] != "" and list(available).index(o) < list(available).index(m)), None)
        if twin is not None:
            aliases[m] = twin
    done = open_log(log_path, args.header(), fresh)
    tasks = build_tasks(args, {m: pid for m, pid in available.items() if m not in aliases})
    wanted = {_record_key(t): t for t in tasks}
    records = {k: r for k, r in done.items() if k in wanted and r.get("policy_id") == wanted[k]["policy_id"]}
    todo = [t for t in tasks if _record_key(t) not in records]
    if max_trials is not None:
        todo = todo[:max_trials]
    wall0 = time.perf_counter()
    if todo:
        if backend == "ray":
            stream: Iterable[dict[str, Any]] = _execute_ray(todo, workers, ray_address)
        elif workers == 1:
            stream = _execute_serial(todo)
        else:
            stream = _execute_pool(todo, workers)
        with open(log_path, "a", encoding="utf-8") as log, tqdm(
                total=len(tasks), initial=len(records), desc="eval paper", unit="run", disable=not progress,
                dynamic_ncols=True) as bar:
            for rec in stream:
                log.write(json.dumps(rec, sort_keys=True) + "\n")
                log.flush()
                records[_record_key(rec)] = rec
                bar.set_postfix_str(f"{rec['method']}{'/' + rec['perturb'] if rec['perturb'] else ''} #{rec['index']}",
                                    refresh=False)
                bar.update(1)
    for alias, twin in aliases.items():
        for rec in [r for r in records.values() if r.get("method") == twin]:
            copy = {**rec, "method": alias, "same_weights_as": twin}
            records[_record_key(copy)] = copy
    results = aggregate(args, records, available, unavailable)
    results["same_weights"] = aliases
    n_done = sum(_record_key(t) in records for t in tasks)  # not the copies made for twins
    results["complete"] = n_done == len(tasks)
    results["runs"] = {"done": n_done, "total": len(tasks), "this_call": len(todo),
                       "this_call_wall_s": round(time.perf_counter() - wall0, 1), "workers": workers,
                       "backend": backend}
    results["command"] = args.command(out, workers, backend)
    write_json(outdir / "results.json", results)
    if figures:
        results["figures"] = write_figures(results, records, outdir)
        write_json(outdir / "results.json", results)

    atomic_write_text(outdir / "report.md", report_markdown(results))
    return results


def _check(args: PaperArgs, workers: int, backend: str) -> None:
    if args.starts < 1:
        raise ConfigError(f"--starts must be >= 1, got {args.starts}")
    if args.pipeline_seeds < 0:
        raise ConfigError(f"--pipeline-seeds must be >= 0, got {args.pipeline_seeds}")
    if not (math.isfinite(args.budget_s) and args.budget_s > 0):
        raise ConfigError(f"--budget-s must be a positive number of seconds, got {args.budget_s}")
    if args.perturb_starts < 1:
        raise ConfigError(f"--perturb-starts must be >= 1, got {args.perturb_starts}")
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    if backend not in ("local", "ray"):
        raise ConfigError(f"--backend must be local or ray, got {backend!r}")
    bad = [m for m in args.methods if m not in METHODS]
    if bad:
        raise ConfigError(f"--methods: unknown {', '.join(bad)}; allowed: {', '.join(METHODS)}")
    for p in args.perturb:
        parse_perturbation(p)
    if args.pipeline_seeds and not Path(args.pipeline_config).is_file():
        raise ConfigError(f"--pipeline-config {args.pipeline_config}: no such file")


# -- aggregation --------------------------------------------------------------------------------


def _method_summary(method: str, recs: list[dict[str, Any]], budget_s: float) -> dict[str, Any]:

    trials = [{"start_mm": r["start_mm"], **r["result"]} for r in sorted(recs, key=lambda r: r["index"])]
    s = summarise(method, trials)
    s.pop("trials")
    first = [t for t, r in zip(trials, sorted(recs, key=lambda r: r["index"]), strict=True) if r["index"] < TRAJ_STARTS]
    good12 = [{"success": True, "path_xy": t["path_mm"]} for t in first if t["success"] and len(t["path_mm"]) >= 2]
    a12 = ats(good12)
    return {
        "label": LABELS[method], "available": True, "n": len(trials), "success_rate": s["success_rate"],
        "successes": sum(bool(t["success"]) for t in trials), "time_s": s["time_s"], "ats": s["ats"],
        "ats_12": None if a12 is None else round(a12, 4), "ats_12_n": len(good12),
        "success_12": sum(bool(t["success"]) for t in first),
        "time_success_s": (None if not any(t["success"] for t in trials)
                           else round(float(np.mean([t["time_s"] for t in trials if t["success"]])), 4)),
        "wall_s_mean": round(float(np.mean([r["result"].get("wall_s", 0.0) for r in recs])), 3),
        "failures": [{"index": r["index"], "start_mm": r["start_mm"], "note": r["result"].get("note", "")}
                     for r in sorted(recs, key=lambda r: r["index"]) if not r["result"]["success"]],
    }


def aggregate(args: PaperArgs, records: Mapping[tuple[str, str, str, int], dict[str, Any]],
              available: Mapping[str, str], unavailable: Mapping[str, str]) -> dict[str, Any]:
    """results.json's content from the finished records."""

    by: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for (kind, method, perturb, _), rec in records.items():
        if kind == "trial":
            by.setdefault((method, perturb), []).append(rec)
    methods: dict[str, Any] = {}
    for m in args.methods:
        if m in unavailable:
            methods[m] = {"label": LABELS[m], "available": False, "reason": f"not available: {unavailable[m]}"}
        elif by.get((m, "")):
            methods[m] = {**_method_summary(m, by[(m, "")], args.budget_s), "policy_id": available[m]}
        else:
            methods[m] = {"label": LABELS[m], "available": True, "n": 0, "reason": "no trial finished yet"}
    perturbations: dict[str, Any] = {}
    for p in args.perturb:
        key = parse_perturbation(p).key
        row: dict[str, Any] = {"what": PERTURBATIONS[key.split("=")[0]]}
        for m in args.methods:
            recs = by.get((m, key), [])
            if m in unavailable:
                row[m] = {"available": False}
            elif recs:
                s = _method_summary(m, recs, args.budget_s)
                row[m] = {"n": s["n"], "success_rate": s["success_rate"], "time_mean_s": s["time_s"]["mean"],
                          "ats": s["ats"]}
        perturbations[key] = row
    pipe = [r["result"] | {"seed": r["seed"]} for (k, *_), r in sorted(records.items()) if k == "pipeline"]
    pipeline: dict[str, Any] = {"n": len(pipe)}
    if pipe:
        pipe.sort(key=lambda r: r["seed"])
        good = [r for r in pipe if r["success"]]
        pipeline |= {
            "policy": pipeline_policy(args), "config": args.pipeline_config,
            "success_rate": round(len(good) / len(pipe), 4),
            "failures": [{"seed": r["seed"], "status": r["status"], "reason": r["reason"]} for r in pipe if not r["success"]],
        }
        for name in ("assembly_s", "stage1_s", "stage2_s", "sim_time_s", "sim_wall_s"):
            vals = [r[name] for r in (good or pipe)]
            pipeline[name] = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in time_stats(vals).items()}
        order = ("Grasp", *STAGE1, *STAGE2, "Release", "Retreat")
        stage_names = sorted(dict.fromkeys(n for r in pipe for n in r["stages"]),
                             key=lambda n: (order.index(n) if n in order else len(order), n))
        pipeline["stages_mean_s"] = {n: round(float(np.mean([r["stages"].get(n, 0.0) for r in (good or pipe)])), 4)
                                     for n in stage_names}
        pipeline["over"] = "successful runs" if good else "all runs (none succeeded)"
        pipeline["runs"] = [{k: r[k] for k in ("seed", "success", "status", "sim_time_s", "assembly_s", "stage1_s",
                                               "stage2_s", "stages", "sim_wall_s")} for r in pipe]
    return {"paper": PAPER, "arguments": args.header(), "methods": methods, "pipeline": pipeline,
            "perturbations": perturbations}


# -- figures ----------------------------------------------------------------------------------


def _save(fig: Any, path: Path) -> str:

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())
    return path.name


def _peg(ax: Any, grid: bool = True) -> None:
    from matplotlib.patches import Circle, Rectangle


    ax.add_patch(Circle((0, 0), PEG_RADIUS_MM, fill=False, color="tab:green", lw=2, label="peg (r 4.85 mm)"))
    if grid:
        ax.add_patch(Rectangle((GRID_X_MM[0], GRID_Y_MM[0]), GRID_X_MM[1] - GRID_X_MM[0], GRID_Y_MM[1] - GRID_Y_MM[0],
                               fill=False, color="0.4", ls="--", lw=1, label="grid region"))
    ax.set_aspect("equal")
    ax.set_xlim(GRID_X_MM[0] - 2, GRID_X_MM[1] + 2)
    ax.set_ylim(GRID_Y_MM[0] - 2, GRID_Y_MM[1] + 2)
    ax.set_xlabel("x offset from the peg axis (mm)")


def write_figures(results: Mapping[str, Any], records: Mapping[tuple[str, str, str, int], dict[str, Any]],
                  outdir: Path) -> dict[str, str]:
    """The PNGs (Agg backend); returns name -> file name."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs: dict[str, str] = {}
    done = [m for m, s in results["methods"].items() if s.get("n")]
    nominal = {m: sorted((r for (k, mm, p, _), r in records.items() if k == "trial" and mm == m and p == ""),
                         key=lambda r: r["index"]) for m in done}
    if done:
        fig, axes = plt.subplots(1, len(done), figsize=(4.0 * len(done), 4.6), squeeze=False, sharey=True,
                                 layout="constrained")
        for ax, m in zip(axes[0], done, strict=True):
            xy = np.array([r["start_mm"] for r in nominal[m]])
            ok = np.array([bool(r["result"]["success"]) for r in nominal[m]])
            ax.scatter(xy[ok, 0], xy[ok, 1], s=14, c="tab:blue", label=f"success ({ok.sum()})")
            ax.scatter(xy[~ok, 0], xy[~ok, 1], s=14, c="purple", marker="x", label=f"failure ({(~ok).sum()})")
            _peg(ax)
            ax.set_title(f"{LABELS[m]}: SR {results['methods'][m]['success_rate'] * 100:.0f} %")
        axes[0][0].legend(loc="lower left", fontsize=7, framealpha=0.9)
        axes[0][0].set_ylabel("y offset from the peg axis (mm)")
        fig.suptitle(f"Robustness: {len(nominal[done[0]])} random starts, {results['arguments']['budget_s']:g} s budget")
        figs["robustness"] = _save(fig, outdir / "robustness.png")
        plt.close(fig)

        fig, ax = plt.subplots(figsize=(1.6 * len(done) + 3, 4.5))
        data = [[r["result"]["time_s"] for r in nominal[m]] for m in done]
        ax.boxplot(data, whis=(2.5, 97.5), showfliers=True, tick_labels=[LABELS[m] for m in done])
        for i, m in enumerate(done, start=1):
            t = results["methods"][m]["time_s"]
            ax.errorbar([i + 0.25], [t["mean"]], yerr=[[t["mean"] - t["ci95_low"]], [t["ci95_high"] - t["mean"]]],
                        fmt="o", color=COLOURS[m], capsize=4, label="mean, 95 % CI" if i == 1 else None)
        ax.axhline(results["arguments"]["budget_s"], color="0.5", ls=":", lw=1, label="budget (failures)")
        for m, v in PAPER["time_s"].items():
            if m in done:
                i = done.index(m) + 1
                ax.plot([i - 0.3, i + 0.3], [v, v], color="black", ls="--", lw=1.2,
                        label="paper" if m == "ppo_finetuned" or "ppo_finetuned" not in done else None)
        ax.set_ylabel("stage 2 time (s, simulated)")
        ax.set_title("Run time per method (box: quartiles, whiskers: 2.5-97.5 %)")
        ax.legend(fontsize=8, loc="center right")
        ax.tick_params(axis="x", labelsize=8)
        figs["runtime"] = _save(fig, outdir / "runtime_box.png")
        plt.close(fig)

        fig, axes = plt.subplots(1, len(done), figsize=(4.0 * len(done), 4.6), squeeze=False, sharey=True,
                                 layout="constrained")
        for ax, m in zip(axes[0], done, strict=True):
            for j, r in enumerate(r for r in nominal[m] if r["index"] < TRAJ_STARTS):
                path = np.asarray(r["result"]["path_mm"])
                col = plt.get_cmap("tab20")(j % 20)
                s = r["start_mm"]
                ax.plot(s[0], s[1], "o" if r["result"]["success"] else "x", color=col, ms=5)
                if len(path) >= 2:
                    ax.plot(path[:, 0], path[:, 1], "-", color=col, lw=1.0 if m != "spiral" else 0.5)
            _peg(ax, grid=True)
            a = results["methods"][m]["ats_12"]
            ax.set_title(f"{LABELS[m]}: ATS {a:.2f}" if a is not None else f"{LABELS[m]}: no success", fontsize=10)
        axes[0][0].set_ylabel("y offset from the peg axis (mm)")
        fig.suptitle(f"Trajectories from the first {TRAJ_STARTS} starts (o: success, x: failure; "
                     "a run stopped by the budget records no path)")
        figs["trajectories"] = _save(fig, outdir / "trajectories.png")
        plt.close(fig)
    pipe = results["pipeline"]
    if pipe.get("n"):
        runs = pipe["runs"]
        fig, ax = plt.subplots(figsize=(max(6.0, 0.45 * len(runs) + 2), 4.5))
        groups = [("stage 1: Return, Detect, Approach", STAGE1, "tab:blue"),
                  ("stage 2: Align, LowerTo, RotateToMesh", STAGE2, "tab:orange"),
                  ("Grasp (before stage 1)", ("Grasp",), "0.75"),
                  ("Release + Retreat", ("Release", "Retreat"), "0.55")]
        x = np.arange(len(runs))
        bottom = np.zeros(len(runs))
        for label, names, shade in groups:
            h = np.array([sum(r["stages"].get(n, 0.0) for n in names) for r in runs])
            ax.bar(x, h, bottom=bottom, color=shade, label=label, width=0.7)
            bottom += h
        for xi, r in enumerate(runs):
            if not r["success"]:
                ax.text(float(xi), float(bottom[xi]) + 0.3, "fail", ha="center", fontsize=7, color="red")
        ax.axhline(PAPER["pipeline_s"], color="black", ls="--", lw=1, label="paper: stages 1+2 ~15 s")
        ax.axhline(PAPER["stage1_s"], color="tab:blue", ls=":", lw=1, label="paper: stage 1 ~9 s")
        ax.set_xticks(x, [str(r["seed"]) for r in runs], fontsize=8)
        ax.set_xlabel("pipeline seed (platform pose, viewing pose)")
        ax.set_ylabel("simulated time (s)")
        ax.set_title("Whole pipeline: simulated time by stage (stages 1 and 2 at the bottom)")
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
        figs["pipeline"] = _save(fig, outdir / "pipeline_stages.png")
        plt.close(fig)
    pert = results["perturbations"]
    if pert:
        ms = [m for m in results["arguments"]["methods"] if any(isinstance(v.get(m), dict) and "success_rate" in v[m]
                                                               for v in pert.values())]
        if ms:
            keys_ = ["nominal", *pert]
            fig, ax = plt.subplots(figsize=(1.3 * len(keys_) * max(1, len(ms)) / 2 + 3, 4.2))
            w = 0.8 / len(ms)
            for i, m in enumerate(ms):
                vals = [results["methods"][m].get("success_rate", np.nan) if k == "nominal"
                        else pert[k].get(m, {}).get("success_rate", np.nan) for k in keys_]
                ax.bar(np.arange(len(keys_)) + (i - (len(ms) - 1) / 2) * w, np.asarray(vals, float) * 100, w,
                       color=COLOURS[m], label=LABELS[m])
            ax.set_xticks(np.arange(len(keys_)), keys_, rotation=20, fontsize=8)
            ax.set_ylabel("success rate (%)")
            ax.set_ylim(0, 105)
            ax.set_title(f"Robustness to perturbations (first {results['arguments']['perturb_starts']} starts)")
            ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
            figs["perturbations"] = _save(fig, outdir / "perturbations.png")
            plt.close(fig)
    return figs


# -- the report ---------------------------------------------------------------------------------


def _pct(x: float | None) -> str:
    return "—" if x is None else f"{x * 100:.0f} %"


def _num(x: float | None, unit: str = "", nd: int = 2) -> str:
    return "—" if x is None else f"{x:.{nd}f}{unit}"


def report_markdown(results: Mapping[str, Any]) -> str:
    """report.md: our numbers beside the paper's, a discussion generated from them, the command, figures."""
    ms = results["methods"]
    a = results["arguments"]
    lines = ["# The paper's experiments, rerun in the physics sim", "",
             f"{a['starts']} random starts (seed {a['seed']}), {a['budget_s']:g} s budget for stage 2, "
             "the same starts for every method; stage 2 runs ApproachUntilForce from the start offset and then "
             "Align, in the pybullet cell (the paper's \"real world\" is our physics sim; its offline grid env is "
             "the same kind of offline env). Fine-tuned = fine-tuned in the physics sim with the sparse reward.", ""]
    if not results.get("complete", True):
        r = results.get("runs", {})
        lines += [f"**Incomplete: {r.get('done')} of {r.get('total')} runs finished.** Rerun the command below to "
                  "resume.", ""]
    lines += ["## Stage 2 (alignment) from random starts", "",
              "| method | SR (paper) | SR (ours) | time mean [95 % CI] (s) | median / p95 (s) | paper time | "
              "ATS, 12 starts (paper) | ATS 12 (ours) | ATS all successes |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for m, s in ms.items():
        psr = PAPER["success_rate"].get(m)
        pt = PAPER["time_s"].get(m)
        pa = PAPER["ats_12"].get(m)
        if not s.get("available", True) or not s.get("n"):
            lines.append(f"| {s['label']} | {_pct(psr)} | {s.get('reason', 'not run')} | | | "
                         f"{_num(pt, ' s', 0)} | {_num(pa, '', 1)} | | |")
            continue
        t = s["time_s"]
        lines.append(
            f"| {s['label']} | {_pct(psr)} | **{_pct(s['success_rate'])}** ({s['successes']}/{s['n']}) | "
            f"{t['mean']:.2f} [{t['ci95_low']:.2f}, {t['ci95_high']:.2f}] | {t['median']:.2f} / {t['p95']:.2f} | "
            f"{_num(pt, ' s', 0)} | {_num(pa, '', 1)} | {_num(s['ats_12'])} ({s['ats_12_n']} of {TRAJ_STARTS} succeeded) | "
            f"{_num(s['ats'])} |")
    lines += ["", "Times are simulated seconds of Align (failures count the full budget, as in the paper); "
              "ATS = path length / straight distance to the peg axis over successful trials.", ""]
    pipe = results["pipeline"]
    if pipe.get("n"):
        lines += ["## Whole pipeline", "",
                  f"`run_assembly` on `{pipe['config']}` with `{pipe['policy']}` over {pipe['n']} seeds "
                  f"(platform pose and viewing pose drawn per seed); times over {pipe['over']}.", "",
                  "| quantity | paper | ours: mean [95 % CI] | median / p95 |", "| --- | --- | --- | --- |",
                  f"| success (seated and meshed) | — | {_pct(pipe['success_rate'])} | |"]
        for key, label, paper in (("assembly_s", "stage 1 + stage 2 (s)", PAPER["pipeline_s"]),
                                  ("stage1_s", "stage 1: Return + Detect + ApproachUntilForce (s)", PAPER["stage1_s"]),
                                  ("stage2_s", "stage 2: Align + LowerTo + RotateToMesh (s)", None),
                                  ("sim_time_s", "whole run incl. grasp, release, retreat (s)", None),
                                  ("sim_wall_s", "wall time of a run on this machine (s)", None)):
            t = pipe[key]
            lines.append(f"| {label} | {_num(paper, ' s', 0)} | {t['mean']:.2f} [{t['ci95_low']:.2f}, "
                         f"{t['ci95_high']:.2f}] | {t['median']:.2f} / {t['p95']:.2f} |")
        lines += ["", "Mean simulated time per stage: " + ", ".join(f"{k} {v:.2f} s" for k, v in pipe["stages_mean_s"].items()) + ".", ""]
        if pipe["failures"]:
            lines += ["Failed runs: " + "; ".join(f"seed {f['seed']}: {f['status']} {f['reason']}" for f in pipe["failures"]), ""]
    if results["perturbations"]:
        lines += ["## Robustness beyond the paper: perturbed cell", "",
                  f"Success rate on the first {a['perturb_starts']} starts (nominal: all {a['starts']}).", ""]
        cols = [m for m in a["methods"] if ms[m].get("available", True)]
        lines += ["| perturbation | " + " | ".join(LABELS[m] for m in cols) + " | what it changes |",
                  "| --- | " + " | ".join("---" for _ in cols) + " | --- |",
                  "| nominal | " + " | ".join(_pct(ms[m].get("success_rate")) for m in cols) + " | |"]
        for k, row in results["perturbations"].items():
            lines.append(f"| `{k}` | " + " | ".join(
                f"{_pct(row[m]['success_rate'])} ({row[m]['time_mean_s']:.1f} s)" if isinstance(row.get(m), dict)
                and "success_rate" in row[m] else "—" for m in cols) + f" | {row['what']} |")
        lines.append("")
    lines += ["## Discussion (generated from the numbers above)", ""] + [f"- {d}" for d in discussion(results)] + [""]
    figs = results.get("figures", {})
    if figs:
        lines += ["## Figures", ""] + [f"- [{n}]({f})" for n, f in figs.items()] + [""]
        lines += [f"![{n}]({f})" for n, f in figs.items()] + [""]
    lines += ["## Reproduce", "", "```", results.get("command", ""), "```", "",
              "Per-trial records (start, seed, result, path) are in `trials.jsonl`; rerunning the same command "
              "resumes it and skips the finished runs.", ""]
    return "\n".join(lines)


def discussion(results: Mapping[str, Any]) -> list[str]:
    """Plain sentences comparing our numbers with the paper's (ahead / behind / level)."""
    ms = results["methods"]
    out: list[str] = []
    for m, p in PAPER["success_rate"].items():
        s = ms.get(m, {})
        if not s.get("n"):
            continue
        d = (s["success_rate"] - p) * 100
        where = "level with" if abs(d) < 3 else ("ahead of" if d > 0 else "behind")
        out.append(f"{s['label']}: success {s['success_rate'] * 100:.0f} % vs the paper's {p * 100:.0f} % "
                   f"({where} it, {d:+.0f} points).")
    for m, p in PAPER["time_s"].items():
        s = ms.get(m, {})
        if not s.get("n"):
            continue
        t = s["time_s"]["mean"]
        where = "faster than" if t < p * 0.9 else ("slower than" if t > p * 1.1 else "about as fast as")
        out.append(f"{s['label']}: stage 2 takes {t:.1f} s on average (median {s['time_s']['median']:.1f} s), "
                   f"{where} the paper's ~{p:.0f} s (simulated seconds vs real ones).")
    for m, p in PAPER["ats_12"].items():
        s = ms.get(m, {})
        if not s.get("n") or s.get("ats_12") is None:
            continue
        where = "straighter than" if s["ats_12"] < p else "less straight than"
        out.append(f"{s['label']}: ATS {s['ats_12']:.2f} over its {s['ats_12_n']} successes of the first "
                   f"{TRAJ_STARTS} starts, {where} the paper's {p:g}.")
    sp = ms.get("spiral", {})
    if sp.get("n") and sp.get("failures"):
        far = [math.hypot(*f["start_mm"]) for f in sp["failures"]]
        out.append(f"Spiral search fails from the farther starts (the nearest failure {min(far):.1f} mm from the axis): "
                   "its radius grows with the square root of time, so the budget bounds the reachable distance; the "
                   "paper saw the same sensitivity to the distance.")
    for m in ("dqn", "dqn_finetuned", "ppo", "ppo_finetuned"):
        s = ms.get(m, {})
        if s.get("n") and s.get("failures"):
            notes = sorted({f["note"].split(":")[0][:70] for f in s["failures"]})
            out.append(f"{s['label']} failed {len(s['failures'])} of {s['n']}: " + "; ".join(notes) + ".")
    for s in ms.values():
        if not s.get("available", True):
            out.append(f"{s['label']}: {s['reason']}; its row is empty.")
    pipe = results["pipeline"]
    if pipe.get("n"):
        t, t1 = pipe["assembly_s"]["mean"], pipe["stage1_s"]["mean"]
        out.append(f"Whole pipeline: stages 1 + 2 take {t:.1f} s on average (paper ~{PAPER['pipeline_s']:.0f} s), "
                   f"stage 1 {t1:.1f} s (paper ~{PAPER['stage1_s']:.0f} s); {pipe['success_rate'] * 100:.0f} % of "
                   f"{pipe['n']} runs seated and meshed the gear. Our stage 2 here includes LowerTo and the rotary "
                   "mesh search, which the paper's stage-2 time does not separate.")
    out.append("Caveats: the physics sim is not the paper's real cell (no camera noise or calibration error unless "
               "perturbed, idealised contact); times are simulated seconds; starts lie within 15 mm of the peg axis "
               "(farther out the 20-tooth gear cannot rest on the peg top, so there is no stage 2 to evaluate).")
    return out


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
                  f"{s['time_s']['mean']:.2f} s, ATS12 {_num(s['ats_12'])}, ATS {_num(s['ats'])}")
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
