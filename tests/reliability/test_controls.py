"""Control characters never reach a terminal raw: refused in node names at load (one line,
exit 2), escaped in echoed user text (file names, ``--set``), in view's text and the DOT
file; no colour for TERM=dumb or NO_COLOR."""

from __future__ import annotations

import io
import json
from pathlib import Path

import py_trees
import pytest

from taskctl.bt.display import to_dot
from taskctl.cli import main
from taskctl.core.errors import colour_ok, shown
from tests.reliability.cases import kin

RAW = ("\x1b", "\r", "\x00", "\x9b", "\x07")


def _clean(text: str) -> None:
    assert not [c for c in RAW if c in text], repr(text[-300:])


@pytest.mark.parametrize("bad", ["Go\x1b[2J", "Go\rX", "Go\x00", "Go\x9b31m", "Go\x1b]8;;http://x\x07a"])
def test_a_control_character_in_a_node_name_is_refused(bad: str, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    task = f"tree:\n  sequence: T\n  children:\n    - Succeed: {{}}\n      name: {json.dumps(bad)}\n"
    assert main(kin(tmp_path, task=task)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "control characters" in err[0], err
    _clean(err[0])


def test_echoed_file_names_and_set_text_are_escaped(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", str(tmp_path / "no\x1b[2Jsuch\nfile.yaml")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "\\x1b[2J" in err and "\\n" in err
    _clean(err)
    assert main([*kin(tmp_path), "--set", "Return\x1b]8;;http://evil\x07.view_mm=1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    _clean(err)
    out = tmp_path / "o\rut"
    assert main([*kin(tmp_path), "--out", str(out)]) == 0
    _clean(capsys.readouterr().out)


def test_view_and_dot_escape_names_from_a_foreign_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "ticks.jsonl"
    assert main([*kin(tmp_path, task="tree:\n  sequence: T\n  children:\n    - Succeed: {}\n      name: Fine\n"), "--log", str(log)]) == 0
    capsys.readouterr()
    log.write_text(log.read_text().replace("Fine", "\\u001b[2J\\u001b]8;;http://x\\u0007Fine\\r"))
    assert main(["view", str(log)]) == 0
    _clean(capsys.readouterr().out)
    root = py_trees.composites.Sequence("Top\x1b[2J", memory=True, children=[py_trees.behaviours.Success("a\rb")])
    _clean(to_dot(root))


def test_shown_and_colour(monkeypatch: pytest.MonkeyPatch) -> None:
    assert shown("a\tb\x1b[0m\r\n\x00\u2028") == "a\tb\\x1b[0m\\r\\n\\x00\\u2028"

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    monkeypatch.delenv("NO_COLOR", raising=False)
    monkeypatch.setenv("TERM", "xterm")
    assert colour_ok(Tty())
    monkeypatch.setenv("TERM", "dumb")
    assert not colour_ok(Tty())
    monkeypatch.setenv("TERM", "xterm")
    monkeypatch.setenv("NO_COLOR", "1")
    assert not colour_ok(Tty())
    assert not colour_ok(io.StringIO())


def test_logged_words_are_escaped(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    """A halted leaf whose terminate fails is logged with its exception's words (here naming the
    run's config file, whose name holds ESC and CR): through ``logging``, escaped in the record
    itself, so every handler (the run's stderr one, pytest's here) prints it escaped."""
    from behaviors.move import Return

    def terminate(self: Return, new_status: object) -> None:
        raise RuntimeError(f"cannot stop {self.name} of {cfg.name}")

    monkeypatch.setattr(Return, "terminate", terminate)
    argv = kin(tmp_path, "max_sim_time: 0.5\n")
    cfg = Path(argv[1]).rename(tmp_path / "cell\x1b[2J\r.yaml")
    argv[1] = str(cfg)
    assert main(argv) == 1
    _clean(capsys.readouterr().err)
    assert "halting the tree: RuntimeError: cannot stop Return of cell\\x1b[2J\\r.yaml" in caplog.messages
    _clean(caplog.text)


def test_warnings_and_third_party_logs_are_escaped(capsys: pytest.CaptureFixture[str]) -> None:
    import logging
    import warnings

    from taskctl.core.errors import escaped_diagnostics

    handler = logging.StreamHandler()  # to the capsys stderr of this moment
    other = logging.getLogger("some.library")
    other.addHandler(handler)
    try:
        with escaped_diagnostics():
            other.warning("loaded %s", "grid\x1b]8;;http://x\x07.npz")
            # what Python's warnings printer writes (pytest records warnings instead of printing)
            shown_warning = warnings.formatwarning("bad \x9b31m value", UserWarning, "conf\r.yaml", 3, "")
        other.warning("after: %s", "untouched\x07")
    finally:
        other.removeHandler(handler)
    lines = capsys.readouterr().err.splitlines()
    assert lines[0] == "loaded grid\\x1b]8;;http://x\\x07.npz"
    assert shown_warning.startswith("conf\\r.yaml:3: UserWarning: bad \\x9b31m value")
    assert lines[-1] == "after: untouched\x07"  # outside a command: library use is left alone
    _clean("\n".join([*lines[:-1], shown_warning]))


def test_the_paper_logs_warning_escapes_its_file_name(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from taskctl.evaluation.paper.log import open_log

    path = tmp_path / "trials\x1b[2J.jsonl"
    path.write_text(json.dumps({"header": {"a": 1}}, sort_keys=True) + "\nnot json\n")
    assert open_log(path, {"a": 1}, fresh=False) == {}
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "trials\\x1b[2J.jsonl: 1 line(s)" in err, err
    _clean(err)
