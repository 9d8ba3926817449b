"""The Franka backend: a real FR3 or Panda through franky-control / libfranka, or franky-sim's FR3.

Registered as ``franka`` (``backend: {type: franka, ...}``); see :mod:`hw.franka.system`.
franky-control and franky-sim are the optional ``franka`` extra (``pip install -e
'.[franka]'``), imported by this package alone; without them a config naming this backend
fails with that line (exit 2).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from hw.franka.system import FrankaConfig, FrankaSystem
from hw.interface import RobotSystem
from hw.registry import register
from taskctl.core import config

__all__ = ["FrankaConfig", "FrankaSystem"]


@register("franka")
def _create(settings: Mapping[str, Any], source: str) -> RobotSystem:
    return FrankaSystem(config.build(FrankaConfig, settings, source=source, prefix="backend"), source)
