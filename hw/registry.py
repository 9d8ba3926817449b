"""Backends by name (as Drake picks drivers by YAML tag): no chains of string ifs.

A backend registers a factory that takes the raw ``backend:`` mapping of a run config
(already stripped of its ``type`` key) and the config file's name for error messages::

    @register("pybullet")
    def _make(settings: Mapping[str, Any], source: str) -> RobotSystem: ...

``create({"type": "pybullet", ...}, source)`` builds one; an unknown name is a ConfigError
naming the allowed ones.

A pip-installed package registers its backend without touching this repository through the
entry-point group :data:`ENTRY_POINTS` (``taskctl.backends``), naming its factory::

    [project.entry-points."taskctl.backends"]
    my_cell = "my_cell.adapter:create"

``backend: {type: my_cell}`` then loads ``my_cell.adapter`` on first use and calls
``create(settings, source)`` (``examples/taskctl-example-cell`` is a runnable one).
"""

from __future__ import annotations

import importlib
import importlib.metadata
from collections.abc import Callable, Mapping
from typing import Any

from hw.interface import RobotSystem
from taskctl.core.errors import ConfigError

Factory = Callable[[Mapping[str, Any], str], RobotSystem]
_FACTORIES: dict[str, Factory] = {}
#: Built-in backends, imported on first use so that importing hw stays light.
_BUILTIN = {"pybullet": "hw.pybullet", "kinematic": "hw.kinematic", "mujoco": "hw.mujoco", "franka": "hw.franka"}


def register(name: str) -> Callable[[Factory], Factory]:
    def deco(fn: Factory) -> Factory:
        _FACTORIES[name] = fn
        return fn

    return deco


#: The entry-point group through which installed packages register backends.
ENTRY_POINTS = "taskctl.backends"


def _installed() -> dict[str, importlib.metadata.EntryPoint]:
    """Backends that installed packages register (entry points of :data:`ENTRY_POINTS`)."""
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=ENTRY_POINTS)}


def names() -> list[str]:
    return sorted(set(_FACTORIES) | set(_BUILTIN) | set(_installed()))


def create(settings: Mapping[str, Any] | None, source: str = "config") -> RobotSystem:
    settings = dict(settings or {})
    name = settings.pop("type", "pybullet")
    if not isinstance(name, str) or name not in names():
        raise ConfigError(f"{source}: backend.type: unknown backend {name!r}; allowed: {', '.join(names())} "
                          f"(a pip-installed backend registers under the entry-point group {ENTRY_POINTS!r})")
    if name not in _FACTORIES:
        if name in _BUILTIN:
            try:
                importlib.import_module(_BUILTIN[name])
            except ModuleNotFoundError as exc:
                raise ConfigError(f"{source}: backend.type: backend {name!r} is not available ({exc})") from None
        else:
            ep = _installed()[name]
            try:
                factory = ep.load()
            except (ImportError, AttributeError) as exc:
                raise ConfigError(f"{source}: backend.type: backend {name!r} ({ep.value}, entry point of "
                                  f"{ENTRY_POINTS!r}) does not load: {exc}") from None
            if not callable(factory):
                raise ConfigError(f"{source}: backend.type: backend {name!r}: {ep.value} is not a factory "
                                  "(settings, source) -> RobotSystem")
            _FACTORIES.setdefault(name, factory)
    return _FACTORIES[name](settings, source)
