"""The command line starts at once: its top-level parser imports no verb's module, and reading
or drawing a task tree imports neither torch nor the physics engine."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from taskctl.cli import VERBS, build_parser
from tests.paths import ROOT as REPO

HEAVY = ("torch", "pybullet", "stable_baselines3", "gymnasium", "mujoco", "matplotlib")


def _imported(argv: list[str]) -> tuple[int, list[str]]:
    """Run ``taskctl ARGV`` in a fresh interpreter; its exit code and the heavy modules it imported."""
    code = ("import json, sys\nfrom taskctl.cli import main\n"
            f"try:\n    rc = main({argv!r})\nexcept SystemExit as e:\n    rc = e.code\n"
            f"print(json.dumps([rc, [m for m in {HEAVY!r} if m in sys.modules]]), file=sys.stderr)\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    rc, mods = json.loads(out.stderr.strip().splitlines()[-1])
    return int(rc or 0), mods


def test_help_imports_no_verb() -> None:
    assert _imported(["--help"]) == (0, [])


@pytest.mark.parametrize("argv", [["tree", "configs/gear_assembly.yaml"], ["tree", "--behaviours"],
                                  ["run", "configs/no_such_file.yaml"]])
def test_tree_tools_and_config_errors_need_no_torch(argv: list[str]) -> None:
    rc, mods = _imported(argv)
    assert mods == [] and rc == (2 if "no_such_file" in argv[-1] else 0)


def test_the_verb_table_is_what_the_modules_register() -> None:
    sub = next(a for a in build_parser()._actions if a.choices)  # noqa: SLF001
    registered = {a.dest: a.help for a in sub._choices_actions}  # noqa: SLF001
    assert registered == {name: help_line for name, (_module, help_line) in VERBS.items()}


def test_running_a_tree_loads_policies_without_sb3_or_gymnasium() -> None:
    """What ``taskctl run`` imports, and every shipped policy loaded and asked for an action,
    pull in neither Stable-Baselines3 nor gymnasium (both are training-only)."""
    code = ("import sys, numpy as np\n"
            "import taskctl.commands.run, taskctl.run.assembly, behaviors.registry, hw.registry\n"
            "from taskctl.models import MODELS_DIR\n"
            "from taskctl.policy.weights import load_policy\n"
            "n = 0\n"
            "for m in sorted((MODELS_DIR / 'policies').glob('*/manifest.json')):\n"
            "    p = load_policy(m.parent)\n"
            "    h, w, c = p.manifest['obs_shape']\n"
            "    img = np.zeros((h, w, c), np.uint8)\n"
            "    wd = p.manifest.get('obs_wrench', {}).get('dim')\n"
            "    p.predict({'image': img, 'wrench': np.zeros(wd, np.float32)} if wd else img)\n"
            "    n += 1\n"
            "print(n, [m for m in ('stable_baselines3', 'gymnasium') if m in sys.modules])\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    n, mods = out.stdout.split(" ", 1)
    assert int(n) >= 2 and mods.strip() == "[]", out.stdout
