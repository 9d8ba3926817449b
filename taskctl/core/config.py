"""Typed, strict configuration loading.

Schemas are frozen, keyword-only dataclasses whose float fields are in SI units (m, s, N,
rad). YAML may state a length in millimetres or an angle in degrees by suffixing the key:
``clearance_mm: 0.15`` fills the field ``clearance`` with 1.5e-4 m, ``yaw_deg: 90`` fills
``yaw`` with pi/2 rad. The conversion happens here, once, on load.

:func:`build` rejects unknown keys, wrong types, NaN/inf and (for fields marked
``positive``/``nonnegative``) out-of-range values with a :class:`ConfigError` naming the
file and the dotted key. Command-line overrides (``--set a.b=1``) are applied to the raw
mapping before it is built.

An integer outside +-:data:`MAX_INT` is a ConfigError. Reading the files (bounds, duplicate
keys, where each value was written, ``base:`` chains, overrides) is :mod:`taskctl.core.yaml_io`'s.
"""

from __future__ import annotations

import contextvars
import dataclasses
import difflib
import inspect
import io
import math
import re
import tokenize
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

from taskctl.core.errors import ConfigError
from taskctl.core.yaml_io import UNIT_SUFFIXES, Marks, apply_overrides, load_yaml, locate

T = TypeVar("T")

#: Largest magnitude of an integer setting (seeds, counts, steps fit with room to spare).
MAX_INT = 2**31 - 1
#: a float in scientific notation without a dot (``1e-4``), which YAML 1.1 leaves a string
_YAML11_FLOAT = re.compile(r"[-+]?\d+[eE][-+]?\d+")



def did_you_mean(word: str, candidates: Any) -> str:
    """``"; did you mean 'X'?"`` for the closest of ``candidates`` (case-insensitive), or ``""``."""
    names = {str(c).lower(): str(c) for c in candidates}
    best = difflib.get_close_matches(word.lower(), list(names), n=1, cutoff=0.6)
    return f"; did you mean {names[best[0]]!r}?" if best and names[best[0]] != word else ""


def _meta(check: str | None, le: float | None, why: str | None, unit: str | None = None,
          doc: str | None = None) -> dict[str, Any]:
    meta: dict[str, Any] = {"check": check} if check else {}
    if le is not None:
        meta["max"] = float(le)
        meta["why"] = why or "the bound"
    if unit is not None:
        if unit not in UNITS and unit not in NON_UNITS:
            raise ValueError(f"unit {unit!r} is none of {', '.join(UNITS + NON_UNITS)}")
        meta["unit"] = unit
    if doc is not None:
        meta["doc"] = doc
    return meta


def param(default: Any = dataclasses.MISSING, *, unit: str, doc: str, le: float | None = None,
          why: str | None = None, **kw: Any) -> Any:
    """A declared parameter: its ``unit`` (SI, one of :data:`UNITS`, or a kind from
    :data:`NON_UNITS`) and one-line meaning ``doc``, for the loader and the task-file reference
    (BT.CPP's ``InputPort<double>("speed", 0.004, "approach speed [m/s]")``); no sign check."""
    return dataclasses.field(default=default, metadata=_meta(None, le, why, unit, doc), **kw)


def positive(default: Any = dataclasses.MISSING, *, le: float | None = None, why: str | None = None,
             unit: str | None = None, doc: str | None = None, **kw: Any) -> Any:
    """A dataclass field that must be > 0 (and, with ``le``, at most ``le`` in SI; ``why`` names
    the bound); ``unit`` and ``doc`` declare it as :func:`param` does."""
    return dataclasses.field(default=default, metadata=_meta("positive", le, why, unit, doc), **kw)


def nonnegative(default: Any = dataclasses.MISSING, *, le: float | None = None, why: str | None = None,
                unit: str | None = None, doc: str | None = None, **kw: Any) -> Any:
    """A dataclass field that must be >= 0 (and, with ``le``, at most ``le`` in SI)."""
    return dataclasses.field(default=default, metadata=_meta("nonnegative", le, why, unit, doc), **kw)


def bounded(default: Any = dataclasses.MISSING, *, le: float, why: str, unit: str | None = None,
            doc: str | None = None, **kw: Any) -> Any:
    """A dataclass field of either sign whose magnitude is at most ``le`` (SI)."""
    return dataclasses.field(default=default, metadata=_meta(None, le, why, unit, doc), **kw)


# -- physical units of fields --------------------------------------------------------------
#
# A field declares its unit (``speed: float = positive(0.008, unit="m/s", doc="descent speed")``):
# the task-file reference prints it, and the loader uses it to refuse a bare key where a
# suffixed spelling exists and to bound the value. A field that declares none (the run
# configuration's dataclasses) has the first word of its trailing comment read instead.

#: SI units (longest first where one is a prefix of another, for reading a comment).
UNITS = ("m/(N s)", "m/s^2", "m/s", "rad/(N m s)", "rad/s", "N m", "N", "m", "s", "rad", "px", "Hz", "DN")
#: What a parameter that is no physical quantity declares as its unit: a dimensionless factor,
#: a count, a switch, one of named choices, a blackboard key, a file or folder, any value.
NON_UNITS = ("1", "count", "flag", "choice", "key", "path", "value")
#: SI unit -> (YAML key suffix, SI-to-YAML factor, unit name as YAML states it).
YAML_UNIT: dict[str, tuple[str, float, str]] = {
    "m": ("_mm", 1e3, "mm"), "rad": ("_deg", 180.0 / math.pi, "deg"), "m/s": ("_mm", 1e3, "mm/s")}

#: m: the largest length or position magnitude (the Panda reaches 0.855 m from its base).
MAX_LENGTH = 1.0
#: m/s: the fastest Cartesian speed a parameter may ask for in free space (Franka's
#: published Cartesian limit is 1.7 m/s; the shipped straight-line moves use 0.25 m/s).
MAX_SPEED = 0.5
#: m/s: the fastest guarded (until-contact or in-contact) speed: at the ~75 N/mm of a
#: stiff contact, 20 mm/s moves 0.08 mm (6 N) in one 4 ms control period.
MAX_GUARDED_SPEED = 0.02
#: N: a commanded or threshold force stays below the run's safety limit (SafetyConfig's
#: default ``force_limit``, Franka's default collision thresholds are 20-30 N).
MAX_FORCE = 30.0
#: rad: an angle's magnitude (one full turn).
MAX_ANGLE = 2 * math.pi
#: rad/s: the Panda's fastest joint (joints 5-7: 2.61 rad/s).
MAX_ANGULAR_SPEED = 2.61

#: The bound a field of that unit gets when it states none: (SI value, what it is).
UNIT_BOUNDS: dict[str, tuple[float, str]] = {
    "m": (MAX_LENGTH, "the Panda's reach"),
    "m/s": (MAX_SPEED, "the free-space speed limit"),
    "N": (MAX_FORCE, "the safety limit"),
    "rad": (MAX_ANGLE, "a full turn"),
    "rad/s": (MAX_ANGULAR_SPEED, "the Panda's joint speed limit"),
}


def field_notes(cls: type[Any]) -> dict[str, str]:
    """Field name -> its trailing comment, read from the class source (cached per class)."""
    cached = _NOTES.get(cls)
    if cached is not None:
        return cached
    out: dict[str, str] = {}
    try:
        src = inspect.getsource(cls)
    except (OSError, TypeError):
        _NOTES[cls] = out
        return out
    by_line: dict[int, str] = {}
    try:
        for tok in tokenize.generate_tokens(io.StringIO(src).readline):
            if tok.type == tokenize.COMMENT:
                by_line[tok.start[0]] = tok.string.lstrip("#").strip()
    except (tokenize.TokenError, IndentationError):
        by_line = {}
    for i, line in enumerate(src.splitlines(), start=1):
        m = re.match(r"\s+(\w+)\s*:", line)
        if m and i in by_line:
            out.setdefault(m.group(1), by_line[i])
    _NOTES[cls] = out
    return out


_NOTES: dict[type[Any], dict[str, str]] = {}


def note_unit(note: str) -> str:
    """The unit a field comment starts with (``"m/s"`` for ``"m/s, descent speed"``), or ``""``."""
    return next((u for u in UNITS if note == u or re.match(re.escape(u) + r"(?=[ ,;:]|$)", note)), "")


def field_unit(cls: type[Any], name: str) -> str:
    """The unit field ``name`` of dataclass ``cls`` declares (its trailing comment's where it
    declares none), or ``""``."""
    declared = getattr(cls, "__dataclass_fields__", {}).get(name)
    if declared is not None and "unit" in declared.metadata:
        return str(declared.metadata["unit"])
    return note_unit(field_notes(cls).get(name, ""))


def field_bound(cls: type[Any], fld: dataclasses.Field[Any]) -> tuple[float, str] | None:
    """(largest magnitude in SI, what the bound is) of a field: its own ``le`` or its unit's."""
    if "max" in fld.metadata:
        return float(fld.metadata["max"]), str(fld.metadata.get("why", "the bound"))
    return UNIT_BOUNDS.get(field_unit(cls, fld.name))



def error_path(exc: ConfigError) -> tuple[Any, ...]:
    """The keys below the built mapping at which :func:`build` found ``exc`` (may be empty)."""
    return tuple(getattr(exc, "path", ()))



def build_located(cls: type[T], data: Any, *, marks: Marks, file: str | Path, at: Sequence[Any] = (),
                  label: str = "") -> T:
    """:func:`build`, its error led by the ``file:line:col`` of the key at fault (``data`` sits at
    ``at`` in the file) and ``label`` (a node's name path)."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{locate(marks, at, file)}: {label + ': ' if label else ''}expected a mapping, "
                          f"got {type(data).__name__}")
    try:
        return typing.cast(T, _build(cls, data, ""))
    except ConfigError as exc:
        place = locate(marks, (*at, *error_path(exc)), file)
        err = ConfigError(f"{place}: {label + ': ' if label else ''}{exc}")
        err.path = error_path(exc)  # type: ignore[attr-defined]
        raise err from None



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


def _bare_key_message(sub: str, key: str, value: Any, unit: str) -> str:
    suffix, _, name = YAML_UNIT[unit]
    return (f"{sub}: {'a length' if unit == 'm' else 'a speed' if unit == 'm/s' else 'an angle'} needs its unit in the "
            f"key: did you mean `{key}{suffix}: {_yaml_text(value)}`? ({key}{suffix} is in {name}; "
            f"a bare `{key}` would be {_yaml_text(value)} {unit})")


def _yaml_text(value: Any) -> str:
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_yaml_text(v) for v in value) + "]"
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e15:
        return str(int(value)) if abs(value) >= 1 else repr(value)
    return str(value)


def _numbers(value: Any) -> list[float]:
    if isinstance(value, bool):
        return []
    if isinstance(value, int | float):
        return [float(value)]
    if isinstance(value, list | tuple):
        return [x for v in value for x in _numbers(v)]
    return []


def _check_bound(value: Any, bound: tuple[float, str], sub: str, unit: str, factor: float) -> None:
    """Refuse a magnitude above the field's bound, both stated in the unit the key was written in."""
    hi, why = bound
    worst = max((abs(x) for x in _numbers(value)), default=0.0)
    if worst <= hi * (1 + 1e-12):
        return
    shown = YAML_UNIT[unit][1:] if factor != 1.0 and unit in YAML_UNIT else (1.0, unit if unit in UNITS else "")
    scale, name = shown
    def fmt(x: float) -> str:
        return f"{x * scale:.6g}" + (f" {name}" if name else "")
    raise ConfigError(f"{sub}: {fmt(worst)} is above {fmt(hi)}, {why}; give at most {fmt(hi)}")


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
        try:
            if key not in fields:
                spellings = set(fields) | {f + s for f in fields for s in UNIT_SUFFIXES}
                raise ConfigError(
                    f"{sub}: unknown key; allowed keys: {', '.join(sorted(fields))}"
                    f"{did_you_mean(str(raw_key), spellings)} (SI; a _mm, _deg or _ms suffix states mm, degrees or ms)"
                )
            if key in kwargs:
                raise ConfigError(f"{sub}: {key!r} is given twice (with and without a unit suffix)")
            fld = fields[key]
            unit = field_unit(cls, key)
            if (factor == 1.0 and unit in YAML_UNIT and _numbers(raw_value) and not isinstance(raw_value, bool)
                    and not _SI_INPUT.get()):
                raise ConfigError(_bare_key_message(sub, key, raw_value, unit))  # a number: say which unit
            scaled_value = _scale(raw_value, factor)
            try:
                kwargs[key] = _convert(hints[key], scaled_value, sub, fld.metadata.get("check"))
            except ConfigError as exc:
                if factor == 1.0:
                    raise
                # say the value as the user wrote it, in the unit of the key's suffix
                raise ConfigError(str(exc).replace(f"got {scaled_value!r}", f"got {raw_value!r}")) from None
            bound = field_bound(cls, fld)
            if bound is not None:
                _check_bound(kwargs[key], bound, sub, unit, factor)
        except ConfigError as exc:
            exc.path = (raw_key, *getattr(exc, "path", ()))  # type: ignore[attr-defined]
            raise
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


#: True while building from a mapping the code made in SI (a manifest's config, a sampler's
#: backend settings, a test's parameters): a bare length, speed or angle key is SI there. What a
#: person wrote (a YAML file, a --set) must say its unit (:func:`_bare_key_message`).
_SI_INPUT: contextvars.ContextVar[bool] = contextvars.ContextVar("si_input", default=False)


def user_written(source: str | Path) -> bool:
    """Whether ``source`` names input a person wrote: a YAML file or a command line's ``--set``."""
    text = str(source)
    return isinstance(source, Path) or text.endswith((".yaml", ".yml")) or ".yaml:" in text or "--set" in text


def build(cls: type[T], data: Any, *, source: str | Path = "config", prefix: str = "") -> T:
    """Build dataclass ``cls`` from a raw mapping; errors name ``source`` and the key. Bare
    length, speed and angle keys are refused when ``source`` is user-written (:func:`user_written`),
    and read as SI when the code made the mapping."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: expected a mapping at the top level, got {type(data).__name__}")
    token = _SI_INPUT.set(not user_written(source))
    try:
        return typing.cast(T, _build(cls, data, prefix))
    except ConfigError as exc:
        err = ConfigError(f"{source}: {exc}")
        err.path = error_path(exc)  # type: ignore[attr-defined]
        raise err from None
    finally:
        _SI_INPUT.reset(token)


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
