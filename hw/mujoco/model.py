"""The gear cell as an MJCF model, built in code with ``mujoco.MjSpec``.

- The Panda: ``pybullet_data``'s ``franka_panda/panda.urdf`` (the project's one description,
  :mod:`hw.panda`) converted here link by link: bodies at the joints' origins, the URDF's
  inertials, hinge and slide joints with the mechanical ranges, the collision meshes (MuJoCo
  collides each as its convex hull, as pybullet does). Only the hand and the fingers collide
  (with the cell); the arm's links carry no contacts. The robot's weight (arm, hand, fingers) is
  compensated (``gravcomp``) so that the position servos track as pybullet's motors do.
- The cell from the shared geometry (:mod:`hw.cell`): bench, tray, the platform (one body in
  frame P, so that moving it moves everything on it) with its printed pattern, the peg and the
  shoulders as cylinder primitives, the mounted 40-tooth gear and the held 20-tooth gear as
  the same convex pieces pybullet builds (every tooth a hull of its two involute flanks, the
  hub in trapezoidal prisms tangent to the bore), each piece one mesh geom.

Collision bits (``contype`` / ``conaffinity``): the cell's static geoms 1 / 7, the held gear
2 / 1, the fingers 4 / 3; the system drops bit 2 from the fingers' affinity while the grasp's
weld holds the gear (their contacts would only fight the weld), so nothing else changes.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import mujoco
import numpy as np
from numpy.typing import NDArray

from hw import panda
from hw.cell import assets, gears
from hw.cell.camera import rpy_matrix
from hw.cell.scene import (
    CENTRE_DISTANCE,
    LookConfig,
    PartsConfig,
    PlatformConfig,
    TrayConfig,
    draw_platform,
    held_gear_spec,
    mounted_gear_spec,
)
from taskctl.core.errors import ConfigError, HardwareError

#: collision bits, see the module doc
STATIC, GEAR, FINGER = 1, 2, 4
#: geom groups: 0 what the cameras see, 3 collision pieces (never rendered)
VISIBLE, HIDDEN = 0, 3


def quat_wxyz(R: NDArray[np.float64]) -> NDArray[np.float64]:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).reshape(9))
    return q


def yaw_quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


@dataclass(frozen=True, kw_only=True)
class ContactConfig:
    """MuJoCo's contact model on the cell's geoms (measured settings: docs/mujoco.md)."""

    solref: tuple[float, float] = (0.0005, 1.0)  # time constant (s, >= 2 time steps), damping ratio
    solimp: tuple[float, float, float, float, float] = (0.99, 0.999, 1e-4, 0.5, 2.0)
    margin: float = 0.0  # m, contact detection distance (contacts act from -margin + gap)
    gap: float = 0.0  # m


@dataclass(frozen=True, kw_only=True)
class MjPhysicsConfig:
    """The MuJoCo solver (see docs/mujoco.md for the measured choice)."""

    time_step: float = 0.00025  # s (docs/mujoco.md: 0.5 ms let a 0.16 mm offset seat)
    solver: str = "Newton"
    iterations: int = 100
    cone: str = "elliptic"  # pyramidal or elliptic friction cones
    impratio: float = 1.0
    noslip_iterations: int = 0
    integrator: str = "implicitfast"
    multiccd: bool = True  # several contact points between two convex pieces
    gravity: float = 9.81  # m/s^2
    contact: ContactConfig = field(default_factory=ContactConfig)


@dataclass(frozen=True, kw_only=True)
class MjSceneConfig:
    """The shared cell (:mod:`hw.cell.scene`) with MuJoCo's physics."""

    seed: int = 0
    physics: MjPhysicsConfig = field(default_factory=MjPhysicsConfig)
    platform: PlatformConfig = field(default_factory=PlatformConfig)
    parts: PartsConfig = field(default_factory=PartsConfig)
    tray: TrayConfig = field(default_factory=TrayConfig)
    look: LookConfig = field(default_factory=LookConfig)


@dataclass
class MjCell:
    """Names, ids and ground-truth geometry of one built cell (world frame, metres)."""

    X_WP: NDArray[np.float64]
    peg_axis_xy: NDArray[np.float64]
    peg_top_z: float
    shoulder_top_z: float
    mounted_axis_xy: NDArray[np.float64]
    mounted_top_z: float
    mesh_phase: float
    gear_start: NDArray[np.float64]  # 4x4, the held gear on the tray (bottom-face frame)
    ids: dict[str, int] = field(default_factory=dict)  # body ids by role
    platform_geoms: frozenset[int] = frozenset()  # the platform's geoms (segmentation)
    gear_geoms: frozenset[int] = frozenset()
    finger_geoms: tuple[int, ...] = ()
    cell_geoms: frozenset[int] = frozenset()  # the static cell's collision geoms (platform, tray, bench)
    robot_geoms: frozenset[int] = frozenset()

    @property
    def platform_centre(self) -> NDArray[np.float64]:
        return self.X_WP[:3, 3].copy()

    @property
    def platform_yaw(self) -> float:
        return math.atan2(self.X_WP[1, 0], self.X_WP[0, 0])


# -- the Panda -------------------------------------------------------------------------------


def _mesh_file(urdf_dir: str, filename: str) -> str:
    path = filename.replace("package://", "")
    full = os.path.join(urdf_dir, path)
    if not os.path.isfile(full):
        raise HardwareError(f"Panda mesh {filename} not found at {full}; reinstall pybullet (it ships pybullet_data)")
    return full


def _origin(el: ET.Element | None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    if el is None:
        return np.zeros(3), np.eye(3)
    xyz = np.array([float(v) for v in el.get("xyz", "0 0 0").split()])
    rpy = np.array([float(v) for v in el.get("rpy", "0 0 0").split()])
    return xyz, rpy_matrix(rpy)


def add_panda(spec: mujoco.MjSpec, render_robot: bool, finger_friction: float, contact: ContactConfig) -> None:
    """The Panda of ``panda.urdf`` under the world body, its base at the origin (see the module doc)."""
    path = panda.urdf_path()
    urdf_dir = os.path.dirname(path)
    root = ET.parse(path).getroot()
    links = {lk.get("name"): lk for lk in root.iter("link")}
    children: dict[str, list[ET.Element]] = {}
    for j in root.iter("joint"):
        parent = j.find("parent")
        if parent is not None:
            children.setdefault(str(parent.get("link")), []).append(j)

    def add_link(body: mujoco.MjsBody, name: str) -> None:
        link = links[name]
        inertial = link.find("inertial")
        if inertial is not None:
            mass_el = inertial.find("mass")
            mass = float(mass_el.get("value", "0")) if mass_el is not None else 0.0
            if mass > 0:
                xyz, R = _origin(inertial.find("origin"))
                inertia = inertial.find("inertia")
                assert inertia is not None
                body.mass = mass
                body.ipos = xyz
                body.iquat = quat_wxyz(R)
                body.fullinertia = [float(inertia.get(k, "0")) for k in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")]
                body.explicitinertial = True
        finger = "finger" in name
        collides = finger or name == panda.HAND_LINK
        for kind in ("collision", "visual"):
            if kind == "visual" and not render_robot:
                continue
            for k, el in enumerate(link.findall(kind)):
                mesh = el.find("geometry/mesh")
                if mesh is None:
                    continue
                mname = f"{name}_{kind}_{k}"
                spec.add_mesh(name=mname, file=_mesh_file(urdf_dir, str(mesh.get("filename"))))
                xyz, R = _origin(el.find("origin"))
                g = body.add_geom(name=mname, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mname, pos=xyz, quat=quat_wxyz(R))
                if kind == "visual":
                    g.contype, g.conaffinity, g.group = 0, 0, VISIBLE
                    g.rgba = [0.95, 0.95, 0.95, 1.0]
                else:
                    g.group = HIDDEN
                    if collides and finger:
                        g.contype, g.conaffinity = FINGER, STATIC | GEAR
                        g.friction = [finger_friction, 0.005, 0.0001]
                    elif collides:
                        g.contype, g.conaffinity = FINGER, STATIC
                    else:
                        g.contype, g.conaffinity = 0, 0
                    g.solref, g.solimp = list(contact.solref), list(contact.solimp)
                    g.margin, g.gap = contact.margin, contact.gap
        for j in children.get(name, []):
            jname, jtype = str(j.get("name")), str(j.get("type"))
            child = j.find("child")
            assert child is not None
            cname = str(child.get("link"))
            xyz, R = _origin(j.find("origin"))
            cb = body.add_body(name=cname, pos=xyz, quat=quat_wxyz(R))
            cb.gravcomp = 1.0
            if jtype in ("revolute", "prismatic"):
                axis = [float(v) for v in (j.find("axis").get("xyz") or "0 0 1").split()]  # type: ignore[union-attr]
                lim = j.find("limit")
                assert lim is not None
                lo, hi = float(lim.get("lower", "0")), float(lim.get("upper", "0"))
                kind = mujoco.mjtJoint.mjJNT_HINGE if jtype == "revolute" else mujoco.mjtJoint.mjJNT_SLIDE
                jt = cb.add_joint(name=jname, type=kind, axis=axis, range=[lo, hi])
                jt.limited = mujoco.mjtLimited.mjLIMITED_TRUE
                jt.armature = 0.01  # rotor inertia (kg m^2): keeps the servos well conditioned
            add_link(cb, cname)

    base = spec.worldbody.add_body(name="panda_link0", pos=[0, 0, 0])
    add_link(base, "panda_link0")


# -- the cell ---------------------------------------------------------------------------------


def part_friction(mu: float) -> float:
    """The sliding friction a part's geoms get here, for two parts of coefficient ``mu`` to touch
    with the friction they have in pybullet's cell: Bullet combines two bodies' coefficients by
    their product (0.3 and 0.3: 0.09), MuJoCo by their maximum. (With 0.3 here, a press on the
    peg's top held 24-29 % of the press sideways against the arm's compliance, pybullet's 1-9 %.)"""
    return mu * mu


def _static(g: mujoco.MjsGeom, friction: float, contact: ContactConfig) -> None:
    g.contype, g.conaffinity = STATIC, STATIC | GEAR | FINGER
    g.friction = [part_friction(friction), 0.005, 0.0001]
    g.solref, g.solimp = list(contact.solref), list(contact.solimp)
    g.margin, g.gap = contact.margin, contact.gap


def _visual(g: mujoco.MjsGeom, rgba: tuple[float, ...] | list[float]) -> None:
    g.contype, g.conaffinity, g.group = 0, 0, VISIBLE
    g.rgba = list(rgba)


def _rgba(rgb: tuple[int, int, int]) -> list[float]:
    return [c / 255 for c in rgb] + [1.0]


#: The part of the pattern texture pybullet's box shows on the platform's top face (its cube's
#: texture atlas; found by matching a pybullet render against the texture: 128 x 96 of 512 px,
#: columns 383-511 along P's +x, rows 393-489 from the top along P's +y), so that both engines
#: print the same pattern at the same place.
PATTERN_UV = ((383 / 512, 511 / 512), (393 / 512, 489 / 512))


def _pattern_uv() -> list[float]:
    """Texture coordinates of the top face's corners (-x-y, +x-y, +x+y, -x+y)."""
    (u0, u1), (r0, r1) = PATTERN_UV
    return [u0, r0, u1, r0, u1, r1, u0, r1]


def _add_gear_meshes(spec: mujoco.MjSpec, prefix: str, gear: gears.GearSpec) -> tuple[list[str], str]:
    """Convex pieces (one mesh each; MuJoCo hulls them) and the visual mesh of a gear."""
    names = []
    for k, verts in enumerate(gears.collision_pieces(gear, shrink=0.0)):
        name = f"{prefix}_piece{k}"
        spec.add_mesh(name=name, uservert=np.asarray(verts, dtype=float).reshape(-1).tolist())
        names.append(name)
    v, f = gears.visual_mesh(gear)
    vis = f"{prefix}_visual"
    spec.add_mesh(name=vis, uservert=v.reshape(-1).tolist(), userface=f.reshape(-1).astype(int).tolist())
    return names, vis


def build_cell(spec: mujoco.MjSpec, cfg: MjSceneConfig) -> dict[str, object]:
    """Add the cell's bodies to ``spec``; the platform pose is drawn from ``cfg.seed`` as pybullet's is."""
    if cfg.parts.peg_chamfer > 0:
        raise ConfigError("backend.scene.parts.peg_chamfer: the mujoco backend builds the sharp peg only (0)")
    rng = np.random.default_rng(cfg.seed)
    look, parts, contact = cfg.look, cfg.parts, cfg.physics.contact
    metal = _rgba(look.metal_rgb)
    wb = spec.worldbody
    # the bench: its top face is z = 0
    tex = spec.add_texture(name="bench_tex", file=str(assets.solid_texture(look.bench_rgb, 6.0, cfg.seed)),
                           type=mujoco.mjtTexture.mjTEXTURE_2D)
    del tex
    spec.add_material(name="bench_mat", textures=["", "bench_tex"], texrepeat=[1, 1], texuniform=False)
    bench = wb.add_geom(name="bench", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.6, 0.7, 0.02], pos=[0.35, 0.0, -0.02],
                        material="bench_mat")
    _static(bench, parts.friction, contact)
    # the C-shaped tray (foot, upright, blue top plate), open towards +x
    tray = cfg.tray
    th, t_half = tray.top_height, 0.035
    tray_body = wb.add_body(name="tray", pos=[tray.position[0], tray.position[1], 0.0])
    for k, (half, pos, rgba) in enumerate((
            ((t_half, t_half, 0.004), (0.0, 0.0, 0.004), (0.35, 0.35, 0.38, 1)),
            ((0.006, t_half, th / 2), (-t_half + 0.006, 0.0, th / 2), (0.35, 0.35, 0.38, 1)),
            ((t_half, t_half, 0.004), (0.0, 0.0, th - 0.004), tuple(_rgba(look.tray_rgb))))):
        g = tray_body.add_geom(name=f"tray{k}", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(half), pos=list(pos),
                               rgba=list(rgba))
        _static(g, parts.friction, contact)
    # the platform: one body in frame P (origin at the top face's centre)
    plat = cfg.platform
    cx, cy, yaw = draw_platform(plat, rng)
    sx, sy, sz = plat.size
    spec.add_texture(name="pattern_tex", file=str(assets.pattern_texture(plat.pattern_seed)),
                     type=mujoco.mjtTexture.mjTEXTURE_2D)
    spec.add_material(name="pattern_mat", textures=["", "pattern_tex"], rgba=[*look.platform_tint, 1.0])
    pb = wb.add_body(name="platform", pos=[cx, cy, sz], quat=yaw_quat(yaw))
    top = pb.add_geom(name="platform_plate", type=mujoco.mjtGeom.mjGEOM_BOX, size=[sx / 2, sy / 2, sz / 2],
                      pos=[0, 0, -sz / 2], rgba=[1, 1, 1, 1])
    _static(top, parts.friction, contact)
    top.group = HIDDEN
    # the printed pattern on the top face: a thin visual plate with the texture mapped once over it
    spec.add_mesh(name="platform_top", uservert=[-sx / 2, -sy / 2, 0, sx / 2, -sy / 2, 0, sx / 2, sy / 2, 0,
                                                 -sx / 2, sy / 2, 0],
                  usertexcoord=_pattern_uv(), userface=[0, 1, 2, 0, 2, 3],
                  inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL)
    face = pb.add_geom(name="platform_top", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="platform_top",
                       pos=[0, 0, 1e-5], material="pattern_mat")
    _visual(face, [1, 1, 1, 1])
    face.material = "pattern_mat"
    sides = pb.add_geom(name="platform_sides", type=mujoco.mjtGeom.mjGEOM_BOX, size=[sx / 2, sy / 2, sz / 2 - 1e-5],
                        pos=[0, 0, -sz / 2 - 1e-5], rgba=[c * 0.8 for c in look.platform_tint] + [1.0])
    _visual(sides, [c * 0.8 for c in look.platform_tint] + [1.0])
    peg_xy = np.array(plat.peg_offset)
    mounted_xy = peg_xy + np.array([CENTRE_DISTANCE, 0.0])
    sh_h = parts.shoulder_height
    m_spec, h_spec = mounted_gear_spec(parts), held_gear_spec(parts)

    def cylinder(name: str, radius: float, height: float, xy: NDArray[np.float64]) -> None:
        g = pb.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[radius, height / 2, 0],
                        pos=[xy[0], xy[1], height / 2], rgba=metal)
        _static(g, parts.friction, contact)

    cylinder("peg", parts.peg_radius, parts.peg_height, peg_xy)
    cylinder("shoulder", parts.shoulder_radius, sh_h, peg_xy)
    cylinder("mounted_shoulder", parts.shoulder_radius, sh_h, mounted_xy)
    cylinder("mounted_shaft", m_spec.bore_radius, sh_h + m_spec.face_width + 0.002, mounted_xy)
    # the mounted 40-tooth gear: a tooth points at the peg
    pieces, vis = _add_gear_meshes(spec, "mounted", m_spec)
    mb = pb.add_body(name="mounted_gear", pos=[mounted_xy[0], mounted_xy[1], sh_h], quat=yaw_quat(math.pi))
    for name in pieces:
        g = mb.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, group=HIDDEN)
        _static(g, parts.friction, contact)
    _visual(mb.add_geom(name="mounted_visual", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=vis), (0.78, 0.62, 0.25, 1))
    # the held 20-tooth gear, free on the tray at its known pose (frame: bottom-face centre)
    pieces, vis = _add_gear_meshes(spec, "gear", h_spec)
    gb = wb.add_body(name="gear", pos=[tray.position[0], tray.position[1], th], quat=yaw_quat(tray.gear_yaw))
    gb.add_freejoint(name="gear_free")
    r_o, r_i, h = h_spec.pitch_radius, h_spec.bore_radius, h_spec.face_width
    izz = 0.5 * parts.gear_mass * (r_o**2 + r_i**2)
    ixx = parts.gear_mass * (3 * (r_o**2 + r_i**2) + h**2) / 12
    gb.mass, gb.ipos, gb.inertia, gb.explicitinertial = parts.gear_mass, [0, 0, h / 2], [ixx, ixx, izz], True
    for name in pieces:
        g = gb.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, group=HIDDEN)
        g.contype, g.conaffinity = GEAR, STATIC
        g.friction = [part_friction(parts.friction), 0.005, 0.0001]
        g.solref, g.solimp = list(contact.solref), list(contact.solimp)
        g.margin, g.gap = contact.margin, contact.gap
        g.density = 0.0
    _visual(gb.add_geom(name="gear_visual", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=vis), metal)
    X_WP = np.eye(4)
    X_WP[:3, :3] = rpy_matrix((0.0, 0.0, yaw))
    X_WP[:3, 3] = (cx, cy, sz)
    gear_start = np.eye(4)
    gear_start[:3, :3] = rpy_matrix((0.0, 0.0, tray.gear_yaw))
    gear_start[:3, 3] = (tray.position[0], tray.position[1], th)

    def in_w(xy: NDArray[np.float64]) -> NDArray[np.float64]:
        return (X_WP @ np.array([xy[0], xy[1], 0.0, 1.0]))[:2]

    return {"X_WP": X_WP, "yaw": yaw, "peg_axis_xy": in_w(peg_xy), "mounted_axis_xy": in_w(mounted_xy),
            "peg_top_z": sz + parts.peg_height, "shoulder_top_z": sz + sh_h,
            "mounted_top_z": sz + sh_h + m_spec.face_width,
            "mesh_phase": (yaw + h_spec.pitch_angle / 2) % h_spec.pitch_angle, "gear_start": gear_start}
