"""Import pybullet without its build banner ("pybullet build time: ...") on stderr.

The C extension prints the banner to file descriptor 2 when it is first imported; every run's
stderr carried it ahead of the console. Here fd 2 points at /dev/null for the length of that
one import (the package imports this module before any module that uses pybullet).
"""

from __future__ import annotations

import os
import sys


def _import_quietly() -> None:
    if "pybullet" in sys.modules:
        return
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        import pybullet  # noqa: F401 (loaded once; the backend's modules import it again by name)
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


_import_quietly()
