"""Where the tasks run: in this process, a process pool (spawn) or Ray; and what a worker does.

A worker keeps one grasped cell per (method, scene perturbation) and restores its snapshot
before each trial, so a trial's outcome depends only on its task (method, start, seed), not
on the worker that ran it nor on the order. Executors yield records as they finish.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np

from hw.capabilities import SeededNoise
from taskctl import keys
from taskctl.assembly import load_run_config, run_assembly
from taskctl.errors import ConfigError
from taskctl.evaluation.paper.published import STAGE1, STAGE2, TRAJ_STARTS
from taskctl.evaluation.paper.tasks import METHODS, row_method
from taskctl.evaluation.perturbations import Perturbation, parse_perturbation
from taskctl.training.trials import AlignTrials, slid_off

#: Blackboard keys a trial reads or writes: cleared before each trial so none leaks from the last.
_TRIAL_KEYS = ("ALIGN_PATH", "ALIGN_TIME", "ALIGN_STEPS", "CONTACT_HEIGHT", "PEG_TOP_Z")

_CELLS: dict[tuple[str, str], Any] = {}  # per worker process: (method, backend key) -> AlignTrials
_MAX_CELLS = 6


def _cell(method: str, pert: Perturbation | None, world: str = "realistic") -> Any:
    """This process's AlignTrials for the method (and scene perturbation), built once and kept;
    a row's Align overrides are set per trial (policy-only and assisted share the cell)."""

    backend = {**(pert.backend() if pert is not None else {}), "world": world}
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
    cell = _cell(row_method(task["method"]), pert, str(task.get("world", "realistic")))
    cell.align_overrides = dict(task.get("align", {}))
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
        res = cell.trial(tuple(task["start_mm"]), float(task["budget_s"]), cell_seed=seed, stop=slid_off)
    finally:
        undo()
    res.pop("start_mm", None)
    if int(task["index"]) >= TRAJ_STARTS:  # the figures draw the first starts' paths; the log stays small
        res.pop("measured_path_mm", None)
    return dict(res)


def _pipeline_run(task: Mapping[str, Any]) -> dict[str, Any]:
    overrides = [f"Align.policy={task['policy']}"] if task.get("policy") else []
    overrides += [*task.get("align_set", []), f"backend.world={task.get('world', 'realistic')}"]
    summary = run_assembly(load_run_config(task["config"], overrides, seed=int(task["seed"])))
    stages = {s["name"]: s["sim_time_s"] for s in summary["stages"]}
    s1 = sum(stages.get(n, 0.0) for n in STAGE1)
    s2 = sum(stages.get(n, 0.0) for n in STAGE2)
    ok = summary["status"] == "SUCCESS" and bool(summary["result"].get("meshed"))
    return {"success": ok, "status": summary["status"], "reason": summary["reason"],
            "sim_time_s": summary["sim_time_s"], "assembly_s": round(s1 + s2, 4), "stage1_s": round(s1, 4),
            "stage2_s": round(s2, 4), "stages": stages, "sim_wall_s": summary["wall_time_s"],
            "result": summary["result"], "align": summary.get("align"), "world": summary.get("world")}


def execute(tasks: Sequence[dict[str, Any]], workers: int, backend: str,
            ray_address: str | None = None) -> Iterator[dict[str, Any]]:
    """The records of ``tasks``, in the order they finish: Ray, or ``workers`` local processes."""
    if backend == "ray":
        return _execute_ray(tasks, workers, ray_address)
    if workers == 1:
        return _execute_serial(tasks)
    return _execute_pool(tasks, workers)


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
