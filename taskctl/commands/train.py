"""``taskctl train WHAT``: train a model (``ppo``, ``dqn``: offline alignment policies; ``detector``).

Each trainer is one entry of :data:`TRAINERS`: a function ``(subparsers, name) -> None``
that adds the ``taskctl train <name>`` parser and sets ``func``. Adding a trainer (e.g.
``detector``) is one such function and one dict entry.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

from taskctl.core.errors import shown


def _add_rl_trainer(sub: Any, name: str) -> None:
    """``taskctl train ppo|dqn``: offline grid training of an alignment policy."""
    p = sub.add_parser(
        name,
        help=f"train the {name.upper()} alignment policy on the offline grid",
        description=f"Train the {name.upper()} alignment policy offline on a recorded grid file "
        "(the paper's pre-training), keep the best exact evaluation, export safetensors + manifest.",
    )
    p.add_argument("--config", type=Path, default=Path(f"configs/train/{name}.yaml"),
                   help=f"training config YAML (default configs/train/{name}.yaml)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, e.g. --set ppo.learning_rate=1e-4 (repeatable)")
    p.add_argument("--steps", type=int, default=None, help="total environment steps (overrides total_timesteps)")
    p.add_argument("--out", type=Path, default=None, help="policy output directory (overrides out)")
    p.add_argument("--seed", type=int, default=None, help="training seed (overrides seed)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run_rl, algo=name)


def _run_rl(args: argparse.Namespace) -> int:
    from taskctl.commands import checks
    from taskctl.core import config as cfg
    from taskctl.core.errors import ConfigError
    from taskctl.core.extras import require

    require("train", f"taskctl train {args.algo}")
    from taskctl.training.rl import train
    from taskctl.training.rl_config import TrainConfig

    overrides = list(args.overrides)
    if args.steps is not None and args.steps > 0:  # <= 0: the config's own check names the key
        checks.ints(steps=(args.steps, 1))
    if args.steps is not None:
        overrides.append(f"total_timesteps={int(args.steps)}")
    if args.out is not None:
        overrides.append(f"out={args.out}")
    if args.seed is not None:
        checks.ints(seed=(args.seed, 0))
        overrides.append(f"seed={int(args.seed)}")
    conf = cfg.load(TrainConfig, args.config, overrides)
    checks.outputs(folders={"--out": conf.out})
    if conf.algo != args.algo:
        raise ConfigError(f"{args.config}: algo is {conf.algo!r} but the command is `taskctl train {args.algo}`; "
                          f"use configs/train/{args.algo}.yaml or --set algo={args.algo}")
    print(f"taskctl train {conf.algo}: grid {conf.grid}, up to {conf.total_timesteps} steps, seed {conf.seed}, out {conf.out}")
    result = train(conf, progress=not args.no_progress, log=print)
    m = result.best_metrics
    ats = f"{m['ats']:.2f}" if m.get("ats") is not None else "-"
    steps = f"{m['mean_steps']:.1f}" if m.get("mean_steps") is not None else "-"
    print(
        f"best @ {result.best_step} steps: SR {m['success_rate']:.3f} ({m['n_success']}/{m['n_starts']}), "
        f"mean steps {steps}, ATS {ats}; {result.total_steps} steps in {result.wall_time_s:.1f} s "
        f"({result.steps_per_s:.0f} steps/s training, {result.eval_time_s:.1f} s evaluating)"
        f"{', stopped early' if result.stopped_early else ''}"
    )
    print(f"wrote {shown(result.manifest)} and {shown(result.manifest.parent / 'policy.safetensors')}")
    return 0


def _add_detector_trainer(sub: Any, name: str) -> None:
    """``taskctl train detector``: the platform detector on a ``taskctl synth`` dataset."""
    p = sub.add_parser(
        name,
        help="train the platform detector on a synthetic dataset",
        description="Train the platform detector (TinyYolo) on a `taskctl synth` dataset dir, report the "
        "held-out (val split) metrics, write weights.safetensors + manifest.json.",
    )
    p.add_argument("--config", type=Path, default=Path("configs/train/detector.yaml"),
                   help="training config YAML (default configs/train/detector.yaml)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, e.g. --set epochs=1 --set dataset=data/synth (repeatable)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")

    def run(args: argparse.Namespace) -> int:
        import sys

        from taskctl.commands import checks
        from taskctl.training.train_detector import load_config, train_detector

        conf = load_config(args.config, args.overrides)
        checks.outputs(folders={"out": Path(conf.out)})
        print(f"taskctl train detector: dataset {conf.dataset}, input {conf.input_size[0]}x{conf.input_size[1]}, "
              f"{conf.epochs} epochs, seed {conf.seed}, out {conf.out}")
        m = train_detector(conf, progress=not args.no_progress and sys.stderr.isatty())
        c, s = m["center_error_px"], m["size_error_px"]
        fp = m["false_positive_rate"]
        fp_text = f"{fp:.3f} of {m['n_empty']} empty" if m["n_empty"] else "- (no empty images)"
        print(f"held-out ({m['n_images']} images): detection rate {m['detection_rate']:.3f} "
              f"({m['detected']}/{m['n_objects']} at IoU >= {m['iou_threshold']}), mean IoU {m['mean_iou']:.3f}, "
              f"centre error px mean {c['mean']:.2f} / p95 {c['p95']:.2f} / max {c['max']:.2f}, "
              f"size error px p95 {s['p95']:.2f}, false positives {fp_text}")
        print(f"trained in {m['train_wall_time_s']:.1f} s (CPU {m['train_cpu_time_s']:.1f} s); "
              f"wrote {shown(Path(conf.out) / 'weights.safetensors')} and {shown(Path(conf.out) / 'manifest.json')}")
        return 0

    p.set_defaults(func=run)


#: Trainer name -> function adding its ``taskctl train <name>`` parser.
TRAINERS: dict[str, Callable[[Any, str], None]] = {
    "ppo": _add_rl_trainer,
    "dqn": _add_rl_trainer,
    "detector": _add_detector_trainer,
}


def register(subparsers: Any) -> None:
    """Add ``taskctl train`` with one sub-command per :data:`TRAINERS` entry."""
    parser = subparsers.add_parser("train", help="train a model (" + ", ".join(TRAINERS) + ")",
                                   description=__doc__.splitlines()[0] if __doc__ else None)
    sub = parser.add_subparsers(dest="trainer", metavar="WHAT", parser_class=type(parser))
    sub.required = True
    for name, add in TRAINERS.items():
        add(sub, name)
