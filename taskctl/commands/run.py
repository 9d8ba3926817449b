"""``taskctl run CONFIG``: one whole assembly with the shipped models.

Exit 0 when the task succeeds, 1 when it fails (or an output cannot be written), 2 for a usage
or config error (every output path is checked before the run starts), 143 / 129 when SIGTERM /
SIGHUP stopped it (the arm halted, the log closed, the summary written with status
``INTERRUPTED``), 130 for Ctrl-C.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path
from typing import Any

EPILOG = """examples:
  taskctl run configs/gear_assembly.yaml --out runs/last
  taskctl run configs/kinematic_smoke.yaml --seed 3 --set max_sim_time=10 --log ticks.jsonl
  taskctl run configs/faults/wrench_spike_unsafe.yaml --quiet     (a safety stop: exit 1)
  taskctl view runs/last/ticks.jsonl --html run.html
"""


def register(sub: Any) -> None:
    p = sub.add_parser("run", help="run one whole assembly (a task tree against a backend)",
                       description="Run a task tree against the configured backend: one line per status change "
                                   "(simulated time, node, old -> new status, feedback) on stderr, the final tree, "
                                   "and a per-stage table at the end.",
                       epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", type=Path, help="run config (YAML), e.g. configs/gear_assembly.yaml")
    p.add_argument("--seed", type=int, default=None, help="run seed (scene and behaviours); default from the config")
    p.add_argument("--gui", action="store_true", help="open the pybullet GUI (needs a display)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="one folder for this run: DIR/summary.json, DIR/ticks.jsonl and DIR/run.html")
    p.add_argument("--summary", type=Path, default=None, help="write the run summary JSON here")
    p.add_argument("--log", type=Path, default=None, help="write the JSONL tick log here")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a run-config key (seed=3, backend.scene.seed=5) or a tree node's "
                        "parameter (Align.method=spiral); repeatable")
    p.add_argument("--verbose", action="store_true", help="every status change, and the whole tree at each")
    p.add_argument("--quiet", action="store_true", help="no status lines or tree, only the final table")
    p.set_defaults(func=run)


def _paths(args: argparse.Namespace) -> tuple[Path | None, Path | None, Path | None]:
    """(summary, log, html) paths: --out's files unless --summary / --log name others."""
    out: Path | None = args.out
    summary = args.summary or (out / "summary.json" if out else None)
    log = args.log or (out / "ticks.jsonl" if out else None)
    return summary, log, (out / "run.html" if out and log else None)


def run(args: argparse.Namespace) -> int:
    from contextlib import nullcontext

    from taskctl.bt.display import Console, legend
    from taskctl.core.errors import ConfigError, Interrupted, colour_ok, shown
    from taskctl.core.io import check_output, output_lock, regular_target, write_json
    from taskctl.run.assembly import load_run_config, run_assembly
    from taskctl.ticklog.view import write_html
    from taskctl.ticklog.writer import stage_table

    summary_path, log_path, html_path = _paths(args)
    if summary_path is not None:
        check_output(summary_path, "--summary" if args.summary else "--out")
    if log_path is not None:
        check_output(log_path, "--log" if args.log else "--out")
        log_path = regular_target(log_path, "--log" if args.log else "--out")
        if summary_path is not None and Path(summary_path).resolve() == log_path.resolve():
            raise ConfigError(f"--log {log_path} and --summary {summary_path} are the same file; give two names")
    if html_path is not None:
        check_output(html_path, "--out")
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    if args.gui and sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or
                                                              os.environ.get("WAYLAND_DISPLAY")):
        raise ConfigError("--gui needs a display, and DISPLAY is not set; run without --gui "
                          "(then `taskctl view LOG --html F`), or under xvfb-run")
    loaded = load_run_config(args.config, args.overrides, args.seed)
    console = None if args.quiet else Console(sys.stderr, colour=colour_ok(sys.stderr), verbose=args.verbose)

    def show(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    with output_lock(log_path, "--log") if log_path is not None else nullcontext():
        if args.out is not None:  # under the log's lock: never another live run's files
            _forget_older_run(args.out, (summary_path, log_path, html_path))
        try:
            summary = run_assembly(loaded, gui=args.gui, log_path=log_path, console=console,
                                   display=show if args.verbose and not args.quiet else None)
        except Interrupted as exc:
            if exc.summary is not None:
                if summary_path is not None:
                    write_json(summary_path, exc.summary)
                print(stage_table(exc.summary["stages"]))
            raise
    written = []  # the files first: a closed stdout (`| true`) must not cost the run its outputs
    if summary_path is not None:
        write_json(summary_path, summary)
        written.append(summary_path)
    if log_path is not None:
        written.append(log_path)
    if html_path is not None and log_path is not None:
        written.append(write_html(log_path, html_path))
    if console is not None and not args.verbose:
        console.final_tree()
        console.write(legend())
    print(stage_table(summary["stages"]))
    r = summary["result"]
    print(f"{summary['status']}{' (' + summary['reason'] + ')' if summary['reason'] else ''}: "
          f"seed {summary['seed']}, {summary['sim_time_s']:.2f} s simulated, {summary['wall_time_s']:.1f} s wall"
          + (f"; seated={r['seated']} meshed={r['meshed']} lateral error {r['lateral_error_mm']:.3f} mm"
             if r["seated"] is not None else ""))
    if written:
        print("wrote " + ", ".join(shown(p) for p in written))
    return 0 if summary["status"] == "SUCCESS" else 1


def _forget_older_run(out: Path, paths: tuple[Path | None, ...]) -> None:
    """Remove an earlier run's files from the ``--out`` folder before this run starts, so that
    an interrupted or failed run never leaves the older SUCCESS summary or page beside its own
    log. Only plain files are removed (a symlink there keeps its documented meaning: its
    target is replaced when this run writes the file)."""
    import stat

    for p in paths:
        if p is None or Path(p).parent != Path(out):
            continue
        try:
            if stat.S_ISREG(os.lstat(p).st_mode):
                os.unlink(p)
        except FileNotFoundError:
            pass
