"""Every red-team case of :mod:`tests.reliability.cases`, through the CLI in this process:
the documented exit code, one line on stderr, no traceback, nothing half-written, no
device, FIFO or symlink replaced."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.reliability.cases import CASES, Case
from tests.reliability.harness import run_inline

PARTS = ("outputs", "bounds", "validation", "models", "paper-log")


def test_every_class_of_the_issue_has_cases() -> None:
    assert len({c.id for c in CASES}) == len(CASES)
    for part in PARTS:
        assert sum(c.part == part for c in CASES) >= 1, part


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_case_is_handled(case: Case, tmp_path: Path) -> None:
    if case.id in ("summary-into-a-device", "log-into-a-device", "summary-on-a-full-device") and os.geteuid() != 0:
        pytest.skip("making a device node needs root")
    out = run_inline(case, tmp_path)
    assert out.handled, f"{case.id}: {out.problems} (stderr: {out.lines[-2:]})"
