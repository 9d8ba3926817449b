"""``taskctl view LOG``: summarise a tick log and render it as one self-contained HTML page."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "view", help="summarise a run's tick log; --html writes a self-contained page",
        description="Print a tick log's outcome, tree and stage table; with --html, write one HTML page "
                    "(tree with final statuses, status timeline over simulated time, stage durations).",
    )
    p.add_argument("log", type=Path, help="tick log (JSONL) written by `taskctl run --log`")
    p.add_argument("--html", type=Path, metavar="FILE", help="write the HTML page to FILE")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from taskctl.io import check_output
    from taskctl.view import load_log, summary_text, write_html

    if args.html is not None:
        check_output(args.html, "--html")
    log = load_log(args.log)
    print(summary_text(log))
    if args.html is not None:
        write_html(log, args.html)
        print(f"wrote {args.html}")
    return 0
