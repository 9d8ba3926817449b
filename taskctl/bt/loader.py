"""Task files (YAML) into py_trees trees (the views are in :mod:`taskctl.bt.display`).

A task file has one key, ``tree:``, holding the root node. A node is one of::

    sequence: Name            # composite: `sequence`, `selector` (alias `fallback`), `parallel`
    memory: true              #   sequence/selector: resume the RUNNING child (default true)
    children: [node, ...]     #   parallel: `policy: success_on_all|success_on_one`, `synchronise`

    retry: {attempts: 3}      # decorator with its parameters (or nothing: `inverter: {}`)
    child: node               #   exactly one child

    Grasp: {force: 40}        # leaf from behaviors.registry with its parameters (SI after the
                              #   `_mm`/`_deg`/`_ms` suffixes are converted); `- Succeed` alone
                              #   is a leaf with default parameters
    include: align.yaml       # the `tree:` of another file, relative to this one

Any node may carry ``name:`` (default: the composite's value, the leaf's registry name, the
decorator's class name). Decorators: ``timeout`` (``seconds``, SIMULATED time: :class:`SimTimeout`),
``retry`` (``attempts``: total tries), ``repeat`` (``num_success``, -1 forever), ``oneshot``
(``policy``), ``inverter``, ``success_is_failure``, ``failure_is_success``, ``failure_is_running``,
``running_is_failure``, ``running_is_success``.

Overrides (``--set NAME.key=value``) set a parameter on every node called ``NAME``.

Every mistake is a :class:`TreeError` of one line: ``<file>: <path in the tree>: <what>; allowed: ...``.
A tree has at most :data:`MAX_NODES` nodes (includes and YAML aliases could otherwise
multiply a few hundred bytes into millions).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Literal

import py_trees

from behaviors.registry import REGISTRY, NoParams, load_all
from taskctl.core import config, yaml_io
from taskctl.core.clock import SimTimeout
from taskctl.core.config import positive
from taskctl.core.errors import CONTROL, ConfigError, TreeError, shown

Behaviour = py_trees.behaviour.Behaviour

# -- node types ----------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class SequenceParams:
    memory: bool = True  # resume the RUNNING child instead of re-ticking earlier ones


@dataclass(frozen=True, kw_only=True)
class ParallelParams:
    policy: Literal["success_on_all", "success_on_one"] = "success_on_all"
    synchronise: bool | None = None  # success_on_all only: skip children that succeeded (default true)

    def validate(self) -> None:
        if self.policy == "success_on_one" and self.synchronise is not None:
            raise ValueError("synchronise applies to policy success_on_all only; remove it")


@dataclass(frozen=True, kw_only=True)
class TimeoutParams:
    seconds: float = positive()  # s, simulated


@dataclass(frozen=True, kw_only=True)
class RetryParams:
    attempts: int = positive()  # total tries: FAILURE only after the last one fails


@dataclass(frozen=True, kw_only=True)
class RepeatParams:
    num_success: int  # successes before SUCCESS; -1 repeats forever

    def validate(self) -> None:
        if self.num_success != -1 and self.num_success < 1:
            raise ValueError(f"num_success must be >= 1 or -1 (forever), got {self.num_success}")


@dataclass(frozen=True, kw_only=True)
class OneShotParams:
    policy: Literal["on_successful_completion", "on_completion"] = "on_successful_completion"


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
    "inverter": DecoratorType(NoParams, "Inverter", _plain(_D.Inverter)),
    "success_is_failure": DecoratorType(NoParams, "SuccessIsFailure", _plain(_D.SuccessIsFailure)),
    "failure_is_success": DecoratorType(NoParams, "FailureIsSuccess", _plain(_D.FailureIsSuccess)),
    "failure_is_running": DecoratorType(NoParams, "FailureIsRunning", _plain(_D.FailureIsRunning)),
    "running_is_failure": DecoratorType(NoParams, "RunningIsFailure", _plain(_D.RunningIsFailure)),
    "running_is_success": DecoratorType(NoParams, "RunningIsSuccess", _plain(_D.RunningIsSuccess)),
}

INCLUDE = "include"
#: Nodes a task tree may have (the shipped ones have a few dozen).
MAX_NODES = 10_000
#: Levels from the root to the deepest leaf (the shipped trees have under 10); deeper trees
#: would exhaust Python's recursion in the code that walks them.
MAX_DEPTH = 64
NODE_TYPES: tuple[str, ...] = (*COMPOSITES, *DECORATORS, INCLUDE)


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


# -- loading -------------------------------------------------------------------------------


@dataclass
class _Context:
    overrides: dict[str, list[str]]  # node name -> ["key=value", ...]
    used: set[tuple[str, str]]  # (node name, "key=value") applied to some node
    names: set[str]
    keys: dict[str, set[str]] = field(default_factory=dict)  # node name -> its parameter names
    nodes: int = 0  # built so far, against MAX_NODES
    marks: dict[str, yaml_io.Marks] = field(default_factory=dict)  # file -> the place of each key in it
    stack: list[str] = field(default_factory=list)  # names of the nodes being built, root first
    depth: int = 0  # of the node being built, against MAX_DEPTH

    def label(self) -> str:
        """The name path of the node being built (``Regrasp/GearAssembly/Detect``)."""
        return "/".join(self.stack) or "tree"

    def place(self, file: Path, where: str) -> str:
        """``file:line:col`` of the tree path ``where`` (``tree/children[2]/retry``)."""
        return yaml_io.locate(self.marks.get(str(file), {}), _where_path(where), file)


def _one_line(msg: str) -> str:
    return " ".join(msg.split("\n"))


def _where_path(where: str) -> tuple[Any, ...]:
    """``tree/children[2]/retry`` -> ("tree", "children", 2, "retry")."""
    out: list[Any] = []
    for seg in where.split("/"):
        m = re.fullmatch(r"(.*?)((?:\[\d+\])*)", seg)
        head, idx = (m.group(1), m.group(2)) if m else (seg, "")
        if head == "child" and out and out[-1] in DECORATORS:
            out.pop()  # the loader's `retry/child` is the YAML's sibling keys `retry:` and `child:`
        if head:
            out.append(head)
        out += [int(i) for i in re.findall(r"\[(\d+)\]", idx)]
    return tuple(out)


def _err(ctx: _Context, file: Path, where: str, msg: str) -> TreeError:
    """One line: ``file:line:col: name/path/of/Node: what``."""
    return TreeError(_one_line(f"{ctx.place(file, where)}: {ctx.label()}: {msg}"))


def load_tree(path: str | Path, overrides: Sequence[str] = ()) -> Behaviour:
    """Build the tree in task file ``path``; ``overrides`` are ``NAME.key=value`` strings."""
    load_all()
    ctx = _Context(overrides=_parse_overrides(overrides), used=set(), names=set())
    root = _load_file(Path(path), ctx, stack=())
    for name, items in ctx.overrides.items():
        for item in items:
            if (name, item) in ctx.used:
                continue
            if name not in ctx.names:
                raise TreeError(f"{path}: --set {name}.{item}: no node is named {name!r}; "
                                f"names: {', '.join(sorted(ctx.names))}{config.did_you_mean(name, ctx.names)}")
            have = ctx.keys.get(name, set())
            spellings = have | {k + s for k in have for s in yaml_io.UNIT_SUFFIXES}
            raise TreeError(f"{path}: --set {name}.{item}: no node named {name!r} has that parameter; "
                            f"allowed: {', '.join(sorted(have)) or 'none'}"
                            f"{config.did_you_mean(item.partition('=')[0], spellings)}")
    return root


def _parse_overrides(overrides: Sequence[str]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for item in overrides:
        parts, _value = yaml_io.parse_override(item)  # validates the key=value shape
        if len(parts) < 2:
            raise ConfigError(
                f"--set {item!r}: a tree override is NODE_NAME.key=value, e.g. --set Grasp.force=30"
            )
        raw = item.partition("=")[2]
        out.setdefault(parts[0], []).append(".".join(parts[1:]) + "=" + raw)
    return out


def _load_file(path: Path, ctx: _Context, stack: tuple[Path, ...]) -> Behaviour:
    try:
        data, ctx.marks[str(path)] = yaml_io.load_yaml_marked(path)
    except ConfigError as exc:
        raise TreeError(_one_line(str(exc))) from None
    if not isinstance(data, Mapping) or "tree" not in data:
        hint = ("; this is a run config (key `task:`): `taskctl tree` reads it, an include needs a task file"
                if isinstance(data, Mapping) and "task" in data else "")
        raise TreeError(
            f"{path}: a task file needs the key 'tree' holding the root node, "
            "e.g. tree: {sequence: Name, children: [...]}" + hint
        )
    extra = sorted(str(k) for k in data if k not in ("tree", "description"))
    if extra:
        raise TreeError(f"{ctx.place(path, extra[0])}: {extra[0]}: unknown key; allowed keys: description, tree")
    return _build(data["tree"], path, "tree", ctx, (*stack, path.resolve()))


def _build(node: Any, file: Path, where: str, ctx: _Context, stack: tuple[Path, ...]) -> Behaviour:
    ctx.nodes += 1
    if ctx.nodes > MAX_NODES:
        raise _err(ctx, file, where, f"the tree has more than {MAX_NODES} nodes; split the task or remove repeated includes")
    if ctx.depth >= MAX_DEPTH:
        raise _err(ctx, file, where.split("/")[0], f"the tree is more than {MAX_DEPTH} levels deep; "
                   "flatten it (a sequence takes any number of children)")
    ctx.depth += 1
    try:
        return _build_node(node, file, where, ctx, stack)
    finally:
        ctx.depth -= 1


def _build_node(node: Any, file: Path, where: str, ctx: _Context, stack: tuple[Path, ...]) -> Behaviour:
    if isinstance(node, str):
        node = {node: None}
    if not isinstance(node, Mapping) or not node:
        raise _err(ctx, file, where, f"expected a node (a mapping such as {{Grasp: {{}}}}), got {node!r}")
    kind_key = _type_key(node, file, where, ctx)
    if kind_key == INCLUDE:
        return _build_include(node, file, where, ctx, stack)
    if kind_key in COMPOSITES:
        return _build_composite(kind_key, node, file, where, ctx, stack)
    if kind_key in DECORATORS:
        return _build_decorator(kind_key, node, file, where, ctx, stack)
    return _build_leaf(kind_key, node, file, where, ctx)


def _type_key(node: Mapping[str, Any], file: Path, where: str, ctx: _Context) -> str:
    found = [str(k) for k in node if str(k) in NODE_TYPES or str(k) in REGISTRY]
    if len(found) > 1:
        raise _err(ctx, file, where, f"one node has one type, found {found[0]!r} and {found[1]!r}; "
                   "give each its own list item")
    if found:
        return found[0]
    structural = {"name", "children", "child"} | {f.name for t in COMPOSITES.values() for f in fields(t.params)}
    unknown = [str(k) for k in node if str(k) not in structural]
    if not unknown:
        raise _err(ctx, file, where, f"the node has no type key; allowed: {', '.join(NODE_TYPES)} "
                   f"or a behaviour ({', '.join(sorted(REGISTRY))})")
    key = unknown[0]
    if key[:1].isupper():
        raise _err(ctx, file, where, f"unknown behaviour {key!r}; allowed: {', '.join(sorted(REGISTRY))}"
                   f"{config.did_you_mean(key, REGISTRY)}")
    raise _err(ctx, file, where, f"unknown node type {key!r}; allowed: {', '.join(NODE_TYPES)} "
               f"or a behaviour ({', '.join(sorted(REGISTRY))}){config.did_you_mean(key, NODE_TYPES)}")


def _check_keys(node: Mapping[str, Any], allowed: set[str], file: Path, where: str, what: str,
                ctx: _Context) -> None:
    for k in node:
        if str(k) not in allowed:
            raise _err(ctx, file, f"{where}/{k}", f"unknown key for {what}; allowed keys: {', '.join(sorted(allowed))}")


def _node_name(node: Mapping[str, Any], default: str, file: Path, where: str, ctx: _Context) -> str:
    name = node.get("name", default)
    if not isinstance(name, str) or not name.strip() or "/" in name or CONTROL.search(name):
        raise _err(ctx, file, f"{where}/name", "a name is a non-empty one-line string without '/' or control "
                                               f"characters (ESC, CR, NUL...), got {shown(repr(name))}")
    ctx.names.add(name)
    return name


def _params(cls: type[Any], raw: Any, name: str, file: Path, where: str, ctx: _Context) -> Any:
    if raw is None:
        raw = {}
    if not isinstance(raw, Mapping):
        raise _err(ctx, file, where, f"parameters must be a mapping such as {{key: value}}, got {raw!r}")
    raw = dict(raw)
    if name in ctx.overrides:
        # an override goes to the nodes of that name that have the parameter (a decorator
        # and its leaf may share a name: `Align.method=...` is meant for the leaf)
        fields_of = {f.name for f in fields(cls)}
        ctx.keys.setdefault(name, set()).update(fields_of)
        mine = []
        for item in ctx.overrides[name]:
            head = item.partition("=")[0].split(".")[0].strip()
            base = next((head[: -len(sfx)] for sfx in yaml_io.UNIT_SUFFIXES if head.endswith(sfx)), head)
            if head in fields_of or base in fields_of:
                mine.append(item)
                ctx.used.add((name, item))
        try:
            raw = yaml_io.apply_overrides(raw, mine)
        except ConfigError as exc:
            raise _err(ctx, file, where, str(exc)) from None
    try:
        return config.build_located(cls, raw, marks=ctx.marks.get(str(file), {}), file=file,
                                    at=_where_path(where), label=ctx.label())
    except ConfigError as exc:
        raise TreeError(_one_line(str(exc))) from None


def _tag(node: Behaviour, type_key: str, params: Any, file: Path, where: str) -> Behaviour:
    node._taskctl_info = NodeInfo(type=type_key, params=params, source=f"{file}: {where}")  # type: ignore[attr-defined]
    return node


def _build_leaf(type_key: str, node: Mapping[str, Any], file: Path, where: str, ctx: _Context) -> Behaviour:
    spec = REGISTRY[type_key]
    here = f"{where}/{type_key}"
    _check_keys(node, {type_key, "name"}, file, where, f"behaviour {type_key!r}", ctx)
    name = _node_name(node, type_key, file, where, ctx)
    ctx.stack.append(name)
    params = _params(spec.params, node[type_key], name, file, here, ctx)
    try:
        leaf = spec.create(name, params)
    except (ValueError, TypeError, ConfigError) as exc:  # a behaviour's own config check
        raise _err(ctx, file, here, f"{type(exc).__name__}: {exc}") from None
    ctx.stack.pop()
    return _tag(leaf, type_key, params, file, here)


def _build_composite(type_key: str, node: Mapping[str, Any], file: Path, where: str,
                     ctx: _Context, stack: tuple[Path, ...]) -> Behaviour:
    ctype = COMPOSITES[type_key]
    here = f"{where}/{type_key}"
    param_keys = {f.name for f in fields(ctype.params)}
    _check_keys(node, {type_key, "name", "children"} | param_keys, file, where, f"a {type_key}", ctx)
    label = node[type_key]
    if label is not None and not isinstance(label, str):
        raise _err(ctx, file, here, f"the value of {type_key!r} is the node's name (a string), got {label!r}")
    if label is not None and "name" in node:
        raise _err(ctx, file, where, f"the name is given twice ({type_key}: {label!r} and name: {node['name']!r})")
    name = _node_name({"name": label} if label is not None else node, type_key.capitalize(), file, where, ctx)
    ctx.stack.append(name)
    params = _params(ctype.params, {k: v for k, v in node.items() if k in param_keys}, name, file, where, ctx)
    children = node.get("children")
    if not isinstance(children, list) or not children:
        raise _err(ctx, file, f"{where}/children", f"a {type_key} needs a non-empty list of children, got {children!r}")
    built = [_build(c, file, f"{where}/children[{i}]", ctx, stack) for i, c in enumerate(children)]
    ctx.stack.pop()
    return _tag(ctype.make(name, params, built), type_key, params, file, where)


def _build_decorator(type_key: str, node: Mapping[str, Any], file: Path, where: str,
                     ctx: _Context, stack: tuple[Path, ...]) -> Behaviour:
    dtype = DECORATORS[type_key]
    here = f"{where}/{type_key}"
    _check_keys(node, {type_key, "name", "child"}, file, where, f"decorator {type_key!r}", ctx)
    name = _node_name(node, dtype.default_name, file, where, ctx)
    ctx.stack.append(name)
    params = _params(dtype.params, node[type_key], name, file, here, ctx)
    if "child" not in node or node["child"] is None:
        raise _err(ctx, file, here, f"decorator {type_key!r} needs exactly one child: add `child:` with one node")
    child = node["child"]
    if isinstance(child, list):
        raise _err(ctx, file, f"{here}/child", "a decorator wraps exactly one node, got a list; "
                   "wrap several in a sequence")
    built = _build(child, file, f"{here}/child", ctx, stack)
    ctx.stack.pop()
    return _tag(dtype.make(name, params, built), type_key, params, file, where)


def _build_include(node: Mapping[str, Any], file: Path, where: str, ctx: _Context,
                   stack: tuple[Path, ...]) -> Behaviour:
    _check_keys(node, {INCLUDE, "name"}, file, where, "an include", ctx)
    rel = node[INCLUDE]
    if not isinstance(rel, str) or not rel.strip():
        raise _err(ctx, file, f"{where}/include", f"expected a file name relative to {file.name}, got {rel!r}")
    target = file.parent / rel
    if not target.is_file():
        raise _err(ctx, file, f"{where}/include", f"include {rel!r} not found (looked for {target})")
    if target.resolve() in stack:
        chain = [p.name for p in stack[stack.index(target.resolve()):]] + [target.name]
        raise _err(ctx, file, f"{where}/include", f"include cycle {' -> '.join(chain)}; remove one include")
    root = _load_file(target, ctx, stack)
    if "name" in node:
        root.name = _node_name(node, root.name, file, where, ctx)
        root.qualified_name = f"{type(root).__qualname__}/{root.name}"
    return root


__all__ = [
    "COMPOSITES", "DECORATORS", "NODE_TYPES", "NodeInfo", "Retry", "failure_reason", "failure_words", "load_tree",
    "node_info", "node_kind", "task_file",
]


def task_file(path: str | Path) -> Path:
    """The task file behind ``path``: itself if it has ``tree:``, else its ``task:`` entry.

    A run config names its task file with ``task: <file>`` relative to the config's folder, or
    inherits it from its ``base:`` run config (relative to the file that states it).
    """
    p = Path(path)
    try:
        data = yaml_io.load_yaml(p)
        if isinstance(data, Mapping) and "tree" in data:
            return p
        if not (isinstance(data, Mapping) and ("task" in data or "base" in data)):
            raise TreeError(f"{p}: expected a task file (key 'tree') or a run config (key 'task' naming one, "
                            "or 'base' naming a run config that does)")
        data, task_dir, marks = yaml_io.load_layered(p)
    except TreeError:
        raise
    except ConfigError as exc:
        raise TreeError(_one_line(str(exc))) from None
    task = data.get("task")
    where = yaml_io.locate(marks, ("task",), p)
    if not isinstance(task, str) or not task.strip():
        raise TreeError(f"{where}: task: expected a task file name relative to {p.name}, got {task!r}")
    target = task_dir / task
    if not target.is_file():
        raise TreeError(f"{where}: task: {task!r} not found (looked for {target})")
    return target
