"""The simulated cell: workbench, placement tray, target platform, peg, and the two gears.

World frame W: origin on the bench top below the Panda's base, z up. The platform frame P
has its origin at the centre of the platform's top face; the peg stands at
``peg_offset`` in P and the mounted 40-tooth gear's axis at ``peg_offset + (centre
distance, 0)`` (P's +x points from the peg to the mounted gear).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pybullet as p
from numpy.typing import NDArray

from hw.pybullet import assets, gears
from taskctl import config
from taskctl.config import nonnegative, positive


@dataclass(frozen=True, kw_only=True)
class PhysicsConfig:
    time_step: float = positive(0.001)  # s; 1 kHz (see notes/physics.md)
    solver_iterations: int = positive(50)
    collision_margin: float = positive(2e-5)  # m, on the gears' convex pieces
    gravity: float = positive(9.81)  # m/s^2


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


@dataclass(frozen=True, kw_only=True)
class SceneConfig:
    seed: int = 0
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    platform: PlatformConfig = field(default_factory=PlatformConfig)
    parts: PartsConfig = field(default_factory=PartsConfig)
    tray: TrayConfig = field(default_factory=TrayConfig)
    look: LookConfig = field(default_factory=LookConfig)


def held_gear_spec(parts: PartsConfig) -> gears.GearSpec:
    return gears.GearSpec(teeth=20, backlash=parts.backlash, hub_segments=16)


def mounted_gear_spec(parts: PartsConfig) -> gears.GearSpec:
    return gears.GearSpec(teeth=40, backlash=parts.backlash, hub_segments=24)


def pose_matrix(pos: Any, quat: Any) -> NDArray[np.float64]:
    X = np.eye(4)
    X[:3, :3] = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
    X[:3, 3] = pos
    return X


@dataclass
class Cell:
    """Body ids and ground-truth geometry of one built cell (world frame, metres)."""

    cfg: SceneConfig
    bench: int
    tray: int
    platform: int
    gear: int
    X_WP: NDArray[np.float64]  # platform frame
    peg_axis_xy: NDArray[np.float64]  # (2,)
    peg_top_z: float
    shoulder_top_z: float
    mounted_axis_xy: NDArray[np.float64]
    mounted_top_z: float
    mesh_phase: float  # rad: held-gear yaw (mod one pitch) at which it meshes
    gear_start: NDArray[np.float64]  # 4x4, the gear on the tray
    platform_bodies: list[int] = field(default_factory=list)

    @property
    def platform_centre(self) -> NDArray[np.float64]:
        return self.X_WP[:3, 3].copy()

    @property
    def platform_yaw(self) -> float:
        return math.atan2(self.X_WP[1, 0], self.X_WP[0, 0])


def _gear_shape(cid: int, spec: gears.GearSpec, margin: float) -> int:
    return p.createCollisionShape(p.GEOM_MESH, fileName=str(assets.gear_collision_obj(spec, margin)),
                                  physicsClientId=cid)


def _texture(cid: int, path: Any) -> int:
    return p.loadTexture(str(path), physicsClientId=cid)


def build_cell(cid: int, cfg: SceneConfig) -> Cell:
    """Create every body of the cell in pybullet client ``cid``; the platform pose is drawn from ``cfg.seed``."""
    rng = np.random.default_rng(cfg.seed)
    look, parts, plat, tray = cfg.look, cfg.parts, cfg.platform, cfg.tray
    margin = cfg.physics.collision_margin

    # Workbench: its top face is z = 0.
    bench_half = (0.6, 0.7, 0.02)
    bench = p.createMultiBody(
        0,
        p.createCollisionShape(p.GEOM_BOX, halfExtents=bench_half, physicsClientId=cid),
        p.createVisualShape(p.GEOM_BOX, halfExtents=bench_half, physicsClientId=cid),
        basePosition=(0.35, 0.0, -bench_half[2]),
        physicsClientId=cid,
    )
    p.changeVisualShape(bench, -1, rgbaColor=(1, 1, 1, 1),
                        textureUniqueId=_texture(cid, assets.solid_texture(look.bench_rgb, 6.0, cfg.seed)),
                        physicsClientId=cid)

    # C-shaped placement tray: base foot, upright, top plate (blue), open towards +x.
    th = tray.top_height
    tx, ty = tray.position
    t_half = 0.035
    boxes = [((t_half, t_half, 0.004), (0.0, 0.0, 0.004)),  # foot
             ((0.006, t_half, th / 2), (-t_half + 0.006, 0.0, th / 2)),  # upright
             ((t_half, t_half, 0.004), (0.0, 0.0, th - 0.004))]  # top plate
    tray_body = p.createMultiBody(
        0,
        p.createCollisionShapeArray([p.GEOM_BOX] * 3, halfExtents=[b[0] for b in boxes],
                                    collisionFramePositions=[b[1] for b in boxes], physicsClientId=cid),
        p.createVisualShapeArray([p.GEOM_BOX] * 3, halfExtents=[b[0] for b in boxes],
                                 visualFramePositions=[b[1] for b in boxes],
                                 rgbaColors=[(0.35, 0.35, 0.38, 1), (0.35, 0.35, 0.38, 1),
                                             tuple(c / 255 for c in look.tray_rgb) + (1,)],
                                 physicsClientId=cid),
        basePosition=(tx, ty, 0.0),
        physicsClientId=cid,
    )

    # Target platform at a seeded random pose on the bench.
    cx = plat.centre[0] + rng.uniform(-plat.xy_range[0], plat.xy_range[0])
    cy = plat.centre[1] + rng.uniform(-plat.xy_range[1], plat.xy_range[1])
    yaw = plat.yaw + rng.uniform(-plat.yaw_range, plat.yaw_range)
    sx, sy, sz = plat.size
    q_wp = p.getQuaternionFromEuler((0, 0, yaw))
    X_WP = pose_matrix((cx, cy, sz), q_wp)
    plate = p.createMultiBody(
        0,
        p.createCollisionShape(p.GEOM_BOX, halfExtents=(sx / 2, sy / 2, sz / 2), physicsClientId=cid),
        p.createVisualShape(p.GEOM_BOX, halfExtents=(sx / 2, sy / 2, sz / 2), physicsClientId=cid),
        basePosition=(cx, cy, sz / 2), baseOrientation=q_wp, physicsClientId=cid,
    )
    tint = tuple(float(t) for t in look.platform_tint) + (1.0,)
    p.changeVisualShape(plate, -1, rgbaColor=tint,
                        textureUniqueId=_texture(cid, assets.pattern_texture(plat.pattern_seed)),
                        physicsClientId=cid)

    def in_w(xy: tuple[float, float] | NDArray[np.float64], z: float) -> list[float]:
        v = X_WP @ np.array([xy[0], xy[1], z, 1.0])
        return [float(v[0]), float(v[1]), float(z + sz)]

    metal = tuple(c / 255 for c in look.metal_rgb) + (1.0,)
    peg_xy = np.array(plat.peg_offset)
    mounted_xy = peg_xy + np.array([0.030, 0.0])
    sh_h, peg_h = parts.shoulder_height, parts.peg_height

    # Peg with its shoulder, and the mounted gear's shaft and shoulder: primitives keep their size.
    def cylinder(radius: float, height: float, xy: Any, z0: float, rgba: Any) -> int:
        pos = in_w(xy, z0 + height / 2)
        return p.createMultiBody(
            0,
            p.createCollisionShape(p.GEOM_CYLINDER, radius=radius, height=height, physicsClientId=cid),
            p.createVisualShape(p.GEOM_CYLINDER, radius=radius, length=height, rgbaColor=rgba, physicsClientId=cid),
            basePosition=pos, baseOrientation=q_wp, physicsClientId=cid,
        )

    peg = cylinder(parts.peg_radius, peg_h, peg_xy, 0.0, metal)
    shoulder = cylinder(parts.shoulder_radius, sh_h, peg_xy, 0.0, metal)
    m_spec = mounted_gear_spec(parts)
    m_shoulder = cylinder(parts.shoulder_radius, sh_h, mounted_xy, 0.0, metal)
    m_shaft = cylinder(m_spec.bore_radius, sh_h + m_spec.face_width + 0.002, mounted_xy, 0.0, metal)

    # The mounted 40-tooth gear: a tooth points at the peg (so the held gear meshes when a
    # gap of its own faces the mounted gear).
    m_yaw = yaw + math.pi
    mounted = p.createMultiBody(
        0,
        _gear_shape(cid, m_spec, margin),
        p.createVisualShape(p.GEOM_MESH, fileName=str(assets.gear_obj(m_spec)), rgbaColor=(0.78, 0.62, 0.25, 1),
                            physicsClientId=cid),
        basePosition=in_w(mounted_xy, sh_h), baseOrientation=p.getQuaternionFromEuler((0, 0, m_yaw)),
        physicsClientId=cid,
    )
    p.changeDynamics(mounted, -1, collisionMargin=margin, lateralFriction=parts.friction, physicsClientId=cid)

    # The held 20-tooth gear, free on the tray at its known pose.
    h_spec = held_gear_spec(parts)
    g_pos = (tx, ty, th)
    g_quat = p.getQuaternionFromEuler((0, 0, tray.gear_yaw))
    gear = p.createMultiBody(
        parts.gear_mass,
        _gear_shape(cid, h_spec, margin),
        p.createVisualShape(p.GEOM_MESH, fileName=str(assets.gear_obj(h_spec)), rgbaColor=metal, physicsClientId=cid),
        basePosition=g_pos, baseOrientation=g_quat,
        baseInertialFramePosition=(0, 0, h_spec.face_width / 2),
        physicsClientId=cid,
    )
    # a gear at rest on the tray may sleep (no contact solving until something touches it)
    p.changeDynamics(gear, -1, collisionMargin=margin, lateralFriction=parts.friction,
                     localInertiaDiagonal=_gear_inertia(h_spec, parts.gear_mass),
                     activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING, physicsClientId=cid)
    for b in (peg, shoulder, m_shoulder, m_shaft, plate):
        # a small margin on the cylinders too: the default rounds their edges by about a
        # millimetre, which would act as a chamfer much larger than the 0.15 mm play
        p.changeDynamics(b, -1, lateralFriction=parts.friction, collisionMargin=margin, physicsClientId=cid)

    # The held gear meshes when one of its gaps faces the mounted gear (direction yaw).
    mesh_phase = (yaw + h_spec.pitch_angle / 2) % h_spec.pitch_angle
    peg_w = in_w(peg_xy, 0.0)
    mounted_w = in_w(mounted_xy, 0.0)
    return Cell(
        cfg=cfg, bench=bench, tray=tray_body, platform=plate, gear=gear, X_WP=X_WP,
        peg_axis_xy=np.array(peg_w[:2]), peg_top_z=sz + peg_h, shoulder_top_z=sz + sh_h,
        mounted_axis_xy=np.array(mounted_w[:2]), mounted_top_z=sz + sh_h + m_spec.face_width,
        mesh_phase=mesh_phase, gear_start=pose_matrix(g_pos, g_quat),
        platform_bodies=[plate, peg, shoulder, m_shoulder, m_shaft, mounted],
    )


def _gear_inertia(spec: gears.GearSpec, mass: float) -> tuple[float, float, float]:
    r_o, r_i, h = spec.pitch_radius, spec.bore_radius, spec.face_width
    izz = 0.5 * mass * (r_o**2 + r_i**2)
    ixx = mass * (3 * (r_o**2 + r_i**2) + h**2) / 12
    return (ixx, ixx, izz)


def load_scene(path: str, overrides: tuple[str, ...] = ()) -> SceneConfig:
    return config.load(SceneConfig, path, overrides)
