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
from hw import registry
from hw.capabilities import SimTiming, missing_capability
from hw.interface import RobotSystem
from taskctl.motion.robot import RobotMotion
from taskctl.runner import run_tree


class _Camera(py_trees.behaviour.Behaviour):
    def __init__(self, system: RobotSystem, rate_hz: float) -> None:
        super().__init__("camera")
        self.system, self.period, self.next, self.frames = system, 1.0 / rate_hz, 0.0, 0

    def update(self) -> Status:
        if self.system.now() >= self.next:
            self.system.camera.capture()
            self.frames += 1
            self.next += self.period
        return Status.RUNNING


def bench_realtime(width: int = 320, height: int = 240, rate_hz: float = 10.0) -> dict[str, Any]:
    system = registry.create({"type": "pybullet", "camera": {"width": width, "height": height}}, "bench realtime")
    if not isinstance(system, SimTiming):
        raise missing_capability(system, SimTiming, "bench realtime")
    system.configure()
    system.activate()
    try:
        robot = RobotMotion(system)
        work = py_trees.composites.Sequence("work", memory=True, children=[
            Grasp("Grasp", GraspParams()), Return("Return", ReturnParams())])
        cam = _Camera(system, rate_hz)
        root = py_trees.composites.Parallel("bench", policy=ParallelPolicy.SuccessOnSelected([work]), children=[work, cam])
        w0 = system.wall_times()
        t0 = time.perf_counter()
        res = run_tree(root, system, max_sim_time=30, setup_kwargs={"robot": robot}, settle_s=0.0)
        wall = time.perf_counter() - t0
        w1 = system.wall_times()
        w = {k: w1[k] - w0[k] for k in w0}
        sim = res.sim_time
        physics, render = w["physics_s"], w["render_s"]
        ticks = max(1, round(sim / system.control_period))
        # Where each simulated second goes (wall seconds): the real-time factor is 1 / their sum.
        per_sim_s = {"physics": physics / sim, "camera": render / sim, "controller": (wall - physics - render) / sim}
        return {"realtime_factor": round(sim / wall, 3), "sim_time_s": round(sim, 3),
                "wall_time_s": round(wall, 3), "camera": f"{width}x{height} at {rate_hz:g} Hz", "frames": cam.frames,
                "status": res.status.name,
                "physics_ms_per_step": round(physics / max(1, w["steps"]) * 1e3, 4),
                "render_ms_per_frame": round(render / max(1, w["frames"]) * 1e3, 3),
                "controller_ms_per_tick": round((wall - physics - render) / ticks * 1e3, 4),
                "wall_s_per_sim_s": {k: round(v, 4) for k, v in per_sim_s.items()}}
    finally:
        system.shutdown()
