"""A stop in fast motion ends with the arm at rest, on the physics backend (pybullet).

A SIGTERM 0.16 s into ApproachUntilForce's move above the peg (the arm near 0.9 rad/s), one
in the middle of a Return (1 rad/s), and a safety stop in that Return (a joint-speed limit
of 0.3 x the published limits, tripped at speed): each exits as documented, and the arm is
still (< 0.02 rad/s) when the run reports, measured here at the last physics step as well as
in the summary. Stopping the Panda from that speed makes its wrist read its own deceleration
(60-70 N against the 30 N limit); the hold must go on through that reading to the end.
"""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from behaviors.approach import ApproachUntilForce
from hw.pybullet.system import PybulletSystem
from taskctl.cli import main
from taskctl.run.loop import AT_REST_SPEED, MAX_SETTLE_S
from tests.paths import ROOT

APPROACH = ("    - SetBlackboard: {key: /perception/peg_position, value: [0.525, 0.100, 0.036]}\n"
            "      name: PegEstimate\n"
            "    - ApproachUntilForce: {f_z: 4.0, f_max: 25.0, speed_mm: 4}\n")
RETURN = "    - Return: {view_mm: [400, -250, 250]}\n"


def _run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, children: str, signal_at: int | None,
         extra: str = "", from_approach: bool = False) -> tuple[int, dict[str, Any], list[dict[str, Any]], dict[str, Any]]:
    """A pybullet run of ``children``; a SIGTERM ``signal_at`` control periods into the motion
    (counted from ApproachUntilForce's start with ``from_approach``, else from the first step)."""
    (tmp_path / "task.yaml").write_text(f"tree:\n  sequence: Stop\n  children:\n{children}")
    cfg = tmp_path / "run.yaml"
    cfg.write_text(f"base: {ROOT / 'configs' / 'gear_assembly.yaml'}\ntask: task.yaml\nmax_sim_time: 10\n{extra}")
    inner, init = PybulletSystem._step, ApproachUntilForce.initialise
    seen: dict[str, Any] = {"steps": -1 if from_approach else 0, "at_signal": None, "last": None}

    def initialise(self: ApproachUntilForce) -> None:
        init(self)
        seen["steps"] = 0

    def step(self: PybulletSystem) -> object:
        if seen["steps"] >= 0:
            seen["steps"] += 1
            if seen["steps"] == signal_at:
                seen["at_signal"] = float(np.max(np.abs(self._joint_state().velocity)))
                os.kill(os.getpid(), signal.SIGTERM)
        out = inner(self)
        seen["last"] = float(np.max(np.abs(self._joint_state().velocity)))  # after this physics step
        return out

    monkeypatch.setattr(ApproachUntilForce, "initialise", initialise)
    monkeypatch.setattr(PybulletSystem, "_step", step)
    inherited = signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not an ignored one inherited from the caller
    try:
        code = main(["run", str(cfg), "--quiet", "--summary", str(tmp_path / "s.json"),
                     "--log", str(tmp_path / "ticks.jsonl")])
    finally:
        signal.signal(signal.SIGTERM, inherited)
    summary = json.loads((tmp_path / "s.json").read_text())
    log = [json.loads(line) for line in (tmp_path / "ticks.jsonl").read_text().splitlines()]
    return code, summary, log, seen


def _held(log: list[dict[str, Any]]) -> float:
    """s of simulated time from the stop to the log's end line: the runner samples the channels
    as the stop comes (before the halt) and once more after it has settled."""
    samples = [e["t"] for e in log if e.get("event") == "sample"]
    return float(log[-1]["sim_time"]) - samples[-2]


def _at_rest(summary: dict[str, Any], log: list[dict[str, Any]], seen: dict[str, Any], err: str) -> None:
    assert summary["at_rest"] is True and summary["final_joint_speed"] < AT_REST_SPEED, summary
    assert seen["last"] < AT_REST_SPEED, f"the arm still moved at {seen['last']:.3f} rad/s after the last step"
    assert 0.1 - 1e-9 <= _held(log) <= MAX_SETTLE_S + 0.05  # held at least settle_s, never cut short
    assert "holding the arm after a halt" not in err


@pytest.mark.parametrize(("children", "at", "from_approach", "fast"), [
    pytest.param(APPROACH, 40, True, 0.5, id="as-the-approach-moves"),
    pytest.param(RETURN, 150, False, 0.8, id="mid-return"),
])
def test_sigterm_in_fast_motion_ends_at_rest(children: str, at: int, from_approach: bool, fast: float,
                                             tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    code, summary, log, seen = _run(tmp_path, monkeypatch, children, at, from_approach=from_approach)
    err = capsys.readouterr().err
    assert code == 143, err
    assert seen["at_signal"] is not None and seen["at_signal"] > fast, f"not fast when signalled: {seen['at_signal']}"
    assert summary["status"] == "INTERRUPTED" and summary["reason"] == "interrupted by SIGTERM"
    assert err.strip().splitlines()[-1].endswith("the arm halted, at rest")
    assert log[-1]["event"] == "end" and log[-1]["reason"] == "stopped"
    _at_rest(summary, log, seen, err)


def test_safety_stop_in_fast_motion_ends_at_rest(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    code, summary, log, seen = _run(tmp_path, monkeypatch, RETURN, None, extra="safety: {velocity_factor: 0.3}\n")
    err = capsys.readouterr().err
    assert code == 1, err
    assert summary["status"] == "FAILURE" and summary["reason"].startswith("safety: joint"), summary["reason"]
    assert any(e.get("event") == "safety" for e in log)
    _at_rest(summary, log, seen, err)
