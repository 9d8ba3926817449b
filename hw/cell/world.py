"""The imperfections of a real cell: what the simulated cell gets wrong on purpose.

``world: realistic`` (the default) draws, per cell and from the scene seed, the errors a
well-set-up real cell still has, and gives the sensors a real sensor's noise; ``world:
ideal`` turns all of it off (exact calibration, noiseless sensors), for comparison. The
controller never sees a draw: it keeps the nominal camera mount, the nominal fixture and
the raw readings, as it would on a real robot.

Magnitudes (each a field below, so a study can change one):

- Hand-eye calibration residual: 0.5 mm per axis and 0.2 deg per axis (standard deviations)
  of the camera mount. Checkerboard hand-eye calibrations of wrist cameras (Tsai & Lenz
  1989; Park & Martin 1994; Daniilidis 1999 and the evaluations that followed) report
  residuals of a few tenths of a millimetre to about a millimetre and 0.1 to 0.5 deg.
- Fixture: the platform's yaw within 0.3 deg (std) of its nominal, and the peg's position on
  the platform within 0.1 mm (std per axis) of the drawing: a dowel-located fixture and a
  machined part, not a perfect one.
- RGB: read noise of 2 DN (of 255) per pixel and channel, and a per-frame exposure gain of
  3 % (std), as a small industrial colour sensor in indoor light.
- Depth: the Intel RealSense D415's own model, RMS error = z^2 * subpixel / (f * baseline),
  with its 55 mm baseline, 0.08 px subpixel RMS and the depth imager's focal length at
  1280 x 720 (0.5 * 1280 / tan(65 deg / 2) = 1005 px): 0.19 mm at 0.36 m, 0.03 mm at 0.15 m.
- Wrist F/T: 0.05 N per force axis and 2 mN m per torque axis of white noise (a Mini45-class
  strain-gauge sensor), and a slow bias drift, a random walk of 0.01 N per sqrt(s) per force
  axis (about 0.08 N a minute): taring the sensor before contact removes what drifted so far.

Machined edges (the chamfer on the peg) are a scene option; see ``PartsConfig``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal, Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray

from hw.cell.scene import PlatformConfig
from taskctl.core.config import nonnegative, positive

World = Literal["realistic", "ideal"]


class _HasPlatform(Protocol):
    """A backend's scene config: every backend's carries the shared platform section."""

    @property
    def platform(self) -> PlatformConfig: ...


SceneT = TypeVar("SceneT", bound=_HasPlatform)


@dataclass(frozen=True, kw_only=True)
class RealismConfig:
    """A real cell's residual errors and sensor noise (standard deviations; see the module doc)."""

    camera_translation: float = nonnegative(0.0005)  # m, hand-eye residual per axis
    camera_rotation: float = nonnegative(math.radians(0.2))  # rad, hand-eye residual per axis
    platform_yaw: float = nonnegative(math.radians(0.3))  # rad, fixture yaw about its nominal
    peg_position: float = nonnegative(0.0001)  # m, per axis, peg on the platform vs the drawing
    rgb_noise: float = nonnegative(2.0)  # DN of 255, per pixel and channel
    exposure: float = nonnegative(0.03)  # relative, per-frame gain
    depth_subpixel: float = nonnegative(0.08)  # px, D415 subpixel RMS
    depth_baseline: float = positive(0.055)  # m, D415 stereo baseline
    depth_focal: float = positive(1005.0)  # px, D415 depth imager at 1280 x 720
    ft_force_noise: float = nonnegative(0.05)  # N, per force axis
    ft_torque_noise: float = nonnegative(0.002)  # N m, per torque axis
    ft_drift: float = nonnegative(0.01)  # N / sqrt(s), random-walk bias per force axis


@dataclass(frozen=True)
class CellDraw:
    """One cell's drawn errors (simulator-side only: the controller never reads them)."""

    X_mount: NDArray[np.float64]  # 4x4: true camera mount = nominal X_HC @ X_mount
    platform_yaw: float  # rad, added to the platform's yaw
    peg_offset: NDArray[np.float64]  # (2,) m, added to the peg's position in the platform frame


IDEAL_DRAW = CellDraw(X_mount=np.eye(4), platform_yaw=0.0, peg_offset=np.zeros(2))


def _rotation(rotvec: NDArray[np.float64]) -> NDArray[np.float64]:
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-15:
        return np.eye(3)
    k = rotvec / angle
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.asarray(np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * K @ K)


def draw_mount(cfg: RealismConfig, rng: np.random.Generator) -> NDArray[np.float64]:
    """A hand-eye calibration residual: true mount = nominal X_HC @ this (4x4)."""
    X = np.eye(4)
    X[:3, :3] = _rotation(rng.normal(0.0, cfg.camera_rotation, 3))
    X[:3, 3] = rng.normal(0.0, cfg.camera_translation, 3)
    return X


def draw_cell(cfg: RealismConfig, seed: int) -> CellDraw:
    """The errors of the cell built from scene seed ``seed`` (the same seed, the same cell)."""
    rng = np.random.default_rng([seed, 0x5EA1])
    X = draw_mount(cfg, rng)
    return CellDraw(X_mount=X, platform_yaw=float(rng.normal(0.0, cfg.platform_yaw)),
                    peg_offset=rng.normal(0.0, cfg.peg_position, 2))


def built_scene(scene: SceneT, draw: CellDraw) -> SceneT:
    """The scene as the cell is really built: the fixture's yaw and the peg's position off
    their nominal values by the draw (the controller keeps the nominal ones)."""
    plat = scene.platform
    peg = (plat.peg_offset[0] + float(draw.peg_offset[0]), plat.peg_offset[1] + float(draw.peg_offset[1]))
    built = dataclasses.replace(plat, yaw=plat.yaw + draw.platform_yaw, peg_offset=peg)
    return dataclasses.replace(scene, platform=built)  # type: ignore[type-var]


def noisy_rgb(rgb: NDArray[np.uint8], cfg: RealismConfig, rng: np.random.Generator) -> NDArray[np.uint8]:
    """Exposure gain and read noise on a uint8 image."""
    gain = max(0.0, 1.0 + rng.normal(0.0, cfg.exposure))
    out = rgb.astype(np.float32) * np.float32(gain) + rng.normal(0.0, cfg.rgb_noise, rgb.shape).astype(np.float32)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def depth_sigma(z: NDArray[np.float32] | float, cfg: RealismConfig) -> NDArray[np.float64] | float:
    """D415 RMS depth error (m) at depth ``z`` (m): z^2 * subpixel / (focal * baseline)."""
    return np.square(z) * cfg.depth_subpixel / (cfg.depth_focal * cfg.depth_baseline)


def noisy_depth(depth: NDArray[np.float32], cfg: RealismConfig, rng: np.random.Generator) -> NDArray[np.float32]:
    """Depth noise growing with distance squared; invalid pixels (0) stay invalid."""
    valid = depth > 0
    noise = rng.normal(0.0, 1.0, depth.shape) * depth_sigma(depth.astype(np.float64), cfg)
    return np.where(valid, depth + noise, 0.0).astype(np.float32)


def gaussian_noise(rgb: NDArray[np.uint8], depth: NDArray[np.float32], rgb_std: float, depth_std: float,
                   rng: np.random.Generator) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
    """A camera config's own white noise (``rgb_noise`` in 0-255, ``depth_noise`` in m), on top of
    the realistic world's: drawn RGB first, then depth; invalid depth pixels (0) stay invalid."""
    if rgb_std > 0:
        rgb = np.clip(rgb + rng.normal(0, rgb_std, rgb.shape), 0, 255).astype(np.uint8)
    if depth_std > 0:
        depth = np.where(depth > 0, depth + rng.normal(0, depth_std, depth.shape), 0).astype(np.float32)
    return rgb, depth


class FtNoise:
    """White noise and a random-walk bias on a wrench, advanced by the reading's time stamp.

    One draw per time stamp, as a sensor sampled at the physics rate: reading the sensor
    twice in one period (the safety monitor, a behaviour, a log's channel) gives the same
    value, so how often it is read never changes a run.
    """

    def __init__(self, cfg: RealismConfig, rng: np.random.Generator) -> None:
        self.cfg, self.rng = cfg, rng
        self.bias = np.zeros(3)
        self._t: float | None = None
        self._noise = (np.zeros(3), np.zeros(3))

    def __call__(self, force: NDArray[np.float64], torque: NDArray[np.float64],
                 now: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        cfg, rng = self.cfg, self.rng
        if self._t is None or now != self._t:
            if self._t is not None and now > self._t and cfg.ft_drift > 0:
                self.bias = self.bias + rng.normal(0.0, cfg.ft_drift * math.sqrt(now - self._t), 3)
            self._t = now
            self._noise = (rng.normal(0.0, cfg.ft_force_noise, 3), rng.normal(0.0, cfg.ft_torque_noise, 3))
        return force + self.bias + self._noise[0], torque + self._noise[1]
