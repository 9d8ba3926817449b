"""``taskctl run CONFIG``: one whole assembly with the shipped models.

Exit 0 when the task succeeds, 1 when it fails (or an output cannot be written), 2 for a usage
or config error (every output path is checked before the run starts), 143 / 129 when SIGTERM /
SIGHUP stopped it (the arm halted, the log closed, the summary written with status
``INTERRUPTED``), 130 for Ctrl-C.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any


def register(sub: Any) -> None:
    p = sub.add_parser("run", help="run one whole assembly (a task tree against a backend)",
                       description="Run a task tree against the configured backend: tree status on stderr "
                                   "whenever it changes, a per-stage table at the end.")
    p.add_argument("config", type=Path, help="run config (YAML), e.g. configs/gear_assembly.yaml")
    p.add_argument("--seed", type=int, default=None, help="run seed (scene and behaviours); default from the config")
    p.add_argument("--gui", action="store_true", help="open the pybullet GUI")
    p.add_argument("--summary", type=Path, default=None, help="write the run summary JSON here")
    p.add_argument("--log", type=Path, default=None, help="write the JSONL tick log here")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a run-config key (seed=3, backend.scene.seed=5) or a tree node's "
                        "parameter (Align.method=spiral); repeatable")
    p.add_argument("--quiet", action="store_true", help="no tree drawings, only the final table")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from contextlib import nullcontext

    from taskctl.assembly import load_run_config, run_assembly
    from taskctl.errors import ConfigError, Interrupted
    from taskctl.io import check_output, output_lock, regular_target, write_json
    from taskctl.treelog import stage_table

    if args.summary is not None:
        check_output(args.summary, "--summary")
    log_path = None
    if args.log is not None:
        check_output(args.log, "--log")
        log_path = regular_target(args.log, "--log")
        if args.summary is not None and Path(args.summary).resolve() == log_path.resolve():
            raise ConfigError(f"--log {args.log} and --summary {args.summary} are the same file; give two names")
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    loaded = load_run_config(args.config, args.overrides, args.seed)

    def show(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    with output_lock(log_path, "--log") if log_path is not None else nullcontext():
        try:
            summary = run_assembly(loaded, gui=args.gui, log_path=log_path, display=None if args.quiet else show)
        except Interrupted as exc:
            if exc.summary is not None:
                print(stage_table(exc.summary["stages"]))
                if args.summary:
                    write_json(args.summary, exc.summary)
            raise
    print(stage_table(summary["stages"]))
    r = summary["result"]
    print(f"{summary['status']}{' (' + summary['reason'] + ')' if summary['reason'] else ''}: "
          f"seed {summary['seed']}, {summary['sim_time_s']:.2f} s simulated, {summary['wall_time_s']:.1f} s wall"
          + (f"; seated={r['seated']} meshed={r['meshed']} lateral error {r['lateral_error_mm']:.3f} mm"
             if r["seated"] is not None else ""))
    if args.summary:
        write_json(args.summary, summary)
    return 0 if summary["status"] == "SUCCESS" else 1
