"""The pybullet backend of the Franka Panda gear-assembly cell."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from hw.interface import RobotSystem
from hw.pybullet import _quiet  # noqa: F401 (first: pybullet imported without its build banner)
from hw.pybullet.scene import SceneConfig
from hw.pybullet.system import BackendConfig, PybulletSystem
from hw.registry import register
from taskctl.core import config

__all__ = ["BackendConfig", "PybulletSystem", "SceneConfig"]


@register("pybullet")
def _create(settings: Mapping[str, Any], source: str) -> RobotSystem:
    return PybulletSystem(config.build(BackendConfig, settings, source=source, prefix="backend"))
