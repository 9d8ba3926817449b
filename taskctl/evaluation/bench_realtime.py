"""Real-time factor of the simulated cell: simulated seconds per wall second while the arm
moves (a grasp and the return to the viewing pose, with real contacts) and the wrist camera
renders at 10 Hz."""

from __future__ import annotations

import time
from typing import Any

import py_trees
from py_trees.common import ParallelPolicy, Status

from behaviors.grasp import Grasp, GraspParams
from behaviors.move import Return, ReturnParams
from hw.pybullet import BackendConfig, PybulletSystem
from hw.pybullet.system import CameraConfig
from taskctl.motion.robot import RobotMotion
from taskctl.runner import run_tree


class _Camera(py_trees.behaviour.Behaviour):
    def __init__(self, system: PybulletSystem, rate_hz: float) -> None:
        super().__init__("camera")
        self.system, self.period, self.next, self.frames = system, 1.0 / rate_hz, 0.0, 0

    def update(self) -> Status:
        if self.system.now() >= self.next:
            self.system.camera.capture()
            self.frames += 1
            self.next += self.period
        return Status.RUNNING


def bench_realtime(width: int = 320, height: int = 240, rate_hz: float = 10.0) -> dict[str, Any]:
    system = PybulletSystem(BackendConfig(camera=CameraConfig(width=width, height=height)))
    system.configure()
    system.activate()
    try:
        robot = RobotMotion(system)
        work = py_trees.composites.Sequence("work", memory=True, children=[
            Grasp("Grasp", GraspParams()), Return("Return", ReturnParams())])
        cam = _Camera(system, rate_hz)
        root = py_trees.composites.Parallel("bench", policy=ParallelPolicy.SuccessOnSelected([work]), children=[work, cam])
        t0 = time.perf_counter()
        res = run_tree(root, system, max_sim_time=30, setup_kwargs={"robot": robot}, settle_s=0.0)
        wall = time.perf_counter() - t0
        return {"realtime_factor": round(res.sim_time / wall, 3), "sim_time_s": round(res.sim_time, 3),
                "wall_time_s": round(wall, 3), "camera": f"{width}x{height} at {rate_hz:g} Hz", "frames": cam.frames,
                "status": res.status.name}
    finally:
        system.shutdown()
