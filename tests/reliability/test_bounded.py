"""Nothing is read before it is known to be a bounded regular file; `view --follow` notices a
deleted or truncated log."""

from __future__ import annotations

import io
import json
import os
from pathlib import Path

import pytest

from taskctl.core import io as tio
from taskctl.core.errors import ConfigError, DatasetError
from taskctl.ticklog.view.follow import follow
from taskctl.training import grid
from tests.reliability.cases import grid_npz


def test_open_regular_refuses_fifos_devices_and_oversized_files(tmp_path: Path) -> None:
    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "zero").symlink_to("/dev/zero")
    with open(tmp_path / "big", "wb") as fh:
        fh.truncate(10 << 30)  # sparse: no disk used
    for name in ("fifo", "zero"):
        with pytest.raises(ConfigError, match="not a regular file"):
            tio.read_bounded(tmp_path / name, 1 << 20, "thing")
    with pytest.raises(ConfigError, match="more than the 1048576 allowed"):
        tio.read_bounded(tmp_path / "big", 1 << 20, "thing")
    with pytest.raises(ConfigError, match="not a regular file"):
        tio.sha256_file(tmp_path / "fifo")


def test_json_depth_is_bounded() -> None:
    for text in ("[" * 100_000 + "]" * 100_000, "[" * 100 + "]" * 100):
        with pytest.raises(json.JSONDecodeError, match="nested deeper"):
            tio.load_json(text)
    assert tio.load_json('{"a": [[1]]}') == {"a": [[1]]}


def test_a_grid_that_would_inflate_past_the_cap_is_refused_unread(tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    p = grid_npz(tmp_path)
    grid.load_grid(p)
    monkeypatch.setattr(grid, "MAX_GRID_BYTES", 1000)
    with pytest.raises(DatasetError, match="would inflate"):
        grid.load_grid(p)


def _partial_log(tmp_path: Path) -> Path:
    p = tmp_path / "ticks.jsonl.tmp"
    p.write_text(json.dumps({"event": "start", "tree": {"name": "T", "path": "T", "type": "Sequence",
                                                        "kind": "sequence", "children": []}}) + "\n")
    return tmp_path / "ticks.jsonl"


@pytest.mark.parametrize("what", ["deleted", "truncated"])
def test_follow_notices_a_deleted_or_truncated_log(what: str, tmp_path: Path) -> None:
    log = _partial_log(tmp_path)
    tmp = log.with_name(log.name + ".tmp")

    def sleep(_s: float) -> None:
        if what == "deleted":
            tmp.unlink(missing_ok=True)
        else:
            os.truncate(tmp, 3)

    with pytest.raises(DatasetError, match=what):
        follow(log, io.StringIO(), interval=0.01, timeout=30, sleep=sleep)


@pytest.mark.parametrize("timeout", [float("nan"), float("inf"), -1.0, 0.0])
def test_follow_refuses_a_timeout_that_is_no_duration(timeout: float, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="--timeout"):
        follow(tmp_path / "x.jsonl", io.StringIO(), timeout=timeout)
