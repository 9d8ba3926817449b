"""A run's outputs do not depend on its stdout: written when the reader went away (``| true``)
or stdout is closed (``>&-``), with the run's own exit status and no "Exception ignored";
an ``--out`` folder tells one run; one ``--json`` has one writer; a run killed in its first
ticks leaves a log with its start line; view works on an ASCII-only stdout."""

from __future__ import annotations

import contextlib
import io
import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from hw.kinematic.system import KinematicSystem
from taskctl.cli import main
from tests.paths import CONFIGS, ROOT
from tests.reliability.cases import kin, leaf_task
from tests.reliability.harness import holding_lock

ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
TASKCTL = [sys.executable, "-m", "taskctl.cli"]


@contextlib.contextmanager
def _reader_gone(buffering: int) -> Iterator[None]:
    """sys.stdout on a pipe whose reader has exited (``| true``): every write to it fails with EPIPE."""
    r, w = os.pipe()
    os.close(r)
    stream = open(w, "w", buffering=buffering, encoding="utf-8")  # noqa: SIM115
    saved, sys.stdout = sys.stdout, stream
    try:
        yield
    finally:
        sys.stdout = saved
        with contextlib.suppress(OSError):
            stream.close()


@pytest.mark.parametrize("buffering", [1, -1], ids=["line-buffered", "buffered"])
def test_outputs_survive_a_reader_that_went_away(buffering: int, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    with capsys.disabled(), _reader_gone(buffering):
        code = main([*kin(tmp_path), "--out", str(tmp_path / "o"), "--quiet"])
    assert code == 0
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["status"] == "SUCCESS"
    assert (tmp_path / "o" / "run.html").stat().st_size > 1000


def test_a_closed_stdout_is_no_error(tmp_path: Path) -> None:
    """A real process started with stdout closed (``>&-``: sys.stdout is None at import): it runs,
    and the file it writes is not handed descriptor 1 (where its own prints would land)."""
    p = subprocess.run([*TASKCTL, "tree", str(CONFIGS / "kinematic_smoke.yaml"), "--dot", str(tmp_path / "t.dot")],
                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=ENV, cwd=ROOT, timeout=300,
                       preexec_fn=lambda: os.close(1))
    assert p.returncode == 0, p.stderr[-500:]
    assert "Traceback" not in p.stderr and "Exception ignored" not in p.stderr, p.stderr[-500:]
    dot = (tmp_path / "t.dot").read_text()
    assert dot.startswith("digraph") and "wrote" not in dot and "KinematicSmoke" in dot


def test_an_out_folder_tells_one_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert main([*kin(tmp_path), "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir()} == {"summary.json", "ticks.jsonl", "run.html"}
    # a run into the same folder that fails while setting up: no older SUCCESS summary or page stays
    code = main([*kin(tmp_path, task=leaf_task(f"Align: {{policy: {tmp_path / 'missing'}}}")), "--out", str(out)])
    capsys.readouterr()
    assert code == 2
    assert not (out / "summary.json").exists() and not (out / "run.html").exists()
    lines = (out / "ticks.jsonl").read_text().splitlines()
    assert json.loads(lines[0])["event"] == "start" and json.loads(lines[-1])["event"] == "end"
    assert "Align" in lines[0]


def test_a_json_another_process_writes_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "a.json"
    with holding_lock(target):
        code = main(["eval", "align", "--method", "spiral", "--starts", "1", "--json", str(target)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "another taskctl process (pid 4242)" in err[0], err
    assert not target.exists()


def test_the_start_line_is_on_disk_from_the_first_tick(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """What a run killed (SIGKILL, a crash in native code) in its first ticks leaves: the start line."""
    inner = KinematicSystem._step
    seen: list[str] = []

    def step(self: KinematicSystem) -> object:
        tmp = tmp_path / "ticks.jsonl.tmp"
        if not seen and tmp.exists():
            seen.append(tmp.read_text().partition("\n")[0])
        return inner(self)

    monkeypatch.setattr(KinematicSystem, "_step", step)
    assert main([*kin(tmp_path), "--log", str(tmp_path / "ticks.jsonl"), "--quiet"]) == 0
    assert seen and json.loads(seen[0])["event"] == "start"


def test_view_on_an_ascii_only_stdout(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "ticks.jsonl"
    assert main([*kin(tmp_path), "--log", str(log)]) == 0
    capsys.readouterr()
    buf = io.BytesIO()
    ascii_out = io.TextIOWrapper(buf, encoding="ascii", errors="strict")
    with capsys.disabled():
        saved, sys.stdout = sys.stdout, ascii_out
        try:
            code = main(["view", str(log), "--html", str(tmp_path / "p.html")])
        finally:
            sys.stdout = saved
    ascii_out.flush()
    assert code == 0 and (tmp_path / "p.html").exists()
    assert "\\u2713" in buf.getvalue().decode("ascii")  # the status symbols escaped, not a crash
