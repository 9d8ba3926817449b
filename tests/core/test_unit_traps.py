"""A length, speed or angle without its unit suffix is refused; every physical parameter is bounded."""

from __future__ import annotations

import dataclasses
import textwrap
from pathlib import Path

import py_trees
import pytest

from behaviors.registry import load_all
from taskctl.cli import main
from taskctl.core import config
from taskctl.motion.robot import MotionConfig
from taskctl.run.injection import FaultsConfig
from taskctl.run.safety import SafetyConfig
from tests.paths import CONFIGS


@pytest.fixture(autouse=True)
def clean_blackboard() -> None:
    py_trees.blackboard.Blackboard.clear()


def _task(tmp: Path, leaf: str) -> Path:
    p = tmp / "t.yaml"
    p.write_text(textwrap.dedent(f"""
        tree:
          sequence: Root
          children:
            - timeout: {{seconds: 8}}
              name: Guard
              child:
                {leaf}
        """), encoding="utf-8")
    return p


def _one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_a_bare_speed_is_refused_naming_the_suffixed_key(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = _task(tmp_path, "ApproachUntilForce: {f_z: 4.0, speed: 4}")
    assert main(["tree", str(p)]) == 2
    line = _one_line(capsys)
    assert "did you mean `speed_mm: 4`?" in line and str(p) in line and "ApproachUntilForce" in line


@pytest.mark.parametrize(("leaf", "needle"), [
    ("ApproachUntilForce: {speed_mm: 40}", "40 mm/s is above 20 mm/s, a guarded speed"),
    ("ApproachUntilForce: {f_max: 45}", "45 N is above 30 N, the safety limit"),
    ("Retreat: {height_mm: 1500}", "1500 mm is above 1000 mm"),
    ("RotateToMesh: {sweep_deg: 400}", "400 deg is above 360 deg"),
    ("Grasp: {force: 90}", "the Franka Hand's continuous force"),
])
def test_values_above_a_physical_bound_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                   leaf: str, needle: str) -> None:
    assert main(["tree", str(_task(tmp_path, leaf))]) == 2
    assert needle in _one_line(capsys)


def test_a_bare_angle_and_a_bare_override_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tree", str(_task(tmp_path, "RotateToMesh: {sweep: 10}"))]) == 2
    assert "did you mean `sweep_deg: 10`?" in _one_line(capsys)
    p = _task(tmp_path, "ApproachUntilForce: {}")
    assert main(["tree", str(p), "--set", "ApproachUntilForce.speed=0.004"]) == 2
    assert "speed_mm" in _one_line(capsys)
    assert main(["tree", str(p), "--set", "ApproachUntilForce.speed_mm=4"]) == 0


def test_run_configs_refuse_bare_lengths_too(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "run.yaml"
    bad.write_text(f"task: {CONFIGS / 'tasks' / 'kinematic_smoke.yaml'}\nmotion: {{tcp_offset: 0.1159}}\n")
    assert main(["run", str(bad), "--quiet"]) == 2
    assert "did you mean `tcp_offset_mm: 0.1159`?" in _one_line(capsys)
    assert main(["run", str(CONFIGS / "kinematic_smoke.yaml"), "--quiet", "--set", "motion.contact_speed_mm=50"]) == 2
    assert "50 mm/s is above 20 mm/s, a guarded speed" in _one_line(capsys)


def _bounded_fields(cls: type) -> list[tuple[str, float, object]]:
    out = []
    for f in dataclasses.fields(cls):
        bound = config.field_bound(cls, f)
        if bound is not None and f.default is not dataclasses.MISSING:
            out.append((f.name, bound[0], f.default))
    return out


def test_every_length_speed_and_force_has_a_bound_its_default_meets() -> None:
    classes = [spec.params for spec in load_all().values()] + [MotionConfig, SafetyConfig, FaultsConfig]
    classes += [t for c in (FaultsConfig,) for t in (f.type for f in dataclasses.fields(c)) if isinstance(t, type)]
    seen = 0
    for cls in classes:
        for f in dataclasses.fields(cls):
            if config.field_unit(cls, f.name) in ("m", "m/s", "N", "rad"):
                assert config.field_bound(cls, f) is not None, f"{cls.__name__}.{f.name}"
        for name, hi, default in _bounded_fields(cls):
            seen += 1
            values = default if isinstance(default, tuple | list) else [default]
            assert all(abs(v) <= hi for v in values if isinstance(v, int | float)), f"{cls.__name__}.{name}"
    assert seen > 50
