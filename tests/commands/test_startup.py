"""The command line starts at once: its top-level parser imports no verb's module, and reading
or drawing a task tree imports neither torch nor the physics engine.

Cost is measured on a fresh interpreter per command: a small Python process runs ``taskctl
ARGV`` as its only child and reports that child's CPU time (user + system) and peak resident
set (``resource.getrusage(RUSAGE_CHILDREN)``). A shared CI machine adds noise to CPU time, so a
command gets three tries and the least CPU time counts; the peak RSS does not depend on load.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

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


#: What ``taskctl --help`` may cost (CPU s, peak MB), and reading a task tree or a tick log (MB).
HELP_CPU_S, HELP_MB, TOOLS_MB = 0.5, 80.0, 150.0


def cost(argv: list[str], tries: int = 1) -> tuple[float, float]:
    """(least CPU seconds over ``tries``, peak RSS in MB) of ``taskctl ARGV`` in a fresh interpreter."""
    probe = ("import json, resource, subprocess, sys\n"
             "code = 'import sys\\nfrom taskctl.cli import main\\nsys.exit(main(sys.argv[1:]))'\n"
             "rc = subprocess.run([sys.executable, '-c', code, *sys.argv[1:]], stdout=subprocess.DEVNULL).returncode\n"
             "r = resource.getrusage(resource.RUSAGE_CHILDREN)\n"
             "print(json.dumps([rc, r.ru_utime + r.ru_stime, r.ru_maxrss]))\n")
    runs = []
    for _ in range(tries):
        out = subprocess.run([sys.executable, "-c", probe, *argv], cwd=REPO, capture_output=True, text=True, timeout=120)
        rc, cpu, maxrss_kb = json.loads(out.stdout.strip().splitlines()[-1])
        assert rc == 0, out.stderr[-2000:]
        runs.append((cpu, maxrss_kb / 1024))
    return min(c for c, _ in runs), max(m for _, m in runs)


def test_help_costs_under_half_a_second_and_80_mb() -> None:
    cpu, mb = cost(["--help"], tries=3)
    assert cpu <= HELP_CPU_S and mb <= HELP_MB, f"taskctl --help: {cpu:.3f} s CPU, {mb:.1f} MB peak"


@pytest.fixture(scope="module")
def tick_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tick log of a whole run on the kinematic backend (a few seconds)."""
    from taskctl.cli import main

    log = tmp_path_factory.mktemp("run") / "ticks.jsonl"
    assert main(["run", str(REPO / "configs" / "kinematic_smoke.yaml"), "--quiet", "--log", str(log)]) == 0
    return log


@pytest.mark.parametrize("verb", ["tree", "view"])
def test_reading_a_tree_or_a_tick_log_needs_no_torch_and_under_150_mb(verb: str, tick_log: Path) -> None:
    argv = ["tree", "configs/gear_assembly.yaml"] if verb == "tree" else ["view", str(tick_log)]
    assert _imported(argv) == (0, [])
    _cpu, mb = cost(argv)
    assert mb <= TOOLS_MB, f"taskctl {' '.join(argv)}: {mb:.1f} MB peak"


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
