"""Leaf behaviours of the gear assembly, registered by name for task files.

Each module defines py_trees leaves and registers them with ``@register("Name", params=...)``;
:func:`behaviors.registry.load_all` imports them all for the tree loader.
"""

from behaviors.registry import REGISTRY, register

__all__ = ["REGISTRY", "register"]
