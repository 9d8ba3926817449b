"""The node types a task file may name besides the behaviours: composites, decorators and
their parameters, and what the loader records on every node it builds (:class:`NodeInfo`).

:mod:`taskctl.bt.loader` builds trees from these; views, logs and ``taskctl tree`` read a
node's kind, type and parameters back through :func:`node_info` and :func:`node_kind`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import py_trees

from behaviors.registry import NoParams
from taskctl.core.clock import SimTimeout
from taskctl.core.config import param, positive

Behaviour = py_trees.behaviour.Behaviour


@dataclass(frozen=True, kw_only=True)
class SequenceParams:
    memory: bool = param(True, unit="flag", doc="resume the RUNNING child instead of re-ticking earlier ones")


@dataclass(frozen=True, kw_only=True)
class ParallelParams:
    policy: Literal["success_on_all", "success_on_one"] = param(
        "success_on_all", unit="choice", doc="SUCCESS when all children succeed, or when one does")
    synchronise: bool | None = param(
        None, unit="flag", doc="success_on_all only: skip children that succeeded (null: true)")

    def validate(self) -> None:
        if self.policy == "success_on_one" and self.synchronise is not None:
            raise ValueError("synchronise applies to policy success_on_all only; remove it")


@dataclass(frozen=True, kw_only=True)
class TimeoutParams:
    seconds: float = positive(unit="s", doc="simulated time before the child is stopped (FAILURE)")


@dataclass(frozen=True, kw_only=True)
class RetryParams:
    attempts: int = positive(unit="count", doc="total tries: FAILURE only after the last one fails")


@dataclass(frozen=True, kw_only=True)
class RepeatParams:
    num_success: int = param(unit="count", doc="successes before SUCCESS; -1 repeats forever")

    def validate(self) -> None:
        if self.num_success != -1 and self.num_success < 1:
            raise ValueError(f"num_success must be >= 1 or -1 (forever), got {self.num_success}")


@dataclass(frozen=True, kw_only=True)
class OneShotParams:
    policy: Literal["on_successful_completion", "on_completion"] = param(
        "on_successful_completion", unit="choice", doc="run the child once: until it succeeds, or until it ends")


def _parallel(name: str, p: ParallelParams, children: list[Behaviour]) -> Behaviour:
    policy: py_trees.common.ParallelPolicy.Base
    if p.policy == "success_on_all":
        policy = py_trees.common.ParallelPolicy.SuccessOnAll(
            synchronise=True if p.synchronise is None else p.synchronise
        )
    else:
        policy = py_trees.common.ParallelPolicy.SuccessOnOne()
    return py_trees.composites.Parallel(name, policy=policy, children=children)


@dataclass(frozen=True)
class CompositeType:
    params: type[Any]
    make: Callable[[str, Any, list[Behaviour]], Behaviour]


@dataclass(frozen=True)
class DecoratorType:
    params: type[Any]
    default_name: str
    make: Callable[[str, Any, Behaviour], Behaviour]


class Retry(py_trees.decorators.Retry):
    """py_trees' Retry with taskctl's words: ``attempt 2/3`` while it runs (and why the last one
    failed), ``failed 3/3: <the failed leaf's words>``, ``succeeded at attempt 2/3``."""

    def __init__(self, name: str, child: Behaviour, num_failures: int) -> None:
        super().__init__(name, child, num_failures=num_failures)
        self.last_why = ""

    def initialise(self) -> None:
        super().initialise()
        self.last_why = ""

    def update(self) -> py_trees.common.Status:
        if self.decorated.status == py_trees.common.Status.FAILURE:
            self.last_why = failure_words(self.decorated)
        status = super().update()
        n, k = self.num_failures, self.failures
        why = f": {self.last_why}" if self.last_why else ""
        if status == py_trees.common.Status.FAILURE:
            self.feedback_message = f"failed {k}/{n}{why}"
        elif status == py_trees.common.Status.SUCCESS:
            self.feedback_message = f"succeeded at attempt {k + 1}/{n}"
        else:
            self.feedback_message = f"attempt {k + 1}/{n}" + (f" (attempt {k} failed{why})" if k else "")
        return status


def failure_words(node: Behaviour) -> str:
    """The deepest feedback message along the chain of FAILED nodes from ``node`` down (the
    leaf's own words, not a wrapper's), or ``""``."""
    why = node.feedback_message if node.status == py_trees.common.Status.FAILURE else ""
    while node.children:
        failed = [c for c in node.children if c.status == py_trees.common.Status.FAILURE]
        if not failed:
            break
        node = failed[-1]
        why = node.feedback_message or why
    return str(why)


class Inverter(py_trees.decorators.Inverter):
    """py_trees' Inverter with taskctl's words: ``inverted: CheckBlackboard answered no`` (a
    guard's answer) or ``inverted: Detect failed`` instead of ``failure -> success``."""

    def update(self) -> py_trees.common.Status:
        status = super().update()
        child, s = self.decorated, self.decorated.status
        if s in (py_trees.common.Status.SUCCESS, py_trees.common.Status.FAILURE):
            if getattr(type(child), "condition", False):
                said = f"answered {'yes' if s == py_trees.common.Status.SUCCESS else 'no'}"
            else:
                said = "succeeded" if s == py_trees.common.Status.SUCCESS else "failed"
            self.feedback_message = f"inverted: {child.name} {said}"
        return status


def failure_reason(root: Behaviour) -> str:
    """Why a FAILED tree failed, in its deepest failed leaf's words: ``Detect failed 3/3: no
    platform in the frame`` (the count of the Retry right above it), ``Grasp failed: ...``."""
    node, retry = root, None
    while node.children:
        failed = [c for c in node.children if c.status == py_trees.common.Status.FAILURE]
        if not failed:
            break
        if isinstance(node, py_trees.decorators.Retry):
            retry = node
        elif not isinstance(node, py_trees.decorators.Decorator):
            retry = None  # a composite between: that retry was not this leaf's
        node = failed[-1]
    words, who = node.feedback_message, node
    while isinstance(who, py_trees.decorators.Decorator):  # a timeout that stopped its child: name the child
        who = who.decorated
    count = f" {retry.failures}/{retry.num_failures}" if retry is not None else ""
    return f"{who.name} failed{count}" + (f": {words}" if words else "")


def _plain(cls: type[py_trees.decorators.Decorator]) -> Callable[[str, Any, Behaviour], Behaviour]:
    return lambda name, _p, child: cls(name=name, child=child)


COMPOSITES: dict[str, CompositeType] = {
    "sequence": CompositeType(
        SequenceParams, lambda n, p, c: py_trees.composites.Sequence(n, memory=p.memory, children=c)
    ),
    "selector": CompositeType(
        SequenceParams, lambda n, p, c: py_trees.composites.Selector(n, memory=p.memory, children=c)
    ),
    "parallel": CompositeType(ParallelParams, _parallel),
}
COMPOSITES["fallback"] = COMPOSITES["selector"]

_D = py_trees.decorators
DECORATORS: dict[str, DecoratorType] = {
    "timeout": DecoratorType(TimeoutParams, "Timeout", lambda n, p, c: SimTimeout(n, c, p.seconds)),
    "retry": DecoratorType(RetryParams, "Retry", lambda n, p, c: Retry(n, c, num_failures=p.attempts)),
    "repeat": DecoratorType(RepeatParams, "Repeat", lambda n, p, c: _D.Repeat(n, c, num_success=p.num_success)),
    "oneshot": DecoratorType(
        OneShotParams, "OneShot",
        lambda n, p, c: _D.OneShot(n, c, policy=py_trees.common.OneShotPolicy[p.policy.upper()]),
    ),
    "inverter": DecoratorType(NoParams, "Inverter", _plain(Inverter)),
    "success_is_failure": DecoratorType(NoParams, "SuccessIsFailure", _plain(_D.SuccessIsFailure)),
    "failure_is_success": DecoratorType(NoParams, "FailureIsSuccess", _plain(_D.FailureIsSuccess)),
    "failure_is_running": DecoratorType(NoParams, "FailureIsRunning", _plain(_D.FailureIsRunning)),
    "running_is_failure": DecoratorType(NoParams, "RunningIsFailure", _plain(_D.RunningIsFailure)),
    "running_is_success": DecoratorType(NoParams, "RunningIsSuccess", _plain(_D.RunningIsSuccess)),
}

@dataclass(frozen=True)
class NodeInfo:
    """What the loader knows about a node it built (for logs, views and `taskctl tree`)."""

    type: str  # the YAML type key: "sequence", "retry", "Grasp", ...
    params: Any  # the built parameter dataclass (SI units)
    source: str  # "<file>: <path in the tree>"


def node_info(node: Behaviour) -> NodeInfo | None:
    """The loader's record of ``node``, or None for a node built by hand."""
    info = getattr(node, "_taskctl_info", None)
    return info if isinstance(info, NodeInfo) else None


def node_kind(node: Behaviour) -> str:
    """``sequence``, ``selector``, ``parallel``, ``decorator`` or ``leaf`` (for views and logs)."""
    if isinstance(node, py_trees.composites.Sequence):
        return "sequence"
    if isinstance(node, py_trees.composites.Selector):
        return "selector"
    if isinstance(node, py_trees.composites.Parallel):
        return "parallel"
    if isinstance(node, py_trees.decorators.Decorator):
        return "decorator"
    if isinstance(node, py_trees.composites.Composite):
        return "composite"
    return "leaf"
