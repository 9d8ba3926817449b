"""The behaviour tests share one physics cell (see :mod:`tests.behaviors.cell`)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.behaviors.cell import Cell


@pytest.fixture(scope="package")
def cell() -> Iterator[Cell]:
    c = Cell()
    yield c
    c.close()
