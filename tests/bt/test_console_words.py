"""The run console reads cause before effect, in taskctl's own words, guards neutral."""

from __future__ import annotations

import io
import textwrap
from pathlib import Path

import py_trees
import pytest

from hw.kinematic import KinematicSystem
from taskctl.bt.display import Console
from taskctl.bt.loader import load_tree
from taskctl.run.loop import run_tree


@pytest.fixture(autouse=True)
def clean_blackboard() -> None:
    py_trees.blackboard.Blackboard.clear()


def test_changes_leaf_first_guards_neutral_and_retry_words(tmp_path: Path) -> None:
    p = tmp_path / "t.yaml"
    p.write_text(textwrap.dedent("""
        tree:
          sequence: Task
          children:
            - inverter: {}
              name: HandEmpty
              child:
                CheckBlackboard: {key: /grasp/gear_in_hand, expected: true}
            - Wait: {seconds: 0.1}
              name: Settle
            - timeout: {seconds: 1}
              name: Budget
              child:
                Wait: {seconds: 0.1}
                name: Pause
            - retry: {attempts: 2}
              name: TryTwice
              child:
                Fail: {}
                name: Never
        """))
    system = KinematicSystem()
    system.configure()
    system.activate()
    out = io.StringIO()
    result = run_tree(load_tree(p), system, max_sim_time=1.0, console=Console(out))
    system.shutdown()
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("t=0.000 CheckBlackboard ? no")  # a guard's answer, no "FAILURE"
    assert not any("CheckBlackboard" in ln and "FAILURE" in ln for ln in lines)
    settled = next(i for i, ln in enumerate(lines) if "Settle RUNNING -> SUCCESS" in ln)
    paused = next(i for i, ln in enumerate(lines) if "Pause -> RUNNING" in ln)
    assert lines[settled].split()[0] == lines[paused].split()[0] and settled < paused  # one tick: the end, then the next
    first_never = next(i for i, ln in enumerate(lines) if " Never " in ln)
    try_twice = next(i for i, ln in enumerate(lines) if " TryTwice " in ln)
    assert first_never < try_twice  # the leaf's failure before the retry's
    assert "TryTwice RUNNING -> FAILURE  failed 2/2" in lines[try_twice]
    assert result.reason == "Never failed 2/2"


def test_follow_counts_down_and_fits_the_terminal(tmp_path: Path) -> None:
    from taskctl.ticklog.view.follow import fit, frame_text
    from taskctl.ticklog.view.reader import load_log
    from taskctl.ticklog.writer import TickLog

    p = tmp_path / "t.yaml"
    p.write_text("tree: {sequence: Task, children: [{timeout: {seconds: 8}, name: Budget, "
                 "child: {Wait: {seconds: 5}}}]}\n")
    root = load_tree(p)
    log_path = tmp_path / "live.jsonl"
    log = TickLog(log_path, seed=0)
    log.start(root)
    for n in root.iterate():
        n.setup(clock=lambda: 0.0)
    root.tick_once()  # Budget and Wait start at t = 0
    for n in root.iterate():
        log.change(t=0.0, tick=1, path=f"Task/{n.name}" if n is not root else "Task", node=n)
    log.event("sample", t=0.0)
    log.event("sample", t=2.5)
    log.flush()
    live = load_log(log_path.with_name(log_path.name + ".tmp"))
    assert "Budget [* RUNNING]  5.5 s of 8 s left" in frame_text(live)
    log.event("sample", t=6.0)
    log.flush()
    live = load_log(log_path.with_name(log_path.name + ".tmp"))
    assert "2.0 s of 8 s left" in frame_text(live)
    small = frame_text(live, size=(30, 4)).splitlines()
    assert len(small) <= 3 and all(len(ln) <= 29 for ln in small) and small[-1].startswith("… ")
    assert fit(["a" * 50], 20, 10) == ["a" * 18 + "…"]
    log.close()


def test_a_guard_answers_no_in_the_final_tree_in_view_and_on_the_page(tmp_path: Path) -> None:
    from taskctl.ticklog.view import load_log, render_html, summary_text
    from taskctl.ticklog.writer import TickLog

    p = tmp_path / "t.yaml"
    p.write_text(textwrap.dedent("""
        tree:
          sequence: Task
          children:
            - inverter: {}
              name: HandEmpty
              child:
                CheckBlackboard: {key: /grasp/gear_in_hand, expected: true}
            - Wait: {seconds: 0.05}
        """))
    system = KinematicSystem()
    system.configure()
    system.activate()
    out, log_path = io.StringIO(), tmp_path / "t.jsonl"
    console = Console(out)
    result = run_tree(load_tree(p), system, max_sim_time=1.0, console=console, tick_log=TickLog(log_path))
    system.shutdown()
    assert result.success
    console.final_tree()
    guard = [ln for ln in out.getvalue().splitlines() if "• CheckBlackboard" in ln]
    assert guard == ["        • CheckBlackboard [no]  /grasp/gear_in_hand is not set"]
    assert "    ◇ HandEmpty [✓ SUCCESS]  inverted: CheckBlackboard answered no" in out.getvalue().splitlines()
    log = load_log(log_path)
    assert any(ln.endswith("• CheckBlackboard [no]  /grasp/gear_in_hand is not set")
               for ln in summary_text(log).splitlines())
    page = render_html(log)
    assert "CheckBlackboard: no 0.000" in page and "CheckBlackboard: FAILURE" not in page
    assert '<span class="badge" style="background:#9aa0a6">no</span>' in page
