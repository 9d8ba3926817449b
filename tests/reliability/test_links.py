"""No file the product writes is created through a planted link: the tick log's temporary
file, the output locks, the paper evaluation's trial log and lock, the asset cache; a
symlink given as the output path itself keeps its documented meaning (target replaced,
link kept)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from taskctl.cli import main
from taskctl.core import io as tio
from taskctl.core.errors import ConfigError
from tests.reliability.cases import kin

SECRET = "precious: do not touch\n"


def _victims(tmp_path: Path, names: list[str], folder: Path) -> dict[str, Path]:
    """A file outside ``folder`` for each name, and a symlink to it planted at that name."""
    victims = {}
    (tmp_path / "outside").mkdir(exist_ok=True)
    for n in names:
        v = tmp_path / "outside" / n.strip(".").replace("/", "_")
        v.write_text(SECRET)
        (folder / n).parent.mkdir(parents=True, exist_ok=True)
        (folder / n).symlink_to(v)
        victims[n] = v
    return victims


def _untouched(victims: dict[str, Path]) -> None:
    for n, v in victims.items():
        assert v.read_text() == SECRET, f"the link planted at {n} was written through"


def test_a_run_never_writes_through_planted_temp_and_lock_links(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    victims = _victims(tmp_path, ["ticks.jsonl.tmp", ".ticks.jsonl.lock"], out)
    code = main([*kin(tmp_path), "--out", str(out)])
    assert code == 0
    _untouched(victims)
    assert json.loads((out / "ticks.jsonl").read_text().splitlines()[-1])["event"] == "end"
    assert not [p for p in out.iterdir() if p.name.endswith((".tmp", ".lock"))]


def test_the_output_path_as_a_symlink_still_replaces_its_target(tmp_path: Path) -> None:
    (tmp_path / "real").mkdir()
    link = tmp_path / "ticks.jsonl"
    link.symlink_to(tmp_path / "real" / "ticks.jsonl")
    assert main([*kin(tmp_path), "--log", str(link)]) == 0
    assert link.is_symlink() and (tmp_path / "real" / "ticks.jsonl").read_text().startswith('{"event":"start"')


def test_lock_never_follows_or_truncates(tmp_path: Path) -> None:
    target = tmp_path / "out.json"
    victims = _victims(tmp_path, [".out.json.lock"], tmp_path)
    with tio.output_lock(target, "--json"):
        assert not (tmp_path / ".out.json.lock").is_symlink()
    _untouched(victims)
    # a hard link to another file at the lock name: that file is not truncated either
    other = tmp_path / "outside" / "hard"
    other.write_text(SECRET)
    os.link(other, tmp_path / ".out.json.lock")
    with tio.output_lock(target, "--json"):
        pass
    assert other.read_text() == SECRET


def test_exclusive_create_and_append_refuse_links(tmp_path: Path) -> None:
    victims = _victims(tmp_path, ["a.tmp", "log.jsonl"], tmp_path)
    fd = tio.create_exclusive(tmp_path / "a.tmp")
    os.write(fd, b"new")
    os.close(fd)
    assert (tmp_path / "a.tmp").read_bytes() == b"new" and not (tmp_path / "a.tmp").is_symlink()
    with pytest.raises(ConfigError, match="symlink"):
        tio.open_append(tmp_path / "log.jsonl", "trial log")
    _untouched(victims)


def test_paper_evaluation_never_follows_its_lock_or_log_links(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    paper = tmp_path / "paper"
    paper.mkdir()
    victims = _victims(tmp_path, [".trials.jsonl.lock"], paper)
    argv = ["eval", "paper", "--out", str(paper), "--starts", "1", "--methods", "spiral", "--pipeline-seeds", "0",
            "--budget-s", "1", "--max-trials", "0", "--no-progress"]
    assert main(argv) == 0
    _untouched(victims)
    (paper / "trials.jsonl").unlink()
    victims = _victims(tmp_path, ["trials.jsonl"], paper)
    main(argv)  # read through the link (not a trial log: refused), never written through it
    capsys.readouterr()
    _untouched(victims)
    assert not (paper / ".trials.jsonl.lock").exists()


def test_asset_cache_refuses_a_folder_others_can_write(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from hw.cell import assets

    shared = tmp_path / "cache"
    shared.mkdir(mode=0o777)
    os.chmod(shared, 0o777)
    monkeypatch.setenv("TASKCTL_ASSET_CACHE", str(shared))
    with pytest.raises(ConfigError, match="only it can write"):
        assets.cache_dir()
    os.chmod(shared, 0o700)
    assert assets.cache_dir() == shared
