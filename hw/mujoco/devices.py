"""The MuJoCo cell's devices: the arm's servos, the gripper, the wrist F/T and RGB-D camera, the ground truth."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import mujoco
import numpy as np
from numpy.typing import NDArray

from hw import panda
from hw.capabilities import (
    SeededNoise,
    TrueMount,
)
from hw.cell.camera import lens_intrinsics, lens_mount
from hw.cell.truth import CellGroundTruth
from hw.cell.world import FtNoise, gaussian_noise, noisy_depth, noisy_rgb
from hw.interface import Arm, ForceTorqueSensor, Gripper, ReturnType, RGBDCamera
from hw.mujoco.model import MjCell
from hw.mujoco.settings import MjCameraConfig
from hw.readings import JointLimits, JointState, RGBDFrame, Wrench

if TYPE_CHECKING:  # the system owns its devices; only the type is needed here
    from hw.mujoco.system import MujocoSystem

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
        self.intrinsics = lens_intrinsics(cfg, pixel_offset=(0.5, 0.5))  # OpenGL samples pixel centres (measured)
        self.X_HC = lens_mount(cfg)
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
        rgb, depth = gaussian_noise(rgb, depth, self.cfg.rgb_noise, self.cfg.depth_noise, self._rng)
        return RGBDFrame(rgb=rgb, depth=depth, intrinsics=K, stamp=self._sys._time, X_WC=X_WC)

    def _capture(self) -> RGBDFrame | None:
        return self._capture_at(None)


class MjTruth(CellGroundTruth):
    """The held gear and the peg as the simulator knows them (world frame W, metres)."""

    def __init__(self, system: MujocoSystem) -> None:
        super().__init__(system)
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
