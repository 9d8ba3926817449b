"""Dependencies: compatible ranges in pyproject.toml, exact versions in requirements.lock (what
`make` installs), and the two agree."""

from __future__ import annotations

import re
import tomllib

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

from tests.paths import ROOT

PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
LOCK = {canonicalize_name(n): v for n, v in re.findall(r"^([A-Za-z0-9_.\-]+)==(\S+)$",
                                                           (ROOT / "requirements.lock").read_text(), re.M)}
MAKE_EXTRAS = re.search(r"-e '\.\[([a-z,]+)\]'", (ROOT / "Makefile").read_text())


def _requirements() -> list[Requirement]:
    assert MAKE_EXTRAS is not None, "the Makefile installs the project with its extras"
    reqs = [Requirement(r) for r in PROJECT["dependencies"]]
    for extra in MAKE_EXTRAS.group(1).split(","):
        reqs += [Requirement(r) for r in PROJECT["optional-dependencies"][extra]]
    return reqs


def test_every_dependency_is_locked_within_its_range() -> None:
    for req in _requirements():
        name = canonicalize_name(req.name)
        if name == "torch":  # the CPU wheel on disk, pinned exactly in pyproject.toml and installed first
            assert str(req.specifier) == "==2.13.0"
            continue
        assert name in LOCK, f"{req.name} is not in requirements.lock"
        assert req.specifier.contains(LOCK[name], prereleases=True), f"{req.name}: {LOCK[name]} outside {req.specifier}"


def test_ranges_not_bare_lower_bounds() -> None:
    """A dependency names an upper bound (a compatible release, a range or an exact pin)."""
    for req in _requirements():
        ops = {s.operator for s in req.specifier}
        assert ops & {"~=", "==", "<", "<="}, f"{req}: a bare lower bound"
