"""The MuJoCo backend: the same Franka Panda gear cell as :mod:`hw.pybullet`, in another engine.

- The model (:mod:`hw.mujoco.model`): the Panda converted from ``panda.urdf``, the cell from
  the shared geometry (:mod:`hw.cell`), the realistic world's errors from the same draw
  (:mod:`hw.cell.world`: the same seed gives the same cell errors as in pybullet).
- The arm tracks joint position targets (velocity feed-forward, extrapolated within the
  control period) through one position servo per joint (``kp``, ``kv``, the torque limited to
  Franka's published efforts), the arm's weight compensated, at the physics rate.
- The gripper's fingers are position servos whose force is limited to the commanded grasp
  force; once both fingers squeeze the gear and stop, a weld holds the gear at the pose it
  was gripped in (grasp offsets are real) and the fingers stop colliding with it.
- The wrist F/T is a ``force`` and a ``torque`` sensor at a site on the flange (the hand's
  mount, the point pybullet's joint reaction is taken at), re-expressed as the wrench the
  environment applies to the tool in world-aligned axes (``frame = "hand_world_aligned"``).
- The wrist RGB-D camera renders offscreen with ``mujoco.Renderer`` (EGL) at the pybullet
  camera's intrinsics (D415, 320 x 240 by default); depth from the depth buffer.

Capabilities (:mod:`hw.capabilities`): snapshots, the held part, rendering from any pose with
segmentation, scene staging, the force reflex, wall-time counters, the cell's imperfections;
the camera's true mount and seeded noise. Not advertised: domain randomisation (the
synthetic-image generator's scene edits are pybullet's).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import mujoco
import numpy as np
from numpy.typing import NDArray

from hw import panda
from hw.capabilities import (
    CellImperfections,
    ForceReflex,
    HeldPart,
    Light,
    PlatformGeometry,
    ReflexReading,
    SceneRender,
    SceneStaging,
    SeededNoise,
    SimTiming,
    Snapshots,
    TrueMount,
)
from hw.cell.scene import held_gear_spec
from hw.cell.world import (
    IDEAL_DRAW,
    FtNoise,
    RealismConfig,
    World,
    built_scene,
    draw_cell,
    draw_mount,
    noisy_depth,
    noisy_rgb,
)
from hw.interface import (
    Arm,
    CameraIntrinsics,
    ForceTorqueSensor,
    Gripper,
    JointLimits,
    JointState,
    ReturnType,
    RGBDCamera,
    RGBDFrame,
    RobotSystem,
    Wrench,
)
from hw.mujoco.model import (
    FINGER,
    GEAR,
    HIDDEN,
    STATIC,
    MjCell,
    MjSceneConfig,
    add_panda,
    build_cell,
    quat_wxyz,
    rpy_matrix,
)
from taskctl.config import nonnegative, positive
from taskctl.errors import ConfigError, HardwareError

Resolution = Literal["native", "reader"]
#: the grasp weld's rotational residual scale (docs/mujoco.md: tilt 0.0007 deg on the peg's top)
WELD_TORQUESCALE = 30.0
#: Where a platform out of view is put.
PARKED = (3.0, 3.0, -2.0)


@dataclass(frozen=True, kw_only=True)
class MjCameraConfig:
    """RealSense D415 colour intrinsics at 640 x 480 (fx = fy = 615), scaled to ``width`` x ``height``
    (the pybullet camera's, :class:`hw.pybullet.sensors.CameraConfig`)."""

    width: int = positive(320)
    height: int = positive(240)
    fx: float = positive(615.0)  # px at 640 x 480
    fy: float = positive(615.0)
    cx: float = positive(320.0)
    cy: float = positive(240.0)
    near: float = positive(0.05)  # m
    far: float = positive(2.0)  # m
    mount_xyz: tuple[float, float, float] = (0.065, 0.0, 0.03)  # m, optical centre in the hand frame
    mount_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rad, optical frame w.r.t. the hand
    depth_noise: float = nonnegative(0.0)  # m, std of Gaussian depth noise
    rgb_noise: float = nonnegative(0.0)  # std of Gaussian pixel noise (0-255)
    resolution: Resolution = "native"  # native: width x height; reader: the size the reader asks for


@dataclass(frozen=True, kw_only=True)
class MjPandaConfig:
    q_start: tuple[float, ...] = panda.Q_READY  # rad
    kp: float = positive(100000.0)  # N m / rad, the joint servos' stiffness (40000 left a 40 um lag at the gear)
    kv: float = positive(1000.0)  # N m s / rad, their damping
    finger_kp: float = positive(5000.0)  # N / m
    finger_kv: float = positive(50.0)  # N s / m
    finger_force: float = positive(20.0)  # N per finger
    render_robot: bool = False  # draw the arm in camera images (the wrist camera rarely sees it)


@dataclass(frozen=True, kw_only=True)
class MjBackendConfig:
    control_period: float = positive(0.004)  # s
    camera: MjCameraConfig = field(default_factory=MjCameraConfig)
    panda: MjPandaConfig = field(default_factory=MjPandaConfig)
    scene: MjSceneConfig = field(default_factory=MjSceneConfig)
    # "realistic": a real cell's residual errors and sensor noise drawn from the scene seed
    # (hw/cell/world.py, the same draw as pybullet's); "ideal": exact calibration, noiseless sensors
    world: World = "realistic"
    realism: RealismConfig = field(default_factory=RealismConfig)


_ENUMS = {
    "solver": {"PGS": mujoco.mjtSolver.mjSOL_PGS, "CG": mujoco.mjtSolver.mjSOL_CG, "Newton": mujoco.mjtSolver.mjSOL_NEWTON},
    "cone": {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC},
    "integrator": {"Euler": mujoco.mjtIntegrator.mjINT_EULER, "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
                   "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST, "RK4": mujoco.mjtIntegrator.mjINT_RK4},
}


def _enum(key: str, value: str) -> Any:
    table = _ENUMS[key]
    if value not in table:
        raise ConfigError(f"backend.scene.physics.{key}: {value!r} is not one of {', '.join(table)}")
    return table[value]


def build_model(cfg: MjBackendConfig, scene: MjSceneConfig) -> tuple[mujoco.MjModel, dict[str, object]]:
    """Compile the cell (``scene``: the built one, the draw applied) into an MjModel."""
    ph = scene.physics
    spec = mujoco.MjSpec()
    spec.modelname = "gear_cell"
    spec.compiler.degree = False  # angles in radians, as the URDF and the config give them
    opt = spec.option
    opt.timestep = ph.time_step
    opt.gravity = [0.0, 0.0, -ph.gravity]
    opt.solver = _enum("solver", ph.solver)
    opt.cone = _enum("cone", ph.cone)
    opt.integrator = _enum("integrator", ph.integrator)
    opt.iterations = ph.iterations
    opt.impratio = ph.impratio
    opt.noslip_iterations = ph.noslip_iterations
    if not ph.multiccd:  # on by default in MuJoCo 4
        opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_MULTICCD)
    spec.stat.extent = 1.0  # so that the clip planes below are in metres
    spec.stat.center = [0.4, 0.0, 0.2]
    vis = spec.visual
    vis.global_.offwidth, vis.global_.offheight = 1280, 960
    vis.headlight.active = 0
    vis.map.znear, vis.map.zfar = cfg.camera.near, cfg.camera.far
    vis.quality.shadowsize = 0
    add_panda(spec, cfg.panda.render_robot, 1.0, ph.contact)
    info = build_cell(spec, scene)
    hand = spec.body(panda.HAND_LINK)
    # the wrench's reference point: the hand link's inertial origin (URDF: 40 mm down the hand's
    # axis from the flange), where pybullet's hand-joint reaction reports it (measured: a 2 N
    # side push at the gear's bottom reads 2 N x 75.9 mm there, 115.9 mm below the flange): the
    # same sensor in both engines, so the torques a touch policy reads mean the same
    hand.add_site(name="ft_site", pos=[float(v) for v in hand.ipos])
    spec.add_sensor(name="ft_force", type=mujoco.mjtSensor.mjSENS_FORCE, objtype=mujoco.mjtObj.mjOBJ_SITE,
                    objname="ft_site")
    spec.add_sensor(name="ft_torque", type=mujoco.mjtSensor.mjSENS_TORQUE, objtype=mujoco.mjtObj.mjOBJ_SITE,
                    objname="ft_site")
    limits = panda.limits()
    pc = cfg.panda
    for name, effort in zip(panda.ARM_JOINTS, limits.effort, strict=True):
        a = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.gaintype, a.biastype = mujoco.mjtGain.mjGAIN_FIXED, mujoco.mjtBias.mjBIAS_AFFINE
        a.gainprm = [pc.kp] + [0.0] * 9
        a.biasprm = [0.0, -pc.kp, -pc.kv] + [0.0] * 7
        a.forcelimited, a.forcerange = mujoco.mjtLimited.mjLIMITED_TRUE, [-float(effort), float(effort)]
    for name in panda.FINGER_JOINTS:
        a = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.gaintype, a.biastype = mujoco.mjtGain.mjGAIN_FIXED, mujoco.mjtBias.mjBIAS_AFFINE
        a.gainprm = [pc.finger_kp] + [0.0] * 9
        a.biasprm = [0.0, -pc.finger_kp, -pc.finger_kv] + [0.0] * 7
        a.forcelimited, a.forcerange = mujoco.mjtLimited.mjLIMITED_TRUE, [-pc.finger_force, pc.finger_force]
    weld = spec.add_equality(name="grasp", type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
                             name1=panda.HAND_LINK, name2="gear")
    weld.active = False
    # the weld: MuJoCo's default impedance in translation (it cushions an impact as a grip does: a
    # rigid one gave 100-235 N contact peaks at 8 mm/s), stiff in rotation (WELD_TORQUESCALE): with
    # torquescale 1 the gear tilted 0.11-0.16 deg in the hand on the peg's top (26 um of the play)
    weld.solref = [2 * ph.time_step, 1.0]
    look = scene.look
    light = spec.worldbody.add_light(name="sun", pos=[0.4, 0.0, 2.0])
    light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    d = np.array(look.light_direction, dtype=float)
    light.dir = (-d / np.linalg.norm(d)).tolist()
    light.castshadow = False
    light.ambient, light.diffuse, light.specular = [look.ambient] * 3, [look.diffuse] * 3, [look.specular] * 3
    spec.worldbody.add_camera(name="render_cam", pos=[0, 0, 1])
    try:
        model = spec.compile()
    except ValueError as exc:
        raise HardwareError(f"mujoco backend: the cell's model does not compile ({exc})") from None
    return model, info


class MjArm(Arm):
    joint_names = panda.ARM_JOINTS

    def __init__(self, system: MujocoSystem, limits: JointLimits) -> None:
        super().__init__(system)
        self.limits = limits
        self._sys = system

    def _read(self) -> JointState:
        return self._sys._joint_state()

    def _command(self, q: NDArray[np.float64], v: NDArray[np.float64]) -> ReturnType:
        dt = self._sys.control_period
        v = np.clip(v, (self.limits.lower - q) / dt, (self.limits.upper - q) / dt)
        s = self._sys
        s._q_cmd, s._v_cmd, s._t_cmd = q.copy(), v.copy(), s._time
        return ReturnType.OK


class MjGripper(Gripper):
    max_width = 0.08

    def __init__(self, system: MujocoSystem) -> None:
        super().__init__(system)
        self._sys = system

    def _width(self) -> float:
        s = self._sys
        return float(s.data.qpos[s._finger_qpos].sum())

    def _move(self, width: float, speed: float) -> ReturnType:
        s = self._sys
        s._release()
        s._finger_goal = (width / 2, speed, s.cfg.panda.finger_force * 3, False)
        return ReturnType.OK

    def _grasp(self, width: float, force: float, speed: float) -> ReturnType:
        self._sys._finger_goal = (width / 2, speed, force, True)
        return ReturnType.OK

    def _is_moving(self) -> bool:
        s = self._sys
        return float(np.abs(s.data.qvel[s._finger_dof]).sum()) > 1e-3

    def holding(self) -> bool:
        """Whether the grasp's weld holds the gear (the simulator's view)."""
        return self._sys._attached


class MjWristFT(ForceTorqueSensor, SeededNoise):
    frame = "hand_world_aligned"

    def __init__(self, system: MujocoSystem) -> None:
        super().__init__(system)
        self._sys = system
        self._noise = FtNoise(system.cfg.realism, np.random.default_rng([system.cfg.scene.seed, 29])) \
            if system.world == "realistic" else None

    def _seed_noise(self, seed: int | Sequence[int]) -> None:
        if self._noise is not None:
            self._noise = FtNoise(self._noise.cfg, np.random.default_rng(seed))

    def _read_raw(self) -> Wrench:
        s = self._sys
        R = s.data.site_xmat[s._ft_site].reshape(3, 3)
        # the sensors give the force the parent (the flange) applies on the hand, in the site's
        # frame: the environment's force on the tool is its opposite
        f = -(R @ s.data.sensordata[s._ft_force:s._ft_force + 3])
        t = -(R @ s.data.sensordata[s._ft_torque:s._ft_torque + 3])
        if self._noise is not None:
            f, t = self._noise(f, t, s._time)
        return Wrench(force=f, torque=t, frame=self.frame, stamp=s._time)


class MjWristCamera(RGBDCamera, TrueMount, SeededNoise):
    def __init__(self, system: MujocoSystem, cfg: MjCameraConfig) -> None:
        super().__init__(system)
        self._sys = system
        self.cfg = cfg
        s = cfg.width / 640.0
        self.intrinsics = CameraIntrinsics(cfg.width, cfg.height, cfg.fx * s, cfg.fy * cfg.height / 480.0,
                                           cfg.cx * s, cfg.cy * cfg.height / 480.0, cfg.near, cfg.far,
                                           pixel_offset=(0.5, 0.5))  # OpenGL samples pixel centres (measured)
        X = np.eye(4)
        X[:3, :3] = rpy_matrix(cfg.mount_rpy)
        X[:3, 3] = cfg.mount_xyz
        self.X_HC = X
        self._rng = np.random.default_rng(system.cfg.scene.seed + 17)
        self._realism = system.cfg.realism if system.world == "realistic" else None
        self._X_cell = system.draw.X_mount.copy()

    def set_cell_mount(self, X_err: NDArray[np.float64]) -> None:
        self._X_cell = np.array(X_err, dtype=float)

    def cell_mount_error(self) -> NDArray[np.float64]:
        return self._X_cell.copy()

    def render_mount(self) -> NDArray[np.float64]:
        return self.X_HC @ self._X_cell if self._X_HC_true is None else self._X_HC_true

    def pose(self) -> NDArray[np.float64]:
        return self._sys.hand_pose() @ self.render_mount()

    def _seed_noise(self, seed: int | Sequence[int]) -> None:
        self._rng = np.random.default_rng(seed)

    def _capture_at(self, size: tuple[int, int] | None) -> RGBDFrame | None:
        K = self.intrinsics
        if size is not None and self.cfg.resolution == "reader" and size != (K.height, K.width):
            K = K.scaled(size[1], size[0])
        X_WC = self.pose()
        rgb, depth, _ = self._sys._render(X_WC, K, False, None)
        if self._realism is not None:
            rgb = noisy_rgb(rgb, self._realism, self._rng)
            depth = noisy_depth(depth, self._realism, self._rng)
        if self.cfg.rgb_noise > 0:
            rgb = np.clip(rgb + self._rng.normal(0, self.cfg.rgb_noise, rgb.shape), 0, 255).astype(np.uint8)
        if self.cfg.depth_noise > 0:
            depth = np.where(depth > 0, depth + self._rng.normal(0, self.cfg.depth_noise, depth.shape),
                             0).astype(np.float32)
        return RGBDFrame(rgb=rgb, depth=depth, intrinsics=K, stamp=self._sys._time, X_WC=X_WC)

    def _capture(self) -> RGBDFrame | None:
        return self._capture_at(None)


class MjTruth:
    """The held gear and the peg as the simulator knows them (world frame W, metres)."""

    def __init__(self, system: MujocoSystem) -> None:
        self._sys = system

    @property
    def cell(self) -> MjCell:
        return self._sys.cell

    def gear_pose(self) -> NDArray[np.float64]:
        s = self._sys
        q = s.data.qpos[s._gear_qpos:s._gear_qpos + 7]
        X = np.eye(4)
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, q[3:7] / np.linalg.norm(q[3:7]))
        X[:3, :3] = R.reshape(3, 3)
        X[:3, 3] = q[:3]
        return X

    def peg_top(self) -> NDArray[np.float64]:
        c = self._sys.cell
        return np.array([c.peg_axis_xy[0], c.peg_axis_xy[1], c.peg_top_z])

    def lateral_error(self) -> float:
        return float(np.linalg.norm(self.gear_pose()[:2, 3] - self._sys.cell.peg_axis_xy))

    def on_peg(self) -> bool:
        return self.lateral_error() < 0.35e-3 and self.gear_pose()[2, 3] < self._sys.cell.peg_top_z - 0.5e-3

    def seated(self) -> bool:
        return self.lateral_error() < 0.5e-3 and self.gear_pose()[2, 3] < self._sys.cell.peg_top_z - 2e-3

    def meshed(self) -> bool:
        X = self.gear_pose()
        return self.seated() and X[2, 3] < self._sys.cell.shoulder_top_z + 1e-3 and abs(X[2, 2]) > 0.999

    def gear_yaw_error(self) -> float:
        X = self.gear_pose()
        yaw = math.atan2(X[1, 0], X[0, 0])
        pitch = self._sys.gear_spec.pitch_angle
        return float((yaw - self._sys.cell.mesh_phase + pitch / 2) % pitch - pitch / 2)

    def mesh_pitch(self) -> float:
        return float(self._sys.gear_spec.pitch_angle)


class MujocoSystem(RobotSystem, Snapshots, HeldPart, SceneRender, SceneStaging, SimTiming, CellImperfections,
                   ForceReflex):
    """The simulated cell in MuJoCo. Build with :func:`hw.registry.create` or from an MjBackendConfig."""

    def __init__(self, cfg: MjBackendConfig | None = None) -> None:
        cfg = cfg or MjBackendConfig()
        super().__init__(control_period=cfg.control_period)
        self.cfg = cfg
        self._time = 0.0
        self.wall: dict[str, float] = {"physics_s": 0.0, "steps": 0, "reflex_s": 0.0, "render_s": 0.0, "frames": 0}
        self.gear_spec = held_gear_spec(cfg.scene.parts)
        self.world = cfg.world
        self.draw = draw_cell(cfg.realism, cfg.scene.seed) if cfg.world == "realistic" else IDEAL_DRAW
        self.scene = built_scene(cfg.scene, self.draw)
        ph = cfg.scene.physics
        n = cfg.control_period / ph.time_step
        if abs(n - round(n)) > 1e-9 or round(n) < 1:
            raise HardwareError(f"control_period {cfg.control_period} s is not a whole number of physics steps "
                                f"({ph.time_step} s); choose a multiple")
        if ph.contact.solref[0] > 0 and ph.contact.solref[0] < 2 * ph.time_step - 1e-12:
            raise ConfigError(f"backend.scene.physics.contact.solref: the time constant {ph.contact.solref[0]} s must "
                              f"be at least two time steps ({2 * ph.time_step} s)")
        for key in _ENUMS:  # a misspelt solver name: one line now, not at configure
            _enum(key, getattr(ph, key))
        self._substeps = int(round(n))
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}

    # -- lifecycle hooks ----------------------------------------------------------------
    def _on_configure(self) -> None:
        cfg = self.cfg
        self.model, info = build_model(cfg, self.scene)
        m = self.model
        self.data = mujoco.MjData(m)
        d = self.data

        def jid(name: str) -> int:
            return int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name))

        self._arm_qpos = np.array([m.jnt_qposadr[jid(n)] for n in panda.ARM_JOINTS])
        self._arm_dof = np.array([m.jnt_dofadr[jid(n)] for n in panda.ARM_JOINTS])
        self._finger_qpos = np.array([m.jnt_qposadr[jid(n)] for n in panda.FINGER_JOINTS])
        self._finger_dof = np.array([m.jnt_dofadr[jid(n)] for n in panda.FINGER_JOINTS])
        self._gear_qpos = int(m.jnt_qposadr[jid("gear_free")])
        self._gear_dof = int(m.jnt_dofadr[jid("gear_free")])
        self._hand = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, panda.HAND_LINK))
        self._gear_body = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "gear"))
        self._platform_body = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "platform"))
        self._ft_site = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "ft_site"))
        self._ft_force = int(m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "ft_force")])
        self._ft_torque = int(m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "ft_torque")])
        self._weld = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, "grasp"))
        self._cam = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "render_cam"))
        self._light = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_LIGHT, "sun"))
        self._arm_act = np.arange(7)
        self._finger_act = np.array([7, 8])
        robot_bodies = {b for b in range(m.nbody) if m.body_rootid[b] == m.body_rootid[self._hand]}
        platform_bodies = {b for b in range(m.nbody) if b == self._platform_body or m.body_parentid[b] == self._platform_body}
        geoms_of = [int(g) for g in range(m.ngeom)]
        finger_geoms = tuple(g for g in geoms_of if m.geom_contype[g] == FINGER and m.geom_conaffinity[g] & GEAR)
        self.cell = MjCell(
            X_WP=np.asarray(info["X_WP"]), peg_axis_xy=np.asarray(info["peg_axis_xy"]),
            peg_top_z=float(info["peg_top_z"]), shoulder_top_z=float(info["shoulder_top_z"]),  # type: ignore[arg-type]
            mounted_axis_xy=np.asarray(info["mounted_axis_xy"]), mounted_top_z=float(info["mounted_top_z"]),  # type: ignore[arg-type]
            mesh_phase=float(info["mesh_phase"]), gear_start=np.asarray(info["gear_start"]),  # type: ignore[arg-type]
            ids={"hand": self._hand, "gear": self._gear_body, "platform": self._platform_body},
            platform_geoms=frozenset(g for g in geoms_of if m.geom_bodyid[g] in platform_bodies),
            gear_geoms=frozenset(g for g in geoms_of if m.geom_bodyid[g] == self._gear_body),
            finger_geoms=finger_geoms,
            cell_geoms=frozenset(g for g in geoms_of if m.geom_contype[g] == STATIC),
            robot_geoms=frozenset(g for g in geoms_of if m.geom_bodyid[g] in robot_bodies),
        )
        self._finger_affinity = {g: int(m.geom_conaffinity[g]) for g in finger_geoms}
        self._X_WP0 = self.cell.X_WP.copy()
        limits = panda.limits()
        q0 = np.array(cfg.panda.q_start, dtype=float)
        if q0.shape != (7,):
            raise HardwareError(f"panda.q_start: expected 7 joint angles, got {len(q0)}")
        d.qpos[self._arm_qpos] = q0
        d.qpos[self._finger_qpos] = 0.04
        self._q_cmd, self._v_cmd, self._t_cmd = q0.copy(), np.zeros(7), 0.0
        self._finger_goal: tuple[float, float, float, bool] = (0.04, 0.1, cfg.panda.finger_force * 3, False)
        self._finger_pos = 0.04
        self._attached = False
        self._X_HG = np.eye(4)
        self.arm = MjArm(self, limits)
        self.gripper = MjGripper(self)
        self.ft = self._wrist_ft = MjWristFT(self)
        self.camera = self._wrist_camera = MjWristCamera(self, cfg.camera)
        self.cell_truth = MjTruth(self)
        self.truth = self.cell_truth
        self._apply_controls()
        mujoco.mj_forward(m, d)
        # let the gear settle on the tray
        for _ in range(int(round(0.2 / m.opt.timestep))):
            self._apply_controls()
            mujoco.mj_step(m, d)
        mujoco.mj_forward(m, d)
        d.time = 0.0
        self._time = 0.0

    def _on_deactivate(self) -> None:
        self._q_cmd, self._v_cmd, self._t_cmd = self._joint_state().position, np.zeros(7), self._time

    def _on_cleanup(self) -> None:
        self._close()

    def _on_shutdown(self) -> None:
        self._close()

    def _close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()

    # -- control cycle ---------------------------------------------------------------------
    def _now(self) -> float:
        return self._time

    def _step(self) -> ReturnType:
        m, d = self.model, self.data
        dt = m.opt.timestep
        t0 = time.perf_counter()
        reflex = 0.0
        self._reflex_period = 0.0
        for _ in range(self._substeps):
            self._apply_controls()
            mujoco.mj_step(m, d)
            self._time += dt
            if self._finger_goal[3] and not self._attached:
                self._update_grasp()
            if self._reflex is not None:
                r0 = time.perf_counter()
                self._watch_force(self._reflex)
                reflex += time.perf_counter() - r0
        # the readings at the end of the period (sensors, poses), with the arm's set-points of
        # this instant: the last substep's would lag the moving joints by one step, and the
        # servo's force on that lag (kp v dt: 6 N m at 0.25 rad/s on the wrist joint) would
        # read as a wrench on the tool (the hand's acceleration-stage sensors see it)
        self._arm_controls()
        mujoco.mj_forward(m, d)
        self.wall["physics_s"] += time.perf_counter() - t0 - reflex
        self.wall["reflex_s"] += reflex
        self.wall["steps"] += self._substeps
        return ReturnType.OK

    def _arm_controls(self) -> None:
        """The arm's servo set-points now: the command interpolated over its control period."""
        t = min(self._time - self._t_cmd, self.control_period)
        q_ref = self._q_cmd + self._v_cmd * t
        pc = self.cfg.panda
        # kp (q_ref - q) + kv (v_ref - qdot) = kp (q_ref + kv / kp v_ref - q) - kv qdot
        self.data.ctrl[self._arm_act] = q_ref + (pc.kv / pc.kp) * self._v_cmd

    def _apply_controls(self) -> None:
        self._arm_controls()
        goal, speed, force, _ = self._finger_goal
        step = speed / 2 * self.model.opt.timestep
        self._finger_pos += float(np.clip(goal - self._finger_pos, -step, step))
        self.data.ctrl[self._finger_act] = self._finger_pos
        self.model.actuator_forcerange[self._finger_act] = (-force, force)

    # -- force reflex ----------------------------------------------------------------------
    _reflex: float | None = None
    _reflex_period, _reflex_peak, _reflex_tripped = 0.0, 0.0, False

    def _set_force_reflex(self, limit: float) -> None:
        self._reflex, self._reflex_period, self._reflex_peak, self._reflex_tripped = limit, 0.0, 0.0, False

    def _force_reflex(self) -> ReflexReading:
        return ReflexReading(self._reflex_period, self._reflex_peak, self._reflex_tripped)

    def external_contact_force(self) -> NDArray[np.float64]:
        """The world's contact force (N, world axes) on the robot and, while held, the gear."""
        m, d, cell = self.model, self.data, self.cell
        own = cell.robot_geoms | cell.gear_geoms if self._attached else cell.robot_geoms
        total = np.zeros(3)
        f6 = np.zeros(6)
        for i in range(d.ncon):
            c = d.contact[i]
            a, b = int(c.geom1) in own, int(c.geom2) in own
            if a == b:
                continue
            mujoco.mj_contactForce(m, d, i, f6)
            # the contact frame's rows are its axes (normal first); the force acts on geom2 from geom1
            f = c.frame.reshape(3, 3).T @ f6[:3]
            total += f if b else -f
        return total

    def gear_penetration(self) -> float:
        """The deepest contact (m, >= 0) between the held gear and the platform's parts now."""
        d, cell = self.data, self.cell
        deepest = 0.0
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if (g1 in cell.gear_geoms and g2 in cell.platform_geoms) or (g2 in cell.gear_geoms and g1 in cell.platform_geoms):
                deepest = max(deepest, -float(c.dist))
        return deepest

    def _watch_force(self, limit: float) -> None:
        f = float(np.linalg.norm(self.external_contact_force()))
        self._reflex_period, self._reflex_peak = max(self._reflex_period, f), max(self._reflex_peak, f)
        if f > limit and not self._reflex_tripped:
            self._reflex_tripped = True
            self._q_cmd, self._v_cmd, self._t_cmd = self._joint_state().position, np.zeros(7), self._time

    # -- grasp -----------------------------------------------------------------------------
    def _fingers_touch_gear(self) -> bool:
        d, cell = self.data, self.cell
        touching = set()
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if g1 in cell.gear_geoms and g2 in self._finger_affinity:
                touching.add(self.model.geom_bodyid[g2])
            elif g2 in cell.gear_geoms and g1 in self._finger_affinity:
                touching.add(self.model.geom_bodyid[g1])
        return len(touching) == 2

    def _update_grasp(self) -> None:
        if self._fingers_touch_gear() and float(np.abs(self.data.qvel[self._finger_dof]).sum()) < 5e-3:
            self._attach()

    def _body_pose(self, body: int) -> NDArray[np.float64]:
        X = np.eye(4)
        X[:3, :3] = self.data.xmat[body].reshape(3, 3)
        X[:3, 3] = self.data.xpos[body]
        return X

    def _set_weld(self, X_HG: NDArray[np.float64]) -> None:
        """The weld holds the gear at ``X_HG`` in the hand (relpose: body2 in body1's frame)."""
        eq = self.model.eq_data[self._weld]
        eq[0:3] = 0.0  # anchor: the gear's frame origin
        eq[3:6] = X_HG[:3, 3]
        eq[6:10] = quat_wxyz(X_HG[:3, :3])
        eq[10] = WELD_TORQUESCALE

    def _attach(self) -> None:
        mujoco.mj_kinematics(self.model, self.data)
        X_HG = np.linalg.inv(self._body_pose(self._hand)) @ self.cell_truth.gear_pose()
        self._X_HG = X_HG
        self._set_weld(X_HG)
        self.data.eq_active[self._weld] = 1
        self._attached = True
        self._finger_pos = float(np.mean(self.data.qpos[self._finger_qpos]))
        self._finger_goal = (self._finger_pos, 0.1, self._finger_goal[2], True)
        for g, aff in self._finger_affinity.items():
            self.model.geom_conaffinity[g] = aff & ~GEAR

    def _release(self) -> None:
        if self._attached:
            self.data.eq_active[self._weld] = 0
            self._attached = False
            for g, aff in self._finger_affinity.items():
                self.model.geom_conaffinity[g] = aff

    def _grasp_pose(self) -> NDArray[np.float64] | None:
        return self._X_HG.copy() if self._attached else None

    def _shift_grasp(self, d_H: NDArray[np.float64]) -> None:
        if not self._attached:
            return
        self._X_HG = self._X_HG.copy()
        self._X_HG[:3, 3] += d_H
        self._set_weld(self._X_HG)

    # -- snapshots --------------------------------------------------------------------------
    _STATE = mujoco.mjtState.mjSTATE_INTEGRATION | mujoco.mjtState.mjSTATE_WARMSTART
    _FIELDS = ("_time", "_q_cmd", "_v_cmd", "_t_cmd", "_finger_goal", "_finger_pos", "_attached", "_X_HG",
               "_reflex", "_reflex_period", "_reflex_peak", "_reflex_tripped")

    def _save_state(self) -> dict[str, Any]:
        m, d = self.model, self.data
        state = np.zeros(mujoco.mj_stateSize(m, self._STATE))
        mujoco.mj_getState(m, d, state, self._STATE)
        snap: dict[str, Any] = {k: getattr(self, k) for k in self._FIELDS}
        snap = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in snap.items()}
        snap.update(_mj=state, _eq=m.eq_data.copy(), _aff=m.geom_conaffinity.copy(),
                    _frange=m.actuator_forcerange.copy(), _body_pos=m.body_pos.copy(), _body_quat=m.body_quat.copy(),
                    _bias=self.ft.bias)
        return snap

    def _restore_state(self, snap: object) -> None:
        if not isinstance(snap, dict) or "_mj" not in snap:
            raise HardwareError(f"restore_state: {type(snap).__name__} is not a snapshot of a MujocoSystem")
        m, d = self.model, self.data
        mujoco.mj_setState(m, d, snap["_mj"], self._STATE)
        m.eq_data[:] = snap["_eq"]
        m.geom_conaffinity[:] = snap["_aff"]
        m.actuator_forcerange[:] = snap["_frange"]
        m.body_pos[:] = snap["_body_pos"]
        m.body_quat[:] = snap["_body_quat"]
        for k in self._FIELDS:
            v = snap[k]
            setattr(self, k, v.copy() if isinstance(v, np.ndarray) else v)
        self.ft._bias_f, self.ft._bias_t = (b.copy() for b in snap["_bias"])
        mujoco.mj_forward(m, d)

    # -- sensing ------------------------------------------------------------------------------
    def _joint_state(self) -> JointState:
        d = self.data
        return JointState(d.qpos[self._arm_qpos].copy(), d.qvel[self._arm_dof].copy(), self._time)

    def hand_pose(self) -> NDArray[np.float64]:
        return self._body_pose(self._hand)

    # -- rendering ----------------------------------------------------------------------------
    def _renderer(self, height: int, width: int) -> mujoco.Renderer:
        key = (height, width)
        if key not in self._renderers:
            if width > self.model.vis.global_.offwidth or height > self.model.vis.global_.offheight:
                raise HardwareError(f"render: {width} x {height} px is larger than the offscreen buffer "
                                    f"({self.model.vis.global_.offwidth} x {self.model.vis.global_.offheight})")
            self._renderers[key] = mujoco.Renderer(self.model, height, width)
        return self._renderers[key]

    def _render(self, X_WC: NDArray[np.float64], K: CameraIntrinsics, segmentation: bool, light: Light | None,
                ) -> tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.int32] | None]:
        m, d = self.model, self.data
        t0 = time.perf_counter()
        c = self._cam
        # pinhole intrinsics in pixel units: the sensor is W x H "units", one per pixel; MuJoCo's
        # principal point is the offset of the optical axis from the sensor's centre (y up)
        m.cam_sensorsize[c] = (K.width, K.height)
        m.cam_resolution[c] = (K.width, K.height)
        m.cam_intrinsic[c] = (K.fx, K.fy, K.width / 2 - K.cx, K.height / 2 - K.cy)
        m.vis.map.znear, m.vis.map.zfar = K.near, K.far
        d.cam_xpos[c] = X_WC[:3, 3]
        d.cam_xmat[c] = (X_WC[:3, :3] @ np.diag([1.0, -1.0, -1.0])).reshape(9)  # MuJoCo's camera looks along -z, y up
        li = light or self.cfg.scene.look.light()
        dvec = np.array(li.direction, dtype=float)
        d.light_xdir[self._light] = -dvec / np.linalg.norm(dvec)
        m.light_ambient[self._light] = (li.ambient,) * 3
        m.light_diffuse[self._light] = (li.diffuse,) * 3
        m.light_specular[self._light] = (li.specular,) * 3
        r = self._renderer(K.height, K.width)
        opt = mujoco.MjvOption()
        opt.geomgroup[:] = 0
        opt.geomgroup[0] = 1
        r.update_scene(d, camera=c, scene_option=opt)
        rgb = np.ascontiguousarray(r.render())
        r.enable_depth_rendering()
        r.update_scene(d, camera=c, scene_option=opt)
        depth = np.asarray(r.render(), dtype=np.float32).copy()
        r.disable_depth_rendering()
        depth[(depth >= K.far * 0.999) | (depth < K.near)] = 0.0
        seg = None
        if segmentation:
            r.enable_segmentation_rendering()
            r.update_scene(d, camera=c, scene_option=opt)
            s = r.render()
            r.disable_segmentation_rendering()
            seg = np.where(s[:, :, 1] == int(mujoco.mjtObj.mjOBJ_GEOM), s[:, :, 0], -1).astype(np.int32)
        self.wall["render_s"] += time.perf_counter() - t0
        self.wall["frames"] += 1
        return rgb, depth, seg

    def _platform_mask(self, segmentation: NDArray[np.int32]) -> NDArray[np.bool_]:
        return np.isin(segmentation, np.fromiter(self.cell.platform_geoms, dtype=np.int32))

    # -- staging --------------------------------------------------------------------------------
    def _set_arm(self, q: NDArray[np.float64]) -> None:
        if q.shape != (7,):
            raise HardwareError(f"set_arm: expected 7 joint angles, got shape {q.shape}")
        self.data.qpos[self._arm_qpos] = q
        self.data.qvel[self._arm_dof] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def _place_held_part(self, X_WT: NDArray[np.float64]) -> None:
        c, s = math.cos(self.cfg.scene.tray.gear_yaw), math.sin(self.cfg.scene.tray.gear_yaw)
        R = X_WT[:3, :3] @ np.diag([1.0, -1.0, -1.0]) @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        q = self.data.qpos
        q[self._gear_qpos:self._gear_qpos + 3] = X_WT[:3, 3]
        q[self._gear_qpos + 3:self._gear_qpos + 7] = quat_wxyz(R)
        self.data.qvel[self._gear_dof:self._gear_dof + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def _platform_geometry(self) -> PlatformGeometry:
        plat = self.cfg.scene.platform
        return PlatformGeometry(size=plat.size, centre=plat.centre, yaw=plat.yaw)

    def _place_platform(self, X_WP: NDArray[np.float64] | None) -> None:
        b = self._platform_body
        if X_WP is None:
            self.model.body_pos[b] = PARKED
        else:
            self.model.body_pos[b] = X_WP[:3, 3]
            self.model.body_quat[b] = quat_wxyz(X_WP[:3, :3])
        mujoco.mj_forward(self.model, self.data)

    def _wall_times(self) -> dict[str, float]:
        return self.wall

    # -- imperfections --------------------------------------------------------------------------
    def _redraw(self, seed: int | Sequence[int]) -> None:
        if self.world != "realistic":
            return
        rng = np.random.default_rng(seed)
        self._wrist_camera.set_cell_mount(draw_mount(self.cfg.realism, rng))
        self._wrist_camera.seed_noise(int(rng.integers(2**63)))
        self._wrist_ft.seed_noise(int(rng.integers(2**63)))

    def imperfections(self) -> dict[str, Any]:
        X = self._wrist_camera.cell_mount_error()
        angle = float(np.arccos(np.clip((np.trace(X[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)))
        return {"world": self.world, "camera_mount_translation_m": X[:3, 3].round(7).tolist(),
                "camera_mount_rotation_rad": round(angle, 7), "platform_yaw_error_rad": round(self.draw.platform_yaw, 7),
                "peg_offset_error_m": self.draw.peg_offset.round(7).tolist()}


__all__ = ["HIDDEN", "MjBackendConfig", "MjCameraConfig", "MjPandaConfig", "MujocoSystem"]
