"""Logs the viewer reads (issue 14, part 8): any node name or feedback the runner accepts
round-trips through the tick log, and a log whose last line was torn mid-write reads as
incomplete instead of being refused."""

from __future__ import annotations

import os
from pathlib import Path

import py_trees
import pytest
from py_trees.common import Status

from taskctl.cli import main
from taskctl.run.loop import run_tree
from taskctl.ticklog.view import load_log
from taskctl.ticklog.writer import TickLog
from tests.backend import active_system

#: Characters ``str.splitlines`` splits on besides \n and \r, and a surrogate-escaped file name.
ODD = ["Grasp\u2028two", "Par\u2029agraph", "Next\x85line", "File\x1csep", "Group\x1dsep", "Record\x1esep",
       "Vertical\x0btab", "Form\x0cfeed"]
SURROGATE_PATH = os.fsdecode(b"/tmp/caf\xe9/run.yaml")  # not UTF-8: decoded with surrogateescape


@pytest.fixture(autouse=True)
def clean_blackboard() -> None:
    py_trees.blackboard.Blackboard.clear()


class Say(py_trees.behaviour.Behaviour):
    def __init__(self, name: str, message: str) -> None:
        super().__init__(name)
        self.message = message

    def update(self) -> Status:
        self.feedback_message = self.message
        return Status.SUCCESS


def odd_log(tmp_path: Path, odd: bool = True) -> Path:
    names = ODD if odd else [f"Step{i}" for i in range(len(ODD))]
    children = [Say(n, f"{n} wrote {SURROGATE_PATH if odd else 'run.yaml'}") for n in names]
    root = py_trees.composites.Sequence("Root\u2028" if odd else "Root", memory=True, children=children)
    path = tmp_path / "odd.jsonl"
    result = run_tree(root, active_system(), max_sim_time=1.0, tick_log=TickLog(path),
                      header={"run_config": SURROGATE_PATH if odd else "run.yaml"})
    assert result.success
    return path


def test_any_name_and_feedback_round_trip(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = odd_log(tmp_path)
    assert path.read_bytes().isascii(), "escaped, so no reader splits a line inside a record"
    log = load_log(path)
    assert log.header["run_config"] == SURROGATE_PATH
    assert [d["name"] for _, d in log.nodes()] == ["Root\u2028", *ODD]
    finals = {c["node"]: c["feedback"] for c in log.changes if c["status"] == "SUCCESS"}
    assert all(finals[n] == f"{n} wrote {SURROGATE_PATH}" for n in ODD)
    assert log.end is not None and log.end["status"] == "SUCCESS"
    assert main(["view", str(path), "--html", str(tmp_path / "odd.html")]) == 0
    assert any(line.startswith("Root") for line in capsys.readouterr().out.splitlines())


def test_a_torn_last_line_reads_as_incomplete(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    full = odd_log(tmp_path, odd=False).read_bytes()
    body = full[: full.rstrip(b"\n").rfind(b"\n") + 1]  # without the end line
    last = body[: body.rstrip(b"\n").rfind(b"\n") + 1]
    torn = tmp_path / "torn.jsonl"
    torn.write_bytes(last + body[len(last): len(last) + 40])  # half a status line, no newline
    assert main(["view", str(torn), "--html", str(tmp_path / "torn.html")]) == 0
    out = capsys.readouterr().out
    assert "incomplete log (no end line)" in out and "cut off mid-write (40 bytes)" in out
    assert "INCOMPLETE" in (tmp_path / "torn.html").read_text(encoding="utf-8")
    # a broken line that is not the last one is skipped and counted, with its number (view
    # survives any log line: the rest of the run is still shown)
    bad = tmp_path / "bad.jsonl"
    bad.write_bytes(last + body[len(last): len(last) + 40] + b"\n" + body[len(last):])
    assert main(["view", str(bad)]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "skipped" in err
