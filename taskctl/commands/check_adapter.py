"""``taskctl check-adapter CONFIG``: the adapter conformance kit (:func:`hw.check.check_adapter`)
on the backend a run config names, for integrators bringing up a new adapter."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

EPILOG = """examples:
  taskctl check-adapter configs/gear_assembly.yaml
  taskctl check-adapter configs/gear_assembly_mujoco.yaml --set backend.world=ideal
"""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "check-adapter", help="check that a run config's backend keeps the hardware contract",
        description="Build the backend of a run config (key `backend:`), walk fresh systems through the whole "
                    "lifecycle, the control cycle, the fault hooks and every optional capability the backend "
                    "advertises, and print each check. Exit 0 when all pass, 1 when one fails, 2 on a bad config.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("config", type=Path, help="run config (YAML) whose backend to check")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a run-config key, e.g. --set backend.world=ideal (repeatable)")
    p.add_argument("--seed", type=int, default=None, help="the run seed (the scene's seed unless the config sets one)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hw import registry
    from hw.check import AdapterCheckError, check_adapter
    from taskctl.commands.checks import ints
    from taskctl.run.assembly import backend_settings, load_run_config

    ints(seed=(args.seed, 0))
    loaded = load_run_config(args.config, args.overrides, seed=args.seed)
    settings = backend_settings(loaded)
    name = settings.get("type", "pybullet")
    registry.create(settings, str(loaded.path))  # a bad backend setting: one line, exit 2, before any check
    print(f"check-adapter: backend {name} of {loaded.path}")
    try:
        passed = check_adapter(lambda: registry.create(settings, str(loaded.path)))
    except AdapterCheckError as exc:
        for line in str(exc).split(": ", 1)[1].split("; "):
            print(f"  FAIL {line}")
        print(f"check-adapter: {name}: FAILED ({exc})".split(" (")[0] + " (see the FAIL lines)")
        return 1
    for line in passed:
        print(f"  ok   {line}")
    print(f"check-adapter: {name}: all {len(passed)} checks passed")
    return 0
