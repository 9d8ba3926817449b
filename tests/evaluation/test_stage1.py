"""``taskctl eval detector`` end to end through the CLI: the shipped model on fresh scenes; bad weights."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from taskctl.cli import main
from taskctl.models import resolve

KEYS = {"scenes", "detection_rate", "peg_error_mm", "detector_ms_median", "localize_ms_median"}


def _one_error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_eval_detector_runs_end_to_end(tmp_path: Path) -> None:
    out = tmp_path / "eval.json"
    assert main(["eval", "detector", "--scenes", "3", "--seed", "7", "--json", str(out), "--no-progress"]) == 0
    res = json.loads(out.read_text())
    assert KEYS <= set(res)
    assert res["scenes"] == 3 and 0.0 <= res["detection_rate"] <= 1.0
    assert set(res["peg_error_mm"]) == {"mean", "p95", "max"}
    assert len(res["per_scene"]) == 3
    # per-scene values carry the unit they are in (they are milliseconds and millimetres)
    assert "detector_ms" in res["per_scene"][0] and "detector_s" not in res["per_scene"][0]
    # the shipped model on fresh scenes: found, and the peg within a few millimetres
    assert res["detection_rate"] == 1.0
    assert res["peg_error_mm"]["max"] < 6.0
    assert res["localize_ms_median"] >= res["detector_ms_median"] > 0


def test_missing_or_corrupt_weights_give_one_line_and_exit_2(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["eval", "detector", "--scenes", "1", "--json", str(tmp_path / "x.json"), "--no-progress"]
    assert main([*argv, "--weights", str(tmp_path / "nowhere")]) == 2
    assert "manifest missing" in _one_error_line(capsys)
    bad = tmp_path / "bad"
    shutil.copytree(resolve("models/detector"), bad)
    blob = bytearray((bad / "weights.safetensors").read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    (bad / "weights.safetensors").write_bytes(bytes(blob))
    assert main([*argv, "--weights", str(bad)]) == 2
    assert "sha256" in _one_error_line(capsys)
    (bad / "manifest.json").write_text("{not json")
    assert main([*argv, "--weights", str(bad)]) == 2
    assert "corrupt manifest" in _one_error_line(capsys)
    assert not (tmp_path / "x.json").exists()
