"""``taskctl finetune WHAT``: fine-tune an offline alignment policy (``ppo``, ``dqn``) in the physics sim.

Each fine-tuner is one entry of :data:`FINETUNERS` (the pattern of ``taskctl train``): a
function ``(subparsers, name) -> None`` that adds ``taskctl finetune <name>`` and sets ``func``.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

from taskctl.core.errors import shown


def _add_rl_finetuner(sub: Any, name: str) -> None:
    """``taskctl finetune ppo|dqn``: the sparse-reward sim fine-tune of an offline policy."""
    p = sub.add_parser(
        name,
        help=f"fine-tune the {name.upper()} policy in the physics sim (sparse reward)",
        description=f"Load the offline {name.upper()} policy's weights into SB3, continue training in the "
        "pybullet cell (the real Align behaviour, reward 1 when the gear drops onto the peg), evaluate on "
        "fixed starts, keep the best, export safetensors + manifest (naming the parent).",
    )
    p.add_argument("--policy", type=Path, default=None,
                   help=f"parent policy folder (default taskctl/models/policies/{name})")
    p.add_argument("--steps", type=int, default=None, help="environment steps (overrides total_timesteps)")
    p.add_argument("--out", type=Path, default=None,
                   help=f"output folder (default taskctl/models/policies/{name}_finetuned)")
    p.add_argument("--seed", type=int, default=None, help="seed (overrides seed)")
    p.add_argument("--max-wall-s", type=float, default=None,
                   help="wall-time limit in s for training and its evaluations (overrides max_wall_s)")
    p.add_argument("--config", type=Path, default=Path("configs/train/finetune.yaml"),
                   help="fine-tune config YAML (default configs/train/finetune.yaml)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, e.g. --set eval_starts=5 --set ppo.n_steps=64 (repeatable)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run, algo=name)


def _run(args: argparse.Namespace) -> int:
    from taskctl.commands import checks
    from taskctl.core import config as cfg
    from taskctl.core.errors import ConfigError
    from taskctl.core.extras import require

    require("train", f"taskctl finetune {args.algo}")
    from taskctl.training.finetune import FinetuneConfig, finetune

    overrides = list(args.overrides)
    for flag, key in ((args.steps, "total_timesteps"), (args.seed, "seed"), (args.max_wall_s, "max_wall_s"),
                      (args.policy, "policy"), (args.out, "out")):
        if flag is not None:
            overrides.append(f"{key}={flag}")
    overrides.append(f"algo={args.algo}")
    if any(o.split("=", 1)[0].strip() == "algo" for o in args.overrides):
        raise ConfigError(f"--set algo=...: the algorithm is the command's (`taskctl finetune {args.algo}`)")
    checks.ints(seed=(args.seed, 0), steps=(args.steps if args.steps is not None and args.steps > 0 else None, 1))
    conf = cfg.load(FinetuneConfig, args.config, overrides)
    checks.outputs(folders={"--out": conf.out_dir()})
    print(f"taskctl finetune {conf.algo}: parent {conf.parent_dir()}, up to {conf.total_timesteps} steps or "
          f"{conf.max_wall_s:.0f} s wall, seed {conf.seed}, out {conf.out_dir()}")
    r = finetune(conf, progress=not args.no_progress, log=print, source=str(args.config))

    def sr(m: dict[str, Any]) -> str:
        steps = f"{m['mean_steps']:.2f}" if m.get("mean_steps") is not None else "-"
        return f"SR {m['success_rate']:.3f} ({m['n_success']}/{m['n_starts']}), mean steps {steps}"

    print(f"parent: {sr(r.parent_metrics)}; best @ {r.best_step} steps: {sr(r.best_metrics)}; "
          f"{r.total_steps} steps in {r.wall_time_s:.1f} s ({r.eval_time_s:.1f} s evaluating)"
          f"{', stopped by the wall-time limit' if r.stopped_by_wall else ''}")
    if r.comparison is not None:
        c = r.comparison
        print(f"same {len(c['starts_mm'])} starts: parent {sr(c['parent'])} -> fine-tuned {sr(c['finetuned'])}")
    print(f"wrote {shown(r.manifest)} and {shown(r.manifest.parent / 'policy.safetensors')}")
    return 0


#: Fine-tuner name -> function adding its ``taskctl finetune <name>`` parser.
FINETUNERS: dict[str, Callable[[Any, str], None]] = {
    "ppo": _add_rl_finetuner,
    "dqn": _add_rl_finetuner,
}


def register(subparsers: Any) -> None:
    """Add ``taskctl finetune`` with one sub-command per :data:`FINETUNERS` entry."""
    parser = subparsers.add_parser("finetune", help="fine-tune a policy in the physics sim (" + ", ".join(FINETUNERS) + ")",
                                   description=__doc__.splitlines()[0] if __doc__ else None)
    sub = parser.add_subparsers(dest="finetuner", metavar="WHAT", parser_class=type(parser))
    sub.required = True
    for name, add in FINETUNERS.items():
        add(sub, name)
