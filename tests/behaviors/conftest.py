"""The behaviour tests share one physics cell (see :mod:`tests.behaviors.cell`)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from taskctl.trials.stage2 import AlignTrials
from tests.behaviors.cell import Cell


@pytest.fixture(scope="package")
def cell() -> Iterator[Cell]:
    c = Cell()
    yield c
    c.close()


@pytest.fixture(scope="package")
def ideal_trials() -> Iterator[AlignTrials]:
    """eval align's cell in the ideal world, the gear grasped: for Align runs from a start on the
    peg top (``approach``) with a policy the test loads itself."""
    t = AlignTrials("ppo", None, {"type": "pybullet", "world": "ideal"})
    yield t
    t.close()
