"""Shared fixtures of the reliability tests."""

from __future__ import annotations

from pathlib import Path

import py_trees
import pytest

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"


@pytest.fixture(autouse=True)
def clean_blackboard() -> None:
    py_trees.blackboard.Blackboard.clear()
