"""Align's phase state objects on their own: probing, yielding, the policy walk, spiral clocks."""

from __future__ import annotations

import numpy as np
import pytest

from behaviors.align import TRANSITIONS, AlignParams, Stall, StallRule
from behaviors.align.state import (
    LowForce,
    Phase,
    PolicyWalk,
    Probing,
    Run,
    SpiralRun,
    Yielding,
    edge_force,
    slide_back_point,
)
from taskctl.policy.spiral import SpiralSearch


def test_probing_goes_round_four_directions_and_centres_between_the_contacts() -> None:
    probe = Probing((0.010, 0.020), 0.0006)
    targets = []
    contacts = [(0.0101, 0.0200), (0.0097, 0.0200), (0.0100, 0.0202), (0.0100, 0.0196)]
    for i, here in enumerate(contacts):
        targets.append(probe.target())
        centre = probe.touch(here)
        assert (centre is None) == (i < 3)
    assert targets == [pytest.approx(t) for t in ((0.0106, 0.02), (0.0094, 0.02), (0.01, 0.0206), (0.01, 0.0194))]
    assert centre == pytest.approx((0.0099, 0.0199))


def test_probing_feels_only_a_push_against_the_probe() -> None:
    probe = Probing((0.0, 0.0), 0.0006)  # first probe: +x
    assert probe.resisted(np.array([-5.0, 0.0, 3.0]), f_jam=4.0)
    assert not probe.resisted(np.array([-3.0, 0.0, 3.0]), f_jam=4.0)
    assert not probe.resisted(np.array([5.0, 0.0, 3.0]), f_jam=4.0)  # pushed along the probe
    assert not probe.resisted(np.array([0.0, -9.0, 3.0]), f_jam=4.0)  # sideways to it
    probe.touch((0.0001, 0.0))  # second probe: -x
    assert probe.resisted(np.array([5.0, 0.0, 3.0]), f_jam=4.0)


def test_edge_force_yields_only_above_the_deadband() -> None:
    assert edge_force(np.array([3.0, 4.0, 1.0]), 5.0, 1.5) == pytest.approx((2.1, 2.8))
    assert edge_force(np.array([0.6, 0.8, 1.0]), 1.0, 1.5) == (0.0, 0.0)
    assert edge_force(np.array([0.0, 0.0, 1.0]), 0.0, 1.5) == (0.0, 0.0)


def test_yielding_extends_while_the_gear_sinks() -> None:
    y = Yielding(until=1.4, paused_at=1.0, depth0=0.0003, resume=Phase.POLICY, clock=None)
    y.extend_if_sinking(1.2, 0.0009, still_sinking=0.0001, window=0.4)  # window still open
    assert y.until == 1.4
    y.extend_if_sinking(1.4, 0.00035, still_sinking=0.0001, window=0.4)  # barely deeper: ends
    assert y.until == 1.4
    y.extend_if_sinking(1.4, 0.0005, still_sinking=0.0001, window=0.4)  # sank 0.2 mm: yield on
    assert (y.until, y.depth0) == (pytest.approx(1.8), 0.0005)


def test_a_lost_push_is_one_that_stays_light_not_one_ticks_chatter() -> None:
    low = LowForce()
    period, f_lost, lasting = 0.004, 1.0, 0.008
    # MuJoCo's slide from rest (the teach-in's spiral): one tick at 0.6 N between 3 N readings
    chatter = [3.0, 3.0, 0.6, 4.7, 2.7, 3.0]
    assert not any(low.lasting(f, f_lost, k * period, lasting) for k, f in enumerate(chatter))
    # over the hole the push finds nothing: lost at the third light tick (8 ms), not before
    over_hole = [3.0, 0.4, 0.3, 0.2, 0.2]
    said = [low.lasting(f, f_lost, 1.0 + k * period, lasting) for k, f in enumerate(over_hole)]
    assert said == [False, False, False, True, True]
    assert not low.lasting(3.0, f_lost, 2.0, lasting) and low.since is None  # contact again: reset
    assert LowForce().lasting(0.5, f_lost, 0.0, 0.0)  # lost_time 0: the first light reading


def test_a_paused_spiral_resumes_where_it_stopped() -> None:
    run = SpiralRun(SpiralSearch(0.0002, 0.0012, 0.006), t_start=2.0)
    assert run.length(2.5) == pytest.approx(0.003)
    run.pause(0.4)
    assert run.length(2.9) == pytest.approx(0.003)


def test_policy_walk_waits_at_rest_and_finds_its_cycles() -> None:
    walk = PolicyWalk()
    assert not walk.at_rest(True, 1.00, settle=0.02)
    assert not walk.at_rest(True, 1.01, settle=0.02)
    assert not walk.at_rest(False, 1.02, settle=0.02)  # moved again: the wait restarts
    assert not walk.at_rest(True, 1.03, settle=0.02)
    assert walk.at_rest(True, 1.05, settle=0.02)
    walk.visited += [(0.0, 0.0), (0.001, 0.0), (0.001, 0.001)]
    rule = StallRule.of(AlignParams(), feels=False)
    assert rule.judge((0.002, 0.0), (0.0011, 0.0003), walk.visited, None) == Stall(first=1)
    assert rule.judge((0.002, 0.0), (0.0005, 0.0005), walk.visited, None) is None
    assert walk.cycle_centre((0.001, 0.0), 1) == ((0.001, 0.0005), 2)
    assert walk.cycle_centre((0.002, 0.0), None) == ((0.002, 0.0), 1)


def test_run_records_only_moves_over_10_um() -> None:
    run = Run(t0=0.0, z_contact=0.1, path=[(0.0, 0.0)])
    run.record((5e-6, 0.0))
    run.record((2e-5, 0.0))
    assert run.path == [(0.0, 0.0), (2e-5, 0.0)]


def test_the_step_schedule_shrinks_the_offsets_at_each_reversal_down_to_its_floor() -> None:
    off = PolicyWalk()
    assert off.schedule((1e-3, 0.0), 1.0, 0.125) == (1e-3, 0.0)
    assert off.schedule((-1e-3, 0.0), 1.0, 0.125) == (-1e-3, 0.0)  # decay 1: no schedule
    walk = PolicyWalk()
    assert walk.schedule((2e-3, 1e-3), 0.5, 0.3) == (2e-3, 1e-3)
    assert walk.schedule((1e-3, 1e-3), 0.5, 0.3) == (1e-3, 1e-3)  # same way: unchanged
    assert walk.schedule((-1e-3, 0.0), 0.5, 0.3) == pytest.approx((-0.5e-3, 0.0))  # reversed
    assert walk.schedule((1e-3, 0.0), 0.5, 0.3) == pytest.approx((0.3e-3, 0.0))  # again: at the floor
    assert walk.gain == 0.3


def test_slide_back_turns_against_the_step_that_slid_off() -> None:
    # slid off moving +x from (15, 0) mm, dropped at 16 mm: 15 mm back along -x
    assert slide_back_point((0.016, 0.0), (0.015, 0.0), 0.015) == pytest.approx((0.001, 0.0))
    # a diagonal step: back along its own direction, whatever its length
    back = slide_back_point((0.011, 0.011), (0.010, 0.010), 0.015 * np.sqrt(2))
    assert back == pytest.approx((-0.004, -0.004))
    # no step, or one too short to give a direction: no recovery
    assert slide_back_point((0.016, 0.0), None, 0.015) is None
    assert slide_back_point((0.016, 0.0), (0.01595, 0.0), 0.015) is None


def test_the_stall_rule_judges_arrivals_returns_and_passed_over_targets() -> None:
    """One rule, its tolerances from the parameters: an image-only policy arrives under
    arrive_tol and cycles within revisit_tol; a feeling one does either only within
    fine_arrive_tol; a target the revisit rule passed over is a return, a cycle where it
    lies near a visited point."""
    p = AlignParams(arrive_tol=0.0006, revisit_tol=0.0004, fine_arrive_tol=0.00005)
    visited = [(0.0, 0.0), (0.003, 0.0)]
    image, touch = StallRule.of(p, feels=False), StallRule.of(p, feels=True)
    assert (image.arrive, image.revisit, image.passed_over) == (0.0006, 0.0004, 0.0004)
    assert (touch.arrive, touch.revisit, touch.passed_over) == (0.00005, 0.00005, 0.0001)
    assert image.judge((0.0005, 0.0), (0.006, 0.0), visited, None) == Stall(first=None)  # arrived
    assert touch.judge((0.0005, 0.0), (0.006, 0.0), visited, None) is None  # a feeling policy moves on
    assert image.judge((0.001, 0.0), (0.0031, 0.0), visited, None) == Stall(first=1)
    assert touch.judge((0.001, 0.0), (0.0031, 0.0), visited, None) is None  # 0.1 mm away: not back for it
    assert touch.judge((0.001, 0.0), (0.006, 0.0), visited, (0.00005, 0.0)) == Stall(first=0)
    assert touch.judge((0.001, 0.0), (0.006, 0.0), visited, (0.009, 0.0)) == Stall(first=None)


def test_every_phase_is_reached_and_only_centre_ends_the_set() -> None:
    reached = {p for targets in TRANSITIONS.values() for p in targets}
    assert set(TRANSITIONS) == set(Phase) and reached == set(Phase) - {Phase.REST}
    assert [p for p, targets in TRANSITIONS.items() if not targets] == [Phase.CENTRE]
    assert all(Phase.PROBE in TRANSITIONS[p] for p in Phase if p not in (Phase.PROBE, Phase.CENTRE))
