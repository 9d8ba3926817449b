"""Record the offline grid in the simulated cell, as the paper records it on the robot.

The robot, holding the gear, drives over a 30-row x 35-column grid at 1 mm pitch about the
taught peg position at the alignment height and records the wrist image at every point. It
drives by the grid alone: the grid is laid out about the taught position, and the peg's
true centre is never used to drive. The taught position is the simulator's peg axis plus an
optional calibration error (a translation and a rotation of the grid's axes about the
taught centre), because the paper traces DQN's failures to exactly that mismatch.

The gear hovers ``hover`` above the peg top, so nothing touches while the grid is recorded.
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

from behaviors.grasp import Grasp, GraspParams
from hw import registry
from hw.interface import RobotSystem
from taskctl import config
from taskctl.config import nonnegative, positive
from taskctl.errors import ConfigError, HardwareError
from taskctl.motion.robot import MotionConfig, RobotMotion, tool_down
from taskctl.policy.observation import preprocess
from taskctl.runner import run_tree
from taskctl.training.grid import GridData, save_grid


@dataclass(frozen=True, kw_only=True)
class CalibrationError:
    translation: tuple[float, float] = (0.0, 0.0)  # m, taught centre minus true peg axis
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


def _run_until_done(system: RobotSystem, robot: RobotMotion, ref: Any) -> None:
    t0 = system.now()
    while True:
        t = system.now() - t0
        q, v, _ = ref.state(t)
        robot.command(q, v if t < ref.duration else np.zeros_like(v))
        system.step()
        if t >= ref.duration:
            return


def sample_grid(cfg: SampleConfig, seed: int, out: Path, progress: bool = True) -> GridData:
    from tqdm import tqdm

    settings = dict(cfg.backend)
    settings.setdefault("scene", {})
    if isinstance(settings["scene"], dict):
        settings["scene"] = {**settings["scene"], "seed": settings["scene"].get("seed", seed)}
    system = registry.create(settings, "sample config")
    wall0 = time.perf_counter()
    system.configure()
    system.activate()
    try:
        truth = system.truth
        if truth is None:
            raise ConfigError("taskctl sample needs a simulated backend (ground truth of the taught peg position)")
        robot = RobotMotion(system, cfg.motion)
        res = run_tree(Grasp("Grasp", GraspParams(yaw=cfg.yaw)), system, max_sim_time=20,
                       setup_kwargs={"robot": robot})
        if not res.success:
            raise HardwareError(f"sampling: the gear could not be grasped ({res.reason})")
        peg = truth.peg_top()
        taught = peg[:2] + np.asarray(cfg.calibration.translation)
        pts, order = grid_points(cfg, taught)
        z = peg[2] + cfg.hover
        r0, c0 = order[0]
        ref = robot.plan_joint(tool_down((pts[r0, c0, 0], pts[r0, c0, 1], z + 0.01), cfg.yaw))
        _run_until_done(system, robot, ref)
        _run_until_done(system, robot, robot.plan_line(tool_down((pts[r0, c0, 0], pts[r0, c0, 1], z), cfg.yaw),
                                                       speed=0.02))
        servo = robot.servo()
        servo.limits = dataclasses.replace(servo.limits, lin_speed=cfg.speed)
        servo.hold_height(z)
        h, w = cfg.image_size
        images = np.zeros((cfg.rows, cfg.cols, h, w, 3), np.uint8)
        for r, col in tqdm(order, desc="sampling grid", unit="pt", disable=not progress):
            servo.move_xy(*pts[r, col])
            while not servo.xy_settled:
                robot.command(*servo.update(0.0))
                system.step()
            t_set = system.now()
            while system.now() - t_set < cfg.settle - 1e-9:
                robot.command(*servo.update(0.0))
                system.step()
            frame = None
            for _ in range(5):  # a dropped frame is retried
                frame = system.camera.capture()
                if frame is not None:
                    break
            if frame is None:
                raise HardwareError(f"sampling: the camera dropped 5 frames in a row at cell ({r}, {col})")
            images[r, col] = preprocess(frame.rgb, (h, w))
        wall = time.perf_counter() - wall0
        meta = {
            "config": config.to_dict(cfg), "seed": seed, "sim_time_s": round(system.now(), 3),
            "wall_time_s": round(wall, 2), "taught_centre_m": taught.tolist(), "true_peg_m": peg[:2].tolist(),
            "calibration_error": config.to_dict(cfg.calibration), "hover_m": cfg.hover,
            "camera": {"width": system.camera.intrinsics.width, "height": system.camera.intrinsics.height},
        }
        data = GridData(images=images, pitch=cfg.pitch, target_rc=(int(cfg.target_rc[0]), int(cfg.target_rc[1])),
                        meta=meta)
        save_grid(out, data)
        return data
    finally:
        system.shutdown()
        py_trees.blackboard.Blackboard.clear()
