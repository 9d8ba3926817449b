"""SIGTERM and SIGHUP halt the arm at rest, close the log, write the summary (INTERRUPTED) and
exit 143 / 129; SIGINT works in a run a script started in the background; a signal during
start-up is one line, not a traceback.

The mid-motion signals are sent from inside a kinematic run (at a fixed control step, while
Return moves the arm), so they land at the same moment every time; the start-up and
background cases need real processes and run side by side.
"""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from hw.kinematic.system import KinematicSystem
from taskctl.cli import main
from taskctl.run import signals
from tests.paths import ROOT
from tests.reliability.harness import SIGNALS, run_signal_scenarios, slow_run

pytestmark = pytest.mark.serial  # signals to real processes within time limits: run alone (see the Makefile's test target)


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGHUP, 129)])
def test_signal_while_the_arm_moves_halts_it_at_rest(sig: int, code: int, tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    inner = KinematicSystem._step
    steps = {"n": 0, "speed": 0.0}

    def step(self: KinematicSystem) -> object:
        steps["n"] += 1
        if steps["n"] == 1000:  # 4 s into a 13 s Return
            steps["speed"] = float(np.max(np.abs(self.arm.read().velocity)))
            os.kill(os.getpid(), sig)
        return inner(self)

    monkeypatch.setattr(KinematicSystem, "_step", step)
    # a signal inherited as ignored (the tests started under nohup) stays ignored by design
    # (test_sighup_under_nohup_is_ignored): give this run the default disposition
    inherited = signal.signal(sig, signal.SIG_DFL)
    try:
        code_got = main([*slow_run(tmp_path), "--quiet"])
        handed_back = signal.getsignal(sig)
    finally:
        signal.signal(sig, inherited)
    err = capsys.readouterr().err.strip().splitlines()
    assert code_got == code, err
    assert err[-1].startswith(f"taskctl: interrupted by {signal.Signals(sig).name}") and "at rest" in err[-1]
    assert steps["speed"] > 0.05, "the arm was not moving when the signal came"
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "INTERRUPTED" and summary["reason"] == f"interrupted by {signal.Signals(sig).name}"
    assert summary["at_rest"] and summary["final_joint_speed"] < 0.02
    assert summary["stages"][0]["status"] == "RUNNING"  # stopped in Return
    end = json.loads((tmp_path / "ticks.jsonl").read_text().splitlines()[-1])
    assert end["event"] == "end" and end["reason"] == "stopped"
    assert not [p for p in tmp_path.iterdir() if p.name.endswith((".tmp", ".lock"))]
    assert handed_back is signal.SIG_DFL  # the disposition the command found, handed back


def test_outside_the_cli_nothing_is_taken_over() -> None:
    before = {s: signal.getsignal(s) for s in signals.HANDLED}
    with signals.stop_on_signal() as flag:
        assert not flag.is_set()
    assert before == {s: signal.getsignal(s) for s in signals.HANDLED}


def test_nohup_is_respected() -> None:
    old = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        with signals.handling():
            signals.arm()
            assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGHUP, old)


def test_sighup_under_nohup_is_ignored(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    """A run started under ``nohup`` (SIGHUP inherited as ignored) goes on through a SIGHUP, as
    nohup promises; a SIGTERM still stops it (143, at rest). Passes under nohup and without."""
    inner = KinematicSystem._step
    steps = {"n": 0}

    def step(self: KinematicSystem) -> object:
        steps["n"] += 1
        if steps["n"] == 500:
            os.kill(os.getpid(), signal.SIGHUP)
        if steps["n"] == 1000:
            os.kill(os.getpid(), signal.SIGTERM)
        return inner(self)

    monkeypatch.setattr(KinematicSystem, "_step", step)
    hup, term = signal.signal(signal.SIGHUP, signal.SIG_IGN), signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        code = main([*slow_run(tmp_path), "--quiet"])
        handed_back = signal.getsignal(signal.SIGHUP)
    finally:
        signal.signal(signal.SIGHUP, hup)
        signal.signal(signal.SIGTERM, term)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 143, err
    assert err[-1].startswith("taskctl: interrupted by SIGTERM") and "at rest" in err[-1]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["reason"] == "interrupted by SIGTERM" and summary["at_rest"]
    assert steps["n"] > 1000  # the SIGHUP at step 500 stopped nothing
    assert handed_back is signal.SIG_IGN


def test_signals_to_real_processes(tmp_path: Path) -> None:
    """Start-up SIGTERM and SIGINT, SIGTERM while moving, SIGINT to a background run: side by side,
    each watched by its own thread, so that every signal comes at its scenario's moment."""
    # SIGHUP: in-process above; the physics one: in-process in test_at_rest.py, at a fixed control step
    chosen = [s.id for s in SIGNALS if s.id != "sighup-while-moving" and not s.physics]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    outcomes = run_signal_scenarios(chosen, tmp_path, env=env)
    assert [o.id for o in outcomes] == chosen
    bad = [(o.id, o.problems, o.lines) for o in outcomes if not o.handled]
    assert not bad, bad


def test_sigterm_as_the_approach_begins_ends_at_rest(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """A SIGTERM while ApproachUntilForce's move speeds up: exit 143, INTERRUPTED, the arm held
    until at rest (not a fixed settle time that leaves it moving)."""
    from behaviors.approach import ApproachUntilForce
    from tests.reliability.cases import kin

    init, inner = ApproachUntilForce.initialise, KinematicSystem._step
    state = {"since": -1, "speed": 0.0}

    def initialise(self: ApproachUntilForce) -> None:
        init(self)
        state["since"] = 0

    def step(self: KinematicSystem) -> object:
        if state["since"] >= 0:
            state["since"] += 1
            if state["since"] == 40:  # 0.16 s into the move
                state["speed"] = float(np.max(np.abs(self.arm.read().velocity)))
                os.kill(os.getpid(), signal.SIGTERM)
        return inner(self)

    monkeypatch.setattr(ApproachUntilForce, "initialise", initialise)
    monkeypatch.setattr(KinematicSystem, "_step", step)
    inherited = signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        code = main([*kin(tmp_path), "--quiet", "--summary", str(tmp_path / "s.json")])
    finally:
        signal.signal(signal.SIGTERM, inherited)
    capsys.readouterr()
    assert code == 143
    assert state["speed"] > 0.05, "the arm was not moving when the signal came"
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["status"] == "INTERRUPTED" and summary["at_rest"] is True
    assert summary["final_joint_speed"] < 0.02
