"""The training and plotting libraries are extras: without them the product still runs its
trees and evaluates in the physics sim, and a command that needs one says in one line how to
install it.

Each case runs in a fresh interpreter where the extra's packages cannot be imported
(``sys.modules[name] = None``: ``import name`` raises ImportError, as on a machine without it).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.paths import ROOT

TRAIN = ("gymnasium", "stable_baselines3")
PLOT = ("matplotlib",)


def _without(blocked: tuple[str, ...], body: str) -> subprocess.CompletedProcess[str]:
    code = "import sys\n" + "".join(f"sys.modules[{m!r}] = None\n" for m in blocked) + body
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)


def _cli(blocked: tuple[str, ...], argv: list[str]) -> subprocess.CompletedProcess[str]:
    return _without(blocked, "from taskctl.cli import main\n"
                             f"try:\n    rc = main({argv!r})\nexcept SystemExit as e:\n    rc = e.code\nsys.exit(rc)\n")


def test_runtime_imports_without_train_and_plot() -> None:
    """The tree, the behaviours, the policy loader, the run loop and both evaluations import."""
    mods = ["behaviors.align", "taskctl.policy.weights", "taskctl.run.assembly", "taskctl.evaluation.align",
            "taskctl.evaluation.paper", "taskctl.trials.stage2", "taskctl.commands.eval"]
    p = _without(TRAIN + PLOT, "import importlib, json\n"
                 f"for m in {mods!r}:\n    importlib.import_module(m)\n"
                 f"print(json.dumps([m for m in {TRAIN + PLOT!r} if sys.modules.get(m) is not None]))\n")
    assert p.returncode == 0, p.stderr[-2000:]
    assert json.loads(p.stdout.strip().splitlines()[-1]) == []


@pytest.mark.parametrize("argv, command", [
    (["train", "ppo", "--config", "configs/train/ppo_touch.yaml"], "taskctl train ppo"),
    (["finetune", "dqn"], "taskctl finetune dqn"),
    (["import-policy", "x.zip", "--out", "/nonexistent/never-written"], "taskctl import-policy"),
    (["bench", "train"], "taskctl bench train"),
    (["eval", "align", "--method", "ppo", "--offline"], "taskctl eval align --offline"),
])
def test_training_commands_name_the_extra(argv: list[str], command: str) -> None:
    p = _cli(TRAIN, argv)
    lines = [ln for ln in p.stderr.strip().splitlines() if ln]
    assert p.returncode == 2 and len(lines) == 1, (p.returncode, p.stderr[-2000:])
    assert lines[0].startswith("taskctl: ") and command in lines[0], lines[0]
    assert "'train' extra" in lines[0] and "pip install -e '.[train]'" in lines[0], lines[0]
    assert "Traceback" not in p.stderr


def test_tree_runs_without_the_extras() -> None:
    p = _cli(TRAIN + PLOT, ["tree", "configs/gear_assembly.yaml"])
    assert p.returncode == 0, p.stderr[-2000:]
    assert "Align" in p.stdout
