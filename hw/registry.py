"""Backends by name (as Drake picks drivers by YAML tag): no chains of string ifs.

A backend registers a factory that takes the raw ``backend:`` mapping of a run config
(already stripped of its ``type`` key) and the config file's name for error messages::

    @register("pybullet")
    def _make(settings: Mapping[str, Any], source: str) -> RobotSystem: ...

``create({"type": "pybullet", ...}, source)`` builds one; an unknown name is a ConfigError
naming the allowed ones.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from hw.interface import RobotSystem
from taskctl.errors import ConfigError

Factory = Callable[[Mapping[str, Any], str], RobotSystem]
_FACTORIES: dict[str, Factory] = {}
#: Built-in backends, imported on first use so that importing hw stays light.
_BUILTIN = {"pybullet": "hw.pybullet", "kinematic": "hw.kinematic", "mujoco": "hw.mujoco", "franka": "hw.franka"}


def register(name: str) -> Callable[[Factory], Factory]:
    def deco(fn: Factory) -> Factory:
        _FACTORIES[name] = fn
        return fn

    return deco


def names() -> list[str]:
    return sorted(set(_FACTORIES) | set(_BUILTIN))


def create(settings: Mapping[str, Any] | None, source: str = "config") -> RobotSystem:
    settings = dict(settings or {})
    name = settings.pop("type", "pybullet")
    if not isinstance(name, str) or name not in names():
        raise ConfigError(f"{source}: backend.type: unknown backend {name!r}; allowed: {', '.join(names())}")
    if name not in _FACTORIES:
        import importlib

        try:
            importlib.import_module(_BUILTIN[name])
        except ModuleNotFoundError as exc:
            raise ConfigError(f"{source}: backend.type: backend {name!r} is not available ({exc})") from None
    return _FACTORIES[name](settings, source)
