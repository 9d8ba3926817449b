"""A fault that fires leaves a trace: console line, summary, tick log, page marker and MCAP event."""

from __future__ import annotations

import json
from pathlib import Path

import py_trees
import pytest
from mcap.reader import make_reader

from taskctl.cli import main
from tests.paths import CONFIGS


@pytest.fixture(autouse=True)
def clean_blackboard() -> None:
    py_trees.blackboard.Blackboard.clear()


def test_a_nan_wrench_fault_shows_everywhere(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "nan.yaml"
    cfg.write_text(f"base: {CONFIGS / 'kinematic_smoke.yaml'}\n"
                   "faults:\n  wrench: {mode: nan, at: ApproachUntilForce, delay: 0.3, duration: 0.02}\n")
    out = tmp_path / "run"
    assert main(["run", str(cfg), "--out", str(out)]) == 1  # the smoke tree has no recovery
    err = capsys.readouterr().err
    fault_lines = [ln for ln in err.splitlines() if " FAULT wrench fault: the F/T sensor reads NaN for 20 ms" in ln]
    assert len(fault_lines) == 1, err
    lines_out = err.splitlines()
    failed = next(i for i, ln in enumerate(lines_out) if "ApproachUntilForce RUNNING -> FAILURE" in ln)
    assert lines_out.index(fault_lines[0]) < failed, err  # the cause before the failure it brought about
    summary = json.loads((out / "summary.json").read_text())
    assert [e.split(" from ")[0] for e in summary["fault_events"]] == ["wrench fault: the F/T sensor reads NaN for 20 ms"]
    assert summary["provenance"]["faults"]["wrench"] == {"mode": "nan", "at": "ApproachUntilForce", "delay": 0.3,
                                                         "duration": 0.02, "spike": 28.0}
    assert summary["reason"] == "ApproachUntilForce failed: the force sensor reads NaN; stopping"
    lines = [json.loads(x) for x in (out / "ticks.jsonl").read_text().splitlines()]
    assert [x["message"] for x in lines if x.get("event") == "fault"] == summary["fault_events"]
    page = (out / "run.html").read_text()
    assert page.count('class="marker"') >= 1 and "wrench fault: the F/T sensor reads NaN" in page
    mcap = tmp_path / "run.mcap"
    assert main(["view", str(out / "ticks.jsonl"), "--mcap", str(mcap)]) == 0
    with open(mcap, "rb") as f:
        events = [json.loads(m.data) for _s, c, m in make_reader(f).iter_messages() if c.topic == "/events"]
    assert [e["kind"] for e in events] == ["fault"] and "NaN" in events[0]["message"]


def test_mcap_alone_prints_one_line_and_pybullet_no_banner(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import subprocess
    import sys

    cfg = tmp_path / "run.yaml"
    cfg.write_text(f"base: {CONFIGS / 'kinematic_smoke.yaml'}\n")
    assert main(["run", str(cfg), "--log", str(tmp_path / "t.jsonl"), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["view", str(tmp_path / "t.jsonl"), "--mcap", str(tmp_path / "r.mcap")]) == 0
    assert capsys.readouterr().out.splitlines() == [f"wrote {tmp_path / 'r.mcap'}"]
    for module in ("hw.pybullet", "taskctl.evaluation.insertion_trials", "taskctl.evaluation.bench_capture"):
        err = subprocess.run([sys.executable, "-c", f"import {module}, os; os.write(2, b'after the import')"],
                             capture_output=True, text=True, cwd=CONFIGS.parent, check=True).stderr
        assert "pybullet build time" not in err and err.endswith("after the import"), (module, err)  # fd 2 back
