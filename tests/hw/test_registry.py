"""hw.registry: backends by name; every bad setting is a one-line ConfigError naming its key."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import pytest

from hw import registry
from hw.interface import RobotSystem, State
from hw.pybullet import PybulletSystem
from taskctl.core.errors import ConfigError, TaskCtlError
from tests.backend import TinySystem


def test_create_pybullet_from_a_mapping_with_unit_suffixes() -> None:
    settings = {"type": "pybullet", "control_period_ms": 2,
                "scene": {"seed": 3, "parts": {"peg_radius_mm": 4.8}, "platform": {"yaw_range_deg": 5}},
                "camera": {"width": 160, "height": 120}}
    s = registry.create(settings, "run.yaml")
    assert isinstance(s, PybulletSystem) and s.state is State.UNCONFIGURED
    assert s.control_period == pytest.approx(0.002)
    assert s.cfg.scene.seed == 3
    assert s.cfg.scene.parts.peg_radius == pytest.approx(4.8e-3)
    assert s.cfg.scene.platform.yaw_range == pytest.approx(math.radians(5))
    assert settings["type"] == "pybullet"  # the caller's mapping is not consumed
    s.configure()
    try:
        assert s.camera.capture().rgb.shape == (120, 160, 3)  # type: ignore[union-attr]
        assert s.cell.peg_top_z == pytest.approx(0.02 + 0.016)
    finally:
        s.shutdown()


def test_default_backend_is_pybullet() -> None:
    assert isinstance(registry.create(None), PybulletSystem)
    assert isinstance(registry.create({}), PybulletSystem)
    assert "pybullet" in registry.names()


@pytest.mark.parametrize("name", ["ros2", "PyBullet", "", 3, None])
def test_unknown_backend_names_the_key_and_the_allowed_names(name: Any) -> None:
    with pytest.raises(ConfigError) as info:
        registry.create({"type": name}, "cell.yaml")
    msg = str(info.value)
    assert msg.startswith("cell.yaml: backend.type: unknown backend ")
    assert repr(name) in msg
    assert ("allowed: " + ", ".join(registry.names()) + " (a pip-installed backend") in msg
    assert "pybullet" in msg and "\n" not in msg


@pytest.mark.parametrize(
    ("settings", "key", "what"),
    [
        ({"scene": {"bogus": 1}}, "backend.scene.bogus", "unknown key; allowed keys: look, parts, physics, platform, seed, tray"),
        ({"scene": {"parts": {"peg_radius": 1, "peg_radius_mm": 4}}}, "backend.scene.parts.peg_radius",
         "did you mean `peg_radius_mm: 1`?"),
        ({"scene": {"physics": {"time_step": -0.001}}}, "backend.scene.physics.time_step", "must be > 0"),
        ({"scene": {"parts": {"backlash_mm": -0.1}}}, "backend.scene.parts.backlash_mm", "must be >= 0"),
        ({"scene": {"physics": {"solver_iterations": 0}}}, "backend.scene.physics.solver_iterations", "must be > 0"),
        ({"scene": {"seed": "abc"}}, "backend.scene.seed", "expected an integer"),
        ({"scene": {"parts": {"gear_mass": "heavy"}}}, "backend.scene.parts.gear_mass", "expected a number"),
        ({"scene": {"parts": {"friction": float("nan")}}}, "backend.scene.parts.friction", "expected a finite number"),
        ({"scene": {"tray": {"position_mm": [400]}}}, "backend.scene.tray.position_mm", "expected a list of 2 values"),
        ({"scene": {"platform": "centre"}}, "backend.scene.platform", "expected a mapping"),
        ({"gui": "yes"}, "backend.gui", "expected true or false"),
        ({"camera": {"width": 0}}, "backend.camera.width", "must be > 0"),
        ({"panda": {"q_start_deg": "ready"}}, "backend.panda.q_start_deg", "expected a list"),
    ],
)
def test_bad_settings_name_the_key(settings: dict[str, Any], key: str, what: str) -> None:
    with pytest.raises(ConfigError) as info:
        registry.create({"type": "pybullet", **settings}, "cell.yaml")
    msg = str(info.value)
    assert msg.startswith(f"cell.yaml: {key}"), msg
    assert what in msg and "\n" not in msg


def test_a_control_period_that_is_not_a_whole_number_of_physics_steps_is_refused() -> None:
    with pytest.raises(TaskCtlError, match=r"control_period 0.004 s is not a whole number of physics steps"):
        registry.create({"scene": {"physics": {"time_step_ms": 3}}}, "cell.yaml")


def test_a_registered_backend_is_created_by_name(monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[tuple[dict[str, Any], str]] = []

    def make(settings: Mapping[str, Any], source: str) -> RobotSystem:
        seen.append((dict(settings), source))
        return TinySystem(control_period=float(settings.get("control_period", 0.01)))

    monkeypatch.setitem(registry._FACTORIES, "tiny", make)  # restored after the test
    s = registry.create({"type": "tiny", "control_period": 0.02}, "cell.yaml")
    assert isinstance(s, TinySystem) and s.control_period == 0.02
    assert seen == [({"control_period": 0.02}, "cell.yaml")]  # the factory gets the mapping without `type`
    assert {"pybullet", "tiny"} <= set(registry.names())
    with pytest.raises(ConfigError, match="allowed: .*pybullet, tiny"):
        registry.create({"type": "tinny"})
