"""The ``taskctl`` command line.

Each verb lives in ``taskctl/commands/<verb>.py`` and defines ``register(subparsers)``,
which adds its parser and sets ``func`` (``args -> exit code``). Errors the product raises
on purpose (:class:`TaskCtlError`) become one line on stderr and exit code 2 (usage, config,
model, data) or 1 (a run that failed, an output that could not be written); SIGTERM and
SIGHUP exit 143 and 129 after the robot was halted, Ctrl-C 130 (:mod:`taskctl.signals`);
nothing prints a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
from collections.abc import Sequence
from typing import NoReturn

from taskctl import signals
from taskctl.errors import Interrupted, TaskCtlError

#: The verb modules, in the order ``taskctl --help`` lists them.
COMMAND_MODULES: tuple[str, ...] = (
    "taskctl.commands.bench",
    "taskctl.commands.check_adapter",
    "taskctl.commands.eval",
    "taskctl.commands.finetune",
    "taskctl.commands.run",
    "taskctl.commands.sample",
    "taskctl.commands.import_policy",
    "taskctl.commands.synth",
    "taskctl.commands.train",
    "taskctl.commands.tree",
    "taskctl.commands.view",
)


_RST = re.compile(r":(?:class|func|mod|data|meth|attr):`~?([^`]+)`|``([^`]+)``")


def plain(text: str) -> str:
    """Help text without the reStructuredText markup of the docstrings it comes from."""
    return _RST.sub(lambda m: m.group(1) or m.group(2), text)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit 2, as argparse but shorter
        self.exit(2, f"taskctl: error: {message} (see taskctl --help)\n")

    def format_help(self) -> str:
        return plain(super().format_help())


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="taskctl", description=__doc__.splitlines()[0] if __doc__ else None)
    from taskctl import __version__

    parser.add_argument("--version", action="version", version=f"taskctl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    with signals.handling():
        try:
            parser = build_parser()
            args = parser.parse_args(argv)
            signals.arm()
            return int(args.func(args))
        except TaskCtlError as exc:
            print(f"taskctl: error: {exc}", file=sys.stderr)
            return exc.exit_code
        except Interrupted as exc:
            print(f"taskctl: {exc}", file=sys.stderr)
            return exc.exit_code
        except KeyboardInterrupt:
            print("taskctl: interrupted", file=sys.stderr)
            return 130
        except OSError as exc:  # an output the product did not foresee (a log on a full disk)
            print(f"taskctl: error: {exc.filename or ''}{': ' if exc.filename else ''}"
                  f"{exc.strerror or type(exc).__name__}", file=sys.stderr)
            return 1


if __name__ == "__main__":
    sys.exit(main())
