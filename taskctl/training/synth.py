"""Synthetic detector data: renders of the real pybullet cell, domain-randomised.

One pybullet cell is built through :mod:`hw.registry` (configured, never stepped); every
sample then restages it through the simulator's capabilities (:class:`~hw.capabilities.SceneStaging`,
:class:`~hw.capabilities.DomainRandomisation`, :class:`~hw.capabilities.SceneRender`) and
renders from the wrist camera's intrinsics at a randomised viewing pose (the paper renders its scanned platform in Blender; here the simulated cell is the
platform). Per sample, from its own seed ``[seed, index, attempt]``:

- camera: the viewing pose (tool ``tcp`` at ``view``, pointing down, yaw 0) offset by
  +-``view_xy_range`` in x/y, +-``view_z_range`` in height, +-``view_yaw_range`` in yaw and
  tilted up to ``view_tilt_range`` about a random horizontal axis; the camera pose is the
  kinematic chain ``X_WC = X_WT inv(X_HT) X_HC`` (the robot itself is not drawn);
- the held 20-tooth gear at its in-hand pose (bottom-face centre on the ``tcp``, z up);
- the platform with its peg, shoulders and mounted gear moved rigidly to a random pose
  (+-``platform_xy_range``, +-``platform_yaw_range`` around the scene's nominal pose), or
  out of view (``empty_frac``: images with no platform);
- light (direction, ambient, diffuse, specular), bench texture and tint, tray colour,
  platform tint, metal colour; a fraction ``nominal_frac`` keeps the runtime look exactly;
- distractor boxes and cylinders of random colours on the bench, clear of the platform;
- an occluder rectangle at an image border (hiding at most half the platform), blur,
  Gaussian pixel noise and a per-channel gain (white balance).

Label: the tight box of the platform bodies' segmentation mask (what is visible after
occlusion, clipped by the image). A platform showing less than ``min_visible`` of its top
face's projected area is ambiguous: that draw is rejected and redrawn (next ``attempt``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from hw import registry
from hw.capabilities import (
    DomainRandomisation,
    Light,
    SceneRender,
    SceneStaging,
    missing_capability,
)
from hw.readings import CameraIntrinsics
from taskctl.core import config
from taskctl.core.config import nonnegative, positive
from taskctl.core.errors import ConfigError, RunError
from taskctl.core.io import atomic_write_bytes
from taskctl.motion.robot import MotionConfig, tool_down
from taskctl.motion.se3 import rotz
from taskctl.training.dataset import Box, box_from_mask, write_dataset_info, write_sample

Mat = NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class SynthConfig:
    """What ``taskctl synth`` renders; lengths in m, angles in rad (YAML: ``_mm`` / ``_deg``)."""

    count: int = positive(2000)  # images in all (train + val)
    seed: int = 0
    val_frac: float = nonnegative(0.15)  # held-out fraction
    width: int = positive(320)  # px, the wrist camera's runtime size
    height: int = positive(240)
    view: tuple[float, float, float] = (0.55, 0.10, 0.36)  # m, tool position of the viewing pose (Return)
    view_xy_range: tuple[float, float] = (0.06, 0.06)  # m, +- uniform
    view_z_range: float = nonnegative(0.04)  # m, +- uniform
    view_yaw_range: float = nonnegative(math.radians(10.0))  # rad, +- uniform tool yaw
    view_tilt_range: float = nonnegative(math.radians(4.0))  # rad, tilt up to this about a random axis
    platform_xy_range: tuple[float, float] = (0.05, 0.05)  # m, +- about the scene's nominal centre
    platform_yaw_range: float = nonnegative(math.radians(8.0))  # rad, +- about the nominal yaw
    empty_frac: float = nonnegative(0.04)  # images without the platform (negatives)
    nominal_frac: float = nonnegative(0.15)  # images with the runtime look (light, colours)
    max_distractors: int = nonnegative(4)
    occlusion_prob: float = nonnegative(0.25)
    blur_prob: float = nonnegative(0.3)
    blur_sigma: tuple[float, float] = (0.4, 1.2)  # px, Gaussian blur sigma range
    noise_std: float = nonnegative(6.0)  # max std of Gaussian pixel noise (0-255)
    gain_range: float = nonnegative(0.08)  # +- per-channel gain
    held_gear: bool = True  # draw the held gear at its in-hand pose
    min_visible: float = positive(0.3)  # of the top face's projected area, else redraw
    bench_textures: int = positive(12)  # size of the bench texture bank

    def validate(self) -> None:
        """Raises ValueError (config.build reports it with the source)."""
        for name in ("val_frac", "empty_frac", "nominal_frac", "occlusion_prob", "blur_prob"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {v}")
        if self.count < 2 and self.val_frac > 0:
            raise ValueError(f"count {self.count} is too small for a train and a val split; use >= 2")
        if self.width % 2 or self.height % 2:
            raise ValueError(f"width x height {self.width}x{self.height} must be even (camera scaling)")
        if not 0 < self.min_visible <= 1:
            raise ValueError(f"min_visible must be in (0, 1], got {self.min_visible}")


@dataclass
class Sample:
    """One rendered image and its truth (world frame W, metres)."""

    index: int
    rgb: NDArray[np.uint8]  # (H, W, 3), after the camera effects
    box: Box | None  # label box (pixel-edge), None = no platform
    mask: NDArray[np.bool_]  # visible platform pixels
    depth: NDArray[np.float32]  # m, 0 = no return (rendered, before the camera effects)
    X_WC: Mat  # camera pose
    X_WT: Mat  # tool pose the camera pose came from
    X_WP: Mat  # platform frame (origin: top-face centre)
    light: Light  # the light it was rendered with
    attempts: int


def _validate(cfg: SynthConfig) -> None:
    try:
        cfg.validate()
    except ValueError as exc:
        raise ConfigError(f"synth: {exc}") from None


def tilt(axis_angle: float, tilt_angle: float) -> Mat:
    """Rotation by ``tilt_angle`` about the horizontal axis at ``axis_angle`` (rad) from world x."""
    a = np.array([math.cos(axis_angle), math.sin(axis_angle), 0.0])
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(tilt_angle) * K + (1 - math.cos(tilt_angle)) * (K @ K)


def camera_pose(X_WT: Mat, X_HT: Mat, X_HC: Mat) -> Mat:
    """X_WC from the tool pose: ``X_WT inv(X_HT) X_HC`` (H the hand, T the tool ``tcp``)."""
    return X_WT @ np.linalg.inv(X_HT) @ X_HC


class CellRenderer:
    """The pybullet cell set up for randomised rendering (one per process; close() it)."""

    def __init__(self, cfg: SynthConfig) -> None:
        _validate(cfg)
        self.cfg = cfg
        system = registry.create({"type": "pybullet", "camera": {"width": cfg.width, "height": cfg.height},
                                  "scene": {"seed": cfg.seed, "platform": {"xy_range": [0.0, 0.0], "yaw_range": 0.0}}},
                                 "synth")
        if not isinstance(system, SceneRender):
            raise missing_capability(system, SceneRender, "synth")
        if not isinstance(system, SceneStaging):
            raise missing_capability(system, SceneStaging, "synth")
        if not isinstance(system, DomainRandomisation):
            raise missing_capability(system, DomainRandomisation, "synth")
        self.system = system  # a RobotSystem with the three capabilities (the type checker knows)
        self.system.configure()
        self.K: CameraIntrinsics = self.system.camera.intrinsics
        self.X_HC = self.system.camera.X_HC.copy()
        self.X_HT = np.eye(4)
        self.X_HT[2, 3] = MotionConfig().tcp_offset
        self.plat = self.system.platform_geometry()
        self.system.prepare_randomisation(np.random.default_rng([cfg.seed, 990]), cfg.bench_textures)

    def close(self) -> None:
        self.system.shutdown()

    def __enter__(self) -> CellRenderer:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- poses ----------------------------------------------------------------------------
    def draw_tool_pose(self, rng: np.random.Generator) -> Mat:
        c = self.cfg
        off = rng.uniform(-1, 1, 3) * np.array([*c.view_xy_range, c.view_z_range])
        X = tool_down(np.asarray(c.view) + off, float(rng.uniform(-c.view_yaw_range, c.view_yaw_range)))
        X[:3, :3] = tilt(float(rng.uniform(0, 2 * math.pi)), float(rng.uniform(0, c.view_tilt_range))) @ X[:3, :3]
        return X

    def draw_platform_pose(self, rng: np.random.Generator) -> Mat:
        c, plat = self.cfg, self.plat
        xy = np.asarray(plat.centre) + rng.uniform(-1, 1, 2) * np.asarray(c.platform_xy_range)
        yaw = plat.yaw + float(rng.uniform(-c.platform_yaw_range, c.platform_yaw_range))
        X = np.eye(4)
        X[:3, :3] = rotz(yaw)
        X[:3, 3] = (xy[0], xy[1], plat.size[2])
        return X

    def top_face_area(self, X_WP: Mat, X_WC: Mat) -> float:
        """Projected area (px^2) of the platform's top face, in the image plane (not clipped)."""
        sx, sy, _ = self.plat.size
        corners = np.array([[sx / 2, sy / 2, 0, 1], [-sx / 2, sy / 2, 0, 1], [-sx / 2, -sy / 2, 0, 1],
                            [sx / 2, -sy / 2, 0, 1]]).T
        pc = (np.linalg.inv(X_WC) @ X_WP @ corners)[:3]
        if np.any(pc[2] <= 0):
            return 0.0
        uv = (self.K.K @ (pc / pc[2]))[:2].T.astype(np.float32)
        return float(abs(cv2.contourArea(uv)))

    # -- one sample --------------------------------------------------------------------
    def render(self, index: int) -> Sample:
        """Sample ``index`` (deterministic in the config's seed and the index)."""
        for attempt in range(50):
            s = self._draw(index, attempt)
            if s is not None:
                return s
        raise RunError(f"synth: sample {index}: no unambiguous draw in 50 attempts; widen the view ranges")

    def _draw(self, index: int, attempt: int) -> Sample | None:
        c = self.cfg
        rng = np.random.default_rng([c.seed, index, attempt])
        X_WT = self.draw_tool_pose(rng)
        X_WC = camera_pose(X_WT, self.X_HT, self.X_HC)
        empty = bool(rng.uniform() < c.empty_frac)
        X_WP = self.draw_platform_pose(rng)
        self.system.place_platform(None if empty else X_WP)
        if c.held_gear:
            self.system.place_held_part(X_WT)
        self.system.scatter_distractors(rng, X_WC, self.K, None if empty else X_WP, c.max_distractors)
        light = self.system.randomise_look(rng, nominal=bool(rng.uniform() < c.nominal_frac))
        rgb, depth, seg = self.system.render(X_WC, self.K, segmentation=True, light=light)
        assert seg is not None
        mask = self.system.platform_mask(seg)
        img = rgb.astype(np.float32)
        if rng.uniform() < c.occlusion_prob:
            occ, colour = self._occluder(rng)
            if not mask.any() or (mask & ~occ).sum() >= 0.5 * mask.sum():
                img[occ] = colour
                mask = mask & ~occ
        n_vis = int(mask.sum())
        if n_vis == 0:
            box = None
        elif empty or n_vis < c.min_visible * self.top_face_area(X_WP, X_WC):
            return None  # a sliver at the border: neither "platform" nor "nothing"
        else:
            box = box_from_mask(mask)
        out = self._camera_effects(img, rng)
        return Sample(index, out, box, mask, depth, X_WC, X_WT, X_WP, light, attempt + 1)

    def _occluder(self, rng: np.random.Generator) -> tuple[NDArray[np.bool_], NDArray[np.float32]]:
        """A rectangle from one image border (a cable, a finger, a neighbour's part)."""
        h, w = self.cfg.height, self.cfg.width
        occ = np.zeros((h, w), bool)
        side = int(rng.integers(4))
        along = w if side < 2 else h
        depth_px = int(rng.uniform(0.05, 0.25) * (h if side < 2 else w))
        length = int(rng.uniform(0.3, 1.0) * along)
        start = int(rng.integers(0, along - length + 1))
        if side == 0:
            occ[:depth_px, start:start + length] = True
        elif side == 1:
            occ[h - depth_px:, start:start + length] = True
        elif side == 2:
            occ[start:start + length, :depth_px] = True
        else:
            occ[start:start + length, w - depth_px:] = True
        colour = rng.uniform(10, 240, 3).astype(np.float32)
        return occ, colour

    def _camera_effects(self, img: NDArray[np.float32], rng: np.random.Generator) -> NDArray[np.uint8]:
        c = self.cfg
        if rng.uniform() < c.blur_prob:
            img = np.asarray(cv2.GaussianBlur(img, (0, 0), float(rng.uniform(*c.blur_sigma))), np.float32)
        out = img * (1 + rng.uniform(-c.gain_range, c.gain_range, 3))
        std = float(rng.uniform(0, c.noise_std))
        if std > 0:
            out = out + rng.normal(0, std, img.shape)
        return np.clip(out + 0.5, 0, 255).astype(np.uint8)


@dataclass
class SynthResult:
    out: Path
    count: dict[str, int]
    empty: int
    seconds: float
    per_image_s: float
    contact_sheet: Path
    attempts: int = 0


def split_indices(count: int, val_frac: float, seed: int) -> dict[int, str]:
    """Sample index -> split: ``round(count * val_frac)`` indices (seeded) go to ``val``."""
    n_val = int(round(count * val_frac))
    if val_frac > 0 and count >= 2:
        n_val = min(max(n_val, 1), count - 1)
    val = set(np.random.default_rng([seed, 991]).permutation(count)[:n_val].tolist())
    return {i: ("val" if i in val else "train") for i in range(count)}


def contact_sheet(samples: list[Sample], cols: int = 4) -> NDArray[np.uint8]:
    """Tiles of samples (RGB) with their label boxes drawn (green; "empty" when none)."""
    h, w = samples[0].rgb.shape[:2]
    rows = math.ceil(len(samples) / cols)
    sheet = np.full((rows * (h + 4), cols * (w + 4), 3), 255, np.uint8)
    for k, s in enumerate(samples):
        tile = np.ascontiguousarray(s.rgb.copy())
        if s.box is not None:
            x0, y0, x1, y1 = s.box
            cv2.rectangle(tile, (int(x0), int(y0)), (int(x1) - 1, int(y1) - 1), (0, 255, 0), 1)
        else:
            cv2.putText(tile, "empty", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(tile, str(s.index), (4, h - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
        r, cc = divmod(k, cols)
        sheet[r * (h + 4):r * (h + 4) + h, cc * (w + 4):cc * (w + 4) + w] = tile
    return sheet


def synthesize(cfg: SynthConfig, out: str | Path, progress: bool = True) -> SynthResult:
    """Render ``cfg.count`` samples into the dataset dir ``out`` (see taskctl.training.dataset).

    Images and labels are written one by one (each atomically), then ``contact_sheet.png``
    (the first 16 samples with their boxes), then ``dataset.json`` last: a dataset without
    it is incomplete and the reader says so.
    """
    _validate(cfg)
    out = Path(out)
    if (out / "dataset.json").exists() or (out / "images").exists():
        raise ConfigError(f"{out}: already holds a dataset; choose a new --out or delete it first")
    t0 = time.perf_counter()
    split_of = split_indices(cfg.count, cfg.val_frac, cfg.seed)
    counts = {"train": 0, "val": 0}
    empty, attempts = 0, 0
    sheet: list[Sample] = []
    with CellRenderer(cfg) as renderer:
        bar = tqdm(total=cfg.count, desc="synth", unit="img", disable=not progress, leave=False)
        for i in range(cfg.count):
            s = renderer.render(i)
            split = split_of[s.index]
            write_sample(out, split, s.index, s.rgb, [] if s.box is None else [s.box])
            counts[split] += 1
            empty += s.box is None
            attempts += s.attempts
            if len(sheet) < 16:
                sheet.append(s)
            bar.update(1)
        bar.close()
    ok, png = cv2.imencode(".png", cv2.cvtColor(contact_sheet(sheet), cv2.COLOR_RGB2BGR))
    assert ok
    sheet_path = atomic_write_bytes(out / "contact_sheet.png", png.tobytes())
    seconds = time.perf_counter() - t0
    generator = {"name": "taskctl.training.synth", "config": config.to_dict(cfg), "empty_images": empty,
                 "draws": attempts, "wall_time_s": round(seconds, 2)}
    write_dataset_info(out, count=counts, seed=cfg.seed, image_size=(cfg.width, cfg.height), generator=generator)
    return SynthResult(out, counts, empty, seconds, seconds / max(1, cfg.count), sheet_path, attempts)


__all__ = ["CellRenderer", "Sample", "SynthConfig", "SynthResult", "camera_pose", "contact_sheet",
           "split_indices", "synthesize"]
