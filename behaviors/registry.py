"""The registry of leaf behaviours that task files name.

A behaviour module registers its leaves with a decorator::

    @dataclass(frozen=True, kw_only=True)
    class GraspParams:
        force: float = positive(40.0)  # N

    @register("Grasp", params=GraspParams)
    class Grasp(py_trees.behaviour.Behaviour):
        # the docstring's first line is the one-line doc `taskctl tree` lists

        def __init__(self, name: str, params: GraspParams) -> None: ...

The tree loader (:mod:`taskctl.tree`) builds ``params`` from the YAML mapping with
:func:`taskctl.config.build` (strict keys, ``_mm``/``_deg`` suffixes converted to SI) and calls
``cls(name, params)``. ``__init__`` does configuration and blackboard key registration only;
hardware arrives later in ``setup(**kwargs)`` (see :mod:`taskctl.runner` for the kwargs).

:func:`load_all` imports every module of the ``behaviors`` package so that their
``@register`` decorators have run; the loader calls it before it looks a name up.
"""

from __future__ import annotations

import dataclasses
import importlib
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import py_trees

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

    ``params`` is a frozen keyword-only dataclass (SI units, see :mod:`taskctl.config`); the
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
