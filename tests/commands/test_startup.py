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
