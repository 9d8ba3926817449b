"""Throughput of ``taskctl eval paper``: runs per wall minute at several worker counts, in one run.

The same small, fixed evaluation (default: 4 starts each of the spiral and the assisted PPO,
seed 0, the 50 s budget, the realistic cell, no pipeline runs) is run through
:func:`~taskctl.evaluation.paper.runner.run_paper` once per worker count, each into its own
fresh folder, one after the other; the ratio of the runs per wall minute is against the first
count's, measured minutes apart in the same process.

Where the time goes, per worker count (worker-seconds: ``workers * wall``):
``cells_s`` building the workers' grasped cells (each worker builds its own, once), ``trials_s``
the trials themselves, ``startup_s`` a worker's process start and imports (measured apart, by a
pool of as many workers running an empty task; 0 for one worker, which is this process, and not
measured for Ray), and ``idle_s`` the rest: workers waiting at the end for the last, long
trials, the parent's log writing (and, with Ray, starting the instance).

The machine's other load is measured, not assumed: the CPU-seconds the whole machine spent busy
during each call (``/proc/stat``) minus this process's and its workers' own (``getrusage``),
as a mean number of busy cores (``other_load_cores``), beside the load averages. Wall-time
speed-ups mean little when that load takes the cores; ``cpu_s_per_run`` (this process's and its
workers' CPU-seconds per run) does not depend on it, and says what running in parallel costs
in extra work (each worker's start-up and cell). ``free_cores_bound`` is a projection, not a
measurement: the speed-up the one-worker count's own trial times would give on that many free
cores, scheduled as the pool schedules them (each worker starting late by its measured start-up
and cell build): the ceiling that the few long trials at the end of a small evaluation set.
"""

from __future__ import annotations

import json
import os
import resource
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from taskctl.core.errors import ConfigError
from taskctl.evaluation.paper.executors import close_cells, startup_seconds
from taskctl.evaluation.paper.runner import run_paper
from taskctl.evaluation.paper.tasks import PaperArgs
from taskctl.trials.stage2 import BUDGET_S

#: Fields of a record's result that may differ between worker counts (timings); the rest must not.
TIMING_FIELDS = ("wall_s", "setup_s")


def _busy_cpu_s() -> float | None:
    """CPU-seconds the whole machine has spent busy since boot (None where /proc/stat is missing)."""
    try:
        with open("/proc/stat", encoding="ascii") as fh:
            fields = [int(v) for v in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)  # idle + iowait
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def _own_cpu_s() -> float:
    """CPU-seconds of this process and its waited-for children (the pool's workers, once joined)."""
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


def trial_results(out: Path) -> dict[str, dict[str, Any]]:
    """The records of an evaluation folder's log by key, their timing fields and stamps removed:
    what must be the same whatever the number of workers."""
    lines = (out / "trials.jsonl").read_text(encoding="utf-8").splitlines()[1:]
    recs: dict[str, dict[str, Any]] = {}
    for ln in lines:
        r = json.loads(ln)
        for k in TIMING_FIELDS:
            r["result"].pop(k, None)
        r.pop("check", None)
        recs[f"{r['kind']}/{r['method']}/{r['perturb']}/{r['index']}"] = r
    return recs


def _one_count(args: PaperArgs, out: Path, workers: int, backend: str) -> dict[str, Any]:
    close_cells()  # one worker runs in this process: it builds its cell like any other, not reuse one
    busy0, own0, load0 = _busy_cpu_s(), _own_cpu_s(), os.getloadavg()
    t0 = time.perf_counter()
    res = run_paper(args, out, workers=workers, backend=backend, fresh=True, progress=False, figures=False)
    wall = time.perf_counter() - t0
    busy1, own1, load1 = _busy_cpu_s(), _own_cpu_s(), os.getloadavg()
    recs = [json.loads(ln)["result"] for ln in (out / "trials.jsonl").read_text().splitlines()[1:]]
    trial_walls = [float(r["wall_s"]) - float(r.get("setup_s", 0.0)) for r in recs]  # in the order they finished
    task_s = sum(float(r["wall_s"]) for r in recs)
    cells_s = sum(float(r.get("setup_s", 0.0)) for r in recs)
    other = None if busy0 is None or busy1 is None else max(0.0, (busy1 - busy0) - (own1 - own0)) / wall
    return {"workers": workers, "runs": len(recs), "complete": bool(res["complete"]), "wall_s": round(wall, 2),
            "runs_per_min": round(len(recs) / wall * 60.0, 3),
            "worker_s": {"total": round(workers * wall, 2), "cells_s": round(cells_s, 2),
                         "trials_s": round(task_s - cells_s, 2)},
            "cells_built": sum(1 for r in recs if float(r.get("setup_s", 0.0)) > 0),
            "own_cpu_s": round(own1 - own0, 2), "cpu_s_per_run": round((own1 - own0) / max(1, len(recs)), 2),
            "other_load_cores": None if other is None else round(other, 2),
            "loadavg_1min": [round(load0[0], 2), round(load1[0], 2)], "_trial_walls": trial_walls}


def list_schedule(durations: Sequence[float], workers: int, overhead: float) -> float:
    """When the last of ``durations`` ends, each task in turn going to the first free of ``workers``
    that each start ``overhead`` late (the pool's dynamic scheduling, as on free cores)."""
    free = [overhead] * workers
    for d in durations:
        i = free.index(min(free))
        free[i] += d
    return max(free)


def schedule_log(folder: Path, workers: Sequence[int] = (1, 2)) -> dict[str, Any]:
    """The free-cores projection for an evaluation that has run: its log's measured run times
    (``wall_s``, the cell builds in them) list-scheduled in the log's order on each worker count.
    Nothing is run; the ratio is to the count's sum (one worker doing every run)."""
    log = Path(folder) / "trials.jsonl"
    if not log.is_file():
        raise ConfigError(f"--from-log {folder}: no trials.jsonl there (a `taskctl eval paper --out` folder)")
    walls = [float(json.loads(ln)["result"]["wall_s"]) for ln in log.read_text(encoding="utf-8").splitlines()[1:]]
    if not walls:
        raise ConfigError(f"--from-log {folder}: the log holds no runs")
    total = sum(walls)
    return {"log": str(log), "runs": len(walls), "run_wall_s_total": round(total, 1), "longest_run_s": max(walls),
            "free_cores_bound": {str(n): round(total / list_schedule(walls, n, 0.0), 3) for n in workers}}


def bench_eval(*, workers: Sequence[int] = (1, 2), starts: int = 4, methods: Sequence[str] = ("spiral", "ppo"),
               seed: int = 0, budget_s: float = BUDGET_S, world: str = "realistic", backend: str = "local",
               work: Path | None = None) -> dict[str, Any]:
    """Run the fixed evaluation once per worker count; runs per minute, speed-up, where the time goes."""
    if not workers or any(w < 1 for w in workers):
        raise ConfigError(f"--workers: give one or more counts >= 1, got {list(workers)}")
    args = PaperArgs(starts=starts, seed=seed, methods=tuple(methods), pipeline_seeds=0, budget_s=budget_s,
                     world=world, policy_only=False)
    with tempfile.TemporaryDirectory(prefix="taskctl-bench-eval-") as tmp:
        root = Path(work) if work is not None else Path(tmp)
        counts: list[dict[str, Any]] = []
        results: list[dict[str, dict[str, Any]]] = []
        for n in workers:
            out = root / f"workers{n}"
            # before the count, so that its processes' CPU time is not counted as the count's
            startup = n * startup_seconds(n) if backend == "local" and n > 1 else 0.0
            c = _one_count(args, out, n, backend)
            c["worker_s"]["startup_s"] = round(startup, 2)
            ws = c["worker_s"]
            ws["idle_s"] = round(ws["total"] - ws["cells_s"] - ws["trials_s"] - ws["startup_s"], 2)
            counts.append(c)
            results.append(trial_results(out))
    base = counts[0]["runs_per_min"]
    first = counts[0]
    walls = first.pop("_trial_walls")
    cell = first["worker_s"]["cells_s"] / max(1, first["cells_built"])
    for c in counts[1:]:
        c.pop("_trial_walls")
    for c in counts:
        c["speedup"] = round(c["runs_per_min"] / base, 3)
        # what free cores would give: the first (one-worker, in-order) count's trial times list-scheduled
        # on this many workers, each starting late by its measured start-up and a cell build
        if workers[0] == 1:
            late = c["worker_s"]["startup_s"] / c["workers"] + cell
            c["free_cores_bound"] = round(first["wall_s"] / list_schedule(walls, c["workers"], late), 3)
    return {"workload": {"starts": starts, "methods": list(methods), "seed": seed, "budget_s": budget_s,
                         "world": world, "policy_only": False, "pipeline_seeds": 0, "backend": backend,
                         "command": args.command("DIR", workers[0], backend)},
            "cpus": os.cpu_count(), "counts": counts,
            "identical_results": all(r == results[0] for r in results[1:])}
