"""Import pybullet without its build banner ("pybullet build time: ...") on stderr.

The C extension prints the banner to file descriptor 2 when it is first imported; every run's
stderr carried it ahead of the console. Here fd 2 points at /dev/null for the length of that
one import (the package imports this module before any module that uses pybullet; a module
outside the package that needs pybullet itself takes it from here: ``from hw.pybullet._quiet
import pybullet as p``). An import that fails still raises; only the C banner is dropped.
"""

from __future__ import annotations

import os
import sys
from types import ModuleType


def _import_quietly() -> ModuleType:
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        import pybullet  # loaded once; the backend's modules import it again by name
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)
    return pybullet


pybullet = _import_quietly()
