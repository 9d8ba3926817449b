"""The README is an entry point whose figures are its sources': the headline table is the one
generated from docs/results/, the task-tree example loads, and it fits in 150 lines."""

from __future__ import annotations

import re
from pathlib import Path

from taskctl.bt.loader import load_tree
from taskctl.evaluation.headline import BEGIN, END, table
from tests.paths import ROOT

README = (ROOT / "README.md").read_text(encoding="utf-8")


def test_the_headline_table_is_generated_from_the_results() -> None:
    block = README[README.index(BEGIN): README.index(END) + len(END)]
    assert block == table(), "regenerate: python -m taskctl.evaluation.headline"


def test_the_readme_is_an_entry_point() -> None:
    lines = README.splitlines()
    assert len(lines) <= 150
    first = "\n".join(lines[:30])
    assert "make run" in first and "make test" in first


def test_the_readmes_task_tree_example_loads(tmp_path: Path) -> None:
    example = re.search(r"```yaml\n(tree:.*?)```", README, re.S)
    assert example is not None
    task = tmp_path / "example.yaml"
    task.write_text(example.group(1))
    names = [n.name for n in load_tree(task).iterate()]
    assert {"Grasp", "Align", "RotateToMesh"} <= set(names)
