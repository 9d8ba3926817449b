"""The ``taskctl`` command line.

Each verb lives in ``taskctl/commands/<verb>.py`` and defines ``register(subparsers)``,
which adds its parser and sets ``func`` (``args -> exit code``). Errors the product raises
on purpose (:class:`TaskCtlError`) become one line on stderr and exit code 2 (usage, config,
model, data) or 1 (a run that failed, an output that could not be written); SIGTERM and
SIGHUP exit 143 and 129 after the robot was halted, Ctrl-C 130 (:mod:`taskctl.run.signals`);
nothing prints a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from taskctl.core.errors import Interrupted, TaskCtlError, escaped_diagnostics, shown
from taskctl.run import signals

#: Each verb: its module and its one-line help, in the order ``taskctl --help`` lists them. The
#: top-level parser is built from this table alone; a verb's module (and what it imports: torch,
#: the physics engine, the evaluations) is imported only when that verb runs. A test keeps each
#: help line equal to the one its module registers.
VERBS: dict[str, tuple[str, str]] = {
    "bench": ("taskctl.commands.bench", "benchmarks of the cell's physics and motion"),
    "check-adapter": ("taskctl.commands.check_adapter", "check that a run config's backend keeps the hardware contract"),
    "eval": ("taskctl.commands.eval", "evaluate the detector, the alignment methods, the paper's experiments"),
    "finetune": ("taskctl.commands.finetune", "fine-tune a policy in the physics sim (ppo, dqn)"),
    "run": ("taskctl.commands.run", "run one whole assembly (a task tree against a backend)"),
    "sample": ("taskctl.commands.sample", "record the 30 x 35 grid of wrist images for offline RL"),
    "import-policy": ("taskctl.commands.import_policy", "convert a trusted stable-baselines3 .zip into a safetensors policy"),
    "synth": ("taskctl.commands.synth", "render randomised images of the platform (YOLO dataset dir)"),
    "train": ("taskctl.commands.train", "train a model (ppo, dqn, detector)"),
    "tree": ("taskctl.commands.tree", "print a task tree (and write it as Graphviz DOT); list the behaviours"),
    "view": ("taskctl.commands.view", "summarise a run's tick log; --html a page, --mcap a Foxglove recording, --follow live"),
}
#: What a verb imports before its start-up is over (:func:`taskctl.run.signals.arm`): a signal that
#: comes while these load is start-up's (one line, nothing run), never lost inside an import.
PRELOAD: dict[str, tuple[str, ...]] = {"run": ("taskctl.run.assembly",)}
#: The verb modules, in the order ``taskctl --help`` lists them.
COMMAND_MODULES: tuple[str, ...] = tuple(dict.fromkeys(module for module, _ in VERBS.values()))

_RST = re.compile(r":(?:class|func|mod|data|meth|attr):`~?([^`]+)`|``([^`]+)``")


def plain(text: str) -> str:
    """Help text without the reStructuredText markup of the docstrings it comes from."""
    return _RST.sub(lambda m: m.group(1) or m.group(2), text)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit 2, as argparse but shorter
        self.exit(2, f"taskctl: error: {message} (see taskctl --help)\n")

    def format_help(self) -> str:
        return plain(super().format_help())


def build_parser(verbs: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The parser with the full parsers of ``verbs`` (default: every verb) and, for the others,
    a name and a help line that import nothing."""
    parser = _Parser(prog="taskctl", description=__doc__.splitlines()[0] if __doc__ else None)
    from taskctl import __version__

    parser.add_argument("--version", action="version", version=f"taskctl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    full = set(VERBS) if verbs is None else set(verbs)
    for name, (module, help_line) in VERBS.items():
        if name in full:
            importlib.import_module(module).register(sub)
        else:
            sub.add_parser(name, help=help_line, add_help=False)
    return parser


def _verb(argv: Sequence[str]) -> str | None:
    """The verb ``argv`` names (its first word that is not an option), if it is one."""
    word = next((a for a in argv if not a.startswith("-")), None)
    return word if word in VERBS else None


class _Forgiving:
    """stdout or stderr that a reader going away cannot break, nor an encoding that lacks a
    character: the first EPIPE (``run --out D | true``, ``| head``) points the descriptor at
    /dev/null and later writes vanish, so the command finishes, writes its files and exits
    with its own status (never "Exception ignored ... BrokenPipeError"); text an ASCII-only
    stream (``LANG=C``, ``PYTHONIOENCODING=ascii``) cannot encode is written backslash-escaped."""

    def __init__(self, stream: Any) -> None:
        self._stream = stream

    def write(self, text: str) -> int:
        try:
            return int(self._stream.write(text))
        except UnicodeEncodeError:
            enc = getattr(self._stream, "encoding", None) or "ascii"
            return self.write(text.encode(enc, "backslashreplace").decode(enc))
        except BrokenPipeError:
            self._gone()
            return len(text)

    def flush(self) -> None:
        try:
            self._stream.flush()
        except BrokenPipeError:
            self._gone()
            try:
                self._stream.flush()
            except OSError:
                pass

    def _gone(self) -> None:
        try:
            fd = self._stream.fileno()
        except (AttributeError, OSError, ValueError):
            return
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, fd)
        os.close(null)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def _reopen_closed_streams() -> None:
    """A descriptor 0, 1 or 2 the caller closed (``taskctl run ... >&-``) is opened on /dev/null,
    so imports that read ``sys.stdout`` work and no file the command opens later becomes fd 1
    (where a print would land in it)."""
    for fd, name in ((0, "stdin"), (1, "stdout"), (2, "stderr")):
        try:
            os.fstat(fd)
        except OSError:
            null = os.open(os.devnull, os.O_RDWR)
            if null != fd:
                os.dup2(null, fd)
                os.close(null)
            if getattr(sys, name) is None:
                setattr(sys, name, open(fd, "r" if fd == 0 else "w", closefd=False))  # noqa: SIM115


def _json_lock(args: argparse.Namespace) -> Any:
    """For a verb with ``--json FILE``: that file checked and locked for the command, so a second
    writer of the same file is refused instead of one result silently replacing the other."""
    from contextlib import nullcontext

    path = getattr(args, "json", None)
    if not isinstance(path, str | Path):
        return nullcontext()
    from taskctl.core.io import check_output, output_lock

    check_output(path, "--json")
    return output_lock(path, "--json")


def main(argv: Sequence[str] | None = None) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    _reopen_closed_streams()
    saved = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = _Forgiving(sys.stdout), _Forgiving(sys.stderr)  # type: ignore[assignment]
    try:
        with escaped_diagnostics():
            return _main(argv)
    finally:
        for stream in (sys.stdout, sys.stderr):
            stream.flush()
        sys.stdout, sys.stderr = saved


def _main(argv: Sequence[str] | None) -> int:
    with signals.handling():
        try:
            words = list(sys.argv[1:] if argv is None else argv)
            verb = _verb(words)
            parser = build_parser([verb] if verb is not None else [])
            args = parser.parse_args(words)
            for module in PRELOAD.get(verb or "", ()):
                importlib.import_module(module)
            signals.arm()
            with _json_lock(args):
                return int(args.func(args))
        except TaskCtlError as exc:
            print(f"taskctl: error: {shown(exc)}", file=sys.stderr)
            return exc.exit_code
        except Interrupted as exc:
            print(f"taskctl: {shown(exc)}", file=sys.stderr)
            return exc.exit_code
        except KeyboardInterrupt:
            print("taskctl: interrupted", file=sys.stderr)
            return 130
        except OSError as exc:  # an output the product did not foresee (a log on a full disk)
            print(f"taskctl: error: {shown(exc.filename or '')}{': ' if exc.filename else ''}"
                  f"{exc.strerror or type(exc).__name__}", file=sys.stderr)
            return 1


def entry() -> NoReturn:
    """The ``taskctl`` program: :func:`main`, then exit. A command a signal ended (exit code 128 +
    the signal, the shell's convention; every other exit is below 128) has closed its files and
    held the arm by the time :func:`main` returns; its process then leaves at once (``os._exit``),
    so a supervisor's SIGTERM is never held up by the native libraries' teardown at exit."""
    code = main()
    if code >= 128:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    entry()
