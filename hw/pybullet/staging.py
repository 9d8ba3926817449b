"""Posing the pybullet cell without physics, and randomising its look (synthetic images).

What :class:`~hw.capabilities.SceneStaging` and :class:`~hw.capabilities.DomainRandomisation`
do on this backend: the held gear put at its in-hand pose, the platform and everything on
it moved rigidly, distractor bodies scattered in the camera's view, colours and textures
changed on the bodies. Every random draw comes from the caller's generator, in a fixed
order, so that a sample is a function of its seed.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
from numpy.typing import NDArray

from hw.capabilities import Light
from hw.cell import assets, gears
from hw.pybullet.scene import Cell, SceneConfig, pose_matrix, quat_from_matrix
from hw.readings import CameraIntrinsics
from taskctl.core.errors import HardwareError

Mat = NDArray[np.float64]

#: Where unused distractors and a platform out of view are put (out of every view).
PARKED = (3.0, 3.0, -2.0)


def unit_quat(R: Mat) -> list[float]:
    """Rotation matrix -> unit quaternion (x, y, z, w) with w >= 0."""
    q = np.array(quat_from_matrix(R))
    q /= np.linalg.norm(q)
    return (-q if q[3] < 0 else q).tolist()


def _rotz(angle: float) -> Mat:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rgb(v: NDArray[np.int64]) -> tuple[int, int, int]:
    return (int(v[0]), int(v[1]), int(v[2]))


class Stage:
    """The scene edits of one built cell (body ids, the platform's start poses, the pools)."""

    def __init__(self, cid: int, cell: Cell, cfg: SceneConfig, gear: gears.GearSpec) -> None:
        self.cid, self.cell, self.cfg, self.gear = cid, cell, cfg, gear
        self.X_WP0 = cell.X_WP.copy()
        self._body_pose0 = {b: pose_matrix(*p.getBasePositionAndOrientation(b, physicsClientId=cid))
                            for b in cell.platform_bodies}
        self._bench_tex: list[int] = []
        self._distractors: list[tuple[int, float, float]] = []  # body, footprint radius m, half height m

    # -- posing ---------------------------------------------------------------------------
    def place_held_part(self, X_WT: Mat) -> None:
        """The 20-tooth gear as grasped from the tray at tool yaw 0: its bottom-face centre on
        the tool point, its z axis along the flipped tool z (up), turned by the tray yaw.
        pybullet's base is the centre of mass, half a face width above the bottom face."""
        R = X_WT[:3, :3] @ np.diag([1.0, -1.0, -1.0]) @ _rotz(self.cfg.tray.gear_yaw)
        com = X_WT[:3, 3] + R @ np.array([0.0, 0.0, self.gear.face_width / 2])
        p.resetBasePositionAndOrientation(self.cell.gear, com.tolist(), unit_quat(R), physicsClientId=self.cid)

    def place_platform(self, X_WP: Mat | None) -> None:
        """Every platform body moved rigidly so that the platform frame is at ``X_WP``."""
        if X_WP is None:
            X_WP = np.eye(4)
            X_WP[:3, 3] = PARKED
        T = X_WP @ np.linalg.inv(self.X_WP0)
        for b, X0 in self._body_pose0.items():
            X = T @ X0
            p.resetBasePositionAndOrientation(b, X[:3, 3].tolist(), unit_quat(X[:3, :3]), physicsClientId=self.cid)

    # -- randomisation --------------------------------------------------------------------
    def prepare(self, rng: np.random.Generator, textures: int) -> None:
        """The bench texture bank (the scene's own first) and a pool of 8 parked distractors."""
        cid = self.cid
        nominal = p.loadTexture(str(assets.solid_texture(self.cfg.look.bench_rgb, 6.0, self.cfg.seed)),
                                physicsClientId=cid)
        self._bench_tex = [nominal] + [
            p.loadTexture(str(assets.solid_texture(
                _rgb(rng.integers(40, 230, 3)), float(rng.uniform(2, 28)), int(rng.integers(1 << 30)),
                size=int(rng.choice([16, 64, 256])))), physicsClientId=cid)
            for _ in range(textures - 1)]
        self._distractors = []
        for k in range(8):
            if k < 4:
                half = (float(rng.uniform(0.008, 0.04)), float(rng.uniform(0.008, 0.04)), float(rng.uniform(0.002, 0.02)))
                if k == 3:  # a plain plate about the platform's size: a hard negative
                    half = (float(rng.uniform(0.04, 0.06)), float(rng.uniform(0.03, 0.045)), 0.008)
                vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
                radius, hz = math.hypot(half[0], half[1]), half[2]
            else:
                r, h = float(rng.uniform(0.006, 0.03)), float(rng.uniform(0.005, 0.05))
                vis = p.createVisualShape(p.GEOM_CYLINDER, radius=r, length=h, physicsClientId=cid)
                radius, hz = r, h / 2
            body = p.createMultiBody(0, -1, vis, basePosition=PARKED, physicsClientId=cid)
            self._distractors.append((body, radius, hz))

    def scatter_distractors(self, rng: np.random.Generator, X_WC: Mat, K: CameraIntrinsics, X_WP: Mat | None,
                            max_count: int) -> None:
        n = int(rng.integers(0, max_count + 1))
        chosen = set(rng.choice(len(self._distractors), size=n, replace=False).tolist()) if n else set()
        sx, sy, _ = self.cfg.platform.size
        # the camera's footprint on the bench: where the optical axis meets z = 0, +- the half view
        c, axis = X_WC[:3, 3], X_WC[:3, 2]
        t = -c[2] / axis[2] if axis[2] < -1e-3 else c[2]
        ground = c + t * axis
        half = (c[2] * K.width / 2 / K.fx, c[2] * K.height / 2 / K.fy)
        for k, (body, radius, hz) in enumerate(self._distractors):
            pos: tuple[float, float, float] = PARKED
            if k in chosen:
                for _ in range(20):
                    xy = ground[:2] + rng.uniform(-1, 1, 2) * half
                    if X_WP is not None:
                        q = np.linalg.inv(X_WP) @ np.array([xy[0], xy[1], X_WP[2, 3], 1.0])
                        if abs(q[0]) < sx / 2 + radius + 0.01 and abs(q[1]) < sy / 2 + radius + 0.01:
                            continue
                    pos = (float(xy[0]), float(xy[1]), hz)
                    break
            quat = p.getQuaternionFromEuler((0, 0, float(rng.uniform(-math.pi, math.pi))))
            p.resetBasePositionAndOrientation(body, pos, quat, physicsClientId=self.cid)
            if pos != PARKED:
                rgba = (*(float(v) for v in rng.uniform(0.05, 1.0, 3)), 1.0)
                p.changeVisualShape(body, -1, rgbaColor=rgba, physicsClientId=self.cid)

    def randomise_look(self, rng: np.random.Generator, nominal: bool) -> Light:
        """Colours on the bodies (``nominal``: the scene's own); the light for the render."""
        if not self._bench_tex:
            raise HardwareError("randomise_look(): call prepare_randomisation() first")
        cid, cell, look = self.cid, self.cell, self.cfg.look
        if nominal:
            bench_tex = self._bench_tex[0]
            bench_tint: tuple[float, ...] = (1.0, 1.0, 1.0)
            tray: tuple[float, ...] = tuple(c / 255 for c in look.tray_rgb)
            plate_tint: tuple[float, ...] = look.platform_tint
            metal: tuple[float, ...] = tuple(c / 255 for c in look.metal_rgb)
            brass: tuple[float, ...] = (0.78, 0.62, 0.25)
        else:
            bench_tex = self._bench_tex[int(rng.integers(len(self._bench_tex)))]
            bench_tint = tuple(float(v) for v in rng.uniform(0.75, 1.0, 3))
            tray = tuple(float(v) for v in rng.uniform(0.05, 1.0, 3))
            plate_tint = tuple(float(v) for v in rng.uniform(0.8, 1.0, 3))
            metal = tuple(float(v) for v in np.clip(rng.uniform(0.55, 0.85) + rng.uniform(-0.05, 0.05, 3), 0, 1))
            brass = tuple(float(v) for v in np.clip(np.array([0.78, 0.62, 0.25]) * rng.uniform(0.8, 1.15)
                                                   + rng.uniform(-0.05, 0.05, 3), 0, 1))
        p.changeVisualShape(cell.bench, -1, rgbaColor=(*bench_tint, 1.0), textureUniqueId=bench_tex,
                            physicsClientId=cid)
        p.changeVisualShape(cell.tray, -1, shapeIndex=2, rgbaColor=(*tray, 1.0), physicsClientId=cid)
        p.changeVisualShape(cell.platform, -1, rgbaColor=(*plate_tint, 1.0), physicsClientId=cid)
        mounted = cell.platform_bodies[-1]
        for b in cell.platform_bodies[1:-1]:
            p.changeVisualShape(b, -1, rgbaColor=(*metal, 1.0), physicsClientId=cid)
        p.changeVisualShape(cell.gear, -1, rgbaColor=(*metal, 1.0), physicsClientId=cid)
        p.changeVisualShape(mounted, -1, rgbaColor=(*brass, 1.0), physicsClientId=cid)
        if nominal:
            return look.light()
        d = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.4, 1.5)])
        return Light(direction=(float(d[0]), float(d[1]), float(d[2])), ambient=float(rng.uniform(0.35, 0.8)),
                     diffuse=float(rng.uniform(0.15, 0.6)), specular=float(rng.uniform(0.0, 0.15)))
