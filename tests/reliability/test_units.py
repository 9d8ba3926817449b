"""The pieces under the red-team cases: NaN-safe safety checks, strict JSON, fsync before the
rename, the bounded YAML loader, the resumable log's schema and identity."""

from __future__ import annotations

import io
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from hw.kinematic import KinematicSystem
from hw.readings import JointState
from taskctl.core import config, yaml_io
from taskctl.core.errors import ConfigError, SafetyError
from taskctl.core.io import atomic_write_text, write_json
from taskctl.evaluation.paper.log import append_record, open_log, problem, run_id
from taskctl.motion.robot import RobotMotion
from taskctl.run.safety import SafetyConfig, SafetyMonitor

# -- 7. safety ------------------------------------------------------------------------------------


@pytest.mark.parametrize("what", ["position", "velocity", "tool"])
def test_a_nan_in_the_arm_state_trips_the_monitor(what: str) -> None:
    s = KinematicSystem()
    s.configure()
    s.activate()
    robot = RobotMotion(s)

    def nan_pose(q: np.ndarray) -> np.ndarray:  # a kinematics that returned NaN
        return np.full((4, 4), np.nan)

    mon = SafetyMonitor(SafetyConfig(), s, nan_pose if what == "tool" else robot.tcp_pose)
    if what != "tool":
        good = s.arm._read

        def read() -> JointState:
            js = good()
            x = (js.position if what == "position" else js.velocity).copy()
            x[2] = np.nan
            return JointState(x, js.velocity, js.stamp) if what == "position" else JointState(js.position, x, js.stamp)

        s.arm._read = read  # type: ignore[method-assign]
    with pytest.raises(SafetyError, match="joint 3 position reads nan|joint 3 velocity reads nan|outside the workspace"):
        mon.check()
    s.shutdown()


# -- 2. output files --------------------------------------------------------------------------------


def test_json_outputs_never_hold_nan(tmp_path: Path) -> None:
    write_json(tmp_path / "r.json", {"a": math.nan, "b": [np.float64(np.inf), 1.5], "c": np.float32(-np.inf)})
    text = (tmp_path / "r.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": None, "b": [None, 1.5], "c": None}


def test_the_data_reaches_the_disk_before_the_rename(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[str] = []
    fsync, replace = os.fsync, os.replace

    def fsync_logged(fd: int) -> None:
        calls.append("fsync")
        fsync(fd)

    def replace_logged(a: str, b: str) -> None:
        calls.append("replace")
        replace(a, b)

    monkeypatch.setattr(os, "fsync", fsync_logged)
    monkeypatch.setattr(os, "replace", replace_logged)
    atomic_write_text(tmp_path / "x.txt", "whole")
    assert calls[:2] == ["fsync", "replace"]


# -- 3. bounded YAML ---------------------------------------------------------------------------------


def test_duplicate_keys_are_refused_at_any_depth_and_merge_keys_still_work() -> None:
    with pytest.raises(yaml.YAMLError, match="duplicate key 'x'"):
        yaml_io.parse_yaml("a:\n  b: {x: 1, x: 2}\n")
    assert yaml_io.parse_yaml("base: &b {x: 1, y: 2}\nc: {<<: *b, x: 3}\n")["c"] == {"x": 3, "y": 2}


def test_shared_aliases_are_counted_as_copies() -> None:
    ok = "a: &a [" + ", ".join(["1"] * 300) + "]\nb: [" + ", ".join(["*a"] * 300) + "]\n"  # 90 000 values
    assert len(yaml_io.parse_yaml(ok)["b"]) == 300
    with pytest.raises(ValueError, match="expands to more than"):
        yaml_io.parse_yaml(ok.replace(", ".join(["*a"] * 300), ", ".join(["*a"] * 400)))


def test_integers_beyond_the_range_and_overflowing_floats_name_their_key() -> None:
    from dataclasses import dataclass

    @dataclass(frozen=True, kw_only=True)
    class C:
        n: int = 0
        x: float = 0.0

    with pytest.raises(ConfigError, match="n: 4294967296 is outside"):
        config.build(C, {"n": 2**32})
    with pytest.raises(ConfigError, match="x: expected a finite number"):
        config.build(C, {"x": 10**400})


# -- 6. resumable logs --------------------------------------------------------------------------------

HEADER = {"starts": 2, "seed": 0}
REC: dict[str, Any] = {"kind": "trial", "method": "spiral", "perturb": "", "index": 0, "start_mm": [1.0, 2.0], "seed": 5,
       "policy_id": "", "result": {"success": True, "time_s": 1.0, "path_mm": [[1.0, 2.0]]}}


def _line(rec: dict[str, Any], rid: str = run_id(HEADER)) -> str:
    buf = io.StringIO()
    append_record(buf, rec, rid)
    return buf.getvalue()


def test_each_bad_line_is_reported_and_rerun_and_the_good_ones_after_it_kept(tmp_path: Path) -> None:
    log = tmp_path / "trials.jsonl"
    head = json.dumps({"header": HEADER}, sort_keys=True) + "\n"
    lines = [_line(REC), '{"kind": "tri\n', _line({**REC, "index": 1}, "f" * 16),
             _line({**REC, "index": 2}).replace("1.0, 2.0]]", "9.0, 9.0]]"),
             _line({**REC, "index": 3, "result": {"success": "yes", "time_s": 1.0, "path_mm": []}}),
             _line({**REC, "index": 4})]
    log.write_text(head + "".join(lines))
    said: list[str] = []
    done = open_log(log, HEADER, fresh=False, report=said.append)
    assert sorted(k[3] for k in done) == [0, 4]  # the one after the torn line survives
    assert len(said) == 1 and "4 line(s)" in said[0]
    for why, line in (("torn", 3), ("another evaluation", 4), ("edited", 5), ("result.success", 6)):
        assert why in said[0] and f"line {line}" in said[0], (why, said[0])
    assert open_log(log, HEADER, fresh=False, report=said.append) == done and len(said) == 1  # cleaned


def test_a_record_reads_back_as_it_was_stamped() -> None:
    rec = json.loads(_line({**REC, "result": {**REC["result"], "time_s": math.nan}}))
    assert problem(rec, run_id(HEADER)) == "field 'result.time_s' missing or of the wrong type"
    assert problem(json.loads(_line(REC)), run_id(HEADER)) == ""
    assert "identity" in problem(dict(REC), run_id(HEADER))


# -- 4. validation at load ------------------------------------------------------------------------------


def test_a_fault_trigger_is_checked_when_the_config_is_loaded(tmp_path: Path) -> None:
    from taskctl.run.assembly import load_run_config
    from tests.reliability.cases import kin

    cfg = kin(tmp_path, "faults: {wrench: {at: Nowhere}}\n")[1]
    with pytest.raises(ConfigError, match=r"faults\.wrench\.at: no tree node is named 'Nowhere'"):
        load_run_config(cfg)  # before any backend exists
