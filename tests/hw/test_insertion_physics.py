"""The contact physics of the insertion, on sharp edges: with the gear held by the real Grasp
behaviour, the real guarded descent (ApproachUntilForce, via the insertion benches' trial) seats
the bore on the peg's shoulder at 0 and 0.14 mm lateral offset, is blocked on the peg's top
at 0.16 mm (0.15 mm radial clearance on the bore's flats), and no contact sinks more than
0.03 mm. Every trial starts from the same snapshot, just after the grasp."""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import py_trees
import pytest

from hw.pybullet import BackendConfig, PybulletSystem
from hw.pybullet.scene import PartsConfig, SceneConfig
from taskctl.core import keys
from taskctl.evaluation.bench_capture import capture_trial
from taskctl.evaluation.bench_insertion import PENETRATION_MAX_MM, geometric_clearance
from taskctl.evaluation.insertion_trials import (
    HEIGHT_TOLERANCE,
    grasped,
    guarded_descent,
    offset_trial,
    tool_yaw,
)
from taskctl.motion.robot import RobotMotion

F_Z = 5.0  # N, contact threshold of the descent
Held = tuple[PybulletSystem, RobotMotion, dict[str, Any]]
DIRECTIONS = pytest.mark.parametrize("direction", [0.0, 90.0, 180.0, 270.0])


@pytest.fixture(scope="module")
def held() -> Iterator[Held]:
    system, robot = grasped()
    try:
        yield system, robot, system.save_state()
    finally:
        system.shutdown()


def test_aligned_gear_slides_down_onto_the_shoulder(held: Held) -> None:
    system, robot, snap = held
    r = offset_trial(system, robot, snap, 0.0, 0.0, F_Z)
    assert r["outcome"] == "seated" and r["seated"], r
    assert abs(r["seat_height_error_mm"]) <= HEIGHT_TOLERANCE * 1e3  # at the geometric seat height
    assert r["final_height_mm"] < -13.9  # the whole way down the peg (16 mm tall, 2 mm shoulder)
    assert r["lateral_error_mm"] < 0.15  # within the radial clearance
    assert 0 < r["peak_penetration_mm"] <= PENETRATION_MAX_MM  # resting on the shoulder, barely sunk in
    assert system.cell_truth.meshed()


@DIRECTIONS
def test_offset_of_0_14_mm_seats(held: Held, direction: float) -> None:
    system, robot, snap = held
    r = offset_trial(system, robot, snap, 0.14, direction, F_Z)
    assert r["entry_offset_mm"] == pytest.approx(0.14, abs=2e-3)  # the gear's axis, grasp offset included
    assert r["outcome"] == "seated", r
    assert r["peak_penetration_mm"] <= PENETRATION_MAX_MM


@DIRECTIONS
def test_offset_of_0_16_mm_is_blocked_on_the_peg_top(held: Held, direction: float) -> None:
    system, robot, snap = held
    r = offset_trial(system, robot, snap, 0.16, direction, F_Z)
    assert r["entry_offset_mm"] == pytest.approx(0.16, abs=2e-3)
    assert r["outcome"] == "blocked" and not r["seated"], r
    assert abs(r["final_height_mm"]) <= HEIGHT_TOLERANCE * 1e3  # resting on the peg's top face
    assert F_Z <= r["peak_force_z_n"] < 25.0  # the guard fired, gently
    assert r["peak_penetration_mm"] <= PENETRATION_MAX_MM


def test_geometric_clearance_is_the_bores_flats_and_corners(held: Held) -> None:
    system, _, _ = held
    values = [geometric_clearance(system, d / 10) for d in range(3600)]  # every 0.1 deg
    assert min(values) == pytest.approx(0.15e-3, abs=1e-8)  # on a flat: bore 5.0 - peg 4.85 mm
    assert max(values) == pytest.approx(0.15e-3 / math.cos(math.pi / 16), abs=1e-7)  # at a corner of the 16-gon


def test_gear_one_mm_off_stops_on_the_peg_top(held: Held) -> None:
    system, robot, snap = held
    system.restore_state(snap)
    a = math.radians(-30)
    r = guarded_descent(system, robot, (1e-3 * math.cos(a), 1e-3 * math.sin(a)), tool_yaw(robot), F_Z)
    assert not r["seated"] and r["outcome"] == "blocked", r
    assert abs(r["final_height_mm"]) < 0.1, r  # resting on the peg top face
    assert r["lateral_error_mm"] == pytest.approx(1.0, abs=0.1)
    assert F_Z <= r["peak_force_z_n"] < 25.0  # the guard fired, gently
    contact = float(py_trees.blackboard.Blackboard.get(keys.CONTACT_HEIGHT))
    assert contact == pytest.approx(system.cell.peg_top_z, abs=0.5e-3)  # the tcp felt the peg top
    assert system.gripper.holding()  # type: ignore[attr-defined]


def test_a_chamfered_peg_is_classified_honestly(held: Held) -> None:
    """scene.parts.peg_chamfer: the C0.5 hull meets a bore 0.4 mm off on its chamfer face. Under
    the shipped contact settings (margin 2e-6 m) it stops at the chamfer's foot, 0.5 mm down: a
    numerical jam, which the capture sweep must call a jam, never a seat (sharp edges ship for
    that reason); 1 mm off, beyond the chamfer, it rests on the top face."""
    system, robot = grasped(BackendConfig(world="ideal", scene=SceneConfig(parts=PartsConfig(peg_chamfer=0.5e-3))))
    try:
        snap = system.save_state()
        r = capture_trial(system, robot, snap, 0.4, 90.0)
        assert -0.5 < r["contact_height_mm"] < -0.2, r  # first contact on the chamfer's face
        seat = abs(r["final_height_mm"] + 14.0) <= HEIGHT_TOLERANCE * 1e3
        assert (r["outcome"] == "seated") == seat, r
        assert r["outcome"] in ("seated", "jammed"), r
        r = capture_trial(system, robot, snap, 1.0, 90.0)
        assert r["outcome"] == "blocked" and abs(r["final_height_mm"]) <= HEIGHT_TOLERANCE * 1e3, r
    finally:
        system.shutdown()
