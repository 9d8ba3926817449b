"""``taskctl eval spread``: mean +- sd over seeds of eval align runs on the same trials."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from taskctl.cli import main


def _run(policy: str, sr: float, t: float, ats: float | None, **kw: Any) -> dict[str, Any]:
    return {"method": "ppo", "mode": "sim", "starts": 20, "seed": 7, "world": "realistic", "policy_only": True,
            "policy": policy, "success_rate": sr, "success_ci95": [sr - 0.1, min(sr + 0.1, 1.0)],
            "time_s": {"mean": t, "median": t / 2}, "ats_measured": ats, "found_by": {"policy": int(sr * 20)},
            "trials": [], **kw}


def test_spread_of_three_seeds(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    files = []
    for i, (sr, t, a) in enumerate([(0.9, 10.0, 1.6), (0.3, 38.0, 1.4), (0.6, 24.0, None)]):
        files.append(tmp_path / f"s{i}.json")
        files[-1].write_text(json.dumps(_run(f"p{i}", sr, t, a)))
    out, md = tmp_path / "spread.json", tmp_path / "spread.md"
    assert main(["eval", "spread", "--runs", *map(str, files), "--json", str(out), "--md", str(md)]) == 0
    res = json.loads(out.read_text())
    assert res["spread"]["success_rate"] == {"mean": 0.6, "sd": 0.3, "n": 3}
    assert res["spread"]["time_mean_s"]["mean"] == 24.0 and res["spread"]["time_mean_s"]["sd"] == 14.0
    assert res["spread"]["ats_measured"]["n"] == 2 and res["spread"]["ats_measured"]["mean"] == 1.5
    assert [r["label"] for r in res["runs"]] == ["p0", "p1", "p2"]
    text = md.read_text()
    assert "60 +- 30 %" in text and "mean +- sd over 3 seeds" in text and text in capsys.readouterr().out


def test_spread_refuses_different_trials(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a, b, c = tmp_path / "a.json", tmp_path / "b.json", tmp_path / "c.json"
    a.write_text(json.dumps(_run("p0", 0.5, 10.0, 1.2)))
    b.write_text(json.dumps(_run("p1", 0.5, 10.0, 1.2, seed=8)))
    c.write_text("{not json")
    for runs, needle in [([a, b], "not the same trials"), ([a, c], "not a readable JSON"),
                         ([a], "at least two runs"), ([a, tmp_path / "nope.json"], "file not found")]:
        assert main(["eval", "spread", "--runs", *map(str, runs)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and needle in err and "Traceback" not in err, err
