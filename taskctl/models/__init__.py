"""Shipped model files (data, not code): the detector and the alignment policies.

Each lives in its own folder with a ``manifest.json`` (config, seed, metrics, sha256) and a
safetensors weights file, produced by ``taskctl train ...`` and loaded without unpickling.
"""

from __future__ import annotations

from pathlib import Path

MODELS_DIR = Path(__file__).resolve().parent


def resolve(path: str | Path) -> Path:
    """A model path as given, or under the shipped models folder when it starts with ``models/``."""
    p = Path(path)
    if not p.is_absolute() and p.parts and p.parts[0] == "models" and not p.exists():
        return MODELS_DIR.joinpath(*p.parts[1:])
    return p
