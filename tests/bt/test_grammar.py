"""The task-file reference is printed from the code: docs/task-files.md holds it verbatim."""

from __future__ import annotations

from taskctl.bt.grammar import BEGIN, END, behaviours_text, reference_markdown
from tests.paths import CONFIGS


def test_the_docs_page_is_the_generated_reference() -> None:
    page = (CONFIGS.parent / "docs" / "task-files.md").read_text(encoding="utf-8")
    block = page[page.index(BEGIN): page.index(END) + len(END)] + "\n"
    assert block == reference_markdown(), "regenerate: taskctl tree --behaviours --markdown"


def test_behaviours_list_parameters_units_and_ports() -> None:
    text = behaviours_text()
    assert ("    h_t (h_t_mm): float, m, > 0, <= 1000 mm (the Panda's reach), default h_t_mm: 3.6 -- below the peg top "
            "(the contact height)") in text
    assert "    reads: /grasp/tool_yaw, /perception/peg_position; writes: /approach/contact_height, " \
           "/approach/peg_top_z" in text
    assert "    reads: /<key>; writes: -" in text  # CheckBlackboard: the key is a parameter
