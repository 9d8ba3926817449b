"""The MCAP export (opened with the mcap reader) and ``taskctl view --follow`` on a log that grows."""

from __future__ import annotations

import io
import json
import threading
import time
from pathlib import Path

import numpy as np
import py_trees
import pytest
from mcap.reader import make_reader

from taskctl.cli import main
from taskctl.ticklog.channels import thumbnail
from taskctl.ticklog.view import load_log, render_html
from taskctl.ticklog.view.follow import follow
from taskctl.ticklog.view.mcap import TOPICS
from taskctl.ticklog.writer import StageRecord, TickLog


@pytest.fixture(autouse=True)
def clean_blackboard() -> None:
    py_trees.blackboard.Blackboard.clear()


def recorded_log(path: Path) -> Path:
    """A log with every kind of line, written through the TickLog API as the runner writes it."""
    detect = py_trees.behaviours.Success("Detect")
    align = py_trees.behaviours.Success("Align")
    root = py_trees.composites.Sequence("Task", memory=True, children=[detect, align])
    log = TickLog(path, seed=1, config={"safety": {"enabled": True, "force_limit": 30.0}})
    log.start(root, channels={"wrench": {"fields": ["fx", "fy", "fz", "tx", "ty", "tz"], "unit": "N, N m"}})
    jpeg, scale = thumbnail(np.full((24, 32, 3), 120, np.uint8))
    log.event("image", t=0.1, node="Detect", path="Task/Detect", width=32, height=24, scale=scale, jpeg=jpeg,
              detection={"box": [4.0, 4.0, 20.0, 16.0], "confidence": 0.9})
    log.event("image", t=0.5, node="Align", path="Task/Align", width=32, height=24, scale=scale, jpeg=jpeg,
              detection=None)
    log.event("action", t=0.5, node="Align", path="Task/Align", value=[0.001, -0.002])
    log.event("fault", t=0.6, message="wrench spike (+45 N) at 0.600 s")
    log.event("recovery", t=0.7, message="retry RetryApproach: ApproachOnce failed (force 45.0 N)")
    log.event("safety", t=0.61, message="contact force 44.9 N above the limit 30 N at t = 0.610 s")
    for k in range(10):
        t = 0.1 * k
        log.event("sample", t=t, wrench=[0.1, 0.2, 44.9 if k == 6 else 1.0, 0.0, 0.0, 0.0],
                  tcp=[0.5, 0.1, 0.05 - 0.001 * k, 0.0], gripper=[0.021], peg_offset=[0.0002, -0.0001])
    detect.status = py_trees.common.Status.SUCCESS
    detect.feedback_message = "platform at [560.9, 81.5, 20.0] mm"
    log.blackboard({"/perception/peg_position": [0.5, 0.1, 0.036]})
    log.change(t=0.1, tick=2, path="Task/Detect", node=detect)
    log.end(status=py_trees.common.Status.SUCCESS, reason="", sim_time=0.9, wall_time=0.1, ticks=10,
            stages=[StageRecord("Detect", "SUCCESS", 0.1, 0.0, 0.1), StageRecord("Align", "INVALID", 0.0, None, None)])
    log.close()
    return path


def test_mcap_holds_every_channel(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log_path = recorded_log(tmp_path / "t.jsonl")
    out = tmp_path / "run.mcap"
    assert main(["view", str(log_path), "--mcap", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {s.id: s for s in summary.schemas.values()}
        topics = {c.topic: schemas[c.schema_id].name for c in summary.channels.values()}
        got: dict[str, list[dict[str, object]]] = {}
        times: list[int] = []
        for _schema, channel, message in reader.iter_messages():
            got.setdefault(channel.topic, []).append(json.loads(message.data))
            times.append(message.log_time)
    assert set(TOPICS) | {"/camera/Detect", "/camera/Align"} == set(topics) == set(got)
    assert topics["/tcp_pose"] == "foxglove.PoseInFrame" and topics["/camera/Detect"] == "foxglove.CompressedImage"
    assert all(s.encoding == "jsonschema" and json.loads(s.data)["type"] == "object" for s in schemas.values())
    assert times == sorted(times)
    assert got["/wrench"][6]["force"] == {"x": 0.1, "y": 0.2, "z": 44.9}
    assert got["/tcp_pose"][0]["pose"]["position"] == {"x": 0.5, "y": 0.1, "z": 0.05}
    assert got["/camera/Detect"][0]["format"] == "jpeg" and got["/detection"][0]["box"] == [4.0, 4.0, 20.0, 16.0]
    assert [e["kind"] for e in got["/events"]] == ["fault", "safety", "recovery"]
    assert got["/policy/action"][0]["dx"] == 0.001
    assert got["/tree/status"][0]["status"] == "SUCCESS" and got["/blackboard"][0]["key"] == "/perception/peg_position"


def test_page_shows_the_trip_force_the_recovery_and_the_detection(tmp_path: Path) -> None:
    page = render_html(load_log(recorded_log(tmp_path / "t.jsonl")))
    assert "safety 30 N" in page and "F_z" in page and "lateral |F_xy|" in page
    assert "contact force 44.9 N above the limit 30 N" in page  # the trip, as a marker and in the events
    assert "retry RetryApproach: ApproachOnce failed" in page
    assert 'href="data:image/jpeg;base64,' in page and "detection confidence 0.90" in page
    assert page.count('class="marker"') == 3 * 3  # three events on the timeline, the force and the height charts
    assert "NOT RUN" in page and "STOPPED" not in page.split("<h2>Stages</h2>")[1].split("<h2>")[0]
    assert "/perception/peg_position" in page and "x/y path over the peg" in page


def test_follow_a_log_that_grows(tmp_path: Path) -> None:
    src = recorded_log(tmp_path / "full.jsonl").read_bytes().split(b"\n")
    target = tmp_path / "live.jsonl"
    tmp = target.with_name("live.jsonl.tmp")

    def writer() -> None:  # as the runner: <log>.tmp line by line, then the rename
        with open(tmp, "wb") as f:
            for line in src:
                if line:
                    f.write(line + b"\n")
                    f.flush()
                    time.sleep(0.01)
        tmp.rename(target)

    out = io.StringIO()
    thread = threading.Thread(target=writer)
    thread.start()
    log = follow(target, out, interval=0.005, timeout=20.0)
    thread.join()
    assert log.end is not None and log.end["status"] == "SUCCESS"
    frames = out.getvalue().split("\n\nTask: ")
    assert len(frames) >= 2, "a frame when the run started, and at the end"
    assert "running, t=" in out.getvalue() and "Task: SUCCESS after" in out.getvalue()
    assert "channels: t=0.900 · F_z +1.00 N" in out.getvalue()
    assert "t=0.610 safety: contact force 44.9 N" in out.getvalue()
