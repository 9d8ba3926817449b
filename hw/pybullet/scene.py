"""The simulated cell in pybullet: workbench, placement tray, target platform, peg, and the two gears.

The cell's dimensions and the platform's draw are shared with the other backends
(:mod:`hw.cell.scene`); this module builds them as pybullet bodies.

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

from hw.cell import assets, gears
from hw.cell.scene import (
    LookConfig,
    PartsConfig,
    PlatformConfig,
    TrayConfig,
    draw_platform,
    held_gear_spec,
    mounted_gear_spec,
)
from hw.pybullet import peg as peg_shape
from taskctl.core import config
from taskctl.core.config import nonnegative, positive


@dataclass(frozen=True, kw_only=True)
class PhysicsConfig:
    time_step: float = positive(0.001)  # s; 1 kHz (see notes/physics.md)
    solver_iterations: int = positive(50)
    # m, on the cell's bodies (gear pieces shrunk by it): a margin rounds every edge by its
    # size, so 2e-5 let a 0.19 mm offset slide on; 1e-6 blocks within 3 um of the geometry
    # (2e-6 with a 2 mm breaking threshold: within 5 um, but a dead stop at the onset and 7 of
    # 20 whole runs needing the fallback spiral, against 1 of 20 with these settings)
    collision_margin: float = positive(1e-6)
    # m, contact points farther than this are dropped (pybullet default 0.02: stale points
    # caught the bore's rim); also pads every bounding box, so smaller is cheaper
    contact_breaking_threshold: float = positive(5e-4)
    contact_slop: float = nonnegative(1e-5)  # m, penetration left uncorrected (resting contacts sink this); pybullet's default
    gravity: float = positive(9.81)  # m/s^2


@dataclass(frozen=True, kw_only=True)
class SceneConfig:
    seed: int = 0
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    platform: PlatformConfig = field(default_factory=PlatformConfig)
    parts: PartsConfig = field(default_factory=PartsConfig)
    tray: TrayConfig = field(default_factory=TrayConfig)
    look: LookConfig = field(default_factory=LookConfig)


def pose_matrix(pos: Any, quat: Any) -> NDArray[np.float64]:
    X = np.eye(4)
    X[:3, :3] = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
    X[:3, 3] = pos
    return X


def quat_from_matrix(R: NDArray[np.float64]) -> tuple[float, float, float, float]:
    """Rotation matrix -> quaternion (x, y, z, w), pybullet's order (not normalised)."""
    tr = np.trace(R)
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
    return (x, y, z, w)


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
    """Create every body of the cell in pybullet client ``cid``; the platform pose is drawn from ``cfg.seed``.

    The builders run in a fixed order: pybullet numbers bodies and textures as they are made.
    """
    rng = np.random.default_rng(cfg.seed)
    bench = _build_bench(cid, cfg)
    tray = _build_tray(cid, cfg.tray, cfg.look)
    plate = _build_platform(cid, cfg, rng)
    peg, shoulder, m_shoulder, m_shaft = _build_shafts(cid, cfg.parts, cfg.look, plate, cfg.physics.collision_margin)
    mounted = _build_mounted_gear(cid, cfg, plate)
    gear, gear_start = _build_held_gear(cid, cfg)
    for b in (peg, shoulder, m_shoulder, m_shaft, plate.body):
        # a small margin on the cylinders too: the default rounds their edges by about a
        # millimetre, which would act as a chamfer much larger than the 0.15 mm play
        p.changeDynamics(b, -1, lateralFriction=cfg.parts.friction, collisionMargin=cfg.physics.collision_margin,
                         physicsClientId=cid)

    # The held gear meshes when one of its gaps faces the mounted gear (direction yaw).
    h_spec, m_spec, parts = held_gear_spec(cfg.parts), mounted_gear_spec(cfg.parts), cfg.parts
    mesh_phase = (plate.yaw + h_spec.pitch_angle / 2) % h_spec.pitch_angle
    peg_w = plate.in_w(plate.peg_xy, 0.0)
    mounted_w = plate.in_w(plate.mounted_xy, 0.0)
    sz = cfg.platform.size[2]
    return Cell(
        cfg=cfg, bench=bench, tray=tray, platform=plate.body, gear=gear, X_WP=plate.X_WP,
        peg_axis_xy=np.array(peg_w[:2]), peg_top_z=sz + parts.peg_height, shoulder_top_z=sz + parts.shoulder_height,
        mounted_axis_xy=np.array(mounted_w[:2]), mounted_top_z=sz + parts.shoulder_height + m_spec.face_width,
        mesh_phase=mesh_phase, gear_start=gear_start,
        platform_bodies=[plate.body, peg, shoulder, m_shoulder, m_shaft, mounted],
    )


def _build_bench(cid: int, cfg: SceneConfig) -> int:
    """The workbench: its top face is z = 0."""
    bench_half = (0.6, 0.7, 0.02)
    bench = p.createMultiBody(
        0,
        p.createCollisionShape(p.GEOM_BOX, halfExtents=bench_half, physicsClientId=cid),
        p.createVisualShape(p.GEOM_BOX, halfExtents=bench_half, physicsClientId=cid),
        basePosition=(0.35, 0.0, -bench_half[2]),
        physicsClientId=cid,
    )
    p.changeVisualShape(bench, -1, rgbaColor=(1, 1, 1, 1),
                        textureUniqueId=_texture(cid, assets.solid_texture(cfg.look.bench_rgb, 6.0, cfg.seed)),
                        physicsClientId=cid)
    return bench


def _build_tray(cid: int, tray: TrayConfig, look: LookConfig) -> int:
    """The C-shaped placement tray: base foot, upright, top plate (blue), open towards +x."""
    th = tray.top_height
    tx, ty = tray.position
    t_half = 0.035
    boxes = [((t_half, t_half, 0.004), (0.0, 0.0, 0.004)),  # foot
             ((0.006, t_half, th / 2), (-t_half + 0.006, 0.0, th / 2)),  # upright
             ((t_half, t_half, 0.004), (0.0, 0.0, th - 0.004))]  # top plate
    return int(p.createMultiBody(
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
    ))


@dataclass(frozen=True)
class _Plate:
    """The target platform as built: its body, frame P and where the shafts stand in P."""

    body: int
    X_WP: NDArray[np.float64]
    yaw: float  # rad, of P in W
    quat: tuple[float, float, float, float]  # P's orientation, pybullet order
    peg_xy: NDArray[np.float64]  # m, peg axis in P
    mounted_xy: NDArray[np.float64]  # m, mounted gear axis in P

    top: float  # m, height of the platform top above the bench

    def in_w(self, xy: tuple[float, float] | NDArray[np.float64], z: float) -> list[float]:
        """A point at ``xy`` in P, ``z`` above the platform top, in W."""
        v = self.X_WP @ np.array([xy[0], xy[1], z, 1.0])
        return [float(v[0]), float(v[1]), float(z + self.top)]


def _build_platform(cid: int, cfg: SceneConfig, rng: np.random.Generator) -> _Plate:
    """The target platform at a seeded random pose on the bench."""
    plat = cfg.platform
    cx, cy, yaw = draw_platform(plat, rng)
    sx, sy, sz = plat.size
    q_wp = p.getQuaternionFromEuler((0, 0, yaw))
    X_WP = pose_matrix((cx, cy, sz), q_wp)
    plate = p.createMultiBody(
        0,
        p.createCollisionShape(p.GEOM_BOX, halfExtents=(sx / 2, sy / 2, sz / 2), physicsClientId=cid),
        p.createVisualShape(p.GEOM_BOX, halfExtents=(sx / 2, sy / 2, sz / 2), physicsClientId=cid),
        basePosition=(cx, cy, sz / 2), baseOrientation=q_wp, physicsClientId=cid,
    )
    tint = tuple(float(t) for t in cfg.look.platform_tint) + (1.0,)
    p.changeVisualShape(plate, -1, rgbaColor=tint,
                        textureUniqueId=_texture(cid, assets.pattern_texture(plat.pattern_seed)),
                        physicsClientId=cid)
    peg_xy = np.array(plat.peg_offset)
    return _Plate(plate, X_WP, yaw, q_wp, peg_xy, peg_xy + np.array([0.030, 0.0]), sz)


def _build_shafts(cid: int, parts: PartsConfig, look: LookConfig, plate: _Plate,
                  margin: float) -> tuple[int, int, int, int]:
    """The peg with its shoulder, and the mounted gear's shoulder and shaft: primitives keep their size."""
    metal = tuple(c / 255 for c in look.metal_rgb) + (1.0,)
    sh_h = parts.shoulder_height

    def cylinder(radius: float, height: float, xy: NDArray[np.float64]) -> int:
        pos = plate.in_w(xy, height / 2)
        return int(p.createMultiBody(
            0,
            p.createCollisionShape(p.GEOM_CYLINDER, radius=radius, height=height, physicsClientId=cid),
            p.createVisualShape(p.GEOM_CYLINDER, radius=radius, length=height, rgbaColor=metal, physicsClientId=cid),
            basePosition=pos, baseOrientation=plate.quat, physicsClientId=cid,
        ))

    peg = (peg_shape.chamfered_peg(cid, parts.peg_radius, parts.peg_height, parts.peg_chamfer, margin,
                                   plate.in_w(plate.peg_xy, 0.0), plate.quat, metal)
           if parts.peg_chamfer > 0 else cylinder(parts.peg_radius, parts.peg_height, plate.peg_xy))
    shoulder = cylinder(parts.shoulder_radius, sh_h, plate.peg_xy)
    m_shoulder = cylinder(parts.shoulder_radius, sh_h, plate.mounted_xy)
    m_shaft = cylinder(mounted_gear_spec(parts).bore_radius, sh_h + mounted_gear_spec(parts).face_width + 0.002,
                       plate.mounted_xy)
    return peg, shoulder, m_shoulder, m_shaft


def _build_mounted_gear(cid: int, cfg: SceneConfig, plate: _Plate) -> int:
    """The mounted 40-tooth gear: a tooth points at the peg (so the held gear meshes when a
    gap of its own faces the mounted gear)."""
    parts, margin = cfg.parts, cfg.physics.collision_margin
    m_spec = mounted_gear_spec(parts)
    mounted = p.createMultiBody(
        0,
        _gear_shape(cid, m_spec, margin),
        p.createVisualShape(p.GEOM_MESH, fileName=str(assets.gear_obj(m_spec)), rgbaColor=(0.78, 0.62, 0.25, 1),
                            physicsClientId=cid),
        basePosition=plate.in_w(plate.mounted_xy, parts.shoulder_height),
        baseOrientation=p.getQuaternionFromEuler((0, 0, plate.yaw + math.pi)),
        physicsClientId=cid,
    )
    p.changeDynamics(mounted, -1, collisionMargin=margin, lateralFriction=parts.friction, physicsClientId=cid)
    return int(mounted)


def _build_held_gear(cid: int, cfg: SceneConfig) -> tuple[int, NDArray[np.float64]]:
    """The held 20-tooth gear, free on the tray at its known pose; returns it and that pose."""
    parts, tray, margin = cfg.parts, cfg.tray, cfg.physics.collision_margin
    h_spec = held_gear_spec(parts)
    metal = tuple(c / 255 for c in cfg.look.metal_rgb) + (1.0,)
    g_pos = (tray.position[0], tray.position[1], tray.top_height)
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
    return int(gear), pose_matrix(g_pos, g_quat)


def _gear_inertia(spec: gears.GearSpec, mass: float) -> tuple[float, float, float]:
    r_o, r_i, h = spec.pitch_radius, spec.bore_radius, spec.face_width
    izz = 0.5 * mass * (r_o**2 + r_i**2)
    ixx = mass * (3 * (r_o**2 + r_i**2) + h**2) / 12
    return (ixx, ixx, izz)


def load_scene(path: str, overrides: tuple[str, ...] = ()) -> SceneConfig:
    return config.load(SceneConfig, path, overrides)
