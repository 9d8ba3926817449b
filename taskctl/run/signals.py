"""SIGTERM and SIGHUP (a supervisor, a closed terminal) stop taskctl as cleanly as Ctrl-C does.

The command line takes the signals over for the whole process with :func:`handling`, in
three modes:

- *deferred* (start-up, until :func:`arm`): a signal is only remembered, so nothing is
  raised while native modules (torch, pybullet) load; :func:`arm` then raises it.
- *raise* (a command's work): the handler raises :class:`~taskctl.core.errors.Interrupted` once
  (later signals are only remembered, so clean-up is not cut short); ``finally`` blocks
  remove temporary files on the way out.
- *stop* (a robot run, inside :func:`stop_on_signal`): the handler sets a flag that the
  runner polls before every tick; the runner halts the tree, holds the arm until it is at
  rest and closes the tick log; the run's caller then raises ``Interrupted``.

Exit codes follow the shell's 128 + signal: 143 for SIGTERM, 129 for SIGHUP (130 for Ctrl-C,
which stays Python's ``KeyboardInterrupt``). A SIGINT inherited as ignored (a script's
``taskctl ... &``) gets Python's default handler back, so Ctrl-C and ``kill -INT`` work; a
SIGHUP or SIGTERM inherited as ignored (``nohup``) stays ignored. Outside :func:`handling`
(library use, worker processes, other threads) nothing here changes any handler.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from types import FrameType
from typing import Any

from taskctl.core.errors import Interrupted

#: The signals taken over (SIGINT stays KeyboardInterrupt once start-up is over).
HANDLED: tuple[signal.Signals, ...] = (signal.SIGTERM, signal.SIGHUP)


class StopFlag:
    """Set by a signal during a run; the runner's ``stop_event`` (it polls :meth:`is_set`)."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def is_set(self) -> bool:
        return self.signum is not None

    def set(self, signum: int) -> None:
        if self.signum is None:
            self.signum = signum


@dataclass
class _State:
    mode: str = "off"  # off | deferred | raise | stop
    pending: int | None = None
    flag: StopFlag | None = None


_state = _State()


def name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def _handler(signum: int, _frame: FrameType | None) -> None:
    if _state.mode == "stop" and _state.flag is not None and signum != signal.SIGINT:
        _state.flag.set(signum)
        return
    if _state.mode == "raise":
        _state.mode = "deferred"  # once: the clean-up on the way out runs to its end
        raise Interrupted(signum, f"interrupted by {name(signum)}")
    if _state.pending is None:
        _state.pending = signum


@contextmanager
def handling() -> Iterator[None]:
    """Take SIGTERM, SIGHUP (and, during start-up, SIGINT) over for the block; restore after.

    Starts deferred; call :func:`arm` once start-up is over. A no-op off the main thread.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous: dict[int, Any] = {}
    for sig in (*HANDLED, signal.SIGINT):
        old = signal.getsignal(sig)
        if old is signal.SIG_IGN and sig != signal.SIGINT:
            continue  # nohup and friends: the caller asked for it to be ignored
        previous[sig] = old
        signal.signal(sig, _handler)
    saved = _State(_state.mode, _state.pending, _state.flag)
    _state.mode, _state.pending, _state.flag = "deferred", None, None
    try:
        yield
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old if old is not None else signal.SIG_DFL)
        _state.mode, _state.pending, _state.flag = saved.mode, saved.pending, saved.flag


def arm() -> None:
    """Start-up is over: hand SIGINT back to Python (KeyboardInterrupt), raise a signal that
    came during start-up, and raise :class:`Interrupted` on the next SIGTERM/SIGHUP."""
    if _state.mode != "deferred":
        return
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
    pending, _state.pending = _state.pending, None
    _state.mode = "raise"
    if pending == signal.SIGINT:
        raise KeyboardInterrupt
    if pending is not None:
        _state.mode = "deferred"
        raise Interrupted(pending, f"interrupted by {name(pending)} during start-up; nothing was run")


@contextmanager
def stop_on_signal() -> Iterator[StopFlag]:
    """For one robot run: SIGTERM/SIGHUP set the yielded flag instead of raising.

    Outside :func:`handling` the flag is never set (the process's handlers are not ours).
    """
    flag = StopFlag()
    if _state.mode != "raise":
        yield flag
        return
    _state.mode, _state.flag = "stop", flag
    try:
        yield flag
    finally:
        if _state.mode == "stop":
            _state.mode = "raise"
        _state.flag = None


__all__ = ["HANDLED", "StopFlag", "arm", "handling", "name", "stop_on_signal"]
