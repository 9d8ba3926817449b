"""One evaluation, start to finish: check, resume the log, run what is missing, aggregate, write."""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from behaviors.align import AlignParams
from taskctl.core import config
from taskctl.core.errors import ConfigError
from taskctl.core.io import atomic_write_text, open_append, write_json
from taskctl.evaluation.paper.aggregate import aggregate
from taskctl.evaluation.paper.executors import execute
from taskctl.evaluation.paper.figures import write_figures
from taskctl.evaluation.paper.log import RecordKey, append_record, open_log, record_key, run_id
from taskctl.evaluation.paper.report import report_markdown
from taskctl.evaluation.paper.tasks import (
    METHODS,
    PaperArgs,
    build_tasks,
    kept_parent,
    policy_id,
    row_method,
)
from taskctl.evaluation.perturbations import parse_perturbation


def check(args: PaperArgs, workers: int, backend: str) -> None:
    """Reject arguments that cannot run, before anything is written."""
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
    for row in args.rows():  # a bad --set fails here, not in every worker
        config.build(AlignParams, {"method": METHODS[row_method(row)][0], **args.align_overrides(row)},
                     source="eval paper --set")
    if args.pipeline_seeds and not Path(args.pipeline_config).is_file():
        raise ConfigError(f"--pipeline-config {args.pipeline_config}: no such file")


def _availability(methods: tuple[str, ...]) -> tuple[dict[str, str], dict[str, str]]:
    """(method -> policy id, for those whose weights exist; method -> why not, for the others)."""
    available: dict[str, str] = {}
    unavailable: dict[str, str] = {}
    for m in methods:
        pid, why = policy_id(m)
        if pid is None:
            unavailable[m] = str(why)
        else:
            available[m] = pid
    return available, unavailable


def _same_run(rec: Mapping[str, Any], task: Mapping[str, Any]) -> bool:
    """Whether a logged record is ``task``'s run: the same weights and, for a trial, the same
    Align settings (its method's and ``--set``'s; a record without them predates them: rerun)."""
    return rec.get("policy_id") == task["policy_id"] and (task["kind"] != "trial" or rec.get("align") == task["align"])


def _run_missing(todo: list[dict[str, Any]], records: dict[RecordKey, dict[str, Any]], log_path: Path, total: int,
                 workers: int, backend: str, ray_address: str | None, progress: bool, rid: str) -> None:
    """Run ``todo``, appending each record to the log and to ``records`` as it finishes."""
    from tqdm import tqdm

    with open(open_append(log_path, "trial log"), "a", encoding="utf-8") as log, tqdm(
            total=total, initial=len(records), desc="eval paper", unit="run", disable=not progress,
            dynamic_ncols=True) as bar:
        for rec in execute(todo, workers, backend, ray_address):
            records[record_key(rec)] = append_record(log, rec, rid)
            bar.set_postfix_str(f"{rec['method']}{'/' + rec['perturb'] if rec['perturb'] else ''} #{rec['index']}",
                                refresh=False)
            bar.update(1)


def planned_tasks(args: PaperArgs, available: dict[str, str] | None = None) -> list[dict[str, Any]]:
    """Every run ``args`` asks for, as :func:`run_paper` runs them: the rows of the methods whose
    weights exist (``available``, default: looked up), but a fine-tune equal to its parent."""
    if available is None:
        available = _availability(args.methods)[0]
    kept = kept_parent(available)
    return build_tasks(args, {m: pid for m, pid in available.items() if m not in kept})


def run_paper(args: PaperArgs, out: str | Path, *, workers: int = 1, backend: str = "local",
              ray_address: str | None = None, fresh: bool = False, max_trials: int | None = None,
              progress: bool = True, figures: bool = True) -> dict[str, Any]:
    """Run (or resume) the evaluation into ``out``; write results.json, report.md and the figures."""
    check(args, workers, backend)
    outdir = Path(out)
    outdir.mkdir(parents=True, exist_ok=True)
    log_path = outdir / "trials.jsonl"
    available, unavailable = _availability(args.methods)
    kept = kept_parent(available)  # a fine-tune equal to its parent: no rows of its own
    done = open_log(log_path, args.header(), fresh)
    tasks = planned_tasks(args, available)
    wanted = {record_key(t): t for t in tasks}
    records = {k: r for k, r in done.items() if k in wanted and _same_run(r, wanted[k])}
    todo = [t for t in tasks if record_key(t) not in records]
    if max_trials is not None:
        todo = todo[:max_trials]
    wall0 = time.perf_counter()
    if todo:
        _run_missing(todo, records, log_path, len(tasks), workers, backend, ray_address, progress, run_id(args.header()))
    results = aggregate(args, records, available, unavailable, kept)
    n_done = sum(record_key(t) in records for t in tasks)
    results["complete"] = n_done == len(tasks)
    results["runs"] = {"done": n_done, "total": len(tasks), "this_call": len(todo),
                       "this_call_wall_s": round(time.perf_counter() - wall0, 1), "workers": workers,
                       "backend": backend,
                       # the finished runs' own wall times added up (every call, every worker)
                       "run_wall_s_total": round(sum(float(r["result"].get("wall_s", 0.0)) for r in records.values()), 1)}
    results["command"] = args.command(out, workers, backend)
    write_json(outdir / "results.json", results)
    if figures:
        results["figures"] = write_figures(results, records, outdir)
        write_json(outdir / "results.json", results)
    atomic_write_text(outdir / "report.md", report_markdown(results))
    return results
