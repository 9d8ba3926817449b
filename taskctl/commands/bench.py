"""``taskctl bench insertion|motion|detector|eval|train``: the physics and motion contract of the cell,
the detector's training and latency on procedural images, the evaluation's throughput by worker count,
and offline training's throughput by image pool and torch threads."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any


def register(sub: Any) -> None:
    p = sub.add_parser("bench", help="benchmarks of the cell's physics and motion",
                       description="Measure the physics (insertion, mesh) and motion (FK, IK, Ruckig, "
                                   "real-time factor) contract of the simulated cell; train and time the detector on "
                                   "procedural images.")
    bs = p.add_subparsers(dest="bench", metavar="WHICH", parser_class=type(p))
    bs.required = True
    ins = bs.add_parser("insertion", help="guarded descents at lateral offsets; mesh checks")
    ins.add_argument("--json", type=Path, default=None, help="write the results here")
    ins.add_argument("--seed", type=int, default=0, help="directions of the offsets")
    ins.add_argument("--backend", choices=("pybullet", "mujoco"), default="pybullet",
                     help="the physics engine of the cell (the ideal world: exact sensors)")
    ins.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                     help="with --backend mujoco: a backend setting, e.g. scene.physics.time_step_ms=0.25")
    ins.set_defaults(func=_insertion)
    mo = bs.add_parser("motion", help="FK vs pybullet, IK, Ruckig timing; real-time factor and where the time goes",
                       description="The motion library's accuracy and timing, then the real-time factor of grasp + "
                                   "return and of the whole assembly, each with the camera streaming (320x240 at "
                                   "10 Hz) and on demand, their wall time split by part (physics, force reflex, "
                                   "rendering, controller, inference, safety, logging, channel sampler, setup).")
    mo.add_argument("--json", type=Path, default=None, help="write the results here")
    mo.add_argument("--markdown", type=Path, default=None, help="write the real-time table here (markdown)")
    mo.add_argument("--n", type=int, default=1000, help="random configurations / targets (default 1000)")
    mo.add_argument("--seed", type=int, default=0)
    mo.add_argument("--backend", choices=tuple(MOTION_CONFIGS), default="pybullet",
                    help="the physics engine of the real-time runs (their default configs); mujoco's camera "
                         "renders on demand only (no streaming runs)")
    mo.add_argument("--config", type=Path, default=None,
                    help="the whole assembly's run config (default: make run's, configs/gear_assembly.yaml, or "
                         "the --backend's)")
    mo.add_argument("--grasp-config", type=Path, default=None,
                    help="the grasp + return run config (default configs/bench_grasp_return[_mujoco].yaml)")
    mo.add_argument("--runs", choices=("grasp_return", "assembly", "both"), default="both",
                    help="which real-time runs (default both)")
    mo.add_argument("--no-profile", action="store_true",
                    help="leave out the profile of one control tick (the whole assembly once more, under cProfile)")
    mo.set_defaults(func=_motion)
    _add_detector(bs)
    _add_eval(bs)
    _add_train(bs)


def _add_train(bs: Any) -> None:
    tr = bs.add_parser("train", help="offline training's env steps/s by image_pool and torch threads, one run",
                       description="Offline training throughput: environment steps per second of a PPO/DQN "
                       "training config on its own records, for each (image_pool, torch threads) variant, all "
                       "measured in one run, the first variant the baseline. Needs the 'train' extra.")
    tr.add_argument("--config", type=Path, default=Path("configs/train/ppo_touch.yaml"),
                    help="training config (default configs/train/ppo_touch.yaml)")
    tr.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    tr.add_argument("--steps", type=int, default=4096, help="timed env steps per variant (default 4096)")
    tr.add_argument("--pools", type=int, nargs="+", default=[1, 2], metavar="P",
                    help="image_pool values (default 1 2; the first is the baseline's)")
    tr.add_argument("--threads", type=int, nargs="+", default=[1, 2], metavar="T",
                    help="torch thread counts (default 1 2; the first is the baseline's)")
    tr.add_argument("--json", type=Path, default=None, help="write the results here")
    tr.set_defaults(func=_train)


def _train(args: argparse.Namespace) -> int:
    from taskctl.commands import checks
    from taskctl.core import config as cfg
    from taskctl.core.extras import require
    from taskctl.core.io import write_json

    require("train", "taskctl bench train")
    from taskctl.evaluation.bench_train import bench_train
    from taskctl.policy.networks import IMAGE_POOLS
    from taskctl.training.rl_config import TrainConfig

    checks.ints(steps=(args.steps, 1))
    for t in args.threads:
        checks.ints(threads=(t, 1))
    for p in args.pools:
        if p not in IMAGE_POOLS:
            raise cfg.ConfigError(f"--pools: {p} is not an image_pool (allowed: {', '.join(map(str, IMAGE_POOLS))})")
    checks.outputs(files={"--json": args.json})
    config = cfg.load(TrainConfig, args.config, args.set)
    res = bench_train(config, [(p, t) for p in args.pools for t in args.threads], args.steps)
    for r in res["variants"]:
        print(f"image_pool {r['image_pool']}, {r['threads']} thread(s): {r['steps']} steps in {r['wall_s']:.1f} s = "
              f"{r['steps_per_s']:.0f} env steps/s (x{r['speedup']:.2f}); rollouts {r['rollout_s']:.1f} s, "
              f"updates {r['update_s']:.1f} s")
    if args.json:
        write_json(args.json, res)
    return 0


def _add_detector(bs: Any) -> None:
    from taskctl.evaluation import detector_bench

    de = bs.add_parser("detector", help="train the detector on procedural images: time, accuracy, latency",
                       description=detector_bench.__doc__)
    de.add_argument("--work", type=Path, required=True, help="folder for the dataset and the model")
    de.add_argument("--train", type=int, default=2000)
    de.add_argument("--val", type=int, default=300)
    de.add_argument("--seed", type=int, default=1)
    de.add_argument("--config", type=Path, default=detector_bench.DEFAULT_CONFIG)
    de.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    de.set_defaults(func=_detector)


def _add_eval(bs: Any) -> None:
    from taskctl.evaluation.paper.tasks import METHODS

    ev = bs.add_parser("eval", help="eval paper's runs per wall minute at 1 and 2 workers; where the time goes",
                       description="Run one small, fixed `taskctl eval paper` (default: 4 starts each of the spiral "
                                   "and the assisted PPO, seed 0, 50 s budget, no pipeline runs) once per worker "
                                   "count; report runs per wall minute, the speed-up over the first count, the "
                                   "worker-seconds spent on start-up, cell builds, trials and idle, the machine's "
                                   "other load, and whether the records are identical.")
    ev.add_argument("--workers", type=int, nargs="+", default=[1, 2], metavar="N",
                    help="worker counts, the first is the baseline (default 1 2)")
    ev.add_argument("--starts", type=int, default=4, help="starts per method (default 4)")
    ev.add_argument("--methods", nargs="+", choices=tuple(METHODS), default=["spiral", "ppo"])
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--budget-s", type=float, default=None,
                    help="stage-2 budget per trial (s; default the paper's, taskctl.trials.stage2.BUDGET_S)")
    ev.add_argument("--world", choices=("realistic", "ideal"), default="realistic")
    ev.add_argument("--backend", choices=("local", "ray"), default="local")
    ev.add_argument("--from-log", type=Path, default=None, metavar="DIR",
                    help="run nothing: project the worker counts' speed-up from an `eval paper --out DIR` log's "
                         "measured run times, scheduled as the pool schedules them")
    ev.add_argument("--json", type=Path, default=None, help="write the results here")
    ev.set_defaults(func=_eval)


def _eval(args: argparse.Namespace) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import math

    from taskctl.commands import checks
    from taskctl.core.errors import ConfigError
    from taskctl.core.io import write_json
    from taskctl.evaluation.bench_eval import bench_eval, schedule_log
    from taskctl.trials.stage2 import BUDGET_S

    checks.ints(starts=(args.starts, 1), seed=(args.seed, 0))
    for w in args.workers:
        checks.ints(workers=(w, 1))
    checks.outputs(files={"--json": args.json})
    args.budget_s = BUDGET_S if args.budget_s is None else args.budget_s
    if not (math.isfinite(args.budget_s) and args.budget_s > 0):
        raise ConfigError(f"--budget-s must be a positive number of seconds, got {args.budget_s}")
    if args.from_log is not None:
        proj = schedule_log(args.from_log, args.workers)
        print(f"{proj['log']}: {proj['runs']} runs, {proj['run_wall_s_total']:.0f} s of run wall time (longest "
              f"{proj['longest_run_s']:.1f} s); on free cores, projected: " + ", ".join(
                  f"{n} worker(s) x{b:.2f}" for n, b in proj["free_cores_bound"].items()))
        if args.json:
            write_json(args.json, proj)
        return 0
    res = bench_eval(workers=args.workers, starts=args.starts, methods=args.methods, seed=args.seed,
                     budget_s=args.budget_s, world=args.world, backend=args.backend)
    for c in res["counts"]:
        ws = c["worker_s"]
        load = "n/a" if c["other_load_cores"] is None else f"{c['other_load_cores']:.2f}"
        print(f"{c['workers']} worker(s): {c['runs']} runs in {c['wall_s']:.1f} s = {c['runs_per_min']:.2f} runs/min "
              f"(x{c['speedup']:.2f}); worker-s {ws['total']:.1f}: start-up {ws['startup_s']:.1f}, cells "
              f"{ws['cells_s']:.1f} ({c['cells_built']} built), trials {ws['trials_s']:.1f}, idle {ws['idle_s']:.1f}; "
              f"{c['cpu_s_per_run']:.1f} CPU-s per run; other load {load} cores of {res['cpus']}"
              + (f"; free cores would give x{c['free_cores_bound']:.2f} (projected)" if "free_cores_bound" in c else ""))
    print(f"records identical across worker counts: {res['identical_results']}")
    if args.json:
        write_json(args.json, res)
    return 0 if res["identical_results"] and all(c["complete"] for c in res["counts"]) else 1


def _insertion(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from taskctl.commands import checks
    from taskctl.core.io import write_json
    from taskctl.evaluation.bench_insertion import bench_insertion

    checks.ints(seed=(args.seed, 0))
    checks.outputs(files={"--json": args.json})
    make = None
    if args.backend == "mujoco":
        from hw import registry
        from taskctl.core import yaml_io

        settings = yaml_io.apply_overrides({"type": "mujoco", "world": "ideal"}, args.overrides)
        registry.create(settings, "--set")  # a bad setting: one line, exit 2, before the grasp

        def make() -> Any:
            return registry.create(settings, "--set")
    elif args.overrides:
        from taskctl.core.errors import ConfigError

        raise ConfigError("bench insertion --set: only with --backend mujoco (pybullet's cell: its scene config)")
    res = bench_insertion(seed=args.seed, make=make)
    t = Table(title="guarded descent onto the peg (clearance 0.15 mm radial)")
    for col in ("offset mm", "direction deg", "outcome", "peak Fz N", "final height mm", "penetration mm"):
        t.add_column(col, justify="right")
    for r in res["trials"]:
        t.add_row(f"{r['offset_mm']:.2f}", f"{r['direction_deg']:g}", r["outcome"], f"{r['peak_force_z_n']:.1f}",
                  f"{r['final_height_mm']:+.3f}", f"{r['peak_penetration_mm']:.4f}")
    c = Console()
    c.print(t)
    m = res["mesh"]
    c.print(f"mesh: in phase seated={m['in_phase_seated']}, half pitch blocked={m['half_pitch_blocked']}, "
            f"rotary search meshed={m['rotary_search_meshed']} ({m['rotary_search_time_s']:.2f} s)")
    if args.json:
        write_json(args.json, res)
    k = res["contract"]
    c.print("effective / geometric radial clearance (mm) by direction: " + ", ".join(
        f"{e['direction_deg']:g} deg {e['effective_mm']:.4f} / {e['geometric_mm']:.4f}" for e in res["clearance"])
        + f"; peak penetration {k['peak_penetration_mm']:.4f} mm")
    cap = res["capture"]
    c.print(f"capture: not run ({cap['not_run']})" if "not_run" in cap else
            f"capture, C{cap['peg_chamfer_mm']:g} peg chamfer ({'shipped' if cap['shipped'] else 'candidate'}): "
            + ", ".join(f"{n} {v}" for n, v in cap["outcomes"].items()))
    return 0 if k["ok"] else 1


#: Each engine's (whole assembly, grasp + return) run configs for ``bench motion``.
MOTION_CONFIGS = {"pybullet": (Path("configs/gear_assembly.yaml"), Path("configs/bench_grasp_return.yaml")),
                  "mujoco": (Path("configs/gear_assembly_mujoco.yaml"), Path("configs/bench_grasp_return_mujoco.yaml"))}


def _motion(args: argparse.Namespace) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    from rich.console import Console

    from taskctl.commands import checks
    from taskctl.core.io import atomic_write_text, write_json
    from taskctl.evaluation.bench_motion import bench_kinematics
    from taskctl.evaluation.bench_realtime import (
        PARTS,
        RUNS,
        bench_realtime,
        markdown,
        tick_profile,
    )
    from taskctl.run.assembly import load_run_config

    checks.ints(seed=(args.seed, 0), n=(args.n, 1))
    checks.outputs(files={"--json": args.json, "--markdown": args.markdown})
    args.config = args.config or MOTION_CONFIGS[args.backend][0]
    args.grasp_config = args.grasp_config or MOTION_CONFIGS[args.backend][1]
    for cfg in (args.config, args.grasp_config):  # a bad config fails now, not after the kinematics
        engine = load_run_config(cfg).cfg.backend.get("type", "pybullet")
        if engine != args.backend:
            from taskctl.core.errors import ConfigError

            raise ConfigError(f"{cfg}: its backend.type is {engine}, not --backend {args.backend}")
    res: dict[str, Any] = dict(bench_kinematics(n=args.n, seed=args.seed))
    c = Console()
    c.print(f"FK max error {res['fk_max_error_m']:.2e} m; IK success {res['ik_success_rate'] * 100:.1f} %, "
            f"median {res['ik_median_ms']:.3f} ms, p99 {res['ik_p99_ms']:.3f} ms; Ruckig median "
            f"{res['ruckig_median_ms']:.4f} ms")
    rt = bench_realtime(args.config, args.grasp_config, RUNS if args.runs == "both" else (args.runs,),
                        stream=args.backend == "pybullet")
    rt["backend"] = args.backend
    res["realtime"] = rt
    for r in rt["runs"]:
        split = ", ".join(f"{k} {r['wall_s_per_sim_s'][k]:.3f}" for k in PARTS)
        load = ", ".join("n/a" if x is None else f"{x:.2f}" for x in r["load_avg_1min"])
        c.print(f"{r['name']}: {r['status']}, {r['realtime_factor']:.2f}x real time ({r['sim_time_s']:.2f} s simulated "
                f"in {r['wall_time_s']:.2f} s; load {load}; camera {r['camera']}, {r['frames']} frames); physics "
                f"alone {r['physics_floor_factor']:.2f}x, this run {r['of_physics_floor']:.2f} of it; Python "
                f"{r['python_s_per_sim_s']:.3f} s per simulated s; wall s per simulated s: {split}")
    prof = None
    if not args.no_profile:
        prof = res["tick_profile"] = tick_profile(args.config)
        c.print(f"one control tick of {prof['config']} under cProfile ({prof['ticks']} ticks): " + "; ".join(
            f"{r['seam'].strip()} {r['calls_per_tick']:.2f} calls {r['us_per_tick']:.0f} us" for r in prof["seams"]))
    if args.json:
        write_json(args.json, res)
    if args.markdown:
        atomic_write_text(args.markdown, markdown(rt, prof))
    return 0


def _detector(args: argparse.Namespace) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    from taskctl.commands import checks
    from taskctl.evaluation.detector_bench import bench_detector

    checks.ints(seed=(args.seed, 0), train=(args.train, 1), val=(args.val, 1))
    checks.outputs(folders={"--work": args.work})
    out = bench_detector(args.work, args.train, args.val, args.seed, args.config, args.set,
                         progress=sys.stderr.isatty())
    print(json.dumps(out, indent=2))
    return 0
