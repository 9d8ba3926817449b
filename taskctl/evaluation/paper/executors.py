"""Where the tasks run: in this process, a process pool (spawn) or Ray; and what a worker does.

A worker keeps one grasped cell per backend (world and scene perturbation), shared by all
methods, and restores its snapshot before each trial, so a trial's outcome depends only on its
task (method, start, seed), not on the worker that ran it nor on the order. Executors yield records as they finish.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

from taskctl.core.errors import ConfigError, RunError
from taskctl.evaluation.paper.published import STAGE1, STAGE2, TRAJ_STARTS
from taskctl.evaluation.paper.tasks import METHODS, row_method
from taskctl.evaluation.perturbations import Perturbation, for_trial, parse_perturbation
from taskctl.run.assembly import load_run_config, run_assembly
from taskctl.trials.stage2 import PIPELINE_CONFIGS, CellTrials, Stage1, slid_off

#: Blackboard keys a trial reads or writes: cleared before each trial so none leaks from the last.
_TRIAL_KEYS = ("ALIGN_PATH", "ALIGN_TIME", "ALIGN_STEPS", "CONTACT_HEIGHT", "PEG_TOP_Z")

_CELLS: dict[str, CellTrials] = {}  # per worker process: backend key (world, scene perturbation) -> its cells
_MAX_CELLS = 4


def _cells(pert: Perturbation | None, world: str = "realistic", engine: str = "pybullet") -> CellTrials:
    """This process's held-out cells for the engine, world and scene perturbation (each trial's
    cell is built from the trial's seed; a few stay prepared, so the rows of one start share theirs)."""
    backend = pert.backend() if pert is not None else {}
    key = json.dumps({**backend, "world": world, "engine": engine}, sort_keys=True)
    if key in _CELLS:
        _CELLS[key] = _CELLS.pop(key)  # most recently used last
    else:
        while len(_CELLS) >= _MAX_CELLS:
            _CELLS.pop(next(iter(_CELLS))).close()
        _CELLS[key] = CellTrials(Stage1.from_run_config(PIPELINE_CONFIGS[engine]), world=world, backend=backend,
                                 source="eval paper")
    return _CELLS[key]


def close_cells() -> None:
    """Shut down this process's cells (the next trial builds a new one)."""
    while _CELLS:
        _CELLS.pop(next(iter(_CELLS))).close()


def _one_thread() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import torch

    torch.set_num_threads(1)


def run_task(task: Mapping[str, Any]) -> dict[str, Any]:
    """Run one task (an align trial or a pipeline run) in this process; return its JSON record.

    Its result's ``wall_s`` is the task's wall time, ``setup_s`` the part of it spent building
    this worker's cell (0 when the cell was already there): the only fields that may differ
    between two runs of the same task.
    """
    _one_thread()
    wall0 = time.perf_counter()
    if task["kind"] == "pipeline":
        result, setup_s = _pipeline_run(task), 0.0
    else:
        result, setup_s = _align_trial(task)
    result["wall_s"] = round(time.perf_counter() - wall0, 3)
    result["setup_s"] = round(setup_s, 3)
    ident = ("kind", "method", "perturb", "index", "start_mm", "seed", "policy_id", "align")
    return {k: task[k] for k in ident if k in task} | {"result": result}


def _align_trial(task: Mapping[str, Any]) -> tuple[dict[str, Any], float]:
    """The trial's result, and the seconds spent building its cell for it (0: prepared already)."""
    pert = parse_perturbation(task["perturb"]) if task["perturb"] else None
    cells = _cells(pert, str(task.get("world", "realistic")), str(task.get("engine", "pybullet")))
    method = METHODS[row_method(task["method"])]
    seed = int(task["seed"])
    built0 = cells.built_s
    res = cells.trial(method[0], method[1], dict(task.get("align", {})), tuple(task["start_mm"]), seed,
                      float(task["budget_s"]), stop=slid_off, per_trial=lambda system: for_trial(pert, system, seed))
    res.pop("start_mm", None)
    if int(task["index"]) >= TRAJ_STARTS:  # the figures draw the first starts' paths; the log stays small
        res.pop("measured_path_mm", None)
    return dict(res), cells.built_s - built0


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
    """The records of ``tasks``, in the order they finish: Ray, or ``workers`` local processes.
    Locally, the trials of one cell (the rows of one start) go to one worker together, so the cell
    is built and its stage 1 run once for them all."""
    if backend == "ray":
        return _execute_ray(tasks, workers, ray_address)
    groups = cell_groups(tasks)
    if workers == 1:
        return (rec for g in groups for rec in run_group(g))
    return (rec for recs in _execute_pool(groups, workers, fn=run_group) for rec in recs)


def cell_groups(tasks: Sequence[dict[str, Any]]) -> list[list[dict[str, Any]]]:
    """``tasks`` grouped by cell (a trial's world, perturbation and seed; a pipeline run alone),
    each group where its first task stood."""
    groups: dict[Any, list[dict[str, Any]]] = {}
    for i, t in enumerate(tasks):
        key = (t.get("world"), t["perturb"], t["seed"]) if t["kind"] == "trial" else ("pipeline", i)
        groups.setdefault(key, []).append(t)
    return list(groups.values())


def die_with_parent(parent: int) -> None:
    """A worker's initializer: the kernel sends it SIGKILL when its parent dies (Linux
    ``prctl(PR_SET_PDEATHSIG)``), so a SIGKILLed ``eval paper`` leaves no worker computing on,
    holding hundreds of MB; a parent already gone before the call is caught by the pid check."""
    if sys.platform.startswith("linux"):
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # 1: PR_SET_PDEATHSIG
    if os.getppid() != parent:
        os._exit(1)


def _execute_serial(tasks: Sequence[dict[str, Any]]) -> Iterator[dict[str, Any]]:
    for t in tasks:
        yield run_task(t)


def run_group(tasks: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """:func:`run_task` of each task, in order (one worker: the tasks of one cell)."""
    return [run_task(t) for t in tasks]


def _execute_pool(tasks: Sequence[Any], workers: int, fn: Callable[[Any], Any] = run_task) -> Iterator[Any]:
    """``fn`` of each task in ``workers`` spawned processes, each taking the next task as it
    finishes one. A worker that dies (a crash, the OOM killer) ends the evaluation with an error
    instead of a hang; the runs finished by then are in the log, and a rerun resumes."""
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    os.environ.setdefault("OMP_NUM_THREADS", "1")  # inherited by the spawned workers
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=die_with_parent,
                               initargs=(os.getpid(),))
    finished = False
    try:
        pending = {pool.submit(fn, t) for t in tasks}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                yield fut.result()
        finished = True
    except BrokenProcessPool:
        raise RunError("eval paper: a worker process died (killed, out of memory or crashed); the runs "
                       "finished so far are in the log: rerun the same command to resume") from None
    finally:
        if not finished:  # stopped early (an error, Ctrl-C): end the running trials too
            procs = getattr(pool, "_processes", None) or {}  # no public way to stop a running task
            for proc in list(procs.values()):
                proc.terminate()
        pool.shutdown(wait=True, cancel_futures=True)


def _ready(_: int) -> float:
    """An empty task: what a worker costs before its first trial (process start, imports, torch)."""
    _one_thread()
    time.sleep(0.5)  # hold this worker so that each of the pool's gets one task
    return time.perf_counter()


def startup_seconds(workers: int) -> float:
    """Wall seconds from starting a pool of ``workers`` spawned processes until each has run an
    empty task (the workers start side by side): a worker's start-up before its first trial."""
    import multiprocessing as mp

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    t0 = time.perf_counter()
    pool = mp.get_context("spawn").Pool(workers, initializer=die_with_parent, initargs=(os.getpid(),))
    try:
        pool.map(_ready, range(workers), chunksize=1)
        return max(0.0, time.perf_counter() - t0 - 0.5)
    finally:
        pool.terminate()
        pool.join()


def _execute_ray(tasks: Sequence[dict[str, Any]], workers: int, address: str | None) -> Iterator[dict[str, Any]]:
    """Each task a Ray task of one CPU: on the cluster at ``address`` (``auto``: ``RAY_ADDRESS``, else
    the cluster ``ray start`` started on this machine), whose CPUs decide how many run at once;
    without an address, on a local instance of ``workers`` CPUs started for this call."""
    # read when Ray is imported or an instance starts: no usage statistics sent out (Ray's default
    # is to send them), and a local instance listens on the loopback address only
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if not address:
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        import ray
    except ModuleNotFoundError:
        raise ConfigError("--backend ray needs Ray: pip install 'taskctl[ray]' (or pip install 'ray>=2.9')") from None
    started = not ray.is_initialized()
    sigterm = signal.getsignal(signal.SIGTERM)  # ray.init installs its own SIGTERM handler and leaves it
    if started:
        if address:
            try:
                ray.init(address=address, log_to_driver=False)
            except ConnectionError as exc:
                raise ConfigError(f"--address {address}: no Ray cluster there ({exc}); start one with "
                                  "`ray start --head` (see the README), or leave --address out for a local "
                                  "instance") from None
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
            if threading.current_thread() is threading.main_thread():
                signal.signal(signal.SIGTERM, sigterm)
