"""The MuJoCo backend of the Franka Panda gear-assembly cell (``backend: {type: mujoco}``).

Offscreen rendering needs an OpenGL context: ``MUJOCO_GL`` defaults to ``egl`` here (Mesa's
software EGL works without a GPU), set before MuJoCo is imported; an explicit setting wins.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from collections.abc import Mapping  # noqa: E402
from typing import Any  # noqa: E402

from hw.interface import RobotSystem  # noqa: E402
from hw.mujoco.model import MjPhysicsConfig, MjSceneConfig  # noqa: E402
from hw.mujoco.system import MjBackendConfig, MujocoSystem  # noqa: E402
from hw.registry import register  # noqa: E402
from taskctl.core import config  # noqa: E402

__all__ = ["MjBackendConfig", "MjPhysicsConfig", "MjSceneConfig", "MujocoSystem"]


@register("mujoco")
def _create(settings: Mapping[str, Any], source: str) -> RobotSystem:
    return MujocoSystem(config.build(MjBackendConfig, settings, source=source, prefix="backend"))
