"""The optional extras: what a command needs beyond the runtime, and the one line that says how to get it.

The runtime (``taskctl run``, ``tree``, ``view``, ``eval align`` in the physics sim, the
policy loader) needs none of them. Training needs the ``train`` extra (gymnasium and
Stable-Baselines3), PNG figures the ``plot`` extra (matplotlib); ``make`` installs both.
"""

from __future__ import annotations

import sys
from importlib.util import find_spec

from taskctl.core.errors import ConfigError

#: extra -> (its import names, its distributions as pip names them)
EXTRAS: dict[str, tuple[tuple[str, ...], str]] = {
    "train": (("gymnasium", "stable_baselines3"), "gymnasium, stable-baselines3"),
    "plot": (("matplotlib",), "matplotlib"),
}


def _importable(name: str) -> bool:
    if name in sys.modules:  # None there: an import that was blocked or failed
        return sys.modules[name] is not None
    try:
        return find_spec(name) is not None
    except (ImportError, ValueError):
        return False


def missing(extra: str) -> list[str]:
    """The import names of ``extra`` this interpreter cannot import (without importing them)."""
    return [m for m in EXTRAS[extra][0] if not _importable(m)]


def install_hint(extra: str) -> str:
    return f"pip install -e '.[{extra}]' ({EXTRAS[extra][1]}; `make run` and `make test` install it)"


def require(extra: str, command: str) -> None:
    """Raise one clear line when ``command`` needs ``extra`` and it is not installed."""
    gone = missing(extra)
    if gone:
        raise ConfigError(f"{command} needs the '{extra}' extra ({', '.join(gone)} not installed): {install_hint(extra)}")
