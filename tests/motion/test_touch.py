"""Touch: lift off the contact, move in free air, (tare,) set down under the push, rest. Pinocchio
and the servo only; the contact is a stiff spring under the resting height (no physics engine)
and, for the tared touch, a sensor whose bias drifts (the pybullet cell's own sensor:
tests/hw/test_sensors.py)."""

from __future__ import annotations

import numpy as np
import pytest

from hw.readings import Wrench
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


class _DriftingSensor:
    """The TouchSensor a touch reads: the spring's push plus a bias that drifts 1 N/s and
    +-0.1 N of noise on x alternating with the control period (a mean over an even count of
    periods cancels it)."""

    def __init__(self, s: object, z_surface: float) -> None:
        self.s, self.z_surface, self.now, self.bias = s, z_surface, 0.0, np.zeros(3)
        self.zeroed_at: list[tuple[float, float]] = []  # (time, tool height) of each tare

    def _raw_force(self) -> np.ndarray:
        noise = 0.1 if round(self.now / DT) % 2 else -0.1
        return np.array([0.5 + 1.0 * self.now + noise, 0.0, contact(self.s.z, self.z_surface)])  # type: ignore[attr-defined]

    def read_raw(self) -> Wrench:
        return Wrench(self._raw_force(), np.zeros(3), "hand_z_up", self.now)

    def read(self) -> Wrench:
        w = self.read_raw()
        return Wrench(w.force - self.bias, w.torque, w.frame, w.stamp)

    def zero_to(self, raw: list[Wrench]) -> None:
        self.bias = np.mean([w.force for w in raw], axis=0)
        self.zeroed_at.append((self.now, self.s.z))  # type: ignore[attr-defined]


def test_a_tared_averaged_touch_zeroes_in_free_air_and_reads_the_rests_mean() -> None:
    s = servo()
    z_rest = s.z
    p = TouchParams(tare=True, tare_settle=0.03, average=10)
    sensor = _DriftingSensor(s, z_rest)
    with pytest.raises(ValueError, match="needs the force/torque sensor"):
        Touch(s, s.x, s.y, z_rest, p)
    t = Touch(s, s.x + 0.001, s.y, z_rest, p, sensor)
    now, seen, t_tare_start = 0.0, [], None
    while not t.done and now < 3.0:
        sensor.now = now
        fz = float(sensor.read().force[2])
        phase = t.tick(fz, now)
        if phase is TouchPhase.TARE and t_tare_start is None:
            t_tare_start = now
        seen.append(phase)
        s.update(contact(s.z, z_rest))
        now += DT
    assert t.done and t.wrench is not None
    assert [ph for i, ph in enumerate(seen) if i == 0 or seen[i - 1] is not ph] == [
        TouchPhase.LIFT, TouchPhase.MOVE, TouchPhase.TARE, TouchPhase.PRESS, TouchPhase.REST, TouchPhase.DONE]
    assert len(sensor.zeroed_at) == 1
    t_zero, z_zero = sensor.zeroed_at[0]
    assert t_tare_start is not None and t_zero >= t_tare_start + p.tare_settle - 1e-9  # the move's transient waited out
    assert z_zero >= z_rest + p.lift - 1e-9  # in free air
    # the tare and the reading are each the mean of 10 periods: the noise cancels, the drift
    # between the two windows (both end at their last reading) is what is left
    assert float(t.wrench.force[0]) == pytest.approx(1.0 * (t.wrench.stamp - t_zero), abs=1e-6)
    assert float(t.wrench.force[2]) >= 0.8 * p.press_force


def test_the_old_records_touch_params_load_without_tare_or_averaging() -> None:
    old = TouchParams.from_record({"lift": 3e-4, "press_force": 3.0, "rest_time": 0.06})
    assert not old.tare and old.average == 1 and not old.uses_sensor
    new = TouchParams.from_record({"lift": 3e-4, "press_force": 3.0, "rest_time": 0.06, "tare": True, "average": 20.0})
    assert new.tare and new.average == 20 and new.uses_sensor



def _run(p: TouchParams, z_surface_above: float = 0.0) -> tuple[list[TouchPhase], float, float, float, object]:
    """One touch 1 mm across onto a surface ``z_surface_above`` above the resting height:
    (the phases in order, the time it took, the fastest set-point speed down, the set-point's
    height above the resting height when the press began, the servo)."""
    s = servo()
    z_rest = s.z
    t = Touch(s, s.x + 0.001, s.y, z_rest, p)
    now, seen, z_prev, v_down, z_press = 0.0, [], s.z, 0.0, float("nan")
    while not t.done and now < 3.0:
        fz = contact(s.z, z_rest + z_surface_above)
        phase = t.tick(fz, now)
        if not seen or seen[-1] is not phase:
            seen.append(phase)
            if phase is TouchPhase.PRESS:
                z_press = s.z - z_rest
        s.update(fz)
        v_down, z_prev = max(v_down, (z_prev - s.z) / DT), s.z
        now += DT
    assert t.done, f"stuck in {t.phase}"
    return seen, now, v_down, z_press, s


def test_a_fast_touch_lifts_and_sets_down_in_free_air_at_its_speed_and_presses_at_the_servos() -> None:
    slow_p = TouchParams(lift=0.0003, press_force=3.0, rest_time=0.06)
    fast_p = TouchParams(lift=0.0003, press_force=3.0, rest_time=0.06, z_speed=0.01, press_gap=0.0001)
    slow, t_slow, v_slow, z_slow, _ = _run(slow_p)
    fast, t_fast, v_fast, z_fast, s = _run(fast_p)
    assert slow == [TouchPhase.LIFT, TouchPhase.MOVE, TouchPhase.PRESS, TouchPhase.REST, TouchPhase.DONE]
    assert fast == [TouchPhase.LIFT, TouchPhase.MOVE, TouchPhase.DESCEND, TouchPhase.PRESS, TouchPhase.REST,
                    TouchPhase.DONE]
    assert v_slow == pytest.approx(s.limits.z_speed) and v_fast == pytest.approx(0.01)
    assert z_slow == pytest.approx(0.0003) and z_fast == pytest.approx(0.0001)  # the press meets the peg at 3 mm/s
    # 0.3 mm up and 0.2 mm down at 10 mm/s instead of 3: about 0.11 s shorter
    assert t_slow - t_fast == pytest.approx(0.3e-3 / 0.003 + 0.2e-3 / 0.003 - 0.5e-3 / 0.01, abs=0.02)
    assert s.z_mode == "force"


def test_a_fast_set_down_meeting_the_peg_early_hands_over_to_the_press_at_once() -> None:
    """A peg top 0.15 mm above the resting height (within the lift, above the gap): the
    position-mode descent stops at the contact and the servo's slow press takes the push."""
    p = TouchParams(lift=0.0003, press_force=3.0, rest_time=0.06, z_speed=0.01, press_gap=0.0001)
    seen, _, _, z_press, s = _run(p, z_surface_above=0.00015)
    assert seen[2:4] == [TouchPhase.DESCEND, TouchPhase.PRESS]
    assert 0.0001 < z_press < 0.00015 and s.z_mode == "force"


@pytest.mark.parametrize("kw, match", [({"z_speed": -0.01}, "z_speed"), ({"z_speed": float("nan")}, "z_speed"),
                                       ({"z_speed": 0.01, "press_gap": 0.0004}, "press_gap")])
def test_a_bad_free_air_speed_or_gap_is_refused(kw: dict[str, float], match: str) -> None:
    s = servo()
    with pytest.raises(ValueError, match=match):
        Touch(s, s.x, s.y, s.z, TouchParams(lift=0.0003, **kw))


def test_a_records_touch_params_carry_the_free_air_speed() -> None:
    base = {"lift": 3e-4, "press_force": 3.0, "rest_time": 0.06}
    assert TouchParams.from_record(base).z_speed == 0.0
    p = TouchParams.from_record({**base, "z_speed": 0.01, "press_gap": 5e-5})
    assert (p.z_speed, p.press_gap) == (0.01, 5e-5)
