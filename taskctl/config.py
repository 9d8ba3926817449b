"""Typed, strict configuration loading.

Schemas are frozen, keyword-only dataclasses whose float fields are in SI units (m, s, N,
rad). YAML may state a length in millimetres or an angle in degrees by suffixing the key:
``clearance_mm: 0.15`` fills the field ``clearance`` with 1.5e-4 m, ``yaw_deg: 90`` fills
``yaw`` with pi/2 rad. The conversion happens here, once, on load.

:func:`build` rejects unknown keys, wrong types, NaN/inf and (for fields marked
``positive``/``nonnegative``) out-of-range values with a :class:`ConfigError` naming the
file and the dotted key. Command-line overrides (``--set a.b=1``) are applied to the raw
mapping before it is built.

Reading is bounded: a file larger than :data:`MAX_FILE_BYTES`, YAML aliases that expand to
more than :data:`MAX_VALUES` values (a few hundred bytes of nested aliases otherwise grow
without bound), a recursive alias, a duplicate key, or an integer outside
+-:data:`MAX_INT` is a ConfigError. The C YAML parser is used where PyYAML has it.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

import yaml

from taskctl.errors import ConfigError
from taskctl.io import open_regular

T = TypeVar("T")

#: Bytes a config, task or scene file may have (the shipped ones have a few kB).
MAX_FILE_BYTES = 1 << 20
#: Values (scalars, lists, mappings) a file may hold once its aliases are expanded.
MAX_VALUES = 100_000
#: Largest magnitude of an integer setting (seeds, counts, steps fit with room to spare).
#: a float in scientific notation without a dot (``1e-4``), which YAML 1.1 leaves a string
_YAML11_FLOAT = re.compile(r"[-+]?\d+[eE][-+]?\d+")
MAX_INT = 2**31 - 1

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


def did_you_mean(word: str, candidates: Any) -> str:
    """``"; did you mean 'X'?"`` for the closest of ``candidates`` (case-insensitive), or ``""``."""
    names = {str(c).lower(): str(c) for c in candidates}
    best = difflib.get_close_matches(word.lower(), list(names), n=1, cutoff=0.6)
    return f"; did you mean {names[best[0]]!r}?" if best and names[best[0]] != word else ""


def positive(default: Any = dataclasses.MISSING, **kw: Any) -> Any:
    """A dataclass field that must be > 0."""
    return dataclasses.field(default=default, metadata={"check": "positive"}, **kw)


def nonnegative(default: Any = dataclasses.MISSING, **kw: Any) -> Any:
    """A dataclass field that must be >= 0."""
    return dataclasses.field(default=default, metadata={"check": "nonnegative"}, **kw)


def load_yaml(path: str | Path) -> Any:
    """Read a YAML file; missing, oversized and malformed files become one-line ConfigErrors."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: {'not a regular file' if p.exists() else 'file not found'}")
    try:
        with open_regular(p, None, "file") as fh:  # a FIFO swapped in after the check: refused, never waited on
            raw = fh.read(MAX_FILE_BYTES + 1)
        if len(raw) > MAX_FILE_BYTES:
            raise ConfigError(f"{p}: larger than {MAX_FILE_BYTES // 1024} KiB; a config file is a few kB")
        text = raw.decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read file ({exc.__class__.__name__})") from None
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


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if dataclasses.is_dataclass(tp):
        return "a mapping"
    if origin in (tuple, list, Sequence):
        return "a list"
    if origin in (dict, Mapping):
        return "a mapping"
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in get_args(tp))
    return getattr(tp, "__name__", str(tp))


def _scale(value: Any, factor: float) -> Any:
    if factor == 1.0:
        return value
    if isinstance(value, bool):
        return value
    if isinstance(value, int | float):
        try:
            return float(value) * factor
        except OverflowError:
            return math.inf  # reported as not finite, with the key name
    if isinstance(value, list):
        return [_scale(v, factor) for v in value]
    return value  # wrong type: reported by the converter with the key name


def _to_float(value: Any, where: str, check: str | None) -> float:
    """A finite float in range; YAML 1.1 reads ``1e-4`` (no dot) as a string: it means the number."""
    if isinstance(value, str) and _YAML11_FLOAT.fullmatch(value.strip()):
        value = float(value)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{where}: expected a number, got {value!r}")
    try:
        f = float(value)
    except OverflowError:
        f = math.inf
    if not math.isfinite(f):
        raise ConfigError(f"{where}: expected a finite number, got {value!r}")
    _check_range(f, where, check)
    return f


def _convert(tp: Any, value: Any, where: str, check: str | None = None) -> Any:
    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        real = [a for a in args if a is not type(None)]
        if len(real) == 1:  # Optional[X]: X's own message names the inner key that was wrong
            return _convert(real[0], value, where, check)
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _convert(a, value, where, check)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")
    if origin is Literal:
        allowed = get_args(tp)
        if value not in allowed:
            raise ConfigError(
                f"{where}: {value!r} is not allowed; allowed values: "
                + ", ".join(repr(a) for a in allowed)
            )
        return value
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a mapping, got {type(value).__name__}")
        return _build(tp, value, where)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise ConfigError(f"{where}: expected an integer, got {value!r}")
        if abs(value) > MAX_INT:
            raise ConfigError(f"{where}: {value} is outside the supported range +-{MAX_INT}")
        _check_range(value, where, check)
        return value
    if tp is float:
        return _to_float(value, where, check)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if tp is Path:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a path string, got {value!r}")
        return Path(value)
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]", check) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected a list of {len(args)} values, got {len(value)}")
        return tuple(_convert(a, v, f"{where}[{i}]", check) for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if origin in (list, Sequence):
        (arg,) = get_args(tp) or (Any,)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        return [_convert(arg, v, f"{where}[{i}]", check) for i, v in enumerate(value)]
    if origin in (dict, Mapping):
        kt, vt = get_args(tp) or (str, Any)
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a mapping, got {value!r}")
        return {str(k): _convert(vt, v, f"{where}.{k}") for k, v in value.items()}
    raise ConfigError(f"{where}: unsupported schema type {tp!r}")  # programming error


def _check_range(v: float, where: str, check: str | None) -> None:
    if check == "positive" and not v > 0:
        raise ConfigError(f"{where}: must be > 0, got {v!r}")
    if check == "nonnegative" and not v >= 0:
        raise ConfigError(f"{where}: must be >= 0, got {v!r}")


def _build(cls: Any, data: Mapping[str, Any], where: str) -> Any:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    kwargs: dict[str, Any] = {}
    for raw_key, raw_value in data.items():
        key, factor = str(raw_key), 1.0
        if key not in fields:
            for suffix, f in UNIT_SUFFIXES.items():
                if key.endswith(suffix) and key[: -len(suffix)] in fields:
                    key, factor = key[: -len(suffix)], f
                    break
        sub = f"{where}.{raw_key}" if where else str(raw_key)
        if key not in fields:
            spellings = set(fields) | {f + s for f in fields for s in UNIT_SUFFIXES}
            raise ConfigError(
                f"{sub}: unknown key; allowed keys: {', '.join(sorted(fields))}{did_you_mean(str(raw_key), spellings)} "
                "(SI; a _mm, _deg or _ms suffix states mm, degrees or ms)"
            )
        if key in kwargs:
            raise ConfigError(f"{sub}: {key!r} is given twice (with and without a unit suffix)")
        fld = fields[key]
        scaled_value = _scale(raw_value, factor)
        try:
            kwargs[key] = _convert(hints[key], scaled_value, sub, fld.metadata.get("check"))
        except ConfigError as exc:
            if factor == 1.0:
                raise
            # say the value as the user wrote it, in the unit of the key's suffix
            raise ConfigError(str(exc).replace(f"got {scaled_value!r}", f"got {raw_value!r}")) from None
    missing = [
        n for n, f in fields.items()
        if n not in kwargs and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    if missing:
        raise ConfigError(f"{where or 'config'}: missing required key(s): {', '.join(missing)}")
    try:
        obj = cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where or 'config'}: {exc}") from None
    validate = getattr(obj, "validate", None)
    if callable(validate):
        try:
            validate()
        except ValueError as exc:
            raise ConfigError(f"{where or 'config'}: {exc}") from None
    return obj


def build(cls: type[T], data: Any, *, source: str | Path = "config", prefix: str = "") -> T:
    """Build dataclass ``cls`` from a raw mapping; errors name ``source`` and the key."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: expected a mapping at the top level, got {type(data).__name__}")
    try:
        return typing.cast(T, _build(cls, data, prefix))
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def load(cls: type[T], path: str | Path, overrides: Sequence[str] = ()) -> T:
    """Load ``path`` into ``cls`` with ``--set`` overrides applied last."""
    data = load_yaml(path)
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return build(cls, apply_overrides(dict(data), overrides), source=path)


def to_dict(obj: Any) -> Any:
    """A dataclass (tree) as plain JSON-able data, in SI units."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    if isinstance(obj, Path):
        return str(obj)
    return obj
