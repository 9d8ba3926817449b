"""`taskctl tree` and `taskctl view` through the CLI, and the HTML page in a real headless browser."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import textwrap
from pathlib import Path

import numpy as np
import py_trees
import pytest

from taskctl.bt.loader import load_tree
from taskctl.cli import main
from taskctl.run.loop import run_tree
from taskctl.ticklog.view import load_log, render_html
from taskctl.ticklog.writer import TickLog
from tests.backend import active_system

CHROMIUM = Path("/usr/bin/chromium")


@pytest.fixture(autouse=True)
def clean_blackboard() -> None:
    py_trees.blackboard.Blackboard.clear()


TASK = """
    tree:
      sequence: GearAssembly
      children:
        - {Wait: {seconds: 1.2}, name: Grasp}
        - {Wait: {seconds: 0.6}, name: Detect}
        - {SetBlackboard: {key: /perception/peg_position, value: [0.5, 0.1, 0.02]}, name: Localise}
        - selector: Align
          children:
            - timeout: {seconds: 2}
              child: {Wait: {seconds: 5}, name: PPO}
            - {Wait: {seconds: 1.5}, name: Spiral}
        - {Wait: {seconds: 0.7}, name: LowerTo}
        - {Wait: {seconds: 0.4}, name: RotateToMesh}
    """


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


def one_error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("taskctl: error: ")
    return err


@pytest.fixture
def run_log(tmp_path: Path) -> Path:
    task = write(tmp_path / "tasks" / "gear.yaml", TASK)
    log_path = tmp_path / "runs" / "ticks.jsonl"
    result = run_tree(load_tree(task), active_system(control_period=0.01), max_sim_time=20.0,
                      tick_log=TickLog(log_path, seed=7))
    assert result.success and result.sim_time == pytest.approx(6.4)
    return log_path


def test_tree_verb_prints_and_writes_dot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    task = write(tmp_path / "tasks" / "gear.yaml", TASK)
    dot = tmp_path / "out" / "tree.dot"
    svg = tmp_path / "out" / "tree.svg"
    assert main(["tree", str(task), "--dot", str(dot), "--svg", str(svg)]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0] == "→ GearAssembly  sequence memory=true"  # the notation of run and view
    assert "            • PPO  Wait" in out and "◇ Timeout  timeout seconds=" in out  # decorator parameters shown
    assert "nodes: → sequence  ? selector  ⇉ parallel  ◇ decorator  • leaf" in out.splitlines()
    picture = svg.read_text(encoding="utf-8")
    assert picture.startswith("<svg ") and picture.count("<rect ") == len(out.split("leaf parameters")[0].splitlines()) - 1
    assert "GearAssembly/Align/Timeout/PPO: Wait seconds=5.0" in out
    text = dot.read_text(encoding="utf-8")
    assert text.startswith('digraph "tree" {') and text.count("->") == 9

    run_config = write(tmp_path / "run.yaml", "task: tasks/gear.yaml\nmax_sim_time: 30\n")
    assert main(["tree", str(run_config), "--set", "Grasp.seconds=3"]) == 0
    assert "GearAssembly/Grasp: Wait seconds=3.0" in capsys.readouterr().out

    assert main(["tree", "--behaviours"]) == 0
    listing = capsys.readouterr().out
    assert re.search(r"^Wait +RUNNING for `seconds` of simulated time, then SUCCESS\.  \[seconds\]$", listing, re.M)


def test_tree_verb_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = write(tmp_path / "bad.yaml", "tree: {sequence: S, children: [{retry: {attempts: 2}, child: Grsp}]}\n")
    assert main(["tree", str(bad)]) == 2
    err = one_error_line(capsys)
    assert f"{bad}:1:55: S/Retry: unknown behaviour 'Grsp'; allowed: " in err
    assert main(["tree", str(tmp_path / "none.yaml")]) == 2
    assert "file not found" in one_error_line(capsys)
    assert main(["tree", str(write(tmp_path / "run.yaml", "task: missing.yaml\n"))]) == 2
    assert "'missing.yaml' not found" in one_error_line(capsys)
    assert main(["tree"]) == 2
    one_error_line(capsys)


def test_view_verb_writes_a_self_contained_page(run_log: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    html_path = tmp_path / "view" / "run.html"
    assert main(["view", str(run_log), "--html", str(html_path)]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0] == "✓ SUCCESS"  # the outcome card first
    assert "GearAssembly: SUCCESS after 6.400 s simulated, 641 ticks" in out.splitlines()
    assert "        ◇ Timeout [✕ FAILURE]" in out and "            • PPO [■ STOPPED]" in out
    assert re.search(r"^Align +SUCCESS +3\.500 +1\.800 +5\.300$", out, re.M)
    page = html_path.read_text(encoding="utf-8")
    assert page.startswith("<!DOCTYPE html>") and page.rstrip().endswith("</html>")
    for forbidden in ("http://", "https://", "<link", " src=", "@import"):
        assert forbidden not in page, f"the page must not load {forbidden!r}"
    assert "<svg" in page and "simulated time (s)" in page
    for name in ("GearAssembly", "Grasp", "PPO", "Spiral", "RotateToMesh"):
        assert f">{name}" in page or f" {name}<" in page
    # the PPO attempt runs 1.8 .. 3.8 s: one RUNNING bar with that tooltip
    assert "PPO: RUNNING 1.800–3.800 s" in page
    assert page.count("<tr>") == 1 + 6 + 1  # header, six stages, total


def test_view_of_an_incomplete_log(run_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    partial = tmp_path / "partial.jsonl"
    partial.write_text("".join(run_log.read_text().splitlines(keepends=True)[:-1]), encoding="utf-8")
    out_html = tmp_path / "partial.html"
    assert main(["view", str(partial), "--html", str(out_html)]) == 0
    assert "incomplete log (no end line)" in capsys.readouterr().out
    assert "INCOMPLETE" in out_html.read_text(encoding="utf-8")


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        ("", "line 1: the file is empty"),
        ("{not json\n", "line 1: not JSON"),
        ('{"t": 0, "status": "RUNNING", "path": "A"}\n', "line 1: the first line must be the start line"),
        ('{"event": "start", "tree": 3}\n', "line 1: the first line must be the start line"),
    ],
)
def test_view_rejects_malformed_logs(tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str,
                                     fragment: str) -> None:
    log = tmp_path / "bad.jsonl"
    log.write_text(content, encoding="utf-8")
    assert main(["view", str(log), "--html", str(tmp_path / "x.html")]) == 2
    err = one_error_line(capsys)
    assert f"{log}: {fragment}" in err
    assert not (tmp_path / "x.html").exists()


START = '{"event": "start", "tree": {"name": "A", "path": "A", "children": []}}\n'


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        (START + '{"t": 0, "status": "DONE", "path": "A"}\n', "a status line whose status is not one of"),
        (START + "[1, 2]\n", "not a JSON object (list)"),
        (START + '{"event": "end", "status": "SUCCESS"}\n', "an end line without status, sim_time and stages"),
        (START + "{not json\n" + '{"t": 0, "status": "RUNNING", "path": "A"}\n', "not JSON"),
    ],
)
def test_view_skips_and_counts_the_lines_it_cannot_read(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                        content: str, fragment: str) -> None:
    log = tmp_path / "bad.jsonl"
    log.write_text(content, encoding="utf-8")
    assert main(["view", str(log), "--html", str(tmp_path / "x.html")]) == 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("taskctl: warning: "), err
    assert "1 line(s) could not be read and were skipped" in err and fragment in err and "(line 2)" in err
    assert (tmp_path / "x.html").exists()


def test_view_of_a_missing_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["view", str(tmp_path / "nope.jsonl")]) == 2
    assert "nope.jsonl: file not found" in one_error_line(capsys)


def test_render_escapes_node_text(tmp_path: Path) -> None:
    log = tmp_path / "x.jsonl"
    start = {"event": "start", "tree": {"name": "<b>Root</b>", "path": "<b>Root</b>", "kind": "leaf", "children": []}}
    change = {"t": 0.0, "tick": 1, "node": "<b>Root</b>", "path": "<b>Root</b>", "type": "X", "status": "RUNNING",
              "feedback": "<script>alert(1)</script>", "blackboard": {}}
    log.write_text(json.dumps(start) + "\n" + json.dumps(change) + "\n", encoding="utf-8")
    page = render_html(load_log(log))
    assert "<script>" not in page and "&lt;script&gt;" in page and "&lt;b&gt;Root&lt;/b&gt;" in page


@pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is absent: apt-get install -y chromium")
def test_page_renders_in_headless_chromium(run_log: Path, tmp_path: Path) -> None:
    import cv2

    html_path = tmp_path / "run.html"
    assert main(["view", str(run_log), "--html", str(html_path)]) == 0
    png = tmp_path / "shot.png"
    cmd = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
           "--disable-component-update", "--disable-sync", "--no-first-run",
           f"--user-data-dir={tmp_path / 'profile'}", f"--screenshot={png}", "--window-size=1200,900",
           f"file://{html_path}"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=90, check=False)
    assert png.is_file(), f"no screenshot; chromium said: {proc.stderr[-500:]}"
    img = cv2.imread(str(png))
    assert img is not None and img.shape[:2] == (900, 1200)
    assert float(img.std()) > 10.0, "the screenshot is blank"

    def share(bgr: tuple[int, int, int]) -> float:
        return float(np.mean(np.all(np.abs(img.astype(int) - np.array(bgr)) <= 12, axis=-1)))

    # the page's own colours are on screen: running bars (blue) and success badges/bars (green)
    assert share((223, 111, 47)) > 0.005, "no running bars in the screenshot"
    assert share((68, 158, 46)) > 0.003, "no success colour in the screenshot"
    shutil.copy(png, tmp_path / "kept.png")
