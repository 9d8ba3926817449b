"""Touch: lift off the contact, move in free air, set down under the push, rest. Pinocchio and
the servo only; the contact is a stiff spring under the resting height (no physics engine)."""

from __future__ import annotations

import pytest

from taskctl.motion.touch import Touch, TouchParams, TouchPhase
from tests.motion.test_servo import DT, servo

STIFFNESS = 75_000.0  # N/m, about the peg top's under the held gear


def contact(z: float, z_surface: float) -> float:
    return max(0.0, (z_surface - z) * STIFFNESS)


def test_a_touch_lifts_clear_moves_in_free_air_then_presses_and_rests() -> None:
    s = servo()
    z_rest = s.z
    p = TouchParams(lift=0.0003, press_force=3.0, rest_time=0.06)
    t = Touch(s, s.x + 0.001, s.y - 0.0005, z_rest, p)
    now, seen = 0.0, []
    x0 = s.x
    while not t.done and now < 3.0:
        fz = contact(s.z, z_rest)
        phase = t.tick(fz, now)
        if phase is TouchPhase.MOVE or (phase is TouchPhase.LIFT and s.x != x0):
            assert s.z >= z_rest + p.lift - 1e-9, "x/y moves only once clear of the contact"
        seen.append(phase)
        s.update(fz)
        now += DT
    assert t.done, f"stuck in {t.phase}"
    assert [ph for i, ph in enumerate(seen) if i == 0 or seen[i - 1] is not ph] == [
        TouchPhase.LIFT, TouchPhase.MOVE, TouchPhase.PRESS, TouchPhase.REST, TouchPhase.DONE]
    assert (s.x, s.y) == pytest.approx((x0 + 0.001, s.target_y)) and s.z_mode == "force"
    assert contact(s.z, z_rest) >= 0.8 * p.press_force  # down under the push at the end
    assert now < 1.0  # 0.3 mm up and down at 3 mm/s, 1.1 mm across, 60 ms at rest


def test_over_the_hole_a_touch_keeps_coming_down_for_the_callers_drop_check() -> None:
    s = servo()
    z_rest = s.z
    t = Touch(s, s.x, s.y + 0.001, z_rest, TouchParams())
    now = 0.0
    while now < 1.0:  # nothing underneath: the push never finds the surface
        t.tick(0.0, now)
        s.update(0.0)
        now += DT
    assert t.phase is TouchPhase.PRESS and s.z < z_rest - 0.001
