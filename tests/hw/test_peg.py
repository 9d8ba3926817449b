"""The chamfered peg's hull (hw/pybullet/peg.py): flats on the nominal surface, a 45 deg
chamfer of the given size, shrunk by the margin, and sizes that cannot be built refused."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hw.pybullet import peg
from taskctl.core.errors import ConfigError

R, H, C = 4.85e-3, 16e-3, 0.5e-3


def inscribed(ring: np.ndarray) -> float:
    """Distance from the axis to the middle of the ring's flats."""
    return float(np.min(np.hypot(*ring[:, :2].T)) * math.cos(math.pi / peg.SEGMENTS))


def test_flats_lie_on_the_nominal_surface_and_the_chamfer_is_45_deg() -> None:
    v = peg.chamfered_peg_vertices(R, H, C)
    foot, edge, top = (v[k * peg.SEGMENTS:(k + 1) * peg.SEGMENTS] for k in range(3))
    assert inscribed(foot) == pytest.approx(R, abs=1e-12) and inscribed(edge) == pytest.approx(R, abs=1e-12)
    assert inscribed(top) == pytest.approx(R - C, abs=1e-12)
    assert foot[:, 2] == pytest.approx(0.0) and edge[:, 2] == pytest.approx(H - C) and top[:, 2] == pytest.approx(H)
    assert len(peg.chamfered_peg_faces()) == 4 * peg.SEGMENTS + 2 * (peg.SEGMENTS - 2)  # two bands, two caps


def test_the_hull_is_shrunk_by_the_margin_along_every_face() -> None:
    s = 1e-6
    v = peg.chamfered_peg_vertices(R, H, C, shrink=s)
    edge, top = v[peg.SEGMENTS:2 * peg.SEGMENTS], v[2 * peg.SEGMENTS:]
    assert inscribed(edge) == pytest.approx(R - s, abs=1e-12) and top[0, 2] == pytest.approx(H - s)
    # the chamfer's face r + z = R + H - C moves in by s along its 45 deg normal
    for ring in (edge, top):
        assert inscribed(ring) + ring[0, 2] == pytest.approx(R + H - C - s * math.sqrt(2), abs=1e-12)


@pytest.mark.parametrize("chamfer", [0.0, R, H + 1e-3])
def test_a_chamfer_that_cannot_be_built_is_a_config_error(chamfer: float) -> None:
    with pytest.raises(ConfigError, match="peg_chamfer"):
        peg.chamfered_peg_vertices(R, H, chamfer)
