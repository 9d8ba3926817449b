"""The run page and `taskctl view` open with the outcome card; headless Chromium checks that the
card is above the fold of a 1280x800 window (skipped only where Chromium is not installed)."""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import py_trees
import pytest

from taskctl.cli import main
from tests.paths import CONFIGS

BAND = (0x2E, 0x9E, 0x44)  # the card's band on SUCCESS (taskctl.ticklog.view.html.COLOURS["SUCCESS"])


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    py_trees.blackboard.Blackboard.clear()
    out = tmp_path_factory.mktemp("run")
    assert main(["run", str(CONFIGS / "kinematic_smoke.yaml"), "--out", str(out), "--quiet"]) == 0
    py_trees.blackboard.Blackboard.clear()
    return out


def test_the_page_opens_with_the_outcome_then_the_stages(run_dir: Path) -> None:
    page = (run_dir / "run.html").read_text()
    title = re.search(r"<title>(.*?)</title>", page)
    assert title is not None and title.group(1).startswith("SUCCESS") and "KinematicSmoke" not in title.group(1)
    body = page.split("<body>", 1)[1]
    assert body.index('id="outcome"') < body.index("<h2>Stages</h2>") < body.index("<h2>Tree")
    card = body[body.index('id="outcome"'): body.index("</section>")]
    for label in ("seated", "meshed", "lateral error", "peak contact force", "peak wrist reading", "recoveries",
                  "faults", "simulated", "wall"):
        assert f"<dt>{label}</dt>" in card, label
    stages = body.split("<h2>Stages</h2>", 1)[1].split("<h2>", 1)[0]
    assert "INVALID" not in stages


def test_view_prints_the_outcome_card_first(run_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    capsys.readouterr()
    assert main(["view", str(run_dir / "ticks.jsonl")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "✓ SUCCESS" and lines[1].split()[0] == "seated"
    wall = next(ln for ln in lines if ln.split()[:1] == ["wall"])
    import json
    summary = json.loads((run_dir / "summary.json").read_text())
    assert wall.split()[1] == f"{summary['wall_time_s']:.1f}"  # the page's wall time is the summary's


def _chromium() -> str | None:
    return next((p for p in (shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome")) if p), None)


def _headless(binary: str, *args: str) -> subprocess.CompletedProcess[str]:
    with tempfile.TemporaryDirectory() as profile:
        return subprocess.run([binary, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                               "--no-first-run", f"--user-data-dir={profile}", "--window-size=1280,800", "--hide-scrollbars",
                               *args], capture_output=True, text=True, timeout=60)


@pytest.mark.skipif(_chromium() is None, reason="chromium is not installed (CI installs it)")
def test_the_outcome_card_is_above_the_fold(run_dir: Path, tmp_path: Path) -> None:
    binary = _chromium()
    assert binary is not None
    # the page has no script; a copy measures the card where Chromium lays it out
    probe = ("<script>const r = document.getElementById('outcome').getBoundingClientRect();"
             "document.body.dataset.card = [r.top, r.bottom, r.width, window.innerHeight].join(' ');</script>")
    measured = tmp_path / "measure.html"
    measured.write_text((run_dir / "run.html").read_text().replace("</body>", probe + "</body>"))
    dom = _headless(binary, "--dump-dom", measured.as_uri())
    found = re.search(r'data-card="([-\d.]+) ([-\d.]+) ([-\d.]+) ([-\d.]+)"', dom.stdout)
    assert found is not None, dom.stderr[-2000:]
    top, bottom, width, height = map(float, found.groups())
    assert 0 <= top < bottom <= min(height, 800) and width > 600, found.groups()
    # and drawn there: the screenshot's top rows carry the card's status colour band
    from PIL import Image

    shot = tmp_path / "shot.png"
    _headless(binary, f"--screenshot={shot}", (run_dir / "run.html").as_uri())
    img = Image.open(shot).convert("RGB")
    assert img.size == (1280, 800)
    band_rows = [y for y in range(0, 200) if sum(img.getpixel((x, y)) == BAND for x in range(0, 1280, 8)) > 60]
    assert band_rows and band_rows[0] < 100, band_rows[:5]
