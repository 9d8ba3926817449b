"""``taskctl synth``: render the detector's training data from the simulated cell."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any

from taskctl.core.errors import shown


def register(sub: Any) -> None:
    p = sub.add_parser(
        "synth", help="render randomised images of the platform (YOLO dataset dir)",
        description="Render domain-randomised wrist-camera images of the pybullet cell (platform pose, "
                    "light, colours, distractors, occluders, noise) with platform boxes from the "
                    "segmentation: a dataset dir for `taskctl train detector`.")
    p.add_argument("--out", type=Path, required=True, help="new dataset directory (e.g. data/synth)")
    p.add_argument("--count", type=int, required=True, help="images in all (train + val)")
    p.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    p.add_argument("--val-frac", type=float, default=0.15, help="held-out fraction (default 0.15)")
    p.add_argument("--width", type=int, default=320, help="image width, px (default 320, the wrist camera's)")
    p.add_argument("--height", type=int, default=240, help="image height, px (default 240)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a SynthConfig field, e.g. --set platform_yaw_range_deg=5 (repeatable)")
    p.add_argument("--add", action="store_true",
                   help="write into --out even though it already holds other files (never over a dataset)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from taskctl.commands import checks
    from taskctl.core import config, yaml_io
    from taskctl.core.errors import ConfigError
    from taskctl.training.synth import SynthConfig, synthesize

    if args.count < 1:
        raise ConfigError(f"--count {args.count}: must be >= 1")
    checks.ints(count=(args.count, 1), seed=(args.seed, 0), width=(args.width, 1), height=(args.height, 1))
    checks.outputs(folders={"--out": args.out})
    if not ((args.out / "dataset.json").exists() or (args.out / "images").exists()):  # synthesize refuses those
        checks.empty_folder(args.out, "--out", allow=args.add, allow_flag="--add")
    base = dataclasses.asdict(SynthConfig())
    base.update(count=args.count, seed=args.seed, val_frac=args.val_frac, width=args.width, height=args.height)
    raw = yaml_io.apply_overrides(base, args.overrides)
    cfg = config.build(SynthConfig, raw, source="taskctl synth")
    res = synthesize(cfg, args.out, progress=not args.no_progress and sys.stderr.isatty())
    print(f"taskctl synth: {cfg.count} images {cfg.width}x{cfg.height} (train {res.count['train']}, "
          f"val {res.count['val']}, {res.empty} without the platform) in {res.seconds:.1f} s "
          f"({res.per_image_s * 1e3:.0f} ms/image, {res.attempts} draws); wrote {shown(args.out)}/dataset.json and "
          f"{res.contact_sheet}")
    return 0
