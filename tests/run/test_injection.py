"""Faults at run time: the wrappers do what the config says (fast, on the kinematic
backend), and a whole pybullet assembly recovers from NaN force readings."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import py_trees
import pytest
from py_trees.common import Status

from hw.kinematic import KinematicSystem
from taskctl.cli import main
from taskctl.core import config
from taskctl.perception.detector import Detection
from taskctl.run.injection import BiasedDetector, FaultsConfig, RecoveryCounter, install
from tests.paths import CONFIGS


def _setup(faults: dict[str, object], node: str = "Detect") -> tuple[KinematicSystem, py_trees.behaviour.Behaviour, object]:
    s = KinematicSystem()
    s.configure()
    s.activate()
    root = py_trees.composites.Sequence("Root", memory=True, children=[py_trees.behaviours.Running(name=node)])
    inj = install(config.build(FaultsConfig, faults), s, root, {})
    return s, root, inj


def _start(s: KinematicSystem, root: py_trees.behaviour.Behaviour, inj: object) -> None:
    root.tick_once()
    s.step()
    inj.on_step()  # type: ignore[attr-defined]


def test_camera_drop_and_depth_holes() -> None:
    s, root, inj = _setup({"camera_drop": {"frames": 2}, "depth_holes": {"fraction": 0.3}})
    assert s.camera.capture() is not None  # before the trigger node runs
    _start(s, root, inj)
    assert s.camera.capture() is None and s.camera.capture() is None
    holed = s.camera.capture()
    assert holed is not None
    clean = s.camera.capture()
    assert clean is not None and np.all(clean.depth > 0)
    assert 0.15 < float(np.mean(holed.depth == 0)) < 0.45


def test_wrench_nan_and_spike_windows() -> None:
    s, root, inj = _setup({"wrench": {"mode": "nan", "at": "Approach", "delay": 0.008, "duration": 0.004}}, "Approach")
    _start(s, root, inj)  # the clock starts at t = 4 ms: bad from 12 ms to 16 ms
    reads = []
    for _ in range(5):
        reads.append(bool(np.isnan(s.ft.read().force[2])))
        s.step()
    assert reads == [False, False, True, True, False]
    s2, root2, inj2 = _setup({"wrench": {"mode": "spike", "spike": 50, "at": "Approach", "delay": 0, "duration": 0}},
                             "Approach")
    f0 = s2.ft.read_raw().force[2]
    _start(s2, root2, inj2)
    assert s2.ft.read_raw().force[2] == pytest.approx(f0 + 50)


def test_calibration_error_renders_off_but_keeps_the_nominal_mount() -> None:
    s, _, _ = _setup({"calibration": {"translation_mm": [0, 0, 50]}})
    nominal = s.camera.X_HC.copy()
    frame = s.camera.capture()
    assert frame is not None and frame.X_WC is None
    assert np.array_equal(s.camera.X_HC, nominal)
    s2 = KinematicSystem()
    s2.configure()
    clean = s2.camera.capture()
    assert clean is not None
    # moved 50 mm along the optical axis: every ray meets the planes 50 mm later
    assert float(np.median(frame.depth - clean.depth)) == pytest.approx(-0.05, abs=1e-3) or \
        float(np.median(frame.depth - clean.depth)) == pytest.approx(0.05, abs=1e-3)


def test_biased_detector_and_grasp_fault_needs_a_simulator() -> None:
    class Fixed:
        def predict(self, rgb: np.ndarray) -> Detection:
            return Detection((10.0, 20.0, 30.0, 40.0), 0.9)

    b = BiasedDetector(Fixed(), (5.0, -2.0), count=1)
    rgb = np.zeros((4, 4, 3), np.uint8)
    assert b.predict(rgb).box == (15.0, 18.0, 35.0, 38.0)
    assert b.predict(rgb).box == (10.0, 20.0, 30.0, 40.0)  # only the first one
    from taskctl.core.errors import ConfigError

    with pytest.raises(ConfigError, match="cannot move the held part"):
        _setup({"grasp": {"offset_mm": [0, 1]}})


def test_recovery_counter_counts_retries_and_fallbacks() -> None:
    flaky = py_trees.behaviours.StatusQueue(name="Flaky", queue=[Status.FAILURE], eventually=Status.SUCCESS)
    retry = py_trees.decorators.Retry("Retry", flaky, num_failures=3)
    sel = py_trees.composites.Selector("Sel", memory=True, children=[
        py_trees.behaviours.Failure(name="First"), py_trees.behaviours.Success(name="Second")])
    root = py_trees.composites.Sequence("Root", memory=True, children=[retry, sel])
    counter = RecoveryCounter(root)
    for _ in range(4):
        root.tick_once()
        counter.observe()
    assert root.status == Status.SUCCESS
    assert counter.count == 2 and counter.events[0].startswith("retry Retry: Flaky failed")
    assert counter.events[1].startswith("fallback Sel: First failed")


def _fault_run(tmp_path: Path, capsys: pytest.CaptureFixture[str], fault: str, *extra: str) -> dict[str, Any]:
    """``taskctl run configs/faults/FAULT.yaml --seed 2`` (+ ``extra``): its summary; exit 0 asserted."""
    summary = tmp_path / "s.json"
    code = main(["run", str(CONFIGS / "faults" / f"{fault}.yaml"), "--quiet", "--seed", "2", *extra,
                 "--summary", str(summary)])
    out = capsys.readouterr().out
    assert code == 0, out
    return dict(json.loads(summary.read_text()))


def test_nan_wrench_in_the_approach_is_recovered(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    s = _fault_run(tmp_path, capsys, "nan_wrench")
    assert s["status"] == "SUCCESS" and s["result"]["meshed"] and s["at_rest"]
    assert s["recoveries"] >= 1
    assert any("the force sensor reads NaN" in e for e in s["recovery_events"]), s["recovery_events"]
    assert [st["name"] for st in s["stages"]] == ["GraspGear", "Return", "DetectPlatform", "ApproachOrRedetect",
                                                   "AlignOrSearch", "LowerTo", "MeshGear", "Release", "Retreat"]


def test_a_grasp_offset_is_recovered_by_the_spiral_fallback_without_a_safety_halt(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # The gear held 1.5 mm off the tool axis: the paper's image-only policy, which sees the
    # peg and not the bore, stops 1.5 mm off; the fallback re-approaches and spirals. This run
    # once tripped the 30 N safety limit: the spiral resumed while the bore was still sinking
    # over the peg and dragged the half-engaged gear sideways (another seed did so in the
    # re-approach, which now lifts clear first: tests/behaviors/test_approach_retry.py).
    s = _fault_run(tmp_path, capsys, "grasp_offset", "--set", "Align.policy=models/policies/ppo",
                   "--set", "Align.decode=[]",  # the image-only policy's manifest has no decoding
                   "--set", "Align.local_patience=1",
                   "--set", "AlignPolicy.seconds=8")  # the image-only policy's budget before the fallback
    assert s["status"] == "SUCCESS" and s["result"]["seated"] and s["result"]["meshed"] and s["at_rest"]
    assert any("fallback Align" in e for e in s["recovery_events"]), s["recovery_events"]
    assert s["peak_force_n"] < 30.0  # the safety limit


def test_the_feeling_policy_finds_the_bore_of_an_offset_grasp_by_itself(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # The same 1.5 mm grasp offset with the task file's feeling policy: the wrench says where
    # the bore is against the peg, whatever the image says, so no fallback is needed. As the
    # task file runs it, the policy or Align's local search (let in at the policy's sixth stall)
    # finds the bore, which one by a few steps and so by the machine's float rounding (this
    # seed: the local search after 18 policy steps on one CPU, the policy on another); with the
    # local search and the step schedule off the network finds it by itself.
    for extra in ((), ("--set", "Align.local_search=false", "--set", "Align.decode=[]")):
        s = _fault_run(tmp_path, capsys, "grasp_offset", *extra)
        assert s["status"] == "SUCCESS" and s["result"]["seated"] and s["result"]["meshed"] and s["at_rest"]
        assert not any("fallback Align" in e for e in s["recovery_events"]), s["recovery_events"]
        assert s["align"]["found_by"] in (("policy",) if extra else ("policy", "policy+schedule", "local_search"))
        assert s["peak_force_n"] < 30.0
