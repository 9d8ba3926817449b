"""One error hierarchy for the whole product.

Every message says what was wrong and how to fix it; the CLI prints ``str(error)`` as one
line and exits with ``exit_code``.
"""

from __future__ import annotations

import logging
import os
import re
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, TextIO

#: What a terminal acts on: C0 controls (tab kept), DEL, C1 controls, the Unicode line separators.
CONTROL = re.compile(r"[\x00-\x08\x0a-\x1f\x7f-\x9f\u2028\u2029]")


def _escape(m: re.Match[str]) -> str:
    c = m.group()
    return {"\n": "\\n", "\r": "\\r"}.get(c) or (f"\\x{ord(c):02x}" if ord(c) < 0x100 else f"\\u{ord(c):04x}")


def shown(text: object) -> str:
    """``text`` as one printable line: control characters (ESC, CR, NUL, newline, C1...) as
    ``\\xNN`` / ``\\n`` escapes (tab kept), lone surrogates of an undecodable file name as
    ``\\udcNN``: for echoing user text (file names, ``--set`` values, node names) to a terminal."""
    return CONTROL.sub(_escape, str(text)).encode("utf-8", "backslashreplace").decode("utf-8")


@contextmanager
def escaped_diagnostics() -> Iterator[None]:
    """For a command's duration: every ``logging`` record's message and every ``warnings``
    message (with its file name) is printed through :func:`shown`, whichever library logs it,
    so user text inside them (a node name, a file name, ``--set`` text in an exception's
    words) cannot drive the terminal. Restored after (library use is left alone)."""
    make, formatwarning = logging.getLogRecordFactory(), warnings.formatwarning

    def record(*args: Any, **kwargs: Any) -> logging.LogRecord:
        rec = make(*args, **kwargs)
        raw = rec.getMessage()
        text = shown(raw)
        if text != raw:
            rec.msg, rec.args = text, None
        return rec

    def warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                line: str | None = None) -> str:
        return formatwarning(shown(message), category, shown(filename), lineno, line)

    logging.setLogRecordFactory(record)
    warnings.formatwarning = warning
    try:
        yield
    finally:
        logging.setLogRecordFactory(make)
        warnings.formatwarning = formatwarning


def colour_ok(stream: TextIO) -> bool:
    """Whether ``stream`` gets terminal colour: a TTY, ``NO_COLOR`` unset or empty, ``TERM`` not ``dumb``."""
    try:
        tty = stream.isatty()
    except (AttributeError, ValueError):
        return False
    return tty and not os.environ.get("NO_COLOR") and os.environ.get("TERM", "") != "dumb"


class TaskCtlError(Exception):
    """Base of every error taskctl raises on purpose."""

    exit_code = 2


class ConfigError(TaskCtlError):
    """A config, task or scene file (or a ``--set`` override) is malformed or invalid."""


class TreeError(ConfigError):
    """A task-tree file describes an invalid tree (unknown node, bad parameter, cycle)."""


class ModelError(TaskCtlError):
    """A model file (weights, manifest) is missing, corrupt, mismatched or unsafe."""


class DatasetError(TaskCtlError):
    """A dataset file (grid file, synthetic image set) is missing or of the wrong shape."""


class HardwareError(TaskCtlError):
    """A hardware adapter refused a call (wrong lifecycle state, bad command, dead sensor)."""

    exit_code = 1


class LifecycleError(HardwareError):
    """A call was made in a lifecycle state that does not allow it."""


class SafetyError(HardwareError):
    """A safety limit (force, workspace, joint) was violated; motion has been stopped."""


class RunError(TaskCtlError):
    """A run, trial or data pipeline could not reach the state it needs (a failed grasp before
    the trials, a scene with no usable view); the inputs were valid."""

    exit_code = 1


class OutputError(TaskCtlError):
    """An output file could not be written whole (disk full, I/O error); nothing half-written is left."""

    exit_code = 1


class Interrupted(BaseException):
    """SIGTERM or SIGHUP asked the process to stop (raised once the robot was halted).

    A ``BaseException``, as ``KeyboardInterrupt`` is, so that no ``except Exception`` on the
    way up (a benchmark recording crashes, a trainer's callback) swallows it. ``summary``: the
    interrupted run's summary when one was running (the CLI writes it before exiting).
    """

    def __init__(self, signum: int, message: str, summary: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.signum = signum
        self.exit_code = 128 + signum  # the shell's convention: 143 SIGTERM, 129 SIGHUP
        self.summary = summary


class MotionError(TaskCtlError):
    """A motion could not be planned (unreachable pose, IK failure, invalid trajectory input)."""

    exit_code = 1
