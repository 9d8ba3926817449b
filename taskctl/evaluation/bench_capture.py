"""Capture range of a chamfered peg: from which lateral offsets does a machined edge guide
the held gear onto the peg?

Each trial starts from the same post-grasp snapshot, runs the insertion bench's guarded
descent (teeth in phase, the gear's axis at the offset) and, when the gear did not go
straight down, presses it lightly while yielding sideways to the contact's lateral force,
as a laterally compliant (impedance-controlled) arm does and as Align does when the bore
catches on the peg's edge. It ends ``seated`` (on the shoulder at the seat height),
``blocked`` (resting on the peg's top face), ``jammed`` (stopped for ``JAM_TIME`` anywhere
between the two: on a 45 deg face with friction 0.3 a real part would slide, so a jam is
numerical, never physics) or ``moving`` (still sliding below the peg top when the press
time ran out).

The press yields to the true contact force on the gear (a passively compliant wrist), not
to the wrist F/T's lateral reading: pressing on the peg top, that reading carries about
5 N sideways that the contacts do not (pybullet's joint reaction with the grasp constraint).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import py_trees
from py_trees.common import Status

from behaviors.base import RobotLeaf
from hw.pybullet import BackendConfig, PybulletSystem
from hw.pybullet._quiet import pybullet as p
from taskctl.evaluation.insertion_trials import (
    HEIGHT_TOLERANCE,
    Monitor,
    directions,
    grasped,
    offset_trial,
    outcome,
)
from taskctl.motion.robot import RobotMotion
from taskctl.run.loop import run_tree

CAPTURE_OFFSETS_MM = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
CHAMFER = 0.5e-3  # m, the peg chamfer swept when the scene's peg is sharp (C0.5, notes/physics.md)
PRESS_FORCE = 3.0  # N, Align's light push
COMPLY_GAIN = 2.5e-4  # m/(N s), Align's yield to the lateral force (here without a deadband)
PRESS_TIME = 8.0  # s, at most: the servo sinks at 3 mm/s and the seat is 14 mm below the peg top
JAM_TIME = 0.5  # s: stopped this long between the peg top and the seat = jammed
JAM_MOTION = 2e-6  # m: "stopped" = the gear moved less than this in JAM_TIME


class _CompliantPress(RobotLeaf):
    """Press down at PRESS_FORCE, yield in x/y to the lateral force; classify the end state."""

    def __init__(self, system: PybulletSystem) -> None:
        super().__init__("CompliantPress")
        self.cell_system = system
        self.outcome = "moving"
        self._track: list[tuple[float, np.ndarray]] = []

    def initialise(self) -> None:
        self.servo = self.arm.servo()
        self.servo.press(PRESS_FORCE)
        self._t0 = self.now()
        self._track = []

    def _stopped_for(self, now: float, pos: np.ndarray) -> bool:
        self._track = [(t, x) for t, x in self._track if t >= now - JAM_TIME] + [(now, pos)]
        span = self._track[-1][0] - self._track[0][0]
        return span >= JAM_TIME - 1e-9 and max(float(np.linalg.norm(x - pos)) for _, x in self._track) < JAM_MOTION

    def update(self) -> Status:
        w = contact_force(self.cell_system)
        now, cell = self.now(), self.cell_system.cell
        pos = self.cell_system.cell_truth.gear_pose()[:3, 3].copy()
        if self._stopped_for(now, pos):  # at rest: where?
            now_at = outcome(self.cell_system)
            tilted_on_top = pos[2] > cell.peg_top_z + HEIGHT_TOLERANCE  # on the top face's edge, above the peg
            self.outcome = now_at if now_at != "stopped" else ("blocked" if tilted_on_top else "jammed")
        elif now - self._t0 < PRESS_TIME:
            self.servo.comply_xy(float(w[0]), float(w[1]), COMPLY_GAIN)
            q, v = self.servo.update(self.fz())
            self.arm.command(q, v)
            return Status.RUNNING
        elif pos[2] >= cell.peg_top_z - HEIGHT_TOLERANCE:
            self.outcome = "blocked"  # still creeping sideways on the top face, but on it
        self.arm.hold()
        self.feedback_message = self.outcome
        return Status.SUCCESS


def contact_force(system: PybulletSystem) -> np.ndarray:
    """Sum of the contact forces (N, world) that the platform's bodies exert on the held gear."""
    cell, total = system.cell, np.zeros(3)
    for body in cell.platform_bodies:
        for c in p.getContactPoints(cell.gear, body, physicsClientId=system.cid):
            # normal from the body to the gear (B to A), then the two friction directions
            total += np.array(c[7]) * c[9] + np.array(c[11]) * c[10] + np.array(c[13]) * c[12]
    return total


def capture_trial(system: PybulletSystem, robot: RobotMotion, snapshot: object, offset_mm: float,
                  direction_deg: float, f_z: float = 5.0) -> dict[str, Any]:
    """The guarded descent at the offset, then (unless it seated) the compliant press."""
    trial = offset_trial(system, robot, snapshot, offset_mm, direction_deg, f_z)
    out = {"offset_mm": offset_mm, "direction_deg": direction_deg, "contact_height_mm": trial["final_height_mm"],
           "entry_offset_mm": trial["entry_offset_mm"]}
    if trial["outcome"] == "seated":
        return {**out, "outcome": "seated", "press_time_s": 0.0, "final_height_mm": trial["final_height_mm"],
                "peak_penetration_mm": trial["peak_penetration_mm"]}
    press, monitor = _CompliantPress(system), Monitor(system)
    root = py_trees.composites.Parallel("press", policy=py_trees.common.ParallelPolicy.SuccessOnSelected([press]),
                                        children=[press, monitor])
    t0 = system.now()
    run_tree(root, system, max_sim_time=PRESS_TIME + 2 * JAM_TIME, setup_kwargs={"robot": robot}, settle_s=0.0)
    z = system.cell_truth.gear_pose()[2, 3]
    return {**out, "outcome": press.outcome, "press_time_s": round(system.now() - t0, 3),
            "final_height_mm": round((z - system.cell.peg_top_z) * 1e3, 4),
            "peak_penetration_mm": round(max(monitor.penetration * 1e3, trial["peak_penetration_mm"]), 4)}


def bench_capture(offsets_mm: tuple[float, ...] | None = None, seed: int = 0, f_z: float = 5.0,
                  backend: BackendConfig | None = None) -> dict[str, Any]:
    """Every capture offset (default :data:`CAPTURE_OFFSETS_MM`) in four directions, on the
    backend's peg chamfer, or :data:`CHAMFER` where that peg is sharp."""
    backend = backend or BackendConfig(world="ideal")
    parts = backend.scene.parts
    shipped = parts.peg_chamfer > 0  # the cell's own edges, or a candidate chamfer on a sharp cell's peg
    if not shipped:
        scene = dataclasses.replace(backend.scene, parts=dataclasses.replace(parts, peg_chamfer=CHAMFER))
        backend = dataclasses.replace(backend, scene=scene)
    system, robot = grasped(backend)
    try:
        snapshot = system.save_state()
        trials = [capture_trial(system, robot, snapshot, off, d, f_z)
                  for off in (CAPTURE_OFFSETS_MM if offsets_mm is None else offsets_mm) for d in directions(seed)]
        counts = {k: sum(t["outcome"] == k for t in trials) for k in ("seated", "blocked", "jammed", "moving")}
        seated = [t["offset_mm"] for t in trials if t["outcome"] == "seated"]
        return {"peg_chamfer_mm": round(backend.scene.parts.peg_chamfer * 1e3, 4), "shipped": shipped,
                "press_force_n": PRESS_FORCE,
                "comply_gain_m_per_n_s": COMPLY_GAIN, "press_time_s": PRESS_TIME, "jam_time_s": JAM_TIME,
                "trials": trials, "outcomes": counts, "largest_seated_offset_mm": max(seated, default=None),
                "ok": counts["jammed"] == 0}
    finally:
        system.shutdown()
