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
- The wrist F/T is a ``force`` and a ``torque`` sensor at a site at the hand's inertial origin
  (the point pybullet's hand-joint reaction is reported at), re-expressed as the wrench the
  environment applies to the tool in world-aligned axes (``frame = "hand_world_aligned"``).
- The wrist RGB-D camera renders offscreen with ``mujoco.Renderer`` (EGL) at the pybullet
  camera's intrinsics (D415, 320 x 240 by default); depth from the depth buffer.

Modules: the settings (:mod:`hw.mujoco.settings`), the compiled model (:mod:`hw.mujoco.build`),
the devices and the ground truth (:mod:`hw.mujoco.devices`), the system and its control cycle
(here).

Capabilities (:mod:`hw.capabilities`): snapshots, the held part, rendering from any pose with
segmentation, scene staging, the force reflex, wall-time counters, the cell's imperfections;
the camera's true mount and seeded noise. Not advertised: domain randomisation (the
synthetic-image generator's scene edits are pybullet's).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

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
    SimTiming,
    Snapshots,
)
from hw.cell.scene import held_gear_spec
from hw.cell.world import (
    IDEAL_DRAW,
    built_scene,
    draw_cell,
    draw_mount,
)
from hw.interface import ReturnType, RobotSystem
from hw.mujoco.build import build_model
from hw.mujoco.devices import MjArm, MjGripper, MjTruth, MjWristCamera, MjWristFT
from hw.mujoco.model import (
    FINGER,
    GEAR,
    HIDDEN,
    STATIC,
    MjCell,
    quat_wxyz,
)
from hw.mujoco.settings import (
    ENUMS,
    PARKED,
    WELD_TORQUESCALE,
    MjBackendConfig,
    MjCameraConfig,
    MjPandaConfig,
    mj_enum,
)
from hw.readings import CameraIntrinsics, JointState
from taskctl.core.errors import ConfigError, HardwareError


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
        for key in ENUMS:  # a misspelt solver name: one line now, not at configure
            mj_enum(key, getattr(ph, key))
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


__all__ = ["HIDDEN", "MjArm", "MjBackendConfig", "MjCameraConfig", "MjGripper", "MjPandaConfig", "MjTruth",
           "MjWristCamera", "MjWristFT", "MujocoSystem", "build_model"]
