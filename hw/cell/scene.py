"""The simulated cell's parameters, shared by every physics backend (one source of the geometry).

World frame W: origin on the bench top below the Panda's base, z up. The platform frame P
has its origin at the centre of the platform's top face; the peg stands at
``peg_offset`` in P and the mounted 40-tooth gear's axis at ``peg_offset + (centre
distance, 0)`` (P's +x points from the peg to the mounted gear). Each backend adds its own
physics section to a scene config holding these.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hw.capabilities import Light
from hw.cell import gears
from taskctl.core.config import nonnegative, positive

#: m, the mounted gear's axis from the peg's, along P's +x (pitch radii 10 + 20 mm)
CENTRE_DISTANCE = 0.030


@dataclass(frozen=True, kw_only=True)
class PlatformConfig:
    size: tuple[float, float, float] = (0.12, 0.09, 0.02)  # m, x/y/z of the plate
    centre: tuple[float, float] = (0.55, 0.10)  # m, nominal x/y of the plate centre in W
    xy_range: tuple[float, float] = nonnegative((0.04, 0.04))  # m, +- uniform randomisation of the centre
    yaw: float = 0.0  # rad, nominal yaw of P in W
    yaw_range: float = nonnegative(0.0)  # rad, +- uniform randomisation of the yaw
    peg_offset: tuple[float, float] = (-0.025, 0.0)  # m, peg axis in P
    pattern_seed: int = 7  # the printed pattern on the top face


@dataclass(frozen=True, kw_only=True)
class PartsConfig:
    peg_radius: float = positive(4.85e-3)  # m: 9.7 mm peg in a 10 mm bore, 0.3 mm diametral tolerance
    shoulder_radius: float = positive(7.0e-3)  # m, collar the gears rest on
    shoulder_height: float = positive(2.0e-3)  # m
    peg_height: float = positive(16.0e-3)  # m above the platform top (the gear sits 4 mm above the mounted gear)
    gear_mass: float = positive(0.025)  # kg, the held 20-tooth gear
    backlash: float = nonnegative(0.15e-3)  # m per gear, taken off the tooth thickness
    friction: float = positive(0.3)
    peg_chamfer: float = nonnegative(0.0)  # m, 45 deg chamfer on the peg's top edge (one convex hull); 0 = sharp


@dataclass(frozen=True, kw_only=True)
class TrayConfig:
    position: tuple[float, float] = (0.40, -0.30)  # m, x/y of the gear's axis on the tray
    top_height: float = positive(0.06)  # m, tray top above the bench
    # rad, the gear's known yaw on the tray: 9 deg puts its teeth in phase with the mounted gear
    # when grasped at tool yaw 0 on a platform at yaw 0 (the fingers clear the mounted gear only
    # within about 9 deg of that yaw, so the rotary search should not have to turn far)
    gear_yaw: float = 0.15707963267948966


@dataclass(frozen=True, kw_only=True)
class LookConfig:
    """Colours (RGB 0-255) and light; domain randomisation varies these."""

    bench_rgb: tuple[int, int, int] = (120, 110, 100)
    tray_rgb: tuple[int, int, int] = (40, 80, 200)  # the paper's blue tray top
    platform_tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    metal_rgb: tuple[int, int, int] = (185, 185, 190)
    light_direction: tuple[float, float, float] = (0.4, -0.3, 1.0)
    ambient: float = 0.6
    diffuse: float = 0.4
    specular: float = 0.05

    def light(self) -> Light:
        """The light fields, as the renderer takes them."""
        return Light(direction=self.light_direction, ambient=self.ambient, diffuse=self.diffuse,
                     specular=self.specular)


def held_gear_spec(parts: PartsConfig) -> gears.GearSpec:
    return gears.GearSpec(teeth=20, backlash=parts.backlash, hub_segments=16)


def mounted_gear_spec(parts: PartsConfig) -> gears.GearSpec:
    return gears.GearSpec(teeth=40, backlash=parts.backlash, hub_segments=24)


def draw_platform(plat: PlatformConfig, rng: np.random.Generator) -> tuple[float, float, float]:
    """The platform's centre x, y (m, W) and yaw (rad), drawn uniformly within its ranges from ``rng``."""
    cx = plat.centre[0] + rng.uniform(-plat.xy_range[0], plat.xy_range[0])
    cy = plat.centre[1] + rng.uniform(-plat.xy_range[1], plat.xy_range[1])
    yaw = plat.yaw + rng.uniform(-plat.yaw_range, plat.yaw_range)
    return float(cx), float(cy), float(yaw)
