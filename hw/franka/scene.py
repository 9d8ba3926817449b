"""The gear cell as MJCF, added to franky-sim's MuJoCo scene (the simulated Franka cell).

Interim geometry until the MuJoCo backend's shared cell builder exists: the pybullet cell's
layout at its nominal pose (``hw/pybullet/scene.py``'s defaults; the kinematic backend's
:class:`~hw.kinematic.system.CellConfig` numbers) built from MuJoCo primitives:

- the placement tray: a box whose top is at ``tray[2]`` (0.06 m), the held gear (a free
  20-tooth gear's envelope: a cylinder of its tip radius, 11 mm, and face width, 10 mm, with a
  12 mm grip collar on top: the hand holds it by friction here, not by a weld) lying on it
  with its bottom-face centre at ``tray``;
- the platform plate (0.12 x 0.09 x 0.02 m) at a seeded position (``xy_range`` about
  ``platform_centre``), the peg (r 4.85 mm, 16 mm above the plate) at ``peg_offset`` and the
  mounted gear's envelope (r 21 mm, top 32 mm above the bench) at ``mounted_offset``.

The held gear here is solid (no bore, no teeth): grasp, return and approach-until-force run
on it; seating and meshing need the bored, toothed gear of the shared cell.
Frames: W is franky-sim's world (the robot base at the origin, the ground plane z = 0 = the
bench top). Units: m.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from taskctl.config import nonnegative, positive


@dataclass(frozen=True, kw_only=True)
class CellConfig:
    """The simulated cell (``backend.scene``; m, W)."""

    seed: int = 0  # the run's seed (the run sets it): draws the platform's position
    platform_centre: tuple[float, float] = (0.55, 0.10)
    xy_range: tuple[float, float] = nonnegative((0.0, 0.0))  # m, +- uniform randomisation of the centre
    platform_size: tuple[float, float, float] = (0.12, 0.09, 0.02)
    peg_offset: tuple[float, float] = (-0.025, 0.0)  # m, peg axis from the platform centre
    peg_height: float = positive(0.016)  # m above the platform top
    peg_radius: float = positive(4.85e-3)
    mounted_offset: tuple[float, float] = (0.005, 0.0)
    mounted_radius: float = positive(0.021)
    mounted_height: float = positive(0.012)  # m above the platform top (tooth top 32 mm above the bench)
    tray: tuple[float, float, float] = (0.40, -0.30, 0.06)  # m, the gear's bottom-face centre on the tray
    gear_radius: float = positive(0.011)  # m, the held gear's tip radius
    gear_width: float = positive(0.010)  # m, its face width
    gear_mass: float = positive(0.02)  # kg
    # m: a grip collar on top of the gear, so that the Franka Hand's finger pads (centred 103 mm
    # below the flange, the gear's face spans 106-116 mm) close on it and hold it by friction
    collar_height: float = positive(0.012)
    friction: float = positive(1.0)


@dataclass(frozen=True)
class BuiltCell:
    """Where the cell's parts ended up (W, m): for the scene's own records, never the controller's."""

    platform_centre: tuple[float, float]
    peg_top: tuple[float, float, float]


def platform_centre(cfg: CellConfig) -> tuple[float, float]:
    rng = np.random.default_rng(cfg.seed)
    dx, dy = (rng.uniform(-r, r) if r > 0 else 0.0 for r in cfg.xy_range)
    return cfg.platform_centre[0] + dx, cfg.platform_centre[1] + dy


def _v(*xs: float) -> str:
    return " ".join(f"{x:.6g}" for x in xs)


def add_cell(worldbody: ET.Element, cfg: CellConfig) -> BuiltCell:
    """Append the cell's bodies to an MJCF ``<worldbody>`` (before the model is compiled)."""
    mu = _v(cfg.friction, 0.005, 0.0001)
    tx, ty, tz = cfg.tray
    tray = ET.SubElement(worldbody, "body", name="cell_tray", pos=_v(tx, ty, tz / 2))
    ET.SubElement(tray, "geom", name="cell_tray_top", type="box", size=_v(0.04, 0.04, tz / 2),
                  rgba="0.16 0.31 0.78 1", friction=mu)
    gear = ET.SubElement(worldbody, "body", name="cell_gear", pos=_v(tx, ty, tz + cfg.gear_width / 2 + 1e-4))
    ET.SubElement(gear, "freejoint", name="cell_gear_free")
    ET.SubElement(gear, "geom", name="cell_gear_body", type="cylinder", size=_v(cfg.gear_radius, cfg.gear_width / 2),
                  mass=f"{cfg.gear_mass:.6g}", rgba="0.75 0.75 0.78 1", friction=_v(cfg.friction, 0.05, 0.001),
                  condim="4")
    ET.SubElement(gear, "geom", name="cell_gear_collar", type="cylinder",
                  size=_v(cfg.gear_radius, cfg.collar_height / 2), pos=_v(0, 0, (cfg.gear_width + cfg.collar_height) / 2),
                  mass="0.005", rgba="0.75 0.75 0.78 1", friction=_v(cfg.friction, 0.05, 0.001), condim="4")
    cx, cy = platform_centre(cfg)
    sx, sy, sz = cfg.platform_size
    plate = ET.SubElement(worldbody, "body", name="cell_platform", pos=_v(cx, cy, sz / 2))
    ET.SubElement(plate, "geom", name="cell_platform_plate", type="box", size=_v(sx / 2, sy / 2, sz / 2),
                  rgba="0.85 0.55 0.15 1", friction=mu)
    px, py = cx + cfg.peg_offset[0], cy + cfg.peg_offset[1]
    ET.SubElement(plate, "geom", name="cell_peg", type="cylinder", size=_v(cfg.peg_radius, cfg.peg_height / 2),
                  pos=_v(cfg.peg_offset[0], cfg.peg_offset[1], sz / 2 + cfg.peg_height / 2), rgba="0.6 0.6 0.65 1",
                  friction=mu)
    ET.SubElement(plate, "geom", name="cell_mounted_gear", type="cylinder",
                  size=_v(cfg.mounted_radius, cfg.mounted_height / 2),
                  pos=_v(cfg.mounted_offset[0], cfg.mounted_offset[1], sz / 2 + cfg.mounted_height / 2),
                  rgba="0.7 0.7 0.72 1", friction=mu)
    return BuiltCell((cx, cy), (px, py, sz + cfg.peg_height))


#: Names the adapter's simulated devices look up in the compiled model.
FT_SITE, FT_FORCE, FT_TORQUE, CAMERA = "ft_site", "ft_force", "ft_torque", "wrist_camera"


def add_wrist_devices(scene: ET.Element, hand: ET.Element, X_HC: np.ndarray, fovy_deg: float) -> None:
    """A force/torque sensor between the flange and the hand, and the wrist camera at ``X_HC``.

    ``hand``: the robot's hand body (its frame is the hand flange H). MuJoCo's camera looks
    along its -z with +y up: the optical frame (z forward, y down) turned by pi about x.
    """
    ET.SubElement(hand, "site", name=FT_SITE, pos="0 0 0", size="0.005")
    R = X_HC[:3, :3] @ np.diag([1.0, -1.0, -1.0])
    xyaxes = _v(*R[:, 0], *R[:, 1])
    ET.SubElement(hand, "camera", name=CAMERA, pos=_v(*X_HC[:3, 3]), xyaxes=xyaxes, fovy=f"{fovy_deg:.6g}")
    sensor = scene.find("sensor")
    if sensor is None:
        sensor = ET.SubElement(scene, "sensor")
    ET.SubElement(sensor, "force", name=FT_FORCE, site=FT_SITE)
    ET.SubElement(sensor, "torque", name=FT_TORQUE, site=FT_SITE)
