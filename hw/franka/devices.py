"""The Franka cell's pluggable wrist devices: F/T sources and cameras (``backend.ft``, ``backend.camera``).

F/T (frame ``hand_world_aligned``: world axes, the force the environment applies to the tool,
as every backend reads it; the hanging hand reads minus its weight):

- ``mujoco``: a MuJoCo force/torque sensor at the flange of franky-sim's FR3 (the simulated
  cell). It measures what the flange exerts on the hand; the environment's share is its
  negative (gravity apart, which zeroing removes as on a real sensor).
- ``robot``: the robot's own estimate of the external wrench, ``O_F_ext_hat_K`` (a real cell
  without a wrist sensor; libfranka reports the force the robot applies, so it is negated).
  franky-sim reports it as zero: use ``mujoco`` there.

Cameras (optical frame: z forward, x right, y down; ``X_HC`` in the hand frame):

- ``mujoco``: an offscreen ``mujoco.Renderer`` (``MUJOCO_GL=egl`` where a GPU is present,
  else osmesa) of the scene the simulated robot stands in, from a camera on the hand.
- ``realsense``: an Intel RealSense through ``pyrealsense2`` (optional: ``pip install
  pyrealsense2``), depth aligned to colour, its factory intrinsics.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

from hw.capabilities import TrueMount
from hw.franka import scene as cell
from hw.interface import ForceTorqueSensor, RGBDCamera, RobotSystem
from hw.mujoco.model import quat_wxyz
from hw.readings import CameraIntrinsics, RGBDFrame, Wrench
from taskctl.core.config import positive
from taskctl.core.errors import ConfigError, HardwareError

if TYPE_CHECKING:
    from hw.franka.simserver import SimServer

FtSource = Literal["mujoco", "robot"]
CameraSource = Literal["mujoco", "realsense"]


@dataclass(frozen=True, kw_only=True)
class CameraConfig:
    source: CameraSource = "mujoco"
    width: int = positive(320)
    height: int = positive(240)
    fovy_deg: float = positive(42.64)  # vertical field of view: the D415 colour camera (fy 615 px at 480 px)
    mount_xyz: tuple[float, float, float] = (0.065, 0.0, 0.03)  # m, optical centre in the hand frame
    near: float = positive(0.05)
    far: float = positive(2.0)
    serial: str = ""  # realsense: the device's serial number ("" = the only one attached)


def mount(cfg: CameraConfig) -> NDArray[np.float64]:
    """X_HC: the optical frame at ``mount_xyz``, axes as the hand's (looking along hand z, down)."""
    X = np.eye(4)
    X[:3, 3] = cfg.mount_xyz
    return X


class SimFT(ForceTorqueSensor):
    """The MuJoCo force/torque sensor between franky-sim's flange and hand (mean over the control period)."""

    frame = "hand_world_aligned"

    def __init__(self, system: RobotSystem, server: SimServer, stamp: Callable[[], float]) -> None:
        super().__init__(system)
        self._server, self._stamp = server, stamp

    def _read_raw(self) -> Wrench:
        with self._server.lock:
            w = self._server.ft.mean()
        return Wrench(-w[:3], -w[3:], self.frame, self._stamp())


class RobotEstimateFT(ForceTorqueSensor):
    """The robot's estimated external wrench at its stiffness frame (base axes = world axes here)."""

    frame = "hand_world_aligned"

    def __init__(self, system: RobotSystem, wrench: Callable[[], NDArray[np.float64]],
                 stamp: Callable[[], float]) -> None:
        super().__init__(system)
        self._wrench, self._stamp = wrench, stamp

    def _read_raw(self) -> Wrench:
        w = -np.asarray(self._wrench(), dtype=float)  # libfranka: the robot's force on the environment
        return Wrench(w[:3], w[3:], self.frame, self._stamp())


class SimCamera(RGBDCamera, TrueMount):
    """Offscreen MuJoCo renders from the wrist camera of the simulated cell."""

    def __init__(self, system: RobotSystem, server: SimServer, cfg: CameraConfig, stamp: Callable[[], float],
                 hand_pose: Callable[[], NDArray[np.float64]]) -> None:
        super().__init__(system)
        import mujoco

        self._server, self._stamp, self._hand_pose = server, stamp, hand_pose
        m = server.model
        self._cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, cell.CAMERA)
        if self._cam < 0:
            raise HardwareError("the simulated cell has no wrist camera")
        f = cfg.height / 2 / np.tan(np.radians(cfg.fovy_deg) / 2)
        # MuJoCo's pixel i spans [i, i+1] about the image centre w/2: it sees OpenCV's u = i
        # with the principal point at (w - 1) / 2
        self.intrinsics = CameraIntrinsics(cfg.width, cfg.height, f, f, (cfg.width - 1) / 2, (cfg.height - 1) / 2,
                                           cfg.near, cfg.far)
        self.X_HC = mount(cfg)
        self._scratch = mujoco.MjData(m)
        self._renderer: Any = None
        self._cfg = cfg
        self._lock = threading.Lock()

    def _capture(self) -> RGBDFrame | None:
        import mujoco

        srv, m, d = self._server, self._server.model, self._scratch
        X = self.render_mount()  # the true mount (a calibration error) or the nominal X_HC
        m.cam_pos[self._cam] = X[:3, 3]  # cameras do not take part in the physics: safe beside the server
        m.cam_quat[self._cam] = quat_wxyz(X[:3, :3] @ np.diag([1.0, -1.0, -1.0]))
        with srv.lock:
            d.qpos[:] = srv.data.qpos
            d.qvel[:] = 0.0
            stamp = self._stamp()
        mujoco.mj_forward(m, d)
        rgb, depth = self._render(d)
        K = self.intrinsics
        depth[(depth < K.near) | (depth > K.far) | ~np.isfinite(depth)] = 0.0
        X_WC = self._hand_pose() @ self.X_HC
        return RGBDFrame(rgb=rgb, depth=depth, intrinsics=K, stamp=stamp, X_WC=X_WC)

    def _render(self, d: Any) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        import mujoco

        if self._renderer is None:
            try:
                self._renderer = mujoco.Renderer(self._server.model, self._cfg.height, self._cfg.width)
            except Exception as exc:  # no GL context: say which one to set, not a traceback
                raise HardwareError(f"the simulated wrist camera needs an offscreen OpenGL context ({exc}); "
                                    "set MUJOCO_GL=egl (a GPU) or MUJOCO_GL=osmesa (CPU)") from None
        r = self._renderer
        r.update_scene(d, camera=self._cam)
        rgb = np.array(r.render(), dtype=np.uint8)
        r.enable_depth_rendering()
        r.update_scene(d, camera=self._cam)
        depth = np.array(r.render(), dtype=np.float32)
        r.disable_depth_rendering()
        return rgb, depth

    def warm(self) -> None:
        """Build the GL context and render once, before any motion. MuJoCo's render holds the GIL, and
        the simulated robot's server is a thread of this process: the first render (context, shader
        compilation; 0.7 s and more on this loaded machine) stalls it, and a stall over libfranka's 1 s
        UDP timeout ends the connection mid-motion. Later renders stall it about 0.15-0.2 s (its clock
        stops with it)."""
        import mujoco

        with self._server.lock:
            self._scratch.qpos[:] = self._server.data.qpos
        mujoco.mj_forward(self._server.model, self._scratch)
        self._render(self._scratch)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class RealSenseCamera(RGBDCamera):
    """An Intel RealSense (D4xx) on the wrist, through pyrealsense2: colour and aligned depth."""

    def __init__(self, system: RobotSystem, cfg: CameraConfig, stamp: Callable[[], float],
                 hand_pose: Callable[[], NDArray[np.float64]]) -> None:
        super().__init__(system)
        try:
            import pyrealsense2 as rs
        except ModuleNotFoundError:
            raise ConfigError("backend.camera.source: realsense needs pyrealsense2: pip install pyrealsense2") from None
        self._rs, self._stamp, self._hand_pose = rs, stamp, hand_pose
        self._pipe = rs.pipeline()
        conf = rs.config()
        if cfg.serial:
            conf.enable_device(cfg.serial)
        conf.enable_stream(rs.stream.color, cfg.width, cfg.height, rs.format.rgb8, 30)
        conf.enable_stream(rs.stream.depth, cfg.width, cfg.height, rs.format.z16, 30)
        try:
            profile = self._pipe.start(conf)
        except RuntimeError as exc:
            raise HardwareError(f"RealSense: {exc} (is the camera attached, at {cfg.width}x{cfg.height}?)") from None
        self._align = rs.align(rs.stream.color)
        self._scale = profile.get_device().first_depth_sensor().get_depth_scale()
        i = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self.intrinsics = CameraIntrinsics(i.width, i.height, i.fx, i.fy, i.ppx, i.ppy, cfg.near, cfg.far)
        self.X_HC = mount(cfg)

    def _capture(self) -> RGBDFrame | None:
        try:
            frames = self._align.process(self._pipe.wait_for_frames(200))
        except RuntimeError:
            return None  # no frame within 200 ms: a dropped frame, as the interface allows
        color, depth = frames.get_color_frame(), frames.get_depth_frame()
        if not color or not depth:
            return None
        K = self.intrinsics
        d = np.asanyarray(depth.get_data()).astype(np.float32) * np.float32(self._scale)
        d[(d < K.near) | (d > K.far)] = 0.0
        return RGBDFrame(rgb=np.asanyarray(color.get_data()).copy(), depth=d, intrinsics=K, stamp=self._stamp(),
                         X_WC=self._hand_pose() @ self.X_HC)

    def close(self) -> None:
        self._pipe.stop()
