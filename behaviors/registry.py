"""The registry of leaf behaviours that task files name.

A behaviour module registers its leaves with a decorator::

    @dataclass(frozen=True, kw_only=True)
    class GraspParams:
        force: float = positive(40.0, unit="N", doc="finger force")

    @register("Grasp", params=GraspParams)
    class Grasp(py_trees.behaviour.Behaviour):
        # the docstring's first line is the one-line doc `taskctl tree` lists

        def __init__(self, name: str, params: GraspParams) -> None: ...

The tree loader (:mod:`taskctl.bt.loader`) builds ``params`` from the YAML mapping with
:func:`taskctl.core.config.build` (strict keys, ``_mm``/``_deg`` suffixes converted to SI) and calls
``cls(name, params)``. ``__init__`` does configuration and blackboard key registration only;
hardware arrives later in ``setup(**kwargs)`` (see :mod:`taskctl.run.loop` for the kwargs).

The reference of every leaf comes from this code, once: :func:`param_docs` reads each
parameter's type and default from the dataclass and its unit, range and meaning from what the
field declares (:func:`taskctl.core.config.param`, ``positive(20.0, unit="N", doc="finger force")``);
a parameter dataclass built from group dataclasses (its bases) lists each field under its
group, the first line of the base's docstring; :func:`ports` builds
the leaf with its defaults and reads the blackboard keys its ``__init__`` registered
(py_trees clients, READ or WRITE). ``taskctl tree --behaviours`` and ``docs/task-files.md``
print both.

:func:`load_all` imports every module of the ``behaviors`` package so that their
``@register`` decorators have run; the loader calls it before it looks a name up.
"""

from __future__ import annotations

import dataclasses
import importlib
import pkgutil
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

import py_trees

from taskctl.core import config

B = TypeVar("B", bound=type[py_trees.behaviour.Behaviour])


@dataclass(frozen=True, kw_only=True)
class NoParams:
    """The parameters of a leaf that takes none (any key in YAML is an error)."""


@dataclass(frozen=True)
class LeafSpec:
    """One registered leaf: the class, its parameter schema and a one-line description."""

    name: str
    cls: type[py_trees.behaviour.Behaviour]
    params: type[Any]
    doc: str

    def create(self, name: str, params: Any) -> py_trees.behaviour.Behaviour:
        """Instantiate the leaf: ``cls(name, params)``."""
        return self.cls(name, params)  # type: ignore[call-arg]


#: Registered leaves by the name a task file uses.
REGISTRY: dict[str, LeafSpec] = {}


def register(name: str, *, params: type[Any] = NoParams, doc: str | None = None) -> Callable[[B], B]:
    """Class decorator: make a ``Behaviour`` subclass available to task files as ``name``.

    ``params`` is a frozen keyword-only dataclass (SI units, see :mod:`taskctl.core.config`); the
    class's ``__init__(self, name: str, params: <params>)`` receives an instance of it. ``doc``
    defaults to the first line of the class docstring. Registering a second class under a
    taken name is a programming error (``ValueError``); re-registering the same class (a
    module reload) replaces the entry.
    """
    if not name or not name.isidentifier():
        raise ValueError(f"behaviour name {name!r} must be an identifier, e.g. 'ApproachUntilForce'")
    if not (isinstance(params, type) and dataclasses.is_dataclass(params)):
        raise ValueError(f"register({name!r}): params must be a dataclass type, got {params!r}")

    def deco(cls: B) -> B:
        if not (isinstance(cls, type) and issubclass(cls, py_trees.behaviour.Behaviour)):
            raise ValueError(f"register({name!r}): {cls!r} is not a py_trees Behaviour subclass")
        old = REGISTRY.get(name)
        if old is not None and (old.cls.__module__, old.cls.__qualname__) != (cls.__module__, cls.__qualname__):
            raise ValueError(
                f"behaviour name {name!r} is already registered by "
                f"{old.cls.__module__}.{old.cls.__qualname__}; pick another name"
            )
        text = doc if doc is not None else next(iter((cls.__doc__ or "").strip().splitlines()), "")
        REGISTRY[name] = LeafSpec(name=name, cls=cls, params=params, doc=text.strip())
        return cls

    return deco


def load_all() -> dict[str, LeafSpec]:
    """Import every module of the ``behaviors`` package (running their ``@register``s)."""
    for info in sorted(pkgutil.iter_modules([str(Path(__file__).parent)]), key=lambda m: m.name):
        if not info.name.startswith("_"):
            importlib.import_module(f"behaviors.{info.name}")
    return REGISTRY


#: SI units a field may declare; the YAML suffix that states a value in a handier unit.
UNITS = config.UNITS
YAML_UNIT = config.YAML_UNIT


@dataclass(frozen=True)
class ParamDoc:
    """One parameter: name, type, default (SI, None if required), unit, range, meaning and
    group (``""`` where the parameter dataclass has no groups)."""

    name: str
    type: str
    default: Any
    required: bool
    unit: str
    range: str
    doc: str
    group: str = ""

    @property
    def yaml(self) -> tuple[str, Any]:
        """The key and default as a task file states them (``h_t_mm``, 3.6 for h_t = 0.0036 m)."""
        suffix = YAML_UNIT.get(self.unit)
        if suffix is None or isinstance(self.default, bool) or self.required:
            return self.name, self.default
        scale = suffix[1]

        def conv(v: Any) -> Any:
            if isinstance(v, int | float) and not isinstance(v, bool):
                return float(f"{v * scale:.6g}")
            if isinstance(v, tuple | list):
                return [conv(x) for x in v]
            return v

        return self.name + suffix[0], conv(self.default)


def _type_text(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return " | ".join(repr(a) for a in get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " | ".join(_type_text(a) for a in get_args(tp))
    if origin is not None:
        args = ", ".join("..." if a is Ellipsis else _type_text(a) for a in get_args(tp))
        return f"{getattr(origin, '__name__', str(origin))}[{args}]"
    return getattr(tp, "__name__", str(tp)).replace("NoneType", "None")


def param_group(cls: type[Any], name: str) -> str:
    """The group of field ``name``: the first docstring line of the base dataclass of ``cls``
    that declares it; ``""`` when ``cls`` declares it itself."""
    owner = next((k for k in cls.__mro__ if name in k.__dict__.get("__annotations__", {})), cls)
    return "" if owner is cls else next(iter((owner.__doc__ or owner.__name__).strip().splitlines()), "").rstrip(".")


def param_docs(cls: type[Any]) -> list[ParamDoc]:
    """The parameters of a parameter dataclass, for the reference (see the module doc), group
    by group in the order the groups first appear."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        unit = str(f.metadata.get("unit", ""))
        doc = str(f.metadata.get("doc", ""))
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        default: Any = None
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        tp = hints.get(f.name, Any)
        check = f.metadata.get("check")
        rng = {"positive": "> 0", "nonnegative": ">= 0"}.get(str(check), "")
        bound = config.field_bound(cls, f)
        if bound is not None:
            scale, shown = YAML_UNIT[unit][1:] if unit in YAML_UNIT else (1.0, unit if unit in UNITS else "")
            hi = f"{bound[0] * scale:.6g}" + (f" {shown}" if shown else "")
            rng = (f"{rng}, <= {hi}" if rng else f"|x| <= {hi}") + f" ({bound[1]})"
        type_text = _type_text(tp)
        if get_origin(tp) is Literal:
            rng, type_text = "one of " + ", ".join(repr(a) for a in get_args(tp)), "str"
        out.append(ParamDoc(f.name, type_text, default, required, unit, rng, doc, param_group(cls, f.name)))
    groups = list(dict.fromkeys(d.group for d in out))
    return sorted(out, key=lambda d: groups.index(d.group))


def _placeholder(tp: Any) -> Any:
    """A value of type ``tp`` for building a leaf whose parameter has no default."""
    return {str: "/<key>", float: 1.0, int: 1, bool: False}.get(tp)


def ports(spec: LeafSpec) -> tuple[list[str], list[str]]:
    """(keys read, keys written) that the leaf registers, built with default parameters;
    a key given by a parameter shows as ``<key>``."""
    hints = typing.get_type_hints(spec.params)
    kwargs = {f.name: _placeholder(hints.get(f.name)) for f in dataclasses.fields(spec.params)
              if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING}
    node = spec.create(f"ports.{spec.name}", spec.params(**kwargs))
    read: set[str] = set()
    write: set[str] = set()
    for client in node.blackboards:
        read |= set(client.read)
        write |= set(client.write) | set(client.exclusive)
        client.unregister(clear=False)
    return sorted(read), sorted(write)
