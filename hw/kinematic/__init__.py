"""The kinematic backend: a Panda cell without dynamics or contact physics, for fast runs.

Registered as ``kinematic`` (``backend: {type: kinematic}``). See :mod:`hw.kinematic.system`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from hw.interface import RobotSystem
from hw.kinematic.system import CellConfig, KinematicConfig, KinematicSystem
from hw.registry import register
from taskctl.core import config

__all__ = ["CellConfig", "KinematicConfig", "KinematicSystem"]


@register("kinematic")
def _create(settings: Mapping[str, Any], source: str) -> RobotSystem:
    return KinematicSystem(config.build(KinematicConfig, settings, source=source, prefix="backend"))
