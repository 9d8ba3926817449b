"""``taskctl sample``: record the offline grid of wrist images in the simulated cell."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from taskctl.core.errors import shown


def register(sub: Any) -> None:
    p = sub.add_parser("sample", help="record the 30 x 35 grid of wrist images for offline RL",
                       description="Teach the peg in with the cell's own means (detect, approach, search until "
                                   "the bore drops), then drive the held gear over the grid about the taught "
                                   "position and record a wrist image at every point (the paper's offline data).")
    p.add_argument("--config", type=Path, default=Path("configs/sample.yaml"), help="sampling config")
    p.add_argument("--out", type=Path, required=True, help="grid file to write (.npz)")
    p.add_argument("--seed", type=int, default=0, help="scene seed")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, e.g. --set calibration.rotation_deg=2")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from taskctl.commands import checks
    from taskctl.core import config
    from taskctl.training.sample import SampleConfig, sample_grid

    checks.ints(seed=(args.seed, 0))
    checks.outputs(files={"--out": args.out})
    cfg = config.load(SampleConfig, args.config, args.overrides)
    data = sample_grid(cfg, args.seed, args.out, progress=not args.no_progress,
                       teach_task=args.config.parent / cfg.teach_task)
    m = data.meta
    touch = f" + a {data.fine.dropped.shape[0]} x {data.fine.dropped.shape[1]} fine grid, touched" if data.fine is not None else ""
    print(f"wrote {shown(args.out)}: {data.n_rows} x {data.n_cols} images of {data.image_shape[1]}x{data.image_shape[0]}{touch}, "
          f"{m['sim_time_s']:.1f} s simulated, {m['wall_time_s']:.1f} s wall (teach-in {m['teach_wall_s']:.1f} s, "
          f"grid {m['grid_wall_s']:.1f} s: {m['points_per_s']:.1f} points/s; the paper: about 30 min on the robot)")
    return 0
