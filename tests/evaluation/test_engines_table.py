"""docs/results/engines/README.md's table is the one generated from the folder's JSON files."""

from __future__ import annotations

from taskctl.evaluation.engines import BEGIN, END, FOLDER, block


def test_the_engines_table_is_generated_from_the_results() -> None:
    text = (FOLDER / "README.md").read_text(encoding="utf-8")
    assert text[text.index(BEGIN): text.index(END) + len(END)] == block(), \
        "regenerate: python -m taskctl.evaluation.engines"
    assert "| contact contract (ideal world) |" in block()  # bench_insertion_mujoco.json is there
