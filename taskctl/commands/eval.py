"""``taskctl eval detector|align|faults|paper``: the evaluations of the product's parts and of the whole.

Each ``_<what>`` handler turns the parsed flags into the typed arguments of a plain function
in ``taskctl/evaluation/``, runs it, writes the JSON and prints the summary line(s).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Any

from taskctl.core.errors import shown

#: The physics engines an evaluation's cell can run in (``--backend``).
BACKENDS = ("pybullet", "mujoco")


def register(sub: Any) -> None:
    p = sub.add_parser("eval", help="evaluate the detector, the alignment methods, the paper's experiments",
                       description="Evaluations of the product's parts and of the whole assembly.")
    es = p.add_subparsers(dest="evaluation", metavar="WHAT", parser_class=type(p))
    es.required = True
    _add_detector(es)
    _add_align(es)
    _add_faults(es)
    _add_paper(es)
    _add_paper_summary(es)
    _add_spread(es)


# -- taskctl eval detector --------------------------------------------------------------------------


def _add_detector(sub: Any) -> None:
    """``taskctl eval detector --scenes N --seed S --json FILE [--weights DIR] [--yaw-range-deg D]``."""
    from taskctl.evaluation.stage1 import DEFAULT_WEIGHTS

    ep = sub.add_parser(
        "detector", help="stage 1 on fresh scenes: detection rate, peg x/y error, latency",
        description="``taskctl eval detector``: stage 1 (detector + depth -> peg) on fresh simulated scenes.")
    ep.add_argument("--scenes", type=int, default=100, help="fresh random scenes (default 100)")
    ep.add_argument("--seed", type=int, default=1, help="scene seeds 10**6 + 10**4 * SEED + i (default 1)")
    ep.add_argument("--json", type=Path, required=True, help="write the results here (atomically)")
    ep.add_argument("--weights", default=DEFAULT_WEIGHTS,
                    help=f"detector folder (default {DEFAULT_WEIGHTS}, the shipped model)")
    ep.add_argument("--yaw-range-deg", type=float, default=0.0,
                    help="platform yaw randomisation +- deg (default 0, the scene's default)")
    ep.add_argument("--backend", choices=BACKENDS, default="pybullet",
                    help="the physics engine whose cell renders the scenes (the same cell in both)")
    ep.add_argument("--no-progress", action="store_true", help="no progress bar")
    ep.set_defaults(func=_detector)


def _detector(args: argparse.Namespace) -> int:
    from taskctl.commands import checks
    from taskctl.core.errors import ConfigError
    from taskctl.core.io import write_json
    from taskctl.evaluation.stage1 import evaluate_detector

    if args.scenes < 1:
        raise ConfigError(f"--scenes {args.scenes}: must be >= 1")
    checks.ints(scenes=(args.scenes, 1), seed=(args.seed, 0))
    checks.outputs(files={"--json": args.json})
    if not (math.isfinite(args.yaw_range_deg) and args.yaw_range_deg >= 0):
        raise ConfigError(f"--yaw-range-deg {args.yaw_range_deg}: must be a finite angle >= 0")
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    res = evaluate_detector(args.weights, args.scenes, args.seed, math.radians(args.yaw_range_deg),
                            progress=not args.no_progress and sys.stderr.isatty(), backend=args.backend)
    write_json(args.json, res)
    e = res["peg_error_mm"]
    b, c = res["paper_recipe_peg_error_mm"], res["box_centre_peg_error_mm"]
    print(f"taskctl eval detector: {res['scenes']} {args.backend} scenes (seed {args.seed}, yaw +-{args.yaw_range_deg:g} deg): "
          f"detection rate {res['detection_rate']:.3f}; peg x/y error mm mean {e['mean']:.2f} / p95 {e['p95']:.2f} / "
          f"max {e['max']:.2f} (paper recipe: p95 {b['p95']:.2f}, max {b['max']:.2f}; box centre on the plane: "
          f"p95 {c['p95']:.2f}, max {c['max']:.2f}); box IoU mean "
          f"{res['box_iou']['mean']:.3f}; median ms: detector {res['detector_ms_median']:.2f}, "
          f"localise {res['localize_ms_median']:.2f} (capture excluded); wrote {shown(args.json)}")
    return 0


# -- taskctl eval align -----------------------------------------------------------------------------


def _add_align(sub: Any) -> None:
    p = sub.add_parser("align", help="stage 2 from many starts: success rate, time, traveling score",
                       description="Evaluate an alignment method (ppo, dqn, spiral) from random starts over the "
                                   "grid region, in the physics sim (default) or the offline grid env.")
    p.add_argument("--method", required=True, metavar="NAME",
                   help="spiral, or a shipped policy's name (ppo, dqn, ppo_touch, dqn_touch, ...: the folders "
                        "under models/policies); the same names as eval paper's --methods")
    p.add_argument("--policy", default=None, help="another policy folder to run under the method's name "
                                                  "(its manifest's algorithm must be the method's)")
    p.add_argument("--starts", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--offline", action="store_true", help="evaluate in the offline grid env instead")
    p.add_argument("--grid", default="data/grid.npz", help="grid file for --offline")
    p.add_argument("--world", choices=("realistic", "ideal"), default="realistic",
                   help="the cell: a real cell's residual errors and sensor noise (default), or none")
    p.add_argument("--backend", choices=BACKENDS, default="pybullet",
                   help="the physics engine of the cell (the same cell and realistic draw in both): the trials "
                        "follow configs/gear_assembly.yaml or configs/gear_assembly_mujoco.yaml")
    p.add_argument("--policy-only", action="store_true",
                   help="the network's own actions alone (the PPO's mean, the DQN's argmax; the paper's system): "
                        "no local search and no decoding unless --decode names one")
    p.add_argument("--decode", default=None, metavar="NAMES",
                   help="hand-written decodings between the network and the servo, from the policy's manifest: "
                        "schedule (its step-size schedule), revisits (a DQN's revisit rule), comma-separated, "
                        "or 'manifest' for all it has; the record names them and counts the actions they changed")
    p.add_argument("--camera-resolution", choices=("native", "reader"), default="native",
                   help="render the wrist camera's frames at its 320x240 (default) or at the size the reader "
                        "asks for (the policy's input): backend.camera.resolution")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="Align.KEY=VALUE",
                   help="an Align parameter, as in a task file, e.g. --set Align.micro_radius_mm=2 "
                        "(--offline: Align.step_decay and Align.step_min_gain, its step schedule)")
    p.add_argument("--perturb", default=None, metavar="NAME=VALUE",
                   help="a change to the cell, as in eval paper (e.g. platform_yaw_deg=3, camera_rot_deg=1)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_align)


def _align(args: argparse.Namespace) -> int:
    from taskctl.commands import checks
    from taskctl.core.errors import ConfigError
    from taskctl.core.io import write_json
    from taskctl.evaluation.align import eval_align_sim, node_overrides
    from taskctl.evaluation.methods import parse_decode, resolve_method
    from taskctl.evaluation.perturbations import parse_perturbation
    from taskctl.trials.stage2 import PIPELINE_CONFIGS

    if args.starts < 1:
        raise ConfigError(f"--starts must be >= 1, got {args.starts}")
    checks.ints(starts=(args.starts, 1), seed=(args.seed, 0))
    checks.outputs(files={"--json": args.json})
    if args.offline and args.perturb:
        raise ConfigError(f"--perturb {args.perturb}: a change to the simulated cell; --offline replays a grid file")
    overrides = node_overrides(args.overrides)
    method = resolve_method(args.method, args.policy)
    decode = parse_decode(args.decode, method)
    decoding_keys = sorted(set(overrides) & {"step_decay", "step_min_gain", "avoid_revisits", "decode", "local_search"})
    if decoding_keys and (args.policy_only or decode):
        raise ConfigError(f"--set {', '.join('Align.' + k for k in decoding_keys)}: --policy-only and --decode say "
                          "what stands between the network and the servo; give one or the other")
    if args.offline:
        from taskctl.core.extras import require

        require("train", "taskctl eval align --offline")  # the offline envs are gymnasium's
        from taskctl.evaluation.align_offline import eval_align_offline

        res = eval_align_offline(args.method, args.starts, args.seed, args.policy, args.grid, overrides, decode)
    else:
        pert = parse_perturbation(args.perturb) if args.perturb else None
        res = eval_align_sim(args.method, args.starts, args.seed, args.policy, progress=not args.no_progress,
                             align_overrides=overrides, world=args.world, policy_only=args.policy_only,
                             decode=decode, backend={"camera": {"resolution": args.camera_resolution}},
                             run_config=PIPELINE_CONFIGS[args.backend],
                             perturb=pert)
    t = res.get("time_s", {})
    print(f"{res['method']} ({res['mode']}{', ' + res['perturb'] if res.get('perturb') else ''}): success {res['success_rate'] * 100:.1f} % of {res['starts']}, "
          + (f"time mean {t['mean']:.2f} s median {t['median']:.2f} s p95 {t['p95']:.2f} s, " if t else "")
          + f"ATS {res['ats'] if res['ats'] is None else round(res['ats'], 3)}"
          + (f", measured ATS {res['ats_measured']}, found by {res['found_by']}" if "found_by" in res else "")
          + (f"; decoding {res['decoding']}, cells seen in training {res['cells_seen_in_training']}"
             if "cells_seen_in_training" in res else ""))
    if args.json:
        write_json(args.json, res)
    return 0


# -- taskctl eval faults ----------------------------------------------------------------------------


def _add_faults(sub: Any) -> None:
    from taskctl.evaluation.faults import DEFAULT_BASE, DEFAULT_DIR

    p = sub.add_parser("faults", help="the whole assembly under each injected fault: success, recoveries, peak force",
                       description="Run the whole assembly once without faults and under each fault config "
                                   "(configs/faults/*.yaml) for several seeds; report success, recovery count, "
                                   "peak force and whether the robot ended at rest.")
    p.add_argument("--json", type=Path, required=True, help="write the results here (atomically)")
    p.add_argument("--seeds", type=int, default=3, help="seeds 0 .. N-1 per fault (default 3)")
    p.add_argument("--backend", choices=BACKENDS, default="pybullet",
                   help="the physics engine: mujoco runs each fault config's faults: section over "
                        "configs/gear_assembly_mujoco.yaml (or --base) instead of the file's own base")
    p.add_argument("--base", type=Path, default=None,
                   help=f"the fault-free run config (default {DEFAULT_BASE}, or the --backend's run config)")
    p.add_argument("--faults", type=Path, default=DEFAULT_DIR, help="folder of fault configs")
    p.add_argument("--only", action="append", default=None, metavar="NAME", help="only this fault (repeatable)")
    p.set_defaults(func=_faults)


def _faults(args: argparse.Namespace) -> int:
    import logging

    from taskctl.commands import checks
    from taskctl.core.errors import ConfigError
    from taskctl.core.io import write_json
    from taskctl.evaluation.faults import BACKEND_BASES, evaluate_faults, fault_configs, table
    from taskctl.run.assembly import load_run_config

    logging.disable(logging.WARNING)  # one line per run below, not the runner's chatter
    if args.seeds < 1:
        raise ConfigError(f"--seeds must be >= 1, got {args.seeds}")
    checks.ints(seeds=(args.seeds, 1))
    checks.outputs(files={"--json": args.json})
    base = args.base or BACKEND_BASES[args.backend]
    if not base.is_file():
        raise ConfigError(f"--base {base}: file not found")
    engine = load_run_config(base).cfg.backend.get("type", "pybullet")
    if engine != args.backend:
        raise ConfigError(f"--base {base}: its backend.type is {engine}, not --backend {args.backend}")
    fault_configs(args.faults, args.only)  # fail fast, before the first run
    res = evaluate_faults(base, args.faults, args.seeds, args.only,
                          log=lambda s: print(s, file=sys.stderr, flush=True), rebase=args.backend != "pybullet")
    res["backend"] = args.backend
    write_json(args.json, res)
    print(table(res))
    print(f"wrote {shown(args.json)}")
    return 0


# -- taskctl eval paper -----------------------------------------------------------------------------


def sized(args: argparse.Namespace) -> argparse.Namespace:
    """Fill the sizes not given on the command line: the paper's (PaperArgs), or with --quick
    :data:`~taskctl.evaluation.paper.tasks.QUICK`'s."""
    from taskctl.evaluation.paper.tasks import QUICK, PaperArgs

    base = QUICK if args.quick else {k: getattr(PaperArgs, k) for k in QUICK}
    for k, v in base.items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    return args


def engine_and_executor(args: argparse.Namespace) -> tuple[str, str]:
    """eval paper's ``--backend`` names the engine (pybullet, mujoco) or, as it did before there
    were two engines, the executor (local, ray); ``--executor`` names the executor."""
    from taskctl.core.errors import ConfigError

    engine, executor = "pybullet", args.executor
    if args.backend in ("local", "ray"):
        if executor is not None and executor != args.backend:
            raise ConfigError(f"--backend {args.backend} and --executor {executor}: two executors; give one")
        executor = args.backend
    elif args.backend is not None:
        engine = args.backend
    return engine, executor or "local"


def _add_paper(sub: Any) -> None:
    from taskctl.evaluation.paper.tasks import METHODS, QUICK, QUICK_WORKERS, PaperArgs
    from taskctl.evaluation.perturbations import PERTURBATIONS

    p = sub.add_parser("paper", help="the paper's experiments: all methods from the same starts, the whole pipeline",
                       description="Rerun the paper's experiments in the physics sim: success rate (Wilson 95 % "
                                   "interval), run time, traveling score on the measured tool path (and on the "
                                   "set-points) for spiral search and the offline and fine-tuned DQN/PPO, each "
                                   "policy alone (the paper's system) and assisted by Align's local search, with "
                                   "who found the hole, from the same random starts; the whole pipeline's time by "
                                   "stage, and optionally the same under perturbations. Resumable "
                                   "(DIR/trials.jsonl); writes DIR/results.json, DIR/report.md and PNG figures.")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--starts", type=int, default=None,
                   help=f"random starts per method (default 100, the paper's; --quick: {QUICK['starts']})")
    p.add_argument("--quick", action="store_true",
                   help=f"the same rows on fewer starts and whole runs, for a check of a change: {QUICK['starts']} "
                        f"starts per row, {QUICK['pipeline_seeds']} pipeline runs, {QUICK['perturb_starts']} starts "
                        f"per perturbation (about 4 min with --workers {QUICK_WORKERS} on an idle 2-core machine); "
                        "--starts, --pipeline-seeds and --perturb-starts still win")
    p.add_argument("--seed", type=int, default=0, help="seed of the starts, the trial seeds and the pipeline seeds")
    p.add_argument("--workers", type=int, default=1,
                   help="worker processes (local) or CPUs of a local Ray instance (not used with --address)")
    p.add_argument("--backend", choices=(*BACKENDS, "local", "ray"), default=None,
                   help="the physics engine of the trials' cells and the pipeline runs (pybullet, the default, or "
                        "mujoco: configs/gear_assembly_mujoco.yaml); local or ray: the executor (--executor)")
    p.add_argument("--executor", choices=("local", "ray"), default=None,
                   help="local (default): multiprocessing (spawn); ray: a Ray cluster (--address) or a local instance")
    p.add_argument("--address", "--ray-address", dest="ray_address", default=None, metavar="ADDR",
                   help="with --executor ray: the cluster (HOST:PORT, or auto: $RAY_ADDRESS or the one `ray start` "
                        "started here); default: start a local instance of --workers CPUs")
    p.add_argument("--methods", nargs="+", choices=tuple(METHODS), default=list(METHODS))
    p.add_argument("--pipeline-seeds", type=int, default=None, help="whole-pipeline runs (0: none; default 20)")
    p.add_argument("--pipeline-config", default=None,
                   help=f"the whole runs' config (default {PaperArgs.pipeline_config}, or the --backend's)")
    p.add_argument("--pipeline-policy", default=None,
                   help="Align policy for the pipeline (default: the one the task file's Align node names)")
    p.add_argument("--budget-s", type=float, default=None,
                   help="stage-2 time budget per trial (s; default the paper's, taskctl.trials.stage2.BUDGET_S)")
    p.add_argument("--world", choices=("realistic", "ideal"), default="realistic",
                   help="the cell: a real cell's residual errors and sensor noise (default), or none")
    p.add_argument("--perturb", action="append", default=[], metavar="NAME=VALUE",
                   help="repeatable; one of: " + "; ".join(f"{k}: {v}" for k, v in PERTURBATIONS.items()))
    p.add_argument("--perturb-starts", type=int, default=None,
                   help="starts per method under each perturbation (default 30)")
    p.add_argument("--no-policy-only", dest="policy_only", action="store_false",
                   help="leave out the policy-only rows (each policy's offsets alone, the paper's system)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="Align.KEY=VALUE",
                   help="an Align parameter for every trial and pipeline run, as in a task file, e.g. "
                        "--set Align.micro_radius_mm=2")
    p.add_argument("--max-trials", type=int, default=None, help="stop after this many new runs (resume later)")
    p.add_argument("--fresh", action="store_true", help="discard DIR/trials.jsonl and start over")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_paper)


def _paper(args: argparse.Namespace) -> int:
    from taskctl.commands import checks
    from taskctl.core.errors import ConfigError
    from taskctl.core.io import output_lock
    from taskctl.evaluation.paper.report import number
    from taskctl.evaluation.paper.runner import check, run_paper
    from taskctl.evaluation.paper.tasks import METHODS, PaperArgs
    from taskctl.evaluation.perturbations import parse_perturbation
    from taskctl.trials.stage2 import BUDGET_S, PIPELINE_CONFIGS

    sized(args)
    args.budget_s = BUDGET_S if args.budget_s is None else args.budget_s
    engine, executor = engine_and_executor(args)
    checks.ints(starts=(args.starts, 1), seed=(args.seed, 0), workers=(args.workers, 1),
                pipeline_seeds=(args.pipeline_seeds, 0), perturb_starts=(args.perturb_starts, 1),
                max_trials=(args.max_trials, 0))
    checks.outputs(folders={"--out": args.out})
    pa = PaperArgs(starts=args.starts, seed=args.seed, methods=tuple(m for m in METHODS if m in args.methods),
                   pipeline_seeds=args.pipeline_seeds,
                   pipeline_config=args.pipeline_config or PIPELINE_CONFIGS[engine], engine=engine,
                   pipeline_policy=args.pipeline_policy, budget_s=args.budget_s,
                   perturb=tuple(parse_perturbation(p).key for p in args.perturb), perturb_starts=args.perturb_starts,
                   world=args.world, policy_only=args.policy_only, align_set=tuple(args.overrides))
    check(pa, args.workers, executor)  # before the lock creates --out
    if args.ray_address and executor != "ray":
        raise ConfigError(f"--address {args.ray_address}: only with --backend ray (--executor ray)")
    from taskctl.core import extras

    figures = not extras.missing("plot")
    if not figures:
        print(f"eval paper: no PNG figures (results.json and report.md as ever): {extras.install_hint('plot')}")
    with output_lock(Path(args.out) / "trials.jsonl", "--out"):  # two evaluations never append to one log
        res = run_paper(pa, args.out, workers=args.workers, backend=executor, ray_address=args.ray_address,
                        fresh=args.fresh, max_trials=args.max_trials, progress=not args.no_progress,
                        figures=figures)
    for s in res["methods"].values():
        if s.get("n"):
            lo, hi = s["success_ci95"]
            print(f"{s['label']:>32}: SR {s['success_rate'] * 100:5.1f} % [{lo * 100:.0f}, {hi * 100:.0f}] of "
                  f"{s['n']}, time mean {s['time_s']['mean']:.2f} s, ATS measured {number(s['ats_measured'])}, "
                  f"set-points {number(s['ats'])}")
        else:
            print(f"{s['label']:>32}: {s.get('reason', 'not run')}")
    pipe = res["pipeline"]
    if pipe.get("n"):
        print(f"{'pipeline':>32}: SR {pipe['success_rate'] * 100:.0f} % of {pipe['n']}, stages 1+2 "
              f"{pipe['assembly_s']['mean']:.2f} s, stage 1 {pipe['stage1_s']['mean']:.2f} s")
    r = res["runs"]
    print(f"{r['done']}/{r['total']} runs done ({r['this_call']} this call, {r['this_call_wall_s']:.0f} s); "
          f"report: {Path(args.out) / 'report.md'}")
    return 0


def _add_paper_summary(sub: Any) -> None:
    p = sub.add_parser("paper-summary", help="the paper's table for several worlds side by side",
                       description="Read the results.json of `taskctl eval paper` runs (one per world, e.g. "
                                   "docs/results/realistic and docs/results/ideal) and write one report with their "
                                   "tables side by side, the paper's numbers and the local search's contribution.")
    p.add_argument("--runs", type=Path, nargs="+", required=True, metavar="DIR", help="evaluation folders")
    p.add_argument("--out", type=Path, required=True, help="the report to write (markdown)")
    p.set_defaults(func=_paper_summary)


def _paper_summary(args: argparse.Namespace) -> int:
    from taskctl.evaluation.paper.summary import write_summary

    write_summary(args.runs, args.out)
    print(f"wrote {shown(args.out)}")
    return 0


# -- taskctl eval spread ----------------------------------------------------------------------------


def _add_spread(sub: Any) -> None:
    p = sub.add_parser("spread", help="mean +- sd over training seeds of eval align runs on the same starts",
                       description="Read the JSON of `taskctl eval align` runs, one per training seed of a design, "
                                   "from the same starts (method, starts, seed, world and policy-only equal), and "
                                   "report each seed's figures and their mean +- sd (sample sd): success rate, "
                                   "stage-2 mean time, measured-path ATS.")
    p.add_argument("--runs", type=Path, nargs="+", required=True, metavar="JSON", help="eval align --json outputs")
    p.add_argument("--labels", nargs="+", default=None, help="one label per run (default: the policy folder)")
    p.add_argument("--json", type=Path, default=None, help="write the spread here (atomically)")
    p.add_argument("--md", type=Path, default=None, help="write the table here (markdown)")
    p.set_defaults(func=_spread)


def _spread(args: argparse.Namespace) -> int:
    from taskctl.commands import checks
    from taskctl.core.io import atomic_write_text, write_json
    from taskctl.evaluation.spread import seed_spread, spread_markdown

    checks.outputs(files={"--json": args.json, "--md": args.md})
    res = seed_spread(args.runs, args.labels)
    table = spread_markdown(res)
    if args.json:
        write_json(args.json, res)
    if args.md:
        atomic_write_text(args.md, table)
    print(table, end="")
    return 0
