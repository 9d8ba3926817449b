"""``taskctl view LOG``: summarise a tick log; an HTML page, an MCAP recording, or follow it live."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from taskctl.core.errors import shown

EPILOG = """examples:
  taskctl view runs/last/ticks.jsonl --html runs/last/run.html
  taskctl view runs/last/ticks.jsonl --mcap runs/last/run.mcap
  taskctl view runs/last/ticks.jsonl --follow    (while `taskctl run ... --out runs/last` runs)
"""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "view", help="summarise a run's tick log; --html a page, --mcap a Foxglove recording, --follow live",
        description="Print a tick log's outcome, tree, events and stage table. --html writes one self-contained "
                    "page (tree, status timeline, force and height charts, x/y path, camera frames, blackboard); "
                    "--mcap writes an MCAP file for Foxglove (tree status, wrench, poses, images); --follow "
                    "shows the tree and the latest channels while a run writes the log.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("log", type=Path, help="tick log (JSONL) written by `taskctl run --log` (or --out)")
    p.add_argument("--html", type=Path, metavar="FILE", help="write the HTML page to FILE")
    p.add_argument("--mcap", type=Path, metavar="FILE", help="write an MCAP recording (JSON channels) to FILE")
    p.add_argument("--follow", action="store_true", help="refresh as the log grows, until the run ends")
    p.add_argument("--timeout", type=float, default=3600.0, metavar="S",
                   help="--follow: give up after S seconds without an end line (default 3600)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from taskctl.core.io import check_output
    from taskctl.ticklog.view import load_log, summary_text, write_html
    from taskctl.ticklog.view.follow import follow
    from taskctl.ticklog.view.mcap import write_mcap

    if args.html is not None:
        check_output(args.html, "--html")
    if args.follow:
        # redrawn in place on a terminal that can clear its screen (not TERM=dumb), else appended
        screen = sys.stdout.isatty() and os.environ.get("TERM", "") != "dumb"
        log = follow(args.log, sys.stdout, timeout=args.timeout, tty=screen)
    else:
        log = load_log(args.log)
        if args.mcap is None or args.html is not None:  # --mcap alone: a file for Foxglove, one line
            print(summary_text(log))
    if log.skipped:
        print(f"taskctl: warning: {shown(log.skipped_text())}", file=sys.stderr)
    if args.html is not None:
        write_html(log, args.html)
        print(f"wrote {shown(args.html)}")
    if args.mcap is not None:
        write_mcap(log, args.mcap)
        print(f"wrote {shown(args.mcap)}")
    return 0
