"""One error hierarchy for the whole product.

Every message says what was wrong and how to fix it; the CLI prints ``str(error)`` as one
line and exits with ``exit_code``.
"""

from __future__ import annotations

from typing import Any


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
