"""The sim screen the stop rule must pass (taskctl.training.screen): the stop rule's gate with
scripted screens, a real screen in the realistic cell, and the whole thing through the CLI."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest

from taskctl import cli
from taskctl.core import config as cfg
from taskctl.models import resolve
from taskctl.policy.weights import load_policy
from taskctl.training.rl import train
from taskctl.training.rl_config import TrainConfig
from taskctl.training.screen import ScreenParams, SimScreen
from tests.conftest import script_offline_evaluations

REPO = Path(__file__).resolve().parents[2]
TINY = ["ppo.n_envs=1", "ppo.n_steps=32", "ppo.batch_size=32", "ppo.n_epochs=1"]


class ScriptedScreen:
    """Stands in for SimScreen in the stop rule's logic test: passes per ``script``, and checks
    that the candidate it is given is a loadable export of the weights at that evaluation."""

    script: list[bool] = []
    seen: list[Path] = []

    def __init__(self, params: ScreenParams, **_: Any) -> None:
        self.params = params

    def __call__(self, export: Any) -> dict[str, Any]:
        folder = Path(self.tmp) / f"c{len(self.seen)}"
        folder.mkdir()
        export(folder)
        assert load_policy(folder).algo == "ppo"
        self.seen.append(folder)
        ok = self.script.pop(0)
        return {"passed": ok, "starts": 4, "ran": 4 if ok else 1, "aligned": 4 if ok else 0,
                "confirmed_on_peg": 4 if ok else 0, "seed": 1, "world": "realistic", "wall_s": 0.5}

    def close(self) -> None:
        pass

    tmp = ""


@pytest.mark.parametrize("rates, steps, rule, script, exported, screened, chosen", [
    # last: the third solved evaluation fails the screen, the fourth passes: stop there
    ([1.0, 1.0, 1.0, 1.0, 1.0], [5.0] * 5, "last", [False, True], 4, [3, 4], "passed the sim screen (4/4"),
    # best: the run's best (the first, fewest steps) fails; then the newest solved one is screened
    ([1.0, 1.0, 1.0, 1.0, 1.0], [2.0, 5.0, 4.0, 6.0, 6.0], "best", [False, True], 4, [1, 4], "passed the sim screen"),
    # no screen passes: training runs to its end, the export is the best offline evaluation
    ([1.0, 1.0, 1.0, 1.0], [5.0, 4.0, 6.0, 6.0], "last", [False, False], 2, [3, 4], "none of 2 sim screens passed"),
])
def test_the_stop_rule_stops_only_on_a_passed_screen(
        small_grid_file: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, rates: list[float],
        steps: list[float], rule: str, script: list[bool], exported: int, screened: list[int], chosen: str) -> None:
    import torch

    from taskctl.training import rl

    torch.set_num_threads(1)
    weights_at = script_offline_evaluations(monkeypatch, rates, steps)
    monkeypatch.setattr(rl, "SimScreen", ScriptedScreen)
    monkeypatch.setattr(ScriptedScreen, "script", list(script))
    monkeypatch.setattr(ScriptedScreen, "seen", [])
    monkeypatch.setattr(ScriptedScreen, "tmp", str(tmp_path))
    config = cfg.load(TrainConfig, REPO / "configs" / "train" / "ppo.yaml",
                      [f"grid={small_grid_file}", f"out={tmp_path / 'ppo'}", f"total_timesteps={32 * len(rates)}",
                       "eval_every=32", *TINY, "stop_after=3", f"stop_export={rule}", "screen.starts=4"])
    result = train(config, progress=False)
    assert [s["step"] for s in result.screens] == [32 * i for i in screened]
    assert result.best_step == 32 * exported and result.stopped_early == any(script)
    manifest = json.loads((result.out_dir / "manifest.json").read_text())
    assert chosen in manifest["train"]["chosen"] and len(manifest["train"]["screens"]) == len(screened)
    live = result.model.policy.state_dict()
    assert all(torch.equal(live[k], v) for k, v in weights_at[exported].items())
    # each screened candidate was the export of that evaluation's weights
    for folder, i in zip(ScriptedScreen.seen, screened, strict=True):
        got = load_policy(folder)
        assert got.algo == "ppo" and folder.is_dir() and i in weights_at


def test_a_screen_passed_at_the_runs_last_evaluation_is_its_export(
        small_grid_file: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The run ends between evaluations (eval_every 64, 96 steps): the final evaluation makes the
    second solved one in a row, its screen passes: that is the export, and the manifest says so."""
    from taskctl.training import rl

    monkeypatch.setattr(rl, "evaluate_offline", lambda *_a, **_k: {"success_rate": 1.0, "mean_steps": 3.0,
                                                                   "ats": 1.0, "n_success": 10, "n_starts": 10})
    monkeypatch.setattr(rl, "SimScreen", ScriptedScreen)
    monkeypatch.setattr(ScriptedScreen, "script", [True])
    monkeypatch.setattr(ScriptedScreen, "seen", [])
    monkeypatch.setattr(ScriptedScreen, "tmp", str(tmp_path))
    config = cfg.load(TrainConfig, REPO / "configs" / "train" / "ppo.yaml",
                      [f"grid={small_grid_file}", f"out={tmp_path / 'ppo'}", "total_timesteps=96", "eval_every=64",
                       *TINY, "stop_after=2", "stop_export=last", "screen.starts=4"])
    lines: list[str] = []
    result = train(config, progress=False, log=lines.append)
    assert [s["step"] for s in result.screens] == [96] and result.best_step == 96
    manifest = json.loads((result.out_dir / "manifest.json").read_text())
    assert "passed the sim screen (4/4" in manifest["train"]["chosen"]
    assert not any("no sim screen passed" in line for line in lines)


def test_a_real_screen_passes_the_shipped_policy_and_stops_at_a_hopeless_one(tmp_path: Path) -> None:
    """In the realistic cell: the shipped feeling PPO aligns from both starts (Align's word, and
    the simulator agrees); given 1 s a start (too short for any policy) with one failure of three
    allowed, it fails twice and the screen stops there, the third start never run."""
    shipped = resolve("models/policies/ppo_touch")
    screen = SimScreen(ScreenParams(starts=2), method="ppo", seed=20_000,
                       align={"step_decay": 0.7, "step_min_gain": 0.3})
    try:
        good = screen(lambda folder: [shutil.copy(p, folder) for p in Path(shipped).iterdir() if p.is_file()])
    finally:
        screen.close()
    assert good["passed"] and good["aligned"] == good["ran"] == 2 and good["confirmed_on_peg"] == 2
    assert good["world"] == "realistic"

    bad_screen = SimScreen(ScreenParams(starts=3, min_success=0.5, budget_s=1.0), method="ppo", seed=20_000,
                           align={"step_decay": 0.7, "step_min_gain": 0.3})
    try:
        bad = bad_screen(lambda folder: [shutil.copy(p, folder) for p in Path(shipped).iterdir() if p.is_file()])
    finally:
        bad_screen.close()
    # 1 s is too short for any policy: one failure is allowed (0.5 of 3), the second ends the screen
    assert not bad["passed"] and bad["ran"] == 2 and bad["aligned"] == 0


def test_train_with_a_screen_end_to_end(small_grid_file: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    """`taskctl train ppo --set screen.starts=1`: every evaluation solved (scripted), so the stop
    rule fires at each one and the real screen runs the real export in the realistic cell; the
    untrained policy fails it (1 s of budget), so training runs to its end, the export is the best
    offline evaluation and the manifest records both screens."""
    from taskctl.training import rl

    monkeypatch.setattr(cli, "COMMAND_MODULES", ("taskctl.commands.train",))
    monkeypatch.setattr(rl, "evaluate_offline", lambda *_a, **_k: {"success_rate": 1.0, "mean_steps": 3.0,
                                                                   "ats": 1.0, "n_success": 10, "n_starts": 10})
    out = tmp_path / "ppo"
    rc = cli.main(["train", "ppo", "--config", str(REPO / "configs/train/ppo.yaml"), "--steps", "64",
                   "--set", f"grid={small_grid_file}", "--out", str(out), "--no-progress",
                   *[a for kv in TINY for a in ("--set", kv)], "--set", "eval_every=32", "--set", "stop_after=1",
                   "--set", "screen.starts=1", "--set", "screen.budget_s=1.0"])
    assert rc == 0
    text = capsys.readouterr().out
    assert text.count("screen @") == 2 and "0/1 aligned by the policy in the realistic sim" in text
    assert "no sim screen passed (2 run)" in text
    manifest = json.loads((out / "manifest.json").read_text())
    train_info = manifest["train"]
    assert [s["step"] for s in train_info["screens"]] == [32, 64] and not any(s["passed"] for s in train_info["screens"])
    assert "none of 2 sim screens passed" in train_info["chosen"] and train_info["screen_time_s"] > 0
    assert manifest["config"]["screen"]["starts"] == 1


@pytest.mark.parametrize("kv, needle", [("screen.min_success=1.5", "screen.min_success must be <= 1"),
                                        ("screen.starts=-1", "screen.starts"),
                                        ("screen.reach_mm=0.2", "screen.reach_mm must lie within [1, 15] mm"),
                                        ("screen.start=3", "screen.start: unknown key")])
def test_bad_screen_settings_are_one_line(kv: str, needle: str, tmp_path: Path, small_grid_file: Path,
                                          monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(cli, "COMMAND_MODULES", ("taskctl.commands.train",))
    rc = cli.main(["train", "ppo", "--config", str(REPO / "configs/train/ppo.yaml"), "--steps", "64",
                   "--set", f"grid={small_grid_file}", "--out", str(tmp_path / "x"), "--no-progress", "--set", kv])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and needle in err and "\n" not in err
