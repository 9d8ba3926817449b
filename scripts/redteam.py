#!/usr/bin/env python3
"""Run every red-team case of issues 14 and 34 as a real ``taskctl`` process; print handled/total.

    python scripts/redteam.py                # this checkout, all cases and signal scenarios
    python scripts/redteam.py --jobs 4       # four at a time
    python scripts/redteam.py --code DIR     # the product code of another checkout (cases from this one)

A case is handled when the process exits with the documented code (2 usage/config, 1 run
failure, 143/129/130 for SIGTERM/SIGHUP/SIGINT), writes one line to stderr and no
traceback, leaves nothing half-written, writes nothing it was not asked to and replaces no
device, FIFO or symlink (see ``tests/reliability/cases.py``), writes nothing through a
planted link (``tests/reliability/cases3.py``, issue 34); the stream scenarios run a command
with its stdout gone (``| true``, ``>&-``) and check its outputs and exit status. Exit 0 when
all are handled.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.reliability.cases import CASES as CASES14  # noqa: E402
from tests.reliability.cases3 import CASES3  # noqa: E402
from tests.reliability.harness import SIGNALS, Outcome, command, run_process, run_signal  # noqa: E402

CASES = [*CASES14, *CASES3]


def _stream(sid: str, shell: str, check: str) -> tuple[str, str, str]:
    return sid, shell, check


#: (id, bash command with {taskctl} and {cfg}, output that must exist afterwards)
STREAMS = [
    _stream("run-piped-to-true", "PYTHONUNBUFFERED=1 {taskctl} run {cfg} --out o | true; exit ${{PIPESTATUS[0]}}",
            "o/run.html"),
    _stream("run-buffered-piped-to-true", "{taskctl} run {cfg} --out o | true; exit ${{PIPESTATUS[0]}}",
            "o/summary.json"),
    _stream("version-stdout-closed", "{taskctl} --version >&-", ""),
    _stream("run-stdout-closed", "{taskctl} run {cfg} --quiet --out o >&-", "o/run.html"),
    _stream("view-ascii-stdout", "{taskctl} run {cfg} --quiet --log l.jsonl > /dev/null && "
            "LANG=C LC_ALL=C PYTHONIOENCODING=ascii {taskctl} view l.jsonl --html p.html", "p.html"),
]


def run_stream(sid: str, shell: str, check: str, folder: Path, python: str, env: dict[str, str],
               cwd: Path) -> Outcome:
    import subprocess

    cmd = shell.format(taskctl=" ".join(command(python)), cfg=ROOT / "configs" / "kinematic_smoke.yaml")
    p = subprocess.run(["bash", "-c", cmd], cwd=folder, env={**env, "PYTHONPATH": str(cwd)},
                       capture_output=True, text=True, timeout=300)
    out = Outcome(sid, "streams", p.returncode, [ln for ln in p.stderr.splitlines() if ln.strip()][-1:])
    if p.returncode != 0:
        out.problems.append(f"exit {p.returncode}, expected 0")
    if "Traceback" in p.stderr or "Exception ignored" in p.stderr:
        out.problems.append("a traceback or 'Exception ignored'")
    if check and not (folder / check).exists():
        out.problems.append(f"{check} was not written")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 2, help="cases at a time (default: the CPUs)")
    ap.add_argument("--code", type=Path, default=ROOT, help="checkout whose taskctl is run (default: this one)")
    ap.add_argument("--python", default=sys.executable, help="interpreter with taskctl's dependencies")
    ap.add_argument("--only", action="append", default=None, metavar="PART_OR_ID", help="only these (repeatable)")
    ap.add_argument("--no-signals", action="store_true", help="skip the signal scenarios")
    args = ap.parse_args()
    other = args.code.resolve() != ROOT
    env = {**os.environ, "PYTHONPATH": str(args.code.resolve())}
    cases = [c for c in CASES if not args.only or c.part in args.only or c.id in args.only]
    skipped = [c.id for c in cases if other and not c.old_code_ok]
    cases = [c for c in cases if not (other and not c.old_code_ok)]
    if os.geteuid() != 0:
        skipped += [c.id for c in cases if "device" in c.id]
        cases = [c for c in cases if "device" not in c.id]
    scenarios = [] if args.no_signals else [s for s in SIGNALS if not args.only or "signals" in args.only
                                            or s.id in args.only]
    streams = [s for s in STREAMS if not args.only or "streams" in args.only or s[0] in args.only]
    with tempfile.TemporaryDirectory(prefix="taskctl-redteam-") as tmp:
        def one(i: int, job: object) -> Outcome:
            folder = Path(tmp) / f"{i:03d}"
            folder.mkdir()
            if job in streams:
                return run_stream(*job, folder, args.python, env, args.code.resolve())  # type: ignore[misc]
            if job in scenarios:
                return run_signal(job, folder, args.python, env, args.code.resolve())  # type: ignore[arg-type]
            return run_process(job, folder, args.python, env, cwd=args.code.resolve())  # type: ignore[arg-type]

        t0 = time.monotonic()
        jobs: list[object] = [*cases, *scenarios, *streams]
        with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            outcomes = list(pool.map(one, range(len(jobs)), jobs))
    out = sys.__stdout__  # cases that build a log run taskctl in a thread, which redirects sys.stdout
    for o in outcomes:
        tail = o.lines[-1] if o.lines else ""
        line = (f"{'handled' if o.handled else 'BAD    '}  {o.part:10}  {o.id:32}  exit {o.code}"
                + (f"  {'; '.join(o.problems)}" if o.problems else f"  {tail[:110]}"))
        print(line, file=out)
    handled = sum(o.handled for o in outcomes)
    print(f"handled {handled}/{len(outcomes)} in {time.monotonic() - t0:.0f} s"
          + (f" (code of {args.code})" if other else "")
          + (f"; not run: {', '.join(skipped)}" if skipped else ""), file=out, flush=True)
    return 0 if handled == len(outcomes) else 1


if __name__ == "__main__":
    sys.exit(main())
