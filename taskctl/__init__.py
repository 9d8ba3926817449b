"""taskctl: a behaviour-tree task controller for high-precision gear assembly."""

from __future__ import annotations

__version__ = "0.1.0"
