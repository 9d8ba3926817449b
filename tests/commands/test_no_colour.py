"""A terminal that asks for no colour (NO_COLOR) or cannot show it (TERM=dumb) gets plain text
from `taskctl run`'s status lines and `taskctl view --follow`, and a colour terminal gets colour."""

from __future__ import annotations

import io
import sys
from pathlib import Path

import py_trees
import pytest

from taskctl.cli import main
from tests.paths import CONFIGS


class Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.fixture(autouse=True)
def clean_blackboard() -> None:
    py_trees.blackboard.Blackboard.clear()


def _run_on_a_terminal(monkeypatch: pytest.MonkeyPatch, tmp_path: Path, env: dict[str, str]) -> tuple[str, str]:
    """(status lines on stderr, view --follow's output on stdout), both terminals."""
    monkeypatch.delenv("NO_COLOR", raising=False)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    err, out = Tty(), Tty()
    monkeypatch.setattr(sys, "stderr", err)
    log = tmp_path / f"{len(list(tmp_path.iterdir()))}.jsonl"
    assert main(["run", str(CONFIGS / "kinematic_smoke.yaml"), "--log", str(log)]) == 0
    monkeypatch.setattr(sys, "stdout", out)
    assert main(["view", str(log), "--follow", "--timeout", "5"]) == 0
    return err.getvalue(), out.getvalue()


def test_no_escape_codes_for_no_color_or_a_dumb_terminal(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    err, out = _run_on_a_terminal(monkeypatch, tmp_path, {"TERM": "xterm-256color"})
    assert "\x1b[" in err and "\x1b[H\x1b[2J" in out  # a colour terminal: colour, and follow redraws in place
    err, out = _run_on_a_terminal(monkeypatch, tmp_path, {"TERM": "xterm-256color", "NO_COLOR": "1"})
    assert "\x1b[" not in err and "->" in err
    err, out = _run_on_a_terminal(monkeypatch, tmp_path, {"TERM": "dumb"})
    assert "\x1b" not in err and "\x1b" not in out and "ApproachTimeout" in out  # appended, not redrawn
