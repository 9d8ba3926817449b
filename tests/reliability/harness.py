"""Running a red-team case (in this process or as a real one) and judging what it did.

:func:`run_inline` calls :func:`taskctl.cli.main`; :func:`run_process` starts
``python -m taskctl.cli`` with the same arguments. :data:`SIGNALS` are the scenarios that
need a real process: a signal while native modules load, SIGTERM/SIGHUP while the arm
moves, SIGINT to a run a script started in the background (which inherits SIGINT ignored).
"""

from __future__ import annotations

import contextlib
import fcntl
import io
import json
import logging
import os
import re
import resource
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from tests.paths import ROOT
from tests.reliability.cases import KIN, Case, write

#: Lines third-party libraries print on their own at import (pybullet's C banner).
BANNERS = (re.compile(r"^pybullet build time:"),)


@dataclass
class Outcome:
    id: str
    part: str
    code: int | None
    lines: list[str]
    problems: list[str] = field(default_factory=list)
    signalled: bool = True  # False: the run had ended before the signal could be sent (nothing was tested)

    @property
    def handled(self) -> bool:
        return not self.problems


def _lines(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.strip() and not any(b.search(ln) for b in BANNERS)]


def _argv(case: Case, folder: Path) -> tuple[list[str], list[Path]]:
    """The case's arguments; a failing run is also given a summary it must not write (and a log,
    which may be written whole: a run that failed in set-up has its start and end lines)."""
    argv = case.argv(folder)
    extra: list[Path] = []
    if argv[0] == "run" and case.code != 0 and "--summary" not in argv and "--log" not in argv:
        extra = [folder / "unwritten-summary.json"]
        argv += ["--summary", str(extra[0]), "--log", str(folder / "ticks.jsonl")]
    return argv, extra


def judge(case: Case, folder: Path, code: int | None, err: str, unwritten: list[Path]) -> Outcome:
    lines = _lines(err)
    out = Outcome(case.id, case.part, code, lines)
    if code != case.code:
        out.problems.append(f"exit {code}, expected {case.code}")
    if "Traceback" in err:
        out.problems.append("a traceback")
    if case.needle and (len(lines) != 1 or case.needle not in lines[0]):
        out.problems.append(f"expected one line naming {case.needle!r}, got {len(lines)}: {lines[-3:]}")
    if not case.needle and lines:
        out.problems.append(f"expected a quiet stderr, got {lines[-3:]}")
    left = [p for p in folder.rglob("*") if p.name.endswith((".tmp", ".lock")) and not p.is_dir()]
    if left:
        out.problems.append(f"left behind: {', '.join(p.name for p in left)}")
    out.problems += [f"{p.name} was written" for p in unwritten if p.exists() or p.is_symlink()]
    if case.after is not None and code == case.code:
        why = case.after(folder)
        if why:
            out.problems.append(why)
    return out


@contextlib.contextmanager
def holding_lock(path: Path) -> Iterator[None]:
    """Another taskctl process writing ``path``: its output lock, taken the way taskctl.core.io takes it."""
    lock = path.with_name(f".{path.name}.lock")
    fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    fcntl.flock(fd, fcntl.LOCK_EX)
    os.write(fd, b"4242\n")
    try:
        yield
    finally:
        os.unlink(lock)
        os.close(fd)


def _fsize_limit(limit: int) -> None:
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG instead of killing
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))


@contextlib.contextmanager
def _limited(limit: int | None) -> Iterator[None]:
    if limit is None:
        yield
        return
    old, prev = resource.getrlimit(resource.RLIMIT_FSIZE), signal.getsignal(signal.SIGXFSZ)
    _fsize_limit(limit)
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, old)
        signal.signal(signal.SIGXFSZ, prev)


def run_inline(case: Case, folder: Path) -> Outcome:
    """The case through :func:`taskctl.cli.main` in this process."""
    from taskctl.cli import main

    argv, unwritten = _argv(case, folder)
    err = io.StringIO()
    lock = holding_lock(folder / case.hold_lock) if case.hold_lock else contextlib.nullcontext()
    with lock, _limited(case.limit_fsize), contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code: int | None = main(argv)
        except SystemExit as exc:  # argparse
            code = exc.code if isinstance(exc.code, int) else 2
        finally:
            logging.disable(logging.NOTSET)  # `eval faults` turns warnings off for its process
    return judge(case, folder, code, err.getvalue(), unwritten)


def command(python: str = sys.executable) -> list[str]:
    return [python, "-m", "taskctl.cli"]


def run_process(case: Case, folder: Path, python: str = sys.executable, env: dict[str, str] | None = None,
                timeout: float = 300.0, cwd: Path = ROOT) -> Outcome:
    """The case as a real ``taskctl`` process, started in ``cwd`` (whose ``taskctl`` it imports)."""
    argv, unwritten = _argv(case, folder)
    lock = holding_lock(folder / case.hold_lock) if case.hold_lock else contextlib.nullcontext()
    limit = case.limit_fsize
    with lock:
        try:
            p = subprocess.run([*command(python), *argv], capture_output=True, text=True, timeout=timeout, env=env,
                               cwd=cwd, preexec_fn=(lambda: _fsize_limit(limit)) if limit else None)
            code: int | None = p.returncode
            err = p.stderr
        except subprocess.TimeoutExpired as exc:
            code, err = None, (exc.stderr or b"").decode() if isinstance(exc.stderr, bytes) else (exc.stderr or "")
    out = judge(case, folder, code, err, unwritten)
    if code is None:
        out.problems.insert(0, f"still running after {timeout:.0f} s (killed)")
    return out


# -- signals ------------------------------------------------------------------------------------------


def slow_run(folder: Path) -> list[str]:
    """A kinematic run whose Return takes some 13 s of simulated time (under a second of wall time
    on an idle machine), then a Wait of 3000 s (a minute or more of wall time: a signal held back
    by a loaded machine still finds the run going), within the runs' 3600 s limit."""
    task = write(folder, "slow_task.yaml", "tree:\n  sequence: Slow\n  children:\n"
                 "    - Return: {view_mm: [550, 100, 360]}\n    - Wait: {seconds: 3000}\n")
    cfg = write(folder, "slow.yaml", f"base: {KIN}\ntask: {task}\nmax_sim_time: 3600\nmotion: {{speed_scale: 0.05}}\n")
    return ["run", str(cfg), "--summary", str(folder / "summary.json"), "--log", str(folder / "ticks.jsonl")]


@dataclass(frozen=True)
class SignalScenario:
    id: str
    sig: int
    when: str  # "start-up": while native modules load; else the node name whose display line triggers it
    code: int
    needle: str
    background: bool = False  # started as a script's `taskctl ... &` (SIGINT inherited as ignored)
    physics: bool = False  # the pybullet run of fast Returns (fast_run) instead of the kinematic slow_run


SIGNALS: list[SignalScenario] = [
    SignalScenario("sigterm-during-start-up", signal.SIGTERM, "start-up", 143, "interrupted by SIGTERM"),
    SignalScenario("sigint-during-start-up", signal.SIGINT, "start-up", 130, "interrupted"),
    SignalScenario("sigterm-while-moving", signal.SIGTERM, "Return", 143, "interrupted by SIGTERM"),
    SignalScenario("sighup-while-moving", signal.SIGHUP, "Return", 129, "interrupted by SIGHUP"),
    SignalScenario("sigint-to-a-background-run", signal.SIGINT, "Wait", 130, "interrupted", background=True),
    SignalScenario("sigterm-in-fast-motion", signal.SIGTERM, "Go2", 143, "interrupted by SIGTERM", physics=True),
]


def fast_run(folder: Path) -> list[str]:
    """A pybullet run of four Returns back and forth (each ~0.7 s of simulated time, the arm up
    to 1.3 rad/s): 3 s of almost unbroken fast motion to signal into."""
    goes = "".join(f"    - Return: {{view_mm: {v}}}\n      name: Go{i}\n"
                   for i, v in enumerate(["[400, -250, 250]", "[550, 150, 360]"] * 2, start=1))
    task = write(folder, "fast_task.yaml", f"tree:\n  sequence: Go\n  children:\n{goes}")
    cfg = write(folder, "fast.yaml", f"base: {ROOT / 'configs' / 'gear_assembly.yaml'}\ntask: {task}\n"
                "max_sim_time: 10\n")
    return ["run", str(cfg), "--summary", str(folder / "summary.json"), "--log", str(folder / "ticks.jsonl")]


#: The scenario's process as a fresh shell would start it: SIGHUP, SIGINT, SIGTERM and SIGQUIT at
#: their defaults and none blocked, whatever the process that starts it holds (a signal ignored or
#: blocked there, as in a suite under nohup or a thread of a long pytest process, would be
#: inherited through exec, and a run that never sees its signal tests nothing; a SIGHUP inherited
#: as ignored stays ignored by design, so it too is reset); a background run's SIGINT ignored, as
#: a script's `taskctl ... &` leaves it. Done by a small Python that then execs the run, not by a
#: ``preexec_fn``: the scenarios start side by side from threads, and Python code between fork and
#: exec in a threaded parent can deadlock (the subprocess documentation's warning).
EXEC_AS_FRESH_SHELL = (
    "import os, signal, sys\n"
    "for s in (signal.SIGHUP, signal.SIGINT, signal.SIGTERM, signal.SIGQUIT):\n"
    "    signal.signal(s, signal.SIG_DFL)\n"
    "signal.pthread_sigmask(signal.SIG_SETMASK, set())\n"
    "if sys.argv[1] == 'background':\n"
    "    signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
    "os.execv(sys.argv[2], sys.argv[2:])\n"
)


def start_signal(s: SignalScenario, folder: Path, python: str = sys.executable,
                 env: dict[str, str] | None = None, cwd: Path = ROOT) -> subprocess.Popen[str]:
    argv = fast_run(folder) if s.physics else slow_run(folder)
    launcher = [python, "-c", EXEC_AS_FRESH_SHELL, "background" if s.background else "foreground"]
    return subprocess.Popen([*launcher, *command(python), *argv], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, cwd=cwd, env=env)


#: Native libraries a run maps while it starts (the CLI imports a verb's modules only when that
#: verb runs, and a kinematic run loads no torch: Pinocchio is the first of them it maps).
NATIVE = ("libtorch", "libpinocchio")


def _wait_for_native_modules(pid: int, timeout: float = 60.0) -> None:
    """Until the process has begun to map a native library of :data:`NATIVE` (Linux), or 1 s elsewhere."""
    maps = Path(f"/proc/{pid}/maps")
    if not maps.exists():
        time.sleep(1.0)
        return
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        try:
            text = maps.read_text()
            if any(lib in text for lib in NATIVE):
                return
        except OSError:
            return
        time.sleep(0.01)


def finish_signal(s: SignalScenario, folder: Path, p: subprocess.Popen[str], timeout: float = 120.0) -> Outcome:
    """Send the scenario's signal at its moment, wait, and judge the exit, the summary and the log."""
    assert p.stderr is not None
    err: list[str] = []
    t0 = time.monotonic()
    if s.when == "start-up":
        _wait_for_native_modules(p.pid)
    else:
        for line in p.stderr:
            err.append(line)
            # the console's first line with that node RUNNING (compact, or the --verbose tree)
            if f" {s.when} -> RUNNING" in line or f"{s.when} [*]" in line:
                break
        time.sleep(0.2)
    ended = p.poll()
    p.send_signal(s.sig)
    # the rest through the same reader as the lines above (communicate() reads the descriptor and
    # would miss what that reader has buffered already); a run still going at the limit is killed
    killer = threading.Timer(max(0.0, timeout - (time.monotonic() - t0)), p.kill)
    killer.start()
    try:
        rest = p.stderr.read()
        p.wait()
    finally:
        killer.cancel()
    text = "".join(err) + rest
    lines = _lines(text)
    out = Outcome(s.id, "signals", p.returncode, lines[-1:])
    if ended is not None:
        out.signalled = False
        out.problems.append(f"the run had ended (exit {ended}) before its signal was sent")
    if p.returncode != s.code:
        out.problems.append(f"exit {p.returncode}, expected {s.code}")
    if "Traceback" in text:
        out.problems.append("a traceback")
    if not lines or s.needle not in lines[-1]:
        out.problems.append(f"last line {lines[-1:]} does not say {s.needle!r}")
    left = [q.name for q in folder.rglob("*") if q.name.endswith((".tmp", ".lock"))]
    if left:
        out.problems.append(f"left behind: {', '.join(left)}")
    if s.when != "start-up":
        out.problems += _check_halted(s, folder)
    return out


def _check_halted(s: SignalScenario, folder: Path) -> list[str]:
    problems = []
    log = (folder / "ticks.jsonl").read_text().splitlines() if (folder / "ticks.jsonl").exists() else []
    if not log or json.loads(log[-1]).get("event") != "end":
        problems.append("the tick log has no end line")
    if s.sig == signal.SIGINT:
        return problems
    summary = json.loads((folder / "summary.json").read_text()) if (folder / "summary.json").exists() else {}
    if summary.get("status") != "INTERRUPTED":
        problems.append(f"summary status {summary.get('status')!r}, expected 'INTERRUPTED'")
    if not summary.get("at_rest"):
        problems.append(f"the arm was not at rest ({summary.get('final_joint_speed')} rad/s)")
    return problems


def run_signal(s: SignalScenario, folder: Path, python: str = sys.executable,
               env: dict[str, str] | None = None, cwd: Path = ROOT) -> Outcome:
    return finish_signal(s, folder, start_signal(s, folder, python, env, cwd))


def run_signal_scenarios(ids: list[str], folder: Path, env: dict[str, str] | None = None) -> list[Outcome]:
    """The scenarios ``ids`` side by side, each watched by its own thread (watched one after
    another, a background run's long Wait could end before its turn); one whose run ended
    before its signal was sent tested nothing and runs once more, alone. A run that got its
    signal is never rerun."""
    chosen = [s for s in SIGNALS if s.id in ids]
    for s in chosen:
        (folder / s.id).mkdir()
    with ThreadPoolExecutor(max_workers=len(chosen)) as pool:
        outcomes = list(pool.map(lambda s: run_signal(s, folder / s.id, env=env), chosen))
    for k, (s, o) in enumerate(zip(chosen, outcomes, strict=True)):
        if not o.signalled:
            print(f"{s.id}: ended before its signal ({o.problems}, last line {o.lines}): run again alone",
                  file=sys.stderr)
            (folder / f"{s.id}-again").mkdir()
            outcomes[k] = run_signal(s, folder / f"{s.id}-again", env=env)
    return outcomes


__all__ = ["SIGNALS", "Outcome", "SignalScenario", "finish_signal", "judge", "run_inline", "run_process",
           "run_signal", "run_signal_scenarios", "start_signal"]

