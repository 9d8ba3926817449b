"""Reading YAML files: bounded, strict parsing, where each value was written, a run config's
``base:`` chain, and ``--set`` overrides.

Reading is bounded: a file larger than :data:`MAX_FILE_BYTES`, YAML aliases that expand to
more than :data:`MAX_VALUES` values (a few hundred bytes of nested aliases otherwise grow
without bound), a recursive alias or a duplicate key is a ConfigError naming the file. The C
YAML parser is used where PyYAML has it. Turning the data into typed settings is
:mod:`taskctl.core.config`'s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from taskctl.core.errors import ConfigError
from taskctl.core.io import open_regular

#: Bytes a config, task or scene file may have (the shipped ones have a few kB).
MAX_FILE_BYTES = 1 << 20
#: Values (scalars, lists, mappings) a file may hold once its aliases are expanded.
MAX_VALUES = 100_000

_BaseLoader: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class _StrictLoader(_BaseLoader):  # type: ignore[misc,valid-type]
    """The safe loader (C where available) that refuses duplicate keys in a mapping."""

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        if isinstance(node, yaml.MappingNode):
            seen: set[Any] = set()
            for key_node, _ in node.value:
                if not isinstance(key_node, yaml.ScalarNode) or key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node)
                if key in seen:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"duplicate key {key!r}; give each key once", key_node.start_mark)
                seen.add(key)
        return super().construct_mapping(node, deep=deep)


def _expanded_size(data: Any) -> int:
    """Values in ``data`` counted as if every alias were copied out; raises ValueError on a cycle
    or past :data:`MAX_VALUES`. Linear in the distinct objects (sizes are memoised by id)."""
    size: dict[int, int] = {}
    on_path: set[int] = set()
    stack: list[tuple[Any, bool]] = [(data, False)]
    while stack:
        obj, done = stack.pop()
        if not isinstance(obj, dict | list | tuple | set):
            continue
        key = id(obj)
        children = [*obj.keys(), *obj.values()] if isinstance(obj, dict) else list(obj)
        if done:
            on_path.discard(key)
            size[key] = 1 + sum(size.get(id(c), 1) for c in children)
            if size[key] > MAX_VALUES:
                raise ValueError(f"expands to more than {MAX_VALUES} values (YAML aliases); write the values out")
            continue
        if key in size:
            continue
        if key in on_path:
            raise ValueError("a recursive alias (a value that contains itself)")
        on_path.add(key)
        stack.append((obj, True))
        stack.extend((c, False) for c in children if isinstance(c, dict | list | tuple | set) and id(c) not in size)
    return size.get(id(data), 1)


def parse_yaml(text: str) -> Any:
    """YAML text to data with the bounds of the module doc; raises yaml.YAMLError or ValueError."""
    try:
        data = yaml.load(text, Loader=_StrictLoader)  # noqa: S506 (a SafeLoader subclass)
    except RecursionError:
        raise ValueError("nested too deeply") from None
    _expanded_size(data)
    return data

#: Key suffixes converted once on load: suffix -> factor to SI.
UNIT_SUFFIXES: dict[str, float] = {"_mm": 1e-3, "_deg": math.pi / 180.0, "_ms": 1e-3}


def load_yaml(path: str | Path) -> Any:
    """Read a YAML file; missing, oversized and malformed files become one-line ConfigErrors."""
    p = Path(path)
    return _parse_file(p, _read_text(p))


# -- where a value was written ---------------------------------------------------------------


@dataclass(frozen=True)
class Mark:
    """A place in a YAML file (1-based line and column), printed ``file:line:col``."""

    file: str
    line: int
    col: int

    def __str__(self) -> str:
        return f"{self.file}:{self.line}:{self.col}"


#: A value's path in a file's data (mapping keys as strings, list indices as ints) -> its place.
Marks = dict[tuple[Any, ...], Mark]


def yaml_marks(text: str, file: str | Path) -> Marks:
    """The place of every mapping key and list item in ``text`` (already parsed once with the
    bounds of :func:`parse_yaml`, so its aliases expand to a bounded size)."""
    try:
        root = yaml.compose(text, Loader=_BaseLoader)  # noqa: S506 (composes nodes, constructs nothing)
    except (yaml.YAMLError, RecursionError):
        return {}
    out: Marks = {}
    name = str(file)
    stack: list[tuple[Any, tuple[Any, ...]]] = [(root, ())]
    while stack and len(out) <= MAX_VALUES:
        node, path = stack.pop()
        if isinstance(node, yaml.MappingNode):
            for key_node, value_node in node.value:
                if not isinstance(key_node, yaml.ScalarNode) or key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                sub = (*path, str(key_node.value))
                out.setdefault(sub, Mark(name, key_node.start_mark.line + 1, key_node.start_mark.column + 1))
                stack.append((value_node, sub))
        elif isinstance(node, yaml.SequenceNode):
            for i, item in enumerate(node.value):
                sub = (*path, i)
                out.setdefault(sub, Mark(name, item.start_mark.line + 1, item.start_mark.column + 1))
                stack.append((item, sub))
    return out


def locate(marks: Marks, path: Sequence[Any], default: str | Path) -> str:
    """``file:line:col`` of the deepest part of ``path`` that ``marks`` knows, else ``default``."""
    key = tuple(p if isinstance(p, int) and not isinstance(p, bool) else str(p) for p in path)
    for n in range(len(key), 0, -1):
        mark = marks.get(key[:n])
        if mark is not None:
            return str(mark)
    return str(default)



def _read_text(p: Path) -> str:
    if not p.is_file():
        raise ConfigError(f"{p}: {'not a regular file' if p.exists() else 'file not found'}")
    try:
        with open_regular(p, None, "file") as fh:  # a FIFO swapped in after the check: refused, never waited on
            raw = fh.read(MAX_FILE_BYTES + 1)
        if len(raw) > MAX_FILE_BYTES:
            raise ConfigError(f"{p}: larger than {MAX_FILE_BYTES // 1024} KiB; a config file is a few kB")
        return raw.decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read file ({exc.__class__.__name__})") from None


def load_yaml_marked(path: str | Path) -> tuple[Any, Marks]:
    """:func:`load_yaml` and the place of every key and list item (for errors that name a line)."""
    p = Path(path)
    text = _read_text(p)
    return _parse_file(p, text), yaml_marks(text, p)


def _parse_file(p: Path, text: str) -> Any:
    try:
        data = parse_yaml(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "syntax error"
        raise ConfigError(f"{p}: malformed YAML{where}: {problem}") from None
    except ValueError as exc:
        raise ConfigError(f"{p}: {exc}") from None
    if data is None:
        raise ConfigError(f"{p}: file is empty; expected a mapping of settings")
    return data


def _base_name(key: str) -> str:
    return next((key[: -len(s)] for s in UNIT_SUFFIXES if key.endswith(s)), key)


def _merge_layer(base: dict[str, Any], top: dict[str, Any], marks: Marks, top_marks: Marks,
                 path: tuple[Any, ...], top_file: Path) -> dict[str, Any]:
    out = dict(base)
    for k, v in top.items():
        key = str(k)
        other = next((b for b in base if str(b) != key and _base_name(str(b)) == _base_name(key)), None)
        if other is not None:
            raise ConfigError(
                f"{locate(top_marks, (*path, key), top_file)}: {'.'.join(map(str, (*path, key)))} overrides "
                f"{'.'.join(map(str, (*path, other)))} of {locate(marks, (*path, other), 'the base')} in another "
                f"unit; spell it {other} to override it")
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge_layer(out[k], v, marks, top_marks, (*path, key), top_file)
        else:
            out[k] = v
            for m in [m for m in marks if m[: len(path) + 1] == (*path, key)]:
                del marks[m]  # the base's places under a replaced value are gone
        marks.update({m: mk for m, mk in top_marks.items() if m[: len(path) + 1] == (*path, key)})
    return out


def load_layered(path: str | Path, stack: tuple[Path, ...] = ()) -> tuple[dict[str, Any], Path, Marks]:
    """The run config at ``path`` with its ``base:`` chain merged mapping by mapping (this file's
    keys over its base's), the folder its ``task`` is relative to, and every key's place (in
    the file that set it). A key that overrides the base's in another unit is refused, naming both."""
    p = Path(path)
    raw, marks = load_yaml_marked(p)
    if not isinstance(raw, dict):
        raise ConfigError(f"{p}: expected a mapping at the top level, got {type(raw).__name__}")
    if "base" not in raw:
        return raw, p.parent, marks
    base = raw.pop("base")
    where = locate(marks, ("base",), p)
    if not isinstance(base, str) or not base.strip():
        raise ConfigError(f"{where}: base: expected a run config file name relative to {p.name}, got {base!r}")
    bp = p.parent / base
    if not bp.is_file():
        raise ConfigError(f"{where}: base: {base!r} not found (looked for {bp})")
    if bp.resolve() in (*stack, p.resolve()):
        raise ConfigError(f"{where}: base: {base!r} includes itself; remove the cycle")
    braw, task_dir, bmarks = load_layered(bp, (*stack, p.resolve()))
    merged = _merge_layer(braw, raw, bmarks, marks, (), p)
    return merged, p.parent if "task" in raw else task_dir, bmarks



def parse_override(item: str) -> tuple[list[str], Any]:
    """Parse ``a.b.c=value`` (value in YAML syntax) into (["a","b","c"], value)."""
    if "=" not in item:
        raise ConfigError(f"--set {item!r}: expected key=value, e.g. --set seed=3")
    key, _, raw = item.partition("=")
    parts = [k for k in key.strip().split(".") if k]
    if not parts:
        raise ConfigError(f"--set {item!r}: empty key")
    try:
        value = parse_yaml(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    except ValueError as exc:
        raise ConfigError(f"--set {item!r}: {exc}") from None
    return parts, value


def apply_overrides(data: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Return a copy of ``data`` with each ``key=value`` override set (creating mappings)."""
    out = _deepcopy(data)
    for item in overrides:
        parts, value = parse_override(item)
        node = out
        for i, k in enumerate(parts[:-1]):
            nxt = node.get(k)
            if nxt is None:
                nxt = node[k] = {}
            if not isinstance(nxt, dict):
                raise ConfigError(f"--set {item!r}: {'.'.join(parts[: i + 1])} is not a mapping")
            node = nxt
        # Replace any unit-suffixed spelling of the same key so the override wins.
        for suffix in UNIT_SUFFIXES:
            node.pop(parts[-1] + suffix, None)
            if parts[-1].endswith(suffix):
                node.pop(parts[-1][: -len(suffix)], None)
        node[parts[-1]] = value
    return out


def _deepcopy(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _deepcopy(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_deepcopy(v) for v in x]
    return x
