"""The task-file reference is printed from the code: docs/task-files.md holds it verbatim."""

from __future__ import annotations

import dataclasses

import pytest

from taskctl.bt.grammar import BEGIN, END, behaviours_text, reference_markdown
from taskctl.core import config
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


def _reference_classes() -> list[type]:
    from behaviors.registry import load_all
    from taskctl.bt.nodes import COMPOSITES, DECORATORS

    return ([c.params for c in COMPOSITES.values()] + [d.params for d in DECORATORS.values()]
            + [s.params for s in load_all().values()])


def test_every_parameter_declares_its_unit_and_meaning_in_code() -> None:
    """Unit and meaning are field metadata (config.param), not comments: every parameter of
    every node type has both, and the reference's unit and meaning cells are never blank."""
    undeclared = [f"{cls.__name__}.{f.name}" for cls in _reference_classes() for f in dataclasses.fields(cls)
                  if not (f.metadata.get("unit") and f.metadata.get("doc"))]
    assert not undeclared, undeclared
    rows = [line for line in reference_markdown().splitlines() if line.startswith("| `")]
    assert len(rows) > 100
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split(" | ")]
        assert len(cells) == 7, row
        assert cells[3] not in ("", "-") and cells[6] not in ("", "-"), row  # unit, meaning
    for line in behaviours_text().splitlines():
        if line.startswith("    ") and not line.startswith("    reads:"):
            assert " -- " in line and line.split(": ", 1)[1].split(", ")[1], line


def test_a_parameter_declares_a_known_unit() -> None:
    with pytest.raises(ValueError, match="unit 'mm' is none of"):
        config.param(1.0, unit="mm", doc="a length")


def test_align_lists_its_parameters_group_by_group() -> None:
    from behaviors.align import AlignParams
    from behaviors.registry import param_docs

    groups = list(dict.fromkeys(d.group for d in param_docs(AlignParams)))
    assert [g.split(":")[0] for g in groups] == ["Policy", "Contact and compliance", "Drop check and probes",
                                                 "Safety net", "Recovery", "Spiral baseline"]
    md = reference_markdown()
    align = md[md.index("#### `Align`"):]
    assert align.index("**Policy:") < align.index("`press_force`") < align.index("**Drop check")
    assert "  Safety net: where a policy stops or cycles" in behaviours_text()


def test_every_documented_align_key_can_be_set_as_the_reference_states_it() -> None:
    """``--set Align.KEY=VALUE`` takes every key of the reference, in the unit it states."""
    from behaviors.align import AlignParams
    from behaviors.registry import param_docs
    from taskctl.bt.grammar import _num
    from taskctl.evaluation.align import node_overrides

    items = [f"Align.{key}={_num(value)}" for key, value in (d.yaml for d in param_docs(AlignParams))]
    assert len(items) == len(dataclasses.fields(AlignParams)) >= 40
    built, default = config.build(AlignParams, node_overrides(items), source="eval align --set"), AlignParams()
    for f in dataclasses.fields(AlignParams):
        want = getattr(default, f.name)
        got = getattr(built, f.name)
        assert got == (pytest.approx(want, rel=1e-12) if isinstance(want, float) else want), f.name
