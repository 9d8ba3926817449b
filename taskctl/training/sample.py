"""Record the offline grid in the simulated cell, as the paper records it on the robot.

First the teach-in (``configs/tasks/teach_peg.yaml``): the cell finds the peg with its own
means, as an operator teaching a real cell would: grasp, detect from the viewing pose,
approach until the contact force, search until the bore drops over the peg (Align's probes
centre it). The tool's measured x/y there is the taught peg position, the contact height
the taught peg top. The simulator's truth is never read: the grid carries whatever error
the cell's calibration, detection and search leave, the mismatch the paper blames for
DQN's failures.

Then the robot, holding the gear, drives over a 30-row x 35-column grid at 1 mm pitch about
the taught position and records the wrist image at every point. An optional deliberate
offset (``calibration``: a translation and a rotation of the grid's axes about the taught
centre) is added on top. The gear hovers ``hover`` above the taught peg top, so nothing
touches while the grid is recorded.

With ``touch: true`` (the touch record, grid format 2) the robot instead sets the gear down
at every node as a feeling policy's step does (:class:`taskctl.motion.touch.Touch`: lift,
move, press under the push, rest) and records the image and the bias-removed wrench there,
and whether the bore dropped over the peg; then it records a finer grid (``fine_pitch``,
``fine_half`` about the taught centre) the same way, where the 0.15 mm play lives.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import py_trees
from tqdm import tqdm

from hw import registry
from hw.interface import RobotSystem
from taskctl.bt.loader import load_tree
from taskctl.core import config, keys
from taskctl.core.config import nonnegative, positive
from taskctl.core.errors import ConfigError, HardwareError, RunError
from taskctl.motion.robot import MotionConfig, RobotMotion, tool_down
from taskctl.motion.servo import CartesianServo
from taskctl.motion.touch import Touch, TouchParams
from taskctl.policy.observation import preprocess
from taskctl.run.loop import run_tree
from taskctl.training.grid import FineGrid, GridData, save_grid

#: The repository's configs/ folder (the teach-in tree's default home).
CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@dataclass(frozen=True, kw_only=True)
class CalibrationError:
    translation: tuple[float, float] = (0.0, 0.0)  # m, added to the taught centre
    rotation: float = 0.0  # rad, grid axes turned about z


@dataclass(frozen=True, kw_only=True)
class SampleConfig:
    rows: int = positive(30)
    cols: int = positive(35)
    pitch: float = positive(0.001)  # m
    target_rc: tuple[int, int] = (15, 17)
    image_size: tuple[int, int] = (64, 64)  # (height, width) of the policy input
    hover: float = nonnegative(0.0005)  # m, gear bottom above the peg top
    settle: float = nonnegative(0.03)  # s at rest before each picture
    speed: float = positive(0.02)  # m/s between grid points
    yaw: float = 0.0  # rad, tool yaw (the assembly's)
    calibration: CalibrationError = field(default_factory=CalibrationError)
    teach_task: str = "tasks/teach_peg.yaml"  # the teach-in tree, relative to the sampling config
    touch: bool = False  # set the gear down at every node and record the wrench (grid format 2)
    touch_params: TouchParams = field(default_factory=TouchParams)
    fine_pitch: float = positive(0.0001)  # m, the fine grid's pitch (touch only)
    fine_half: float = positive(0.001)  # m, the fine grid reaches this far from the centre
    drop_depth: float = positive(0.0008)  # m below the taught peg top: the bore went over the peg
    motion: MotionConfig = field(default_factory=MotionConfig)
    backend: dict[str, Any] = field(default_factory=lambda: {"type": "pybullet"})


def grid_points(cfg: SampleConfig, centre: np.ndarray) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """World x/y of every cell (rows, cols, 2) and a serpentine visiting order."""
    c, s = math.cos(cfg.calibration.rotation), math.sin(cfg.calibration.rotation)
    R = np.array([[c, -s], [s, c]])
    tr, tc = cfg.target_rc
    pts = np.zeros((cfg.rows, cfg.cols, 2))
    for r in range(cfg.rows):
        for col in range(cfg.cols):
            pts[r, col] = centre + R @ (np.array([col - tc, r - tr]) * cfg.pitch)
    order = [(r, col) for r in range(cfg.rows) for col in (range(cfg.cols) if r % 2 == 0 else range(cfg.cols - 1, -1, -1))]
    return pts, order


def fine_points(cfg: SampleConfig, centre: np.ndarray) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """World x/y of the fine grid's nodes (n, n, 2) about ``centre`` and a serpentine order."""
    k = int(round(cfg.fine_half / cfg.fine_pitch))
    n = 2 * k + 1
    c, s = math.cos(cfg.calibration.rotation), math.sin(cfg.calibration.rotation)
    R = np.array([[c, -s], [s, c]])
    pts = np.zeros((n, n, 2))
    for r in range(n):
        for col in range(n):
            pts[r, col] = centre + R @ (np.array([col - k, r - k]) * cfg.fine_pitch)
    order = [(r, col) for r in range(n) for col in (range(n) if r % 2 == 0 else range(n - 1, -1, -1))]
    return pts, order


class _Toucher:
    """Sets the held gear down at one node after another (see :class:`Touch`) and reads there."""

    def __init__(self, system: RobotSystem, robot: RobotMotion, servo: CartesianServo, cfg: SampleConfig,
                 peg_top: float) -> None:
        self.system, self.robot, self.servo, self.cfg, self.peg_top = system, robot, servo, cfg, peg_top
        self.tcp_z = lambda: float(robot.tcp_pose()[2, 3])

    def visit(self, x: float, y: float, where: str) -> tuple[np.ndarray, np.ndarray, bool]:
        """Touch at (x, y): (image (H, W, 3), wrench (6,) float32, dropped)."""
        sysm, cfg = self.system, self.cfg
        touch = Touch(self.servo, x, y, self.peg_top, cfg.touch_params, sysm.ft)
        t_end = sysm.now() + 3.0
        dropped = False
        while not touch.done:
            fz = float(sysm.ft.read().force[2])
            if not math.isfinite(fz):
                raise HardwareError(f"sampling: the force sensor reads NaN at {where}")
            touch.tick(fz, sysm.now())
            if touch.phase.value in ("press", "rest") and self.tcp_z() < self.peg_top - cfg.drop_depth:
                dropped = True
                break
            if sysm.now() > t_end:
                raise RunError(f"sampling: the touch at {where} did not come to rest within 3 s "
                               f"({touch.phase.value}); the taught peg top may be wrong")
            self.robot.command(*self.servo.update(fz))
            sysm.step()
        w = touch.wrench if touch.wrench is not None else sysm.ft.read()  # a plain touch (or a drop): now
        wrench = np.concatenate([w.force, w.torque]).astype(np.float32)
        return _capture(sysm, where), wrench, dropped


def _capture(system: RobotSystem, where: str) -> np.ndarray:
    for _ in range(5):  # a dropped frame is retried
        frame = system.camera.capture()
        if frame is not None:
            return frame.rgb
    raise HardwareError(f"sampling: the camera dropped 5 frames in a row at {where}")


def _touch_grid(toucher: _Toucher, pts: np.ndarray, order: list[tuple[int, int]], size: tuple[int, int],
                label: str, progress: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rows, cols = pts.shape[:2]
    h, w = size
    images = np.zeros((rows, cols, h, w, 3), np.uint8)
    wrench = np.zeros((rows, cols, 6), np.float32)
    dropped = np.zeros((rows, cols), bool)
    for r, col in tqdm(order, desc=f"touching {label}", unit="pt", disable=not progress):
        rgb, wrench[r, col], dropped[r, col] = toucher.visit(float(pts[r, col, 0]), float(pts[r, col, 1]),
                                                             f"{label} node ({r}, {col})")
        images[r, col] = preprocess(rgb, size)
    return images, wrench, dropped


def _run_until_done(system: RobotSystem, robot: RobotMotion, ref: Any) -> None:
    t0 = system.now()
    while True:
        t = system.now() - t0
        q, v, _ = ref.state(t)
        robot.command(q, v if t < ref.duration else np.zeros_like(v))
        system.step()
        if t >= ref.duration:
            return


def teach_peg(system: RobotSystem, robot: RobotMotion, task: Path, yaw: float) -> tuple[np.ndarray, float]:
    """Run the teach-in tree; the taught peg axis x/y (the tool's measured position once the
    bore dropped over the peg, m, W) and the taught peg-top height (m, W)."""
    root = load_tree(task, [f"Grasp.yaw_deg={math.degrees(yaw)!r}"])
    res = run_tree(root, system, max_sim_time=120, setup_kwargs={"robot": robot, "models": {}})
    if not res.success:
        raise RunError(f"sampling: the teach-in ({task}) failed: {res.reason}; the peg was not found")
    bb = py_trees.blackboard.Blackboard
    taught = robot.tcp_pose()[:2, 3].copy()
    top = float(bb.get(keys.PEG_TOP_Z)) if bb.exists(keys.PEG_TOP_Z) else float(bb.get(keys.CONTACT_HEIGHT))
    return taught, top


def sample_grid(cfg: SampleConfig, seed: int, out: Path, progress: bool = True,
                teach_task: Path | None = None) -> GridData:
    """Teach the peg in, then record the grid about it (see the module doc); ``teach_task``
    defaults to ``configs/`` + ``cfg.teach_task``."""
    settings = dict(cfg.backend)
    settings.setdefault("scene", {})
    if isinstance(settings["scene"], dict):
        settings["scene"] = {**settings["scene"], "seed": settings["scene"].get("seed", seed)}
    task = teach_task or CONFIGS / cfg.teach_task
    if not task.is_file():
        raise ConfigError(f"sample config: teach_task: {task} not found")
    system = registry.create(settings, "sample config")
    wall0 = time.perf_counter()
    system.configure()
    system.activate()
    try:
        robot = RobotMotion(system, cfg.motion)
        centre, peg_top = teach_peg(system, robot, task, cfg.yaw)
        taught = centre + np.asarray(cfg.calibration.translation)
        # lift the bore straight off the peg before anything moves sideways
        x, y, z_now = robot.tcp_pose()[:3, 3]
        _run_until_done(system, robot, robot.plan_line(tool_down((x, y, max(z_now, peg_top) + 0.01), cfg.yaw),
                                                       speed=0.01))
        pts, order = grid_points(cfg, taught)
        z = peg_top + cfg.hover
        r0, c0 = order[0]
        ref = robot.plan_joint(tool_down((pts[r0, c0, 0], pts[r0, c0, 1], z + 0.01), cfg.yaw))
        _run_until_done(system, robot, ref)
        _run_until_done(system, robot, robot.plan_line(tool_down((pts[r0, c0, 0], pts[r0, c0, 1], z), cfg.yaw),
                                                       speed=0.02))
        servo = robot.servo()
        servo.limits = dataclasses.replace(servo.limits, lin_speed=cfg.speed)
        servo.hold_height(z)
        wall_grid0 = time.perf_counter()  # the teach-in and the first move are over: the grid itself from here
        h, w = cfg.image_size
        touched: dict[str, Any] = {}
        if cfg.touch:
            toucher = _Toucher(system, robot, servo, cfg, peg_top)
            images, wrench, dropped = _touch_grid(toucher, pts, order, (h, w), "grid", progress)
            fpts, forder = fine_points(cfg, taught)
            fimg, fwrench, fdropped = _touch_grid(toucher, fpts, forder, (h, w), "fine grid", progress)
            touched = {"wrench": wrench, "dropped": dropped,
                       "fine": FineGrid(images=fimg, wrench=fwrench, dropped=fdropped, pitch=cfg.fine_pitch)}
            order = []  # recorded
        else:
            images = np.zeros((cfg.rows, cfg.cols, h, w, 3), np.uint8)
        for r, col in tqdm(order, desc="sampling grid", unit="pt", disable=not progress or not order):
            servo.move_xy(*pts[r, col])
            while not servo.xy_settled:
                robot.command(*servo.update(0.0))
                system.step()
            t_set = system.now()
            while system.now() - t_set < cfg.settle - 1e-9:
                robot.command(*servo.update(0.0))
                system.step()
            images[r, col] = preprocess(_capture(system, f"cell ({r}, {col})"), (h, w))
        wall_end = time.perf_counter()
        wall, grid_wall = wall_end - wall0, wall_end - wall_grid0
        points = cfg.rows * cfg.cols + (int(touched["fine"].dropped.size) if cfg.touch else 0)
        meta = {
            "config": config.to_dict(cfg), "seed": seed, "sim_time_s": round(system.now(), 3),
            "wall_time_s": round(wall, 2), "teach_wall_s": round(wall_grid0 - wall0, 2),
            "grid_wall_s": round(grid_wall, 2), "points": points,
            "points_per_s": round(points / grid_wall, 3) if grid_wall > 0 else None, "taught_centre_m": taught.tolist(), "taught_peg_top_m": peg_top,
            "calibration_error": config.to_dict(cfg.calibration), "hover_m": cfg.hover,
            "camera": {"width": system.camera.intrinsics.width, "height": system.camera.intrinsics.height},
            "world": str(settings.get("world", "realistic")),
        }
        if cfg.touch:
            meta["touch"] = {**config.to_dict(cfg.touch_params), "fine_pitch_m": cfg.fine_pitch,
                             "fine_half_m": cfg.fine_half, "drop_depth_m": cfg.drop_depth,
                             "dropped_nodes": int(touched["dropped"].sum()),
                             "fine_dropped_nodes": int(touched["fine"].dropped.sum())}
        data = GridData(images=images, pitch=cfg.pitch, target_rc=(int(cfg.target_rc[0]), int(cfg.target_rc[1])),
                        meta=meta, **touched)
        save_grid(out, data)
        return data
    finally:
        system.shutdown()
        py_trees.blackboard.Blackboard.clear()
