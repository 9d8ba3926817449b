"""A kinematic Panda cell: no dynamics, no physics engine, an analytic contact model.

What makes it genuinely different from the pybullet backend (and fast: a control period
costs one forward-kinematics call):

- **Arm**: the 7 Panda joints follow the commands exactly. After ``step()`` the joint
  position is the commanded one advanced by its velocity feed-forward over the period
  (``q + v dt``, clipped to the limits) and the joint velocity is the commanded one.
- **Gripper**: the finger width moves towards the goal at the commanded speed; a grasp
  closes until ``object_width`` (a part in the fingers, when the tool is at the tray) or
  the commanded width.
- **F/T sensor**: the hand's weight plus a spring contact between the tool (the held part's
  bottom face: an annulus from ``bore_radius`` to ``tool_radius`` about the tool axis,
  ``tool_offset`` below the flange) and the cell's surfaces: the bench plane, the platform
  top, the peg top disc (the bore passes over it when the peg fits inside) and the mounted
  gear's tooth top disc. ``fz = stiffness x penetration``; frame ``hand_world_aligned``
  (the force the environment applies to the tool, world axes), as the pybullet backend.
- **Camera**: a renderer-free frame: a flat two-tone image (bench, platform) and the depth
  of the planes the rays meet (the bench, the platform top), at D415-like intrinsics, from
  the camera's true mount (:class:`~hw.capabilities.TrueMount`: a calibration error).
- **Snapshots** (:class:`~hw.capabilities.Snapshots`): the joint, gripper and clock state and
  the F/T bias, saved and restored.

No ground truth of the assembly (``truth is None``): the gear is not simulated.
Frames: W on the bench top (z up), H the ``panda_hand`` flange, C the optical frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from hw import panda
from hw.capabilities import Snapshots, TrueMount
from hw.interface import Arm, ForceTorqueSensor, Gripper, ReturnType, RGBDCamera, RobotSystem
from hw.readings import CameraIntrinsics, JointLimits, JointState, RGBDFrame, Wrench
from taskctl.core.config import nonnegative, positive
from taskctl.core.errors import HardwareError


@dataclass(frozen=True, kw_only=True)
class CellConfig:
    """The analytic cell (``backend.scene``; m, W): the pybullet scene's layout at its nominal pose."""

    seed: int = 0  # the run's seed (the run sets it); this cell draws nothing at random

    platform_centre: tuple[float, float] = (0.55, 0.10)
    platform_size: tuple[float, float] = (0.12, 0.09)  # m, x/y
    platform_top: float = positive(0.02)  # m above the bench
    peg_offset: tuple[float, float] = (-0.025, 0.0)  # m, peg axis from the platform centre
    peg_height: float = positive(0.016)  # m above the platform top
    peg_radius: float = positive(4.85e-3)
    mounted_offset: tuple[float, float] = (0.005, 0.0)  # m, mounted gear axis from the platform centre
    mounted_radius: float = positive(0.021)  # m, its tip radius
    teeth_top: float = positive(0.032)  # m, its tooth top above the bench (4 mm below the peg top)
    tray: tuple[float, float, float] = (0.40, -0.30, 0.06)  # m, the part's bottom-face centre on the tray
    stiffness: float = positive(20000.0)  # N/m of penetration


@dataclass(frozen=True, kw_only=True)
class KinematicCameraConfig:
    width: int = positive(320)
    height: int = positive(240)
    fx: float = positive(307.5)  # px at width x height
    fy: float = positive(307.5)
    mount_xyz: tuple[float, float, float] = (0.065, 0.0, 0.03)  # m, optical centre in the hand frame
    near: float = positive(0.05)
    far: float = positive(2.0)


@dataclass(frozen=True, kw_only=True)
class KinematicConfig:
    control_period: float = positive(0.004)  # s
    q_start: tuple[float, ...] = panda.Q_READY  # rad
    tool_offset: float = positive(0.1159)  # m, flange to the tool's contact face along hand z
    tool_radius: float = positive(0.011)  # m, outer radius of the contact face (the gear's tip)
    bore_radius: float = nonnegative(0.005)  # m, inner radius (the gear's bore)
    hand_weight: float = positive(9.9)  # N the hanging hand reads in free air
    object_width: float = positive(0.022)  # m, the part the fingers close on at the tray
    camera: KinematicCameraConfig = field(default_factory=KinematicCameraConfig)
    scene: CellConfig = field(default_factory=CellConfig)


class KinematicArm(Arm):
    joint_names = tuple(f"panda_joint{i + 1}" for i in range(7))

    def __init__(self, system: KinematicSystem, limits: JointLimits) -> None:
        super().__init__(system)
        self.limits = limits
        self._sys = system

    def _read(self) -> JointState:
        s = self._sys
        return JointState(s._q.copy(), s._v.copy(), s._time)

    def _command(self, q: NDArray[np.float64], v: NDArray[np.float64]) -> ReturnType:
        self._sys._q_cmd, self._sys._v_cmd = q.copy(), v.copy()
        return ReturnType.OK


class KinematicGripper(Gripper):
    max_width = 0.08

    def __init__(self, system: KinematicSystem) -> None:
        super().__init__(system)
        self._sys = system

    def _width(self) -> float:
        return self._sys._width

    def _move(self, width: float, speed: float) -> ReturnType:
        self._sys._grip_goal, self._sys._grip_speed = width, speed
        return ReturnType.OK

    def _grasp(self, width: float, force: float, speed: float) -> ReturnType:
        goal = width
        if self._sys.tool_near_tray():
            goal = max(width, self._sys.cfg.object_width)
        self._sys._grip_goal, self._sys._grip_speed = goal, speed
        return ReturnType.OK

    def _is_moving(self) -> bool:
        return abs(self._sys._width - self._sys._grip_goal) > 1e-6


class ContactFT(ForceTorqueSensor):
    frame = "hand_world_aligned"

    def __init__(self, system: KinematicSystem) -> None:
        super().__init__(system)
        self._sys = system

    def _read_raw(self) -> Wrench:
        fz = self._sys.contact_force()
        return Wrench(np.array([0.0, 0.0, fz - self._sys.cfg.hand_weight]), np.zeros(3), self.frame,
                      self._sys._time)


class PlanarCamera(RGBDCamera, TrueMount):
    """Renderer-free frames: each pixel's ray meets the bench plane or the platform top."""

    def __init__(self, system: KinematicSystem, cfg: KinematicCameraConfig) -> None:
        super().__init__(system)
        self._sys = system
        self.intrinsics = CameraIntrinsics(cfg.width, cfg.height, cfg.fx, cfg.fy, cfg.width / 2, cfg.height / 2,
                                           cfg.near, cfg.far)
        X = np.eye(4)
        X[:3, 3] = cfg.mount_xyz
        self.X_HC = X
        u, v = np.meshgrid(np.arange(cfg.width) + 0.5, np.arange(cfg.height) + 0.5)
        self._rays = np.stack([(u - cfg.width / 2) / cfg.fx, (v - cfg.height / 2) / cfg.fy,
                               np.ones_like(u)], axis=-1)  # (H, W, 3), z = 1: depth = ray parameter

    def _capture(self) -> RGBDFrame | None:
        X_WC = self._sys.hand_pose() @ self.render_mount()
        rgb, depth = self._sys.render(X_WC, self._rays, self.intrinsics)
        return RGBDFrame(rgb=rgb, depth=depth, intrinsics=self.intrinsics, stamp=self._sys._time, X_WC=X_WC)


class _HandFK:
    """The hand's pose in W (base at the origin) from the 7 arm angles, with Pinocchio.

    The backend's own forward model of its robot (as a simulator has one); the controller's
    kinematics live above the adapter, in :mod:`taskctl.motion`.
    """

    def __init__(self) -> None:
        full = pin.buildModelFromUrdf(panda.urdf_path())
        locked = [full.getJointId(name) for name in panda.FINGER_JOINTS]
        self._model = pin.buildReducedModel(full, locked, pin.neutral(full))
        self._data = self._model.createData()
        self._frame = self._model.getFrameId(panda.HAND_LINK)

    def __call__(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        pin.framesForwardKinematics(self._model, self._data, np.asarray(q, dtype=float))
        return np.asarray(self._data.oMf[self._frame].homogeneous, dtype=np.float64)


@dataclass(frozen=True)
class _Snapshot:
    """The whole state of a kinematic cell (arrays copied)."""

    q: NDArray[np.float64]
    v: NDArray[np.float64]
    q_cmd: NDArray[np.float64]
    v_cmd: NDArray[np.float64]
    gripper: tuple[float, float, float]  # m, m, m/s: width, goal, speed
    time: float
    bias: tuple[NDArray[np.float64], NDArray[np.float64]]


class KinematicSystem(RobotSystem, Snapshots):
    """The kinematic cell; build with :func:`hw.registry.create` (``type: kinematic``) or directly."""

    def __init__(self, cfg: KinematicConfig | None = None) -> None:
        cfg = cfg or KinematicConfig()
        super().__init__(control_period=cfg.control_period)
        self.cfg = cfg
        self._time = 0.0

    # -- lifecycle hooks ----------------------------------------------------------------
    def _on_configure(self) -> None:
        q0 = np.asarray(self.cfg.q_start, dtype=float)
        if q0.shape != (7,):
            raise HardwareError(f"backend.q_start: expected 7 joint angles, got {q0.size}")
        self._fk = _HandFK()
        limits = panda.limits()
        if np.any(q0 < limits.lower) or np.any(q0 > limits.upper):
            raise HardwareError(f"backend.q_start_deg {np.degrees(q0).round(1).tolist()} is outside the joint limits")
        self._q, self._v = q0.copy(), np.zeros(7)
        self._q_cmd, self._v_cmd = q0.copy(), np.zeros(7)
        self._width = self._grip_goal = 0.04
        self._grip_speed = 0.1
        self._time = 0.0
        self.arm = KinematicArm(self, limits)
        self.gripper = KinematicGripper(self)
        self.ft = ContactFT(self)
        self.camera = PlanarCamera(self, self.cfg.camera)
        self.truth = None

    def _on_deactivate(self) -> None:
        self._q_cmd, self._v_cmd, self._v = self._q.copy(), np.zeros(7), np.zeros(7)

    def _save_state(self) -> _Snapshot:
        return _Snapshot(self._q.copy(), self._v.copy(), self._q_cmd.copy(), self._v_cmd.copy(),
                         (self._width, self._grip_goal, self._grip_speed), self._time, self.ft.bias)

    def _restore_state(self, snapshot: object) -> None:
        if not isinstance(snapshot, _Snapshot):
            raise HardwareError(f"restore_state: {type(snapshot).__name__} is not a snapshot of a KinematicSystem")
        s = snapshot
        self._q, self._v, self._q_cmd, self._v_cmd = s.q.copy(), s.v.copy(), s.q_cmd.copy(), s.v_cmd.copy()
        self._width, self._grip_goal, self._grip_speed = s.gripper
        self._time = s.time
        self.ft._bias_f, self.ft._bias_t = (b.copy() for b in s.bias)

    # -- control cycle ---------------------------------------------------------------------
    def _now(self) -> float:
        return self._time

    def _step(self) -> ReturnType:
        dt = self.control_period
        lim = self.arm.limits
        self._q = np.clip(self._q_cmd + self._v_cmd * dt, lim.lower, lim.upper)
        self._v = self._v_cmd.copy()
        self._q_cmd = self._q.copy()  # the feed-forward was spent on this period
        step = self._grip_speed * dt
        self._width += float(np.clip(self._grip_goal - self._width, -step, step))
        self._time += dt
        return ReturnType.OK

    # -- the analytic cell -----------------------------------------------------------------
    def hand_pose(self) -> NDArray[np.float64]:
        return self._fk(self._q)

    def tool_point(self) -> NDArray[np.float64]:
        """The centre of the tool's contact face (W, m)."""
        X = self.hand_pose()
        return X[:3, 3] + X[:3, 2] * self.cfg.tool_offset

    def tool_near_tray(self) -> bool:
        return bool(np.linalg.norm(self.tool_point() - np.asarray(self.cfg.scene.tray)) < 0.005)

    def surface_height(self, xy: NDArray[np.float64]) -> float:
        """Highest surface (m) the tool's contact annulus at axis ``xy`` rests on."""
        c, r_out, r_in = self.cfg.scene, self.cfg.tool_radius, self.cfg.bore_radius
        centre = np.asarray(c.platform_centre)
        h = 0.0
        half = np.asarray(c.platform_size) / 2
        gap = np.maximum(np.abs(xy - centre) - half, 0.0)
        if float(np.hypot(*gap)) < r_out:
            h = c.platform_top
        if float(np.linalg.norm(xy - centre - c.mounted_offset)) < r_out + c.mounted_radius:
            h = max(h, c.teeth_top)
        d = float(np.linalg.norm(xy - centre - c.peg_offset))
        if d - c.peg_radius < r_out and d + c.peg_radius > r_in:  # the peg top meets the annulus
            h = max(h, c.platform_top + c.peg_height)
        return h

    def contact_force(self) -> float:
        """N the cell pushes the tool up with (0 in free air)."""
        p = self.tool_point()
        pen = self.surface_height(p[:2]) - p[2]
        return self.cfg.scene.stiffness * pen if pen > 0 else 0.0

    def render(self, X_WC: NDArray[np.float64], rays: NDArray[np.float64], K: CameraIntrinsics,
               ) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        """A flat image (bench 90, platform 200 grey) and metric depth along the optical axis."""
        c = self.cfg.scene
        R, o = X_WC[:3, :3], X_WC[:3, 3]
        d = rays @ R.T  # (H, W, 3) world directions, scaled so the camera-z component is 1
        with np.errstate(divide="ignore", invalid="ignore"):
            t_plat = (c.platform_top - o[2]) / d[..., 2]
            hit = o + d * t_plat[..., None]
            on_plat = ((np.abs(hit[..., 0] - c.platform_centre[0]) <= c.platform_size[0] / 2)
                       & (np.abs(hit[..., 1] - c.platform_centre[1]) <= c.platform_size[1] / 2) & (t_plat > 0))
            t_bench = (0.0 - o[2]) / d[..., 2]
        t = np.where(on_plat, t_plat, t_bench)
        valid = np.isfinite(t) & (t >= K.near) & (t <= K.far)
        depth = np.where(valid, t, 0.0).astype(np.float32)
        rgb = np.full((*depth.shape, 3), 90, np.uint8)
        rgb[on_plat & valid] = 200
        return rgb, depth
