"""The physics contract of the cell: does the bore seat on the peg when (and only when) it
should, and do the teeth block or mesh as real teeth do?

With the gear held in the gripper (grasped by the real ``Grasp`` behaviour), each trial
starts from the same snapshot, puts the gear's axis at a known lateral offset from the
peg's axis (simulator ground truth, the grasp offset included: this checks physics, not
perception) with its teeth in phase with the mounted gear, and runs the real
``ApproachUntilForce`` guarded descent. A trial *seats* when the gear ends on the peg's
shoulder at the geometric seat height, is *blocked* when it ends on the peg's top face,
and *stopped* anywhere else (a jam, or the teeth). The radial clearance is 0.15 mm on the
bore's flats (0.152 mm in the directions swept), so every offset up to 0.14 mm must seat
and every offset from 0.16 mm must be blocked, with the contacts sinking at most 0.03 mm.

Then the mesh checks: teeth in phase (the gear should slide down into mesh untouched), half
a tooth pitch out (blocked on the mounted gear's teeth) and, from there, the bounded rotary
search of ``RotateToMesh``; and the capture sweep of a chamfered peg (``bench_capture``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import py_trees

from behaviors.mesh import RotateParams, RotateToMesh
from hw.pybullet import BackendConfig, PybulletSystem
from taskctl.core import keys
from taskctl.evaluation.bench_capture import bench_capture
from taskctl.evaluation.insertion_trials import (
    directions,
    grasped,
    guarded_descent,
    in_phase_yaw,
    offset_trial,
    tool_yaw,
)
from taskctl.motion.robot import RobotMotion
from taskctl.run.loop import run_tree

OFFSETS_MM = (0.0, 0.05, 0.1, 0.12, 0.14, 0.15, 0.16, 0.18, 0.2, 0.25, 0.3, 0.5, 1.0, 3.0)
SEATS_UP_TO_MM = 0.14  # every offset up to this seats
BLOCKED_FROM_MM = 0.16  # every offset from this is blocked
PENETRATION_MAX_MM = 0.03  # deepest contact allowed during a trial
CLEARANCE_TOLERANCE_MM = 0.01  # the onset of blocking is the geometric play within this
CLEARANCE_RESOLUTION_MM = 0.001  # the bisection of the onset stops at this bracket


def _mesh_checks(system: PybulletSystem, robot: RobotMotion, snapshot: object, f_z: float) -> dict[str, Any]:
    """Teeth in phase, half a pitch out, and the rotary search from there (zero lateral offset)."""
    system.restore_state(snapshot)
    yaw0 = tool_yaw(robot)
    in_phase = guarded_descent(system, robot, (0.0, 0.0), in_phase_yaw(system, robot), f_z, travel=0.03)
    in_phase_seated = bool(system.cell_truth.meshed())
    system.restore_state(snapshot)
    half = guarded_descent(system, robot, (0.0, 0.0), in_phase_yaw(system, robot) + system.gear_spec.pitch_angle / 2,
                            f_z, travel=0.03)
    py_trees.blackboard.Blackboard.set(keys.TOOL_YAW, yaw0)  # the grasp's nominal yaw
    # the descent stopped on the teeth: the rotary search measures its depths from the peg top
    py_trees.blackboard.Blackboard.set(keys.PEG_TOP_Z, float(system.cell_truth.peg_top()[2]))
    half_blocked = bool(system.cell_truth.seated() and not system.cell_truth.meshed()
                        and half["final_height_mm"] > -4.5)
    rotate = RotateToMesh("RotateToMesh", RotateParams())
    rot = run_tree(rotate, system, max_sim_time=10, setup_kwargs={"robot": robot})
    return {"in_phase_seated": in_phase_seated, "half_pitch_blocked": half_blocked,
            "rotary_search_meshed": bool(rot.success and system.cell_truth.meshed()),
            "in_phase_final_height_mm": in_phase["final_height_mm"],
            "half_pitch_final_height_mm": half["final_height_mm"],
            "in_phase_peak_penetration_mm": in_phase["peak_penetration_mm"],
            "rotary_search_time_s": round(rot.sim_time, 3),
            "rotary_search_message": rotate.feedback_message}


def geometric_clearance(system: PybulletSystem, direction_deg: float) -> float:
    """Radial play (m) of the held gear's polygonal bore on the peg in the platform-frame
    direction ``direction_deg``, with the teeth in phase (the trials' yaw): the flats give
    bore - peg radius, the corners up to 1/cos(pi/n) of that."""
    spec, X = system.gear_spec, system.cell_truth.gear_pose()
    gear_yaw = math.atan2(X[1, 0], X[0, 0]) - system.cell_truth.gear_yaw_error()
    a = math.radians(direction_deg) + system.cell.platform_yaw - gear_yaw
    seg = 2 * math.pi / spec.hub_segments
    off_flat = (a + seg / 2) % seg - seg / 2  # from the nearest flat's normal
    return (spec.bore_radius - system.cfg.scene.parts.peg_radius) / math.cos(off_flat)


def clearance_onset(system: PybulletSystem, robot: RobotMotion, snapshot: object, direction_deg: float,
                    lo_mm: float, hi_mm: float, resolution_mm: float, f_z: float = 5.0) -> dict[str, Any]:
    """Bisect the offset at which the gear stops seating (``lo_mm`` seats, ``hi_mm`` is blocked)."""
    trials = 0
    stopped: list[float] = []
    while hi_mm - lo_mm > resolution_mm:
        mid = round((lo_mm + hi_mm) / 2, 6)
        outcome = offset_trial(system, robot, snapshot, mid, direction_deg, f_z)["outcome"]
        trials += 1
        if outcome == "seated":
            lo_mm = mid
        else:
            hi_mm = mid
            if outcome != "blocked":
                stopped.append(mid)
    return {"direction_deg": direction_deg, "effective_mm": round((lo_mm + hi_mm) / 2, 5),
            "geometric_mm": round(geometric_clearance(system, direction_deg) * 1e3, 5),
            "seats_at_mm": lo_mm, "blocked_at_mm": hi_mm, "trials": trials, "stopped_at_mm": stopped}


def _bracket(trials: list[dict[str, Any]], direction_deg: float) -> tuple[float, float]:
    """The smallest blocked offset (mm) in a direction and the largest seated one below it."""
    mine = [t for t in trials if t["direction_deg"] == direction_deg or t["offset_mm"] == 0]
    hi = min((t["offset_mm"] for t in mine if t["outcome"] == "blocked"), default=max(OFFSETS_MM))
    lo = max((t["offset_mm"] for t in mine if t["outcome"] == "seated" and t["offset_mm"] < hi), default=0.0)
    return lo, hi


def contract(trials: list[dict[str, Any]], mesh: dict[str, Any], clearance: list[dict[str, Any]],
             capture: dict[str, Any]) -> dict[str, Any]:
    """The clearance contract (on the cell's edges; sharp by default): the trials seat up to
    0.14 mm and are blocked from 0.16 mm, no contact sinks more than 0.03 mm, the bisected
    onset of blocking is the geometric play within 0.01 mm in every direction, the mesh
    checks pass, and no capture trial on the shipped edges jams (a chamfer swept only as a
    candidate reports its jams without failing the contract)."""
    seats = all(t["outcome"] == "seated" for t in trials if t["offset_mm"] <= SEATS_UP_TO_MM)
    blocked = all(t["outcome"] == "blocked" for t in trials if t["offset_mm"] >= BLOCKED_FROM_MM)
    deepest = max((t["peak_penetration_mm"] for t in trials), default=0.0)
    worst = max((abs(c["effective_mm"] - c["geometric_mm"]) for c in clearance), default=0.0)
    # a gear stopped part-way in (not seated, not on the peg top) at an offset within the
    # tolerance of the geometric play is the onset itself, where the bore's rim rests on the
    # peg's edge (reported in stopped_at_mm); a stop anywhere else breaks the contract
    clearance_ok = worst <= CLEARANCE_TOLERANCE_MM and not any(
        abs(s - c["geometric_mm"]) > CLEARANCE_TOLERANCE_MM for c in clearance for s in c["stopped_at_mm"])
    mesh_ok = bool(mesh["in_phase_seated"] and mesh["half_pitch_blocked"] and mesh["rotary_search_meshed"])
    capture_ok = bool(capture["ok"] or not capture["shipped"])
    return {"seats_up_to_mm": SEATS_UP_TO_MM, "blocked_from_mm": BLOCKED_FROM_MM,
            "penetration_max_mm": PENETRATION_MAX_MM, "clearance_tolerance_mm": CLEARANCE_TOLERANCE_MM,
            "peak_penetration_mm": deepest, "worst_clearance_error_mm": round(worst, 5),
            "seats": seats, "blocked": blocked, "penetration_ok": deepest <= PENETRATION_MAX_MM,
            "clearance_ok": clearance_ok, "mesh_ok": mesh_ok, "capture_ok": capture_ok,
            "ok": bool(seats and blocked and deepest <= PENETRATION_MAX_MM and clearance_ok and mesh_ok and capture_ok)}


def bench_insertion(offsets_mm: tuple[float, ...] | None = None, seed: int = 0, f_z: float = 5.0,
                    backend: BackendConfig | None = None, make: Callable[[], Any] | None = None) -> dict[str, Any]:
    """Every offset (default :data:`OFFSETS_MM`) in four directions (offset 0 once), the
    bisected onset of blocking in each, the mesh checks, the capture sweep (see
    :mod:`taskctl.evaluation.bench_capture`) and the contract.

    ``make``: another engine's cell (``hw.mujoco``), whose sharp peg has no capture sweep
    (the chamfer is pybullet's candidate geometry): the sweep is reported as not run."""
    dirs = directions(seed)
    system, robot = grasped(backend, make)
    try:
        snapshot = system.save_state()
        trials = [offset_trial(system, robot, snapshot, off, d, f_z)
                  for off in (OFFSETS_MM if offsets_mm is None else offsets_mm) for d in (dirs if off > 0 else dirs[:1])]
        clearance = [clearance_onset(system, robot, snapshot, d, *_bracket(trials, d), CLEARANCE_RESOLUTION_MM, f_z)
                     for d in dirs]
        mesh = _mesh_checks(system, robot, snapshot, f_z)
        physics = dataclasses.asdict(system.cfg.scene.physics)
    finally:
        system.shutdown()
    capture = bench_capture(seed=seed, f_z=f_z, backend=backend) if make is None else {
        "peg_chamfer_mm": 0.0, "shipped": False, "ok": True, "trials": [], "outcomes": {},
        "not_run": "this engine's cell builds the sharp peg only"}
    return {"physics": physics, "trials": trials, "clearance": clearance, "mesh": mesh, "capture": capture,
            "contract": contract(trials, mesh, clearance, capture)}
