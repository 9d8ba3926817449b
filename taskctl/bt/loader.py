"""Task files (YAML) into py_trees trees (the node types are in :mod:`taskctl.bt.nodes`, the
views in :mod:`taskctl.bt.display`).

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
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import py_trees

from behaviors.registry import REGISTRY, load_all
from taskctl.bt.nodes import COMPOSITES, DECORATORS, NodeInfo
from taskctl.core import config, yaml_io
from taskctl.core.errors import CONTROL, ConfigError, TreeError, shown

Behaviour = py_trees.behaviour.Behaviour

INCLUDE = "include"
#: Nodes a task tree may have (the shipped ones have a few dozen).
MAX_NODES = 10_000
#: Levels from the root to the deepest leaf (the shipped trees have under 10); deeper trees
#: would exhaust Python's recursion in the code that walks them.
MAX_DEPTH = 64
NODE_TYPES: tuple[str, ...] = (*COMPOSITES, *DECORATORS, INCLUDE)


# -- loading -------------------------------------------------------------------------------


@dataclass
class _Context:
    overrides: dict[str, list[str]]  # node name -> ["key=value", ...]
    used: set[tuple[str, str]]  # (node name, "key=value") applied to some node
    names: set[str]
    keys: dict[str, set[str]] = field(default_factory=dict)  # node name -> its parameter names
    hits: dict[tuple[str, str], list[tuple[str, str]]] = field(default_factory=dict)  # (name, item) -> [(path, type)]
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
    for (name, item), hit in ctx.hits.items():
        if len({kind for _, kind in hit}) > 1:  # a wrapper and its leaf (or two kinds of node) share the name
            both = ", ".join(f"{p} ({kind})" for p, kind in hit)
            raise TreeError(f"{path}: --set {name}.{item}: ambiguous, {len(hit)} nodes named {name!r} of different "
                            f"types have that parameter: {both}; give one of them another name (name: ...)")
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


def _params(cls: type[Any], raw: Any, name: str, file: Path, where: str, ctx: _Context, kind: str) -> Any:
    if raw is None:
        raw = {}
    if not isinstance(raw, Mapping):
        raise _err(ctx, file, where, f"parameters must be a mapping such as {{key: value}}, got {raw!r}")
    raw = dict(raw)
    mine: list[str] = []  # the overrides applied to this node
    if name in ctx.overrides:
        # an override goes to the nodes of that name that have the parameter; nodes of two
        # types that share the name and the parameter are refused in load_tree (ambiguous)
        fields_of = {f.name for f in fields(cls)}
        ctx.keys.setdefault(name, set()).update(fields_of)
        for item in ctx.overrides[name]:
            head = item.partition("=")[0].split(".")[0].strip()
            base = next((head[: -len(sfx)] for sfx in yaml_io.UNIT_SUFFIXES if head.endswith(sfx)), head)
            if head in fields_of or base in fields_of:
                mine.append(item)
                ctx.used.add((name, item))
                ctx.hits.setdefault((name, item), []).append((ctx.label(), kind))
        try:
            raw = yaml_io.apply_overrides(raw, mine)
        except ConfigError as exc:
            raise _err(ctx, file, where, str(exc)) from None
    try:
        return config.build_located(cls, raw, marks=ctx.marks.get(str(file), {}), file=file,
                                    at=_where_path(where), label=ctx.label())
    except ConfigError as exc:
        msg = _one_line(str(exc))
        key = _bare(str(next(iter(config.error_path(exc)), "")))
        hit = next((i for i in mine if _bare(i.partition("=")[0].split(".")[0].strip()) == key), None)
        if hit is not None:  # the value came from the command line: name it, not the file's line
            raise TreeError(f"{file}: --set {name}.{hit}: {ctx.label()}: "
                            f"{msg.split(f'{ctx.label()}: ', 1)[-1]}") from None
        raise TreeError(msg) from None


def _bare(key: str) -> str:
    """``speed_mm`` -> ``speed``: a key without its unit suffix."""
    return next((key[: -len(sfx)] for sfx in yaml_io.UNIT_SUFFIXES if key.endswith(sfx)), key)


def _tag(node: Behaviour, type_key: str, params: Any, file: Path, where: str) -> Behaviour:
    node._taskctl_info = NodeInfo(type=type_key, params=params, source=f"{file}: {where}")  # type: ignore[attr-defined]
    return node


def _build_leaf(type_key: str, node: Mapping[str, Any], file: Path, where: str, ctx: _Context) -> Behaviour:
    spec = REGISTRY[type_key]
    here = f"{where}/{type_key}"
    _check_keys(node, {type_key, "name"}, file, where, f"behaviour {type_key!r}", ctx)
    name = _node_name(node, type_key, file, where, ctx)
    ctx.stack.append(name)
    params = _params(spec.params, node[type_key], name, file, here, ctx, type_key)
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
    params = _params(ctype.params, {k: v for k, v in node.items() if k in param_keys}, name, file, where, ctx,
                     type_key)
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
    params = _params(dtype.params, node[type_key], name, file, here, ctx, type_key)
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


__all__ = ["MAX_DEPTH", "MAX_NODES", "NODE_TYPES", "load_tree", "task_file"]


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
