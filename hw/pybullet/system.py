"""The pybullet backend: the Franka Panda cell with real contact physics.

- Panda from ``pybullet_data``'s ``franka_panda/panda.urdf`` with its published limits; the
  arm tracks joint position targets (with velocity feed-forward, extrapolated within the
  control period) through pybullet's position motors at the 1 kHz physics rate.
- The gripper closes its two fingers with force; once they squeeze the gear and stop, the
  gear is held by a rigid constraint at the pose it was gripped in (grasp offsets are real)
  and the fingers stop colliding with it (their contacts would only fight the constraint
  inside the solver). Contact stiffness gives proportional forces: about 75 N per mm of
  over-travel on a steel stop (measured), so force-guarded moves must be slow near contact.
- The wrist force/torque sensor and RGB-D camera: :mod:`hw.pybullet.sensors`.
- Simulator capabilities (:mod:`hw.capabilities`): snapshots, moving the held gear, rendering
  from any pose, posing and randomising the scene (:mod:`hw.pybullet.staging`), wall-time
  counters; the ground truth is :class:`hw.pybullet.truth.CellTruth`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pybullet as p
from numpy.typing import NDArray

from hw import panda
from hw.capabilities import (
    CellImperfections,
    DomainRandomisation,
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
from hw.interface import Arm, Gripper, ReturnType, RobotSystem
from hw.pybullet.scene import SceneConfig, build_cell, held_gear_spec, pose_matrix, quat_from_matrix
from hw.pybullet.sensors import CameraConfig, WristCamera, WristFT, render_image
from hw.pybullet.staging import Stage
from hw.pybullet.truth import CellTruth
from hw.pybullet.world import IDEAL_DRAW, RealismConfig, World, built_scene, draw_cell, draw_mount
from hw.readings import CameraIntrinsics, JointLimits, JointState
from taskctl.core.config import positive
from taskctl.core.errors import HardwareError


@dataclass(frozen=True, kw_only=True)
class PandaConfig:
    q_start: tuple[float, ...] = panda.Q_READY  # rad
    position_gain: float = positive(1.0)  # pybullet motor gain (see notes/motion.md)
    velocity_gain: float = positive(1.0)
    finger_force: float = positive(20.0)  # N per finger
    render_robot: bool = False  # draw the arm in camera images (slower; the wrist camera rarely sees it)


@dataclass(frozen=True, kw_only=True)
class BackendConfig:
    gui: bool = False
    control_period: float = positive(0.004)  # s
    camera: CameraConfig = field(default_factory=CameraConfig)
    panda: PandaConfig = field(default_factory=PandaConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    # "realistic": a real cell's residual errors and sensor noise, drawn from the scene seed
    # (hw/pybullet/world.py); "ideal": exact calibration, noiseless sensors
    world: World = "realistic"
    realism: RealismConfig = field(default_factory=RealismConfig)


class PandaArm(Arm):
    joint_names = tuple(f"panda_joint{i + 1}" for i in range(7))

    def __init__(self, system: PybulletSystem, limits: JointLimits) -> None:
        super().__init__(system)
        self.limits = limits
        self._sys = system

    def _read(self) -> JointState:
        return self._sys._joint_state()

    def _command(self, q: NDArray[np.float64], v: NDArray[np.float64]) -> ReturnType:
        # extrapolating q + v t over the period must stay inside the limits too
        dt = self._sys.control_period
        v = np.clip(v, (self.limits.lower - q) / dt, (self.limits.upper - q) / dt)
        self._sys._q_cmd, self._sys._v_cmd, self._sys._v_list = q.copy(), v.copy(), v.tolist()
        self._sys._t_cmd = self._sys._time
        return ReturnType.OK


class PandaGripper(Gripper):
    max_width = 0.08

    def __init__(self, system: PybulletSystem) -> None:
        super().__init__(system)
        self._sys = system

    def _width(self) -> float:
        s = p.getJointStates(self._sys.robot, self._sys.finger_joints, physicsClientId=self._sys.cid)
        return float(s[0][0] + s[1][0])

    def _move(self, width: float, speed: float) -> ReturnType:
        self._sys._release()
        self._sys._finger_goal = (width / 2, speed, self._sys.cfg.panda.finger_force * 3, False)
        return ReturnType.OK

    def _grasp(self, width: float, force: float, speed: float) -> ReturnType:
        self._sys._finger_goal = (width / 2, speed, force, True)
        return ReturnType.OK

    def _is_moving(self) -> bool:
        s = p.getJointStates(self._sys.robot, self._sys.finger_joints, physicsClientId=self._sys.cid)
        return abs(s[0][1]) + abs(s[1][1]) > 1e-3

    def holding(self) -> bool:
        """Whether the grasp constraint holds the gear (the simulator's view)."""
        return self._sys._grasp_cid is not None


class PybulletSystem(RobotSystem, Snapshots, HeldPart, SceneRender, SceneStaging, DomainRandomisation, SimTiming,
                     CellImperfections, ForceReflex):
    """The simulated cell. Build with :func:`hw.registry.create` or directly from a BackendConfig."""

    def __init__(self, cfg: BackendConfig | None = None) -> None:
        cfg = cfg or BackendConfig()
        super().__init__(control_period=cfg.control_period)
        self.cfg = cfg
        self.cid = -1
        self._time = 0.0
        #: bumped whenever pybullet's state may have changed (a physics step, a joint reset, a
        #: restored snapshot): readings taken at the same generation are the same, so the joint
        #: state and the wrist F/T reading are read from pybullet once per generation
        self._gen = 0
        self._js_cache: tuple[int, JointState] | None = None
        #: wall seconds spent in pybullet's physics steps, the force reflex's contact queries and
        #: the renderer, and their counts: where a run's wall time goes (``taskctl bench motion``)
        self.wall: dict[str, float] = {"physics_s": 0.0, "steps": 0, "reflex_s": 0.0, "render_s": 0.0, "frames": 0}
        self.gear_spec = held_gear_spec(cfg.scene.parts)
        self.world = cfg.world
        #: this cell's drawn errors (simulator-side; the controller never reads them)
        self.draw = draw_cell(cfg.realism, cfg.scene.seed) if cfg.world == "realistic" else IDEAL_DRAW
        #: the scene as built: the nominal one moved by the fixture's drawn error
        self.scene = built_scene(cfg.scene, self.draw)
        n = cfg.control_period / cfg.scene.physics.time_step
        if abs(n - round(n)) > 1e-9 or round(n) < 1:
            raise HardwareError(
                f"control_period {cfg.control_period} s is not a whole number of physics steps "
                f"({cfg.scene.physics.time_step} s); choose a multiple"
            )
        self._substeps = int(round(n))

    # -- lifecycle hooks ----------------------------------------------------------------
    def _on_configure(self) -> None:
        cfg = self.cfg
        self.cid = p.connect(p.GUI if cfg.gui else p.DIRECT)
        cid = self.cid
        if cfg.gui:
            p.configureDebugVisualizer(p.COV_ENABLE_GUI, 0, physicsClientId=cid)
        ph = cfg.scene.physics
        p.setTimeStep(ph.time_step, physicsClientId=cid)
        p.setGravity(0, 0, -ph.gravity, physicsClientId=cid)
        p.setPhysicsEngineParameter(numSolverIterations=ph.solver_iterations, deterministicOverlappingPairs=1,
                                    contactBreakingThreshold=ph.contact_breaking_threshold,
                                    contactSlop=ph.contact_slop, physicsClientId=cid)
        flags = p.URDF_ENABLE_CACHED_GRAPHICS_SHAPES
        if not (cfg.panda.render_robot or cfg.gui):
            flags |= p.URDF_IGNORE_VISUAL_SHAPES
        self.robot = p.loadURDF(panda.urdf_path(), (0, 0, 0), useFixedBase=True, flags=flags, physicsClientId=cid)
        index = {p.getJointInfo(self.robot, j, physicsClientId=cid)[1].decode(): j
                 for j in range(p.getNumJoints(self.robot, physicsClientId=cid))}
        #: pybullet joint indices (a link's index is its joint's): the arm, the fingers, the hand
        self.arm_joints = tuple(index[n] for n in panda.ARM_JOINTS)
        self.finger_joints = tuple(index[n] for n in panda.FINGER_JOINTS)
        self.hand_link = index[panda.HAND_JOINT]
        limits = panda.limits()
        q0 = np.array(cfg.panda.q_start, dtype=float)
        if q0.shape != (7,):
            raise HardwareError(f"panda.q_start: expected 7 joint angles, got {len(q0)}")
        for j, q in zip(self.arm_joints, q0, strict=True):
            p.resetJointState(self.robot, j, q, physicsClientId=cid)
        for j in self.finger_joints:
            p.resetJointState(self.robot, j, 0.04, physicsClientId=cid)
            p.changeDynamics(self.robot, j, lateralFriction=1.0, physicsClientId=cid)
        p.enableJointForceTorqueSensor(self.robot, self.hand_link, True, physicsClientId=cid)
        self.cell = build_cell(cid, self.scene)
        self._q_cmd, self._v_cmd, self._t_cmd = q0.copy(), np.zeros(7), 0.0
        self._v_list = [0.0] * 7
        self._effort = limits.effort.tolist()
        self._kp = [cfg.panda.position_gain] * 7
        self._kd = [cfg.panda.velocity_gain] * 7
        self._finger_force = -1.0
        self._finger_goal: tuple[float, float, float, bool] = (0.04, 0.1, 60.0, False)
        self._finger_pos = 0.04
        self._grasp_cid: int | None = None
        self._X_HG = np.eye(4)  # gear in hand at grasp
        self.arm = PandaArm(self, limits)
        self.gripper = PandaGripper(self)
        self.ft = self._wrist_ft = WristFT(self)
        self.camera = self._wrist_camera = WristCamera(self, cfg.camera)
        self.cell_truth = CellTruth(self)
        self.truth = self.cell_truth
        self._apply_motors()
        # let the gear settle on the tray, then let it sleep until the fingers touch it
        for _ in range(200):
            p.stepSimulation(physicsClientId=cid)
        p.changeDynamics(self.cell.gear, -1, activationState=p.ACTIVATION_STATE_SLEEP, physicsClientId=cid)
        self._time = 0.0
        self._gen += 1
        self._stage = Stage(cid, self.cell, self.scene, self.gear_spec)

    def _on_deactivate(self) -> None:
        self._q_cmd, self._v_cmd, self._v_list = self._joint_state().position, np.zeros(7), [0.0] * 7
        self._t_cmd = self._time

    def _on_cleanup(self) -> None:
        self._disconnect()

    def _on_shutdown(self) -> None:
        self._disconnect()

    def _disconnect(self) -> None:
        if self.cid >= 0:
            try:
                p.disconnect(physicsClientId=self.cid)
            except p.error:
                pass
            self.cid = -1

    # -- control cycle ---------------------------------------------------------------------
    def _now(self) -> float:
        return self._time

    def _step(self) -> ReturnType:
        dt = self.cfg.scene.physics.time_step
        t0 = time.perf_counter()
        reflex = 0.0  # s of wall time in the reflex's contact queries
        self._reflex_period = 0.0
        for _ in range(self._substeps):
            self._apply_motors()
            p.stepSimulation(physicsClientId=self.cid)
            self._time += dt
            self._gen += 1
            self._update_grasp()
            if self._reflex is not None:
                r0 = time.perf_counter()
                self._watch_force(self._reflex)
                reflex += time.perf_counter() - r0
        self.wall["physics_s"] += time.perf_counter() - t0 - reflex
        self.wall["reflex_s"] += reflex
        self.wall["steps"] += self._substeps
        if self._wrist_camera.streaming:
            self._wrist_camera.stream_tick()
        return ReturnType.OK

    # -- force reflex (hw.capabilities.ForceReflex): read-only until it trips ---------------
    _reflex: float | None = None  # N, the limit
    _reflex_period, _reflex_peak, _reflex_tripped = 0.0, 0.0, False

    def _set_force_reflex(self, limit: float) -> None:
        self._reflex, self._reflex_period, self._reflex_peak, self._reflex_tripped = limit, 0.0, 0.0, False

    def _force_reflex(self) -> ReflexReading:
        return ReflexReading(self._reflex_period, self._reflex_peak, self._reflex_tripped)

    def _watch_force(self, limit: float) -> None:
        """The world's contact force on the arm and the held gear (normal and friction), against ``limit``."""
        own = (self.robot, self.cell.gear) if self._grasp_cid is not None else (self.robot,)
        # summed in plain floats, in numpy's order (n f_n + d1 f_1) + d2 f_2 per axis: the same
        # bits as numpy's vector sum, without its per-contact overhead (this runs every physics step)
        fx = fy = fz = 0.0
        touching = False
        for body in own:
            for c in p.getContactPoints(bodyA=body, physicsClientId=self.cid):
                if c[2] not in own:  # (bodyB, ..., normal on B, distance, normal force, friction 1, dir 1, 2, dir 2)
                    fn, n, f1, d1, f2, d2 = c[9], c[7], c[10], c[11], c[12], c[13]
                    fx += fn * n[0] + f1 * d1[0] + f2 * d2[0]
                    fy += fn * n[1] + f1 * d1[1] + f2 * d2[1]
                    fz += fn * n[2] + f1 * d1[2] + f2 * d2[2]
                    touching = True
        if touching:  # np.linalg.norm's own sum for a vector (dot, then sqrt), without its dispatch
            v = np.array((fx, fy, fz))
            f = math.sqrt(float(v.dot(v)))
        else:
            f = 0.0
        self._reflex_period, self._reflex_peak = max(self._reflex_period, f), max(self._reflex_peak, f)
        if f > limit and not self._reflex_tripped:  # hold here, not at the end of the control period
            self._reflex_tripped = True
            self._q_cmd, self._v_cmd, self._v_list = self._joint_state().position, np.zeros(7), [0.0] * 7
            self._t_cmd = self._time

    def _apply_motors(self) -> None:
        """Joint references for this physics step: the command extrapolated by its velocity."""
        t = min(self._time - self._t_cmd, self.control_period)
        q_ref = self._q_cmd + self._v_cmd * t  # within limits: Arm.command checked the target
        p.setJointMotorControlArray(
            self.robot, self.arm_joints, p.POSITION_CONTROL, targetPositions=q_ref.tolist(),
            targetVelocities=self._v_list, forces=self._effort, positionGains=self._kp,
            velocityGains=self._kd, physicsClientId=self.cid,
        )
        goal, speed, force, _ = self._finger_goal
        if self._finger_pos != goal or self._finger_force != force:
            # the fingers move towards the goal at the commanded speed (a rate-limited target)
            step = speed / 2 * self.cfg.scene.physics.time_step
            self._finger_pos += float(np.clip(goal - self._finger_pos, -step, step))
            self._finger_force = force
            p.setJointMotorControlArray(self.robot, self.finger_joints, p.POSITION_CONTROL,
                                        targetPositions=[self._finger_pos] * 2, forces=[force] * 2,
                                        positionGains=[0.2] * 2, physicsClientId=self.cid)

    # -- grasp -----------------------------------------------------------------------------
    def _fingers_touch_gear(self) -> bool:
        g = self.cell.gear
        return all(
            len(p.getContactPoints(self.robot, g, linkIndexA=j, physicsClientId=self.cid)) > 0 for j in self.finger_joints
        )

    def _update_grasp(self) -> None:
        """Attach the gear once a grasp command's fingers have closed on it and stopped."""
        if self._grasp_cid is not None or not self._finger_goal[3] or not self._fingers_touch_gear():
            return
        s = p.getJointStates(self.robot, self.finger_joints, physicsClientId=self.cid)
        if abs(s[0][1]) + abs(s[1][1]) < 5e-3:
            self._attach()

    def _hand_com_pose(self) -> NDArray[np.float64]:
        ls = p.getLinkState(self.robot, self.hand_link, computeForwardKinematics=True, physicsClientId=self.cid)
        return pose_matrix(ls[0], ls[1])

    def _attach(self) -> None:
        X_WHc = self._hand_com_pose()
        pos, quat = p.getBasePositionAndOrientation(self.cell.gear, physicsClientId=self.cid)
        self._X_HcGc = np.linalg.inv(X_WHc) @ pose_matrix(pos, quat)
        self._X_HG = np.linalg.inv(self.hand_pose()) @ self.cell_truth.gear_pose()
        self._grasp_cid = p.createConstraint(
            self.cell.gear, -1, self.robot, self.hand_link, p.JOINT_FIXED, (0, 0, 0),
            parentFramePosition=(0, 0, 0), childFramePosition=self._X_HcGc[:3, 3].tolist(),
            parentFrameOrientation=(0, 0, 0, 1), childFrameOrientation=quat_from_matrix(self._X_HcGc[:3, :3]),
            physicsClientId=self.cid,
        )
        p.changeConstraint(self._grasp_cid, maxForce=500, physicsClientId=self.cid)
        st = p.getJointStates(self.robot, self.finger_joints, physicsClientId=self.cid)
        self._finger_pos = float(np.mean([st[0][0], st[1][0]]))
        self._finger_goal = (self._finger_pos, 0.1, self._finger_goal[2], True)
        # The constraint now carries the gear: finger contacts would only fight it inside the
        # solver (noise in the wrist reading), so the fingers stop colliding with the gear.
        for j in self.finger_joints:
            p.setCollisionFilterPair(self.robot, self.cell.gear, j, -1, 0, physicsClientId=self.cid)

    def _set_grasp_frame(self, X_HcGc: NDArray[np.float64]) -> None:
        assert self._grasp_cid is not None
        p.changeConstraint(self._grasp_cid, jointChildPivot=X_HcGc[:3, 3].tolist(),
                           jointChildFrameOrientation=quat_from_matrix(X_HcGc[:3, :3]), maxForce=500,
                           physicsClientId=self.cid)

    def _shift_grasp(self, d_H: NDArray[np.float64]) -> None:
        if self._grasp_cid is None:
            return
        R_HcH = self._hand_com_pose()[:3, :3].T @ self.hand_pose()[:3, :3]
        self._X_HcGc = self._X_HcGc.copy()
        self._X_HcGc[:3, 3] += R_HcH @ d_H
        self._X_HG = self._X_HG.copy()
        self._X_HG[:3, 3] += d_H
        self._set_grasp_frame(self._X_HcGc)

    def _grasp_pose(self) -> NDArray[np.float64] | None:
        return None if self._grasp_cid is None else self._X_HG.copy()

    def _release(self) -> None:
        if self._grasp_cid is not None:
            p.removeConstraint(self._grasp_cid, physicsClientId=self.cid)
            self._grasp_cid = None
            for j in self.finger_joints:
                p.setCollisionFilterPair(self.robot, self.cell.gear, j, -1, 1, physicsClientId=self.cid)

    # -- simulation snapshots (evaluation: every trial starts from the same state) ---------------
    _SNAPSHOT_FIELDS = ("_time", "_q_cmd", "_v_cmd", "_v_list", "_t_cmd", "_finger_goal", "_finger_pos",
                        "_finger_force", "_grasp_cid", "_X_HcGc", "_X_HG")

    def _save_state(self) -> dict[str, Any]:
        """The physics and the backend's own state (same bodies and constraints assumed)."""
        snap = {k: getattr(self, k, None) for k in self._SNAPSHOT_FIELDS}
        snap = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in snap.items()}
        snap["_bullet"] = p.saveState(physicsClientId=self.cid)
        snap["_bias"] = self.ft.bias
        return snap

    def _restore_state(self, snap: object) -> None:
        if not isinstance(snap, dict) or "_bullet" not in snap:
            raise HardwareError(f"restore_state: {type(snap).__name__} is not a snapshot of a PybulletSystem")
        if (snap["_grasp_cid"] is None) != (self._grasp_cid is None):
            raise HardwareError("restore_state: the grasp constraint differs from the snapshot's")
        p.restoreState(snap["_bullet"], physicsClientId=self.cid)
        self._gen += 1
        for k in self._SNAPSHOT_FIELDS:
            v = snap[k]
            setattr(self, k, v.copy() if isinstance(v, np.ndarray) else v)
        self.ft._bias_f, self.ft._bias_t = (b.copy() for b in snap["_bias"])
        self._wrist_camera.restart_stream()

    # -- sensing -------------------------------------------------------------------------
    def _joint_state(self) -> JointState:
        """The arm's joints, read from pybullet once per state generation (each caller gets its own arrays)."""
        c = self._js_cache
        if c is None or c[0] != self._gen:
            s = p.getJointStates(self.robot, self.arm_joints, physicsClientId=self.cid)
            c = self._js_cache = (self._gen, JointState(np.array([x[0] for x in s]), np.array([x[1] for x in s]),
                                                        self._time))
        js = c[1]
        return JointState(js.position.copy(), js.velocity.copy(), js.stamp)

    def hand_pose(self) -> NDArray[np.float64]:
        ls = p.getLinkState(self.robot, self.hand_link, computeForwardKinematics=True, physicsClientId=self.cid)
        return pose_matrix(ls[4], ls[5])

    # -- capabilities: rendering, staging, randomisation, timing ------------------------------
    def _render(self, X_WC: NDArray[np.float64], K: CameraIntrinsics, segmentation: bool, light: Light | None,
                ) -> tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.int32] | None]:
        return render_image(self.cid, X_WC, K, light or self.cfg.scene.look.light(), segmentation, self.wall)

    def _platform_mask(self, segmentation: NDArray[np.int32]) -> NDArray[np.bool_]:
        return np.isin(segmentation, self.cell.platform_bodies)

    def _set_arm(self, q: NDArray[np.float64]) -> None:
        if q.shape != (len(self.arm_joints),):
            raise HardwareError(f"set_arm: expected {len(self.arm_joints)} joint angles, got shape {q.shape}")
        for j, v in zip(self.arm_joints, q, strict=True):
            p.resetJointState(self.robot, j, float(v), physicsClientId=self.cid)
        self._gen += 1

    def _place_held_part(self, X_WT: NDArray[np.float64]) -> None:
        self._stage.place_held_part(X_WT)

    def _platform_geometry(self) -> PlatformGeometry:
        plat = self.cfg.scene.platform
        return PlatformGeometry(size=plat.size, centre=plat.centre, yaw=plat.yaw)

    def _place_platform(self, X_WP: NDArray[np.float64] | None) -> None:
        self._stage.place_platform(X_WP)

    def _prepare_randomisation(self, rng: np.random.Generator, textures: int) -> None:
        self._stage.prepare(rng, textures)

    def _scatter_distractors(self, rng: np.random.Generator, X_WC: NDArray[np.float64], K: CameraIntrinsics,
                             X_WP: NDArray[np.float64] | None, max_count: int) -> None:
        self._stage.scatter_distractors(rng, X_WC, K, X_WP, max_count)

    def _randomise_look(self, rng: np.random.Generator, nominal: bool) -> Light:
        return self._stage.randomise_look(rng, nominal)

    def _wall_times(self) -> dict[str, float]:
        return self.wall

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
