"""``taskctl import-policy MODEL.zip --out DIR --trust-pickle``: convert an SB3 zip once.

Run-time loading never unpickles; this explicit, operator-confirmed conversion is the only
way an SB3 ``.zip`` (pickled objects) becomes a shipped-style safetensors policy.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from taskctl.core.errors import shown


def register(sub: Any) -> None:
    p = sub.add_parser("import-policy", help="convert a trusted stable-baselines3 .zip into a safetensors policy",
                       description="Convert a stable-baselines3 .zip (PPO or DQN with this project's CNN) into a "
                                   "policy folder (safetensors + manifest). The zip unpickles objects, so this "
                                   "refuses unless --trust-pickle is given.")
    p.add_argument("model", type=Path, help="the SB3 .zip file")
    p.add_argument("--out", type=Path, required=True, help="policy folder to write")
    p.add_argument("--trust-pickle", action="store_true", help="I trust this file: allow unpickling it once")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from taskctl.commands import checks
    from taskctl.core.extras import require

    require("train", "taskctl import-policy")  # reading an SB3 zip takes SB3
    from taskctl.training.sb3 import convert_sb3_zip

    checks.outputs(folders={"--out": args.out})
    manifest = convert_sb3_zip(args.model, args.out, allow_pickle=args.trust_pickle)
    print(f"wrote {shown(manifest)} (loads as data from now on)")
    return 0
