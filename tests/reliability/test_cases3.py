"""Every red-team case of issue 34 (:mod:`tests.reliability.cases3`) through the CLI in this
process: the documented exit code, one line on stderr, no traceback, nothing half-written,
nothing written through a planted link."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.reliability.cases import Case
from tests.reliability.cases3 import CASES3
from tests.reliability.harness import run_inline

PARTS3 = ("links", "controls", "unbounded", "bounds3", "outputs3", "logs", "at-rest")


def test_every_class_of_issue_34_has_cases() -> None:
    assert len({c.id for c in CASES3}) == len(CASES3)
    for part in PARTS3:
        assert sum(c.part == part for c in CASES3) >= 1, part


#: In this process: all but the cases that need a second process to follow (``view --follow`` of a
#: log changed under it; in process: test_bounded.py's test_follow_notices_a_deleted_or_truncated_log)
INLINE3 = [c for c in CASES3 if c.inline_ok]


@pytest.mark.parametrize("case", INLINE3, ids=[c.id for c in INLINE3])
def test_case_is_handled(case: Case, tmp_path: Path) -> None:
    out = run_inline(case, tmp_path)
    assert out.handled, f"{case.id}: {out.problems} (stderr: {out.lines[-2:]})"
