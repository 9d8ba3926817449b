"""A task function that kills its worker process, as a segfault or the OOM killer would; its own
small module so that a spawned worker imports nothing else to run it."""

from __future__ import annotations

import os
from typing import Any


def die(task: dict[str, Any]) -> dict[str, Any]:
    os._exit(3)
