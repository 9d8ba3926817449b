"""An out-of-tree backend: the example package registers `example_cell` by entry point, passes
check_adapter and runs `taskctl run` with `type:` alone; docs/integrators.md shows its code."""

from __future__ import annotations

import importlib.metadata
import json
import re
import sys
import types
from pathlib import Path

import py_trees
import pytest

from hw import registry
from hw.check import check_adapter
from taskctl.cli import main
from tests.paths import CONFIGS

ROOT = CONFIGS.parent
EXAMPLE = ROOT / "examples" / "taskctl-example-cell"
INSTALLED = any(ep.name == "example_cell" for ep in importlib.metadata.entry_points(group=registry.ENTRY_POINTS))
needs_install = pytest.mark.skipif(not INSTALLED, reason="pip install -e examples/taskctl-example-cell (make does)")


def _docs_example() -> str:
    page = (ROOT / "docs" / "integrators.md").read_text(encoding="utf-8")
    section = page[page.index("## 2. A worked example"): page.index("## 3. Register it")]
    found = re.search(r"```python\n(.*?)```", section, re.S)
    assert found is not None
    return found.group(1)


def test_the_docs_show_the_example_adapter_and_it_imports_and_passes_check_adapter() -> None:
    code = _docs_example()
    assert code == (EXAMPLE / "taskctl_example_cell" / "adapter.py").read_text(encoding="utf-8")
    module = types.ModuleType("docs_example_adapter")
    sys.modules[module.__name__] = module  # its dataclasses resolve their annotations through it
    try:
        exec(compile(code, "docs/integrators.md", "exec"), module.__dict__)  # noqa: S102 (the repository's own docs)
        passed = check_adapter(lambda: module.create({"control_period_ms": 4}, "docs example"))
    finally:
        del sys.modules[module.__name__]
    assert "now() in UNCONFIGURED is a finite time" in passed and "shutdown() from ACTIVE -> FINALIZED" in passed


@needs_install
def test_an_installed_backend_runs_by_type_alone(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert "example_cell" in registry.names()
    py_trees.blackboard.Blackboard.clear()
    summary = tmp_path / "s.json"
    assert main(["run", str(EXAMPLE / "configs" / "example_cell.yaml"), "--quiet", "--summary", str(summary)]) == 0
    s = json.loads(summary.read_text())
    assert s["status"] == "SUCCESS" and s["provenance"]["world"]["backend"] == "example_cell"
    assert main(["run", str(EXAMPLE / "configs" / "example_cell.yaml"), "--quiet",
                 "--set", "backend.tool_ofset_mm=100"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "example_cell.yaml:8:1: backend.tool_ofset_mm: unknown key" in err[0], err
