"""The wrist sensors of the pybullet cell and its renderer.

- The force/torque sensor is pybullet's joint reaction at ``panda_hand_joint`` (everything
  below the flange: hand, fingers, held gear), re-expressed as the wrench the environment
  applies to the tool, with world-aligned axes (``frame = "hand_world_aligned"``).
- The RGB-D camera renders with TinyRenderer (headless) at RealSense D415 intrinsics, from
  its mount (:class:`~hw.capabilities.TrueMount`: a calibration error renders from another
  one), with optional Gaussian image noise from a re-seedable generator.

The camera's ``mode`` says when it renders (``CameraConfig``):

- ``on_demand`` (default): a frame is rendered when a reader captures one, stamped with the
  simulated time of the render; nothing is rendered between reads. ``resolution: native``
  (default) renders ``width`` x ``height`` whatever the reader asks for: the pixels a
  streaming camera's frame would have at the instant of the read; ``resolution: reader`` renders at the size the reader asks for
  (``capture(size=...)``: the policy's input, the detector's), intrinsics scaled: cheaper.
  TinyRenderer point-samples while a reader's own downsampling of a native frame averages,
  so a reader's frame is rendered at ``supersample`` times its size (at most the native
  size) and area-averaged down, its colour noise drawn at that size with the spread that
  leaves the averaged pixel as noisy as the native frame's average (measured at 64 x 64 on
  the peg: 2.6-3.4 DN mean difference from native-then-resized point-sampled, 0.6-0.7 at
  3x, for about half the native render's time).
- ``stream``: like a real camera, a frame every ``1 / rate_hz`` s of simulated time, rendered
  at the end of the control period in which it falls; ``capture()`` returns the latest (its
  stamp is its render time; the first one is rendered at the first read). For the GUI
  and for ``taskctl bench motion``'s continuous-camera figure. Changing the mount,
  the noise seed or restoring a snapshot restarts the stream.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import cv2
import numpy as np
import pybullet as p
from numpy.typing import NDArray

from hw.capabilities import Light, SeededNoise, TrueMount
from hw.cell.camera import LensConfig, lens_intrinsics, lens_mount
from hw.cell.world import gaussian_noise
from hw.interface import ForceTorqueSensor, RGBDCamera
from hw.pybullet.world import FtNoise, noisy_depth, noisy_rgb
from hw.readings import CameraIntrinsics, RGBDFrame, Wrench
from taskctl.core.config import positive

if TYPE_CHECKING:  # the system owns its sensors; only the type is needed here
    from hw.pybullet.system import PybulletSystem


CameraMode = Literal["on_demand", "stream"]
Resolution = Literal["native", "reader"]


@dataclass(frozen=True, kw_only=True)
class CameraConfig(LensConfig):
    """The shared lens and mount (:class:`hw.cell.camera.LensConfig`), and how pybullet renders it."""

    mode: CameraMode = "on_demand"  # on_demand: render when read; stream: every 1 / rate_hz s (module doc)
    rate_hz: float = positive(10.0)  # Hz of simulated time, the stream's frame rate (mode: stream)
    resolution: Resolution = "native"  # on_demand: native = width x height; reader = the size the reader asks for
    supersample: int = positive(3)  # resolution reader: render at this many times the reader's size, then average


class WristFT(ForceTorqueSensor, SeededNoise):
    frame = "hand_world_aligned"

    def __init__(self, system: PybulletSystem) -> None:
        super().__init__(system)
        self._sys = system
        self._noise = FtNoise(system.cfg.realism, np.random.default_rng([system.cfg.scene.seed, 29])) \
            if system.world == "realistic" else None
        # the last reading and the (state generation, noise draw) it was taken at: the monitor, the
        # behaviours and the log's channels read the sensor between the same two physics steps
        self._last: tuple[tuple[int, int], Wrench] | None = None
        self._noise_epoch = 0

    def _seed_noise(self, seed: int | Sequence[int]) -> None:
        if self._noise is not None:
            self._noise = FtNoise(self._noise.cfg, np.random.default_rng(seed))
            self._noise_epoch += 1

    def _read_raw(self) -> Wrench:
        key = (self._sys._gen, self._noise_epoch)
        last = self._last
        if last is None or last[0] != key:
            last = self._last = (key, self._read_physics())
        w = last[1]
        return Wrench(force=w.force.copy(), torque=w.torque.copy(), frame=w.frame, stamp=w.stamp)

    def _read_physics(self) -> Wrench:
        """The joint reaction at the hand in world axes, with the sensor's noise at this time stamp
        (one draw per time stamp: :class:`~hw.pybullet.world.FtNoise`)."""
        s = self._sys
        react = p.getJointState(s.robot, s.hand_link, physicsClientId=s.cid)[2]
        # The reaction is expressed in the hand joint frame (= link8 frame, hand-aligned);
        # rotate it into world axes and flip it into "environment on the tool". R is
        # hand_pose()'s rotation, without building the 4x4 (this runs twice a control period).
        quat = p.getLinkState(s.robot, s.hand_link, computeForwardKinematics=True, physicsClientId=s.cid)[5]
        R = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
        f = -(R @ np.array(react[:3]))
        t = -(R @ np.array(react[3:]))
        if self._noise is not None:
            f, t = self._noise(f, t, s._time)
        return Wrench(force=f, torque=t, frame=self.frame, stamp=s._time)


class WristCamera(RGBDCamera, TrueMount, SeededNoise):
    def __init__(self, system: PybulletSystem, cfg: CameraConfig) -> None:
        super().__init__(system)
        self._sys = system
        self.cfg = cfg
        self.intrinsics = lens_intrinsics(cfg, pixel_offset=(0.0, 1.0))  # see notes/motion.md
        self.X_HC = lens_mount(cfg)
        self._rng = np.random.default_rng(system.cfg.scene.seed + 17)
        self._realism = system.cfg.realism if system.world == "realistic" else None
        #: the cell's hand-eye residual: the images come from X_HC @ this unless a fault or a
        #: perturbation sets another true mount (identity in the ideal world)
        self._X_cell = system.draw.X_mount.copy()
        #: stream mode: the latest frame and the simulated time the next one is due
        self._latest: RGBDFrame | None = None
        self._next_frame = 0.0

    def set_cell_mount(self, X_err: NDArray[np.float64]) -> None:
        """The cell's hand-eye residual (true mount = X_HC @ X_err); see CellImperfections.redraw."""
        self._X_cell = np.array(X_err, dtype=float)
        self.restart_stream()

    def cell_mount_error(self) -> NDArray[np.float64]:
        return self._X_cell.copy()

    def set_true_mount(self, X_HC: NDArray[np.float64] | None) -> None:
        super().set_true_mount(X_HC)
        self.restart_stream()

    def render_mount(self) -> NDArray[np.float64]:
        return self.X_HC @ self._X_cell if self._X_HC_true is None else self._X_HC_true

    def pose(self) -> NDArray[np.float64]:
        """X_WC the images come from: the simulator's hand pose and the (true) mount."""
        return self._sys.hand_pose() @ self.render_mount()

    def _seed_noise(self, seed: int | Sequence[int]) -> None:
        self._rng = np.random.default_rng(seed)
        self.restart_stream()

    # -- when frames are rendered (module doc) --------------------------------------------------
    @property
    def streaming(self) -> bool:
        return self.cfg.mode == "stream"

    def restart_stream(self) -> None:
        """Stream mode: forget the latest frame; the next read or control period renders a fresh one."""
        self._latest, self._next_frame = None, self._sys._time

    def stream_tick(self) -> None:
        """Called by the system after each control period: render the frame that fell due in it."""
        now = self._sys._time
        if now < self._next_frame - 1e-9:
            return
        self._latest = self._render(None)
        self._next_frame = (math.floor(now * self.cfg.rate_hz + 1e-6) + 1) / self.cfg.rate_hz

    def _capture_at(self, size: tuple[int, int] | None) -> RGBDFrame | None:
        if self.streaming:
            if self._latest is None:  # nothing streamed yet (before the first control period)
                self._latest = self._render(None)
                self._next_frame = (math.floor(self._sys._time * self.cfg.rate_hz + 1e-6) + 1) / self.cfg.rate_hz
            return self._latest
        return self._render(size if self.cfg.resolution == "reader" else None)

    def _capture(self) -> RGBDFrame | None:
        return self._capture_at(None)

    def _render(self, size: tuple[int, int] | None) -> RGBDFrame:
        """One frame now, at ``size`` (height, width) with the intrinsics scaled, or at the configured size
        (a reader's size: supersampled and averaged down, see the module doc)."""
        K = native = self.intrinsics
        m = 1
        if size is not None and size != (K.height, K.width):
            K = K.scaled(size[1], size[0])
            m = max(1, min(self.cfg.supersample, native.width // K.width, native.height // K.height))
        X_WC = self.pose()
        rgb, depth, _ = self._sys._render(X_WC, K.scaled(K.width * m, K.height * m) if m > 1 else K, False, None)
        if self._realism is not None:
            # the averaged pixel as noisy as a native one averaged over the same patch
            noise = self._realism if K is native else dataclasses.replace(self._realism, rgb_noise=(
                self._realism.rgb_noise * m * math.sqrt(K.width * K.height / (native.width * native.height))))
            rgb = noisy_rgb(rgb, noise, self._rng)
        if m > 1:
            rgb = np.ascontiguousarray(cv2.resize(rgb, (K.width, K.height), interpolation=cv2.INTER_AREA))
            # depth unmixed (a surface's): the fine pixel that the coarse one's ray goes through
            ox, oy = (int(round((m - 1) * o)) for o in K.pixel_offset)
            depth = np.ascontiguousarray(depth[oy::m, ox::m][:K.height, :K.width])
        if self._realism is not None:
            depth = noisy_depth(depth, self._realism, self._rng)
        rgb, depth = gaussian_noise(rgb, depth, self.cfg.rgb_noise, self.cfg.depth_noise, self._rng)
        return RGBDFrame(rgb=rgb, depth=depth, intrinsics=K, stamp=self._sys._time, X_WC=X_WC)


def render_image(cid: int, X_WC: NDArray[np.float64], K: CameraIntrinsics, light: Light, segmentation: bool,
                 wall: dict[str, float],
                 ) -> tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.int32] | None]:
    """RGB, metric depth (0 = no return) and optionally the body segmentation; counts into ``wall``."""
    R = X_WC[:3, :3]
    eye = X_WC[:3, 3]
    view = p.computeViewMatrix(eye.tolist(), (eye + R[:, 2]).tolist(), (-R[:, 1]).tolist())
    proj = _projection(K)
    flags = 0 if segmentation else p.ER_NO_SEGMENTATION_MASK
    t0 = time.perf_counter()
    w, h, rgba, dbuf, seg = p.getCameraImage(
        K.width, K.height, view, proj, renderer=p.ER_TINY_RENDERER, shadow=0,
        lightDirection=list(light.direction), lightAmbientCoeff=light.ambient,
        lightDiffuseCoeff=light.diffuse, lightSpecularCoeff=light.specular, flags=flags,
        physicsClientId=cid,
    )
    rgb = np.asarray(rgba, np.uint8).reshape(h, w, 4)[:, :, :3].copy()
    d = np.asarray(dbuf, np.float32).reshape(h, w)
    near, far = K.near, K.far
    depth = (far * near / (far - (far - near) * d)).astype(np.float32)
    depth[(d >= 1.0) | (depth >= far)] = 0.0
    segm = np.asarray(seg, np.int32).reshape(h, w) if segmentation else None
    wall["render_s"] += time.perf_counter() - t0
    wall["frames"] += 1
    return rgb, depth, segm


def _projection(K: CameraIntrinsics) -> list[float]:
    """OpenGL projection (column-major) from pinhole intrinsics (off-centre principal points allowed)."""
    w, h, n, f = K.width, K.height, K.near, K.far
    m = np.zeros((4, 4))
    m[0, 0] = 2 * K.fx / w
    m[1, 1] = 2 * K.fy / h
    m[0, 2] = 1 - 2 * K.cx / w
    m[1, 2] = 2 * K.cy / h - 1
    m[2, 2] = -(f + n) / (f - n)
    m[2, 3] = -2 * f * n / (f - n)
    m[3, 2] = -1
    return m.T.flatten().tolist()
