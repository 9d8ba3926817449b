"""The realistic world of the pybullet cell: shared with every backend, see :mod:`hw.cell.world`."""

from __future__ import annotations

from hw.cell.world import (
    IDEAL_DRAW,
    CellDraw,
    FtNoise,
    RealismConfig,
    World,
    built_scene,
    depth_sigma,
    draw_cell,
    draw_mount,
    noisy_depth,
    noisy_rgb,
)

__all__ = ["IDEAL_DRAW", "CellDraw", "FtNoise", "RealismConfig", "World", "built_scene", "depth_sigma", "draw_cell",
           "draw_mount", "noisy_depth", "noisy_rgb"]
