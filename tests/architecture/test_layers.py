"""The package layers point one way: a module imports only from its own layer or below.

Walks every module of the product with ``ast`` (imports at module level and inside
functions alike) and fails on an import that points up a layer, on a project import inside
a function outside ``taskctl.commands`` (start-up time is the command line's concern only),
and on a module outside the adapter registry that imports a hardware backend.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("taskctl", "behaviors", "hw")

#: Lowest first; a module belongs to the longest prefix that names it.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("core", ("taskctl", "taskctl.core", "taskctl.models")),
    ("hw", ("hw",)),
    ("runtime", ("taskctl.motion", "taskctl.perception", "taskctl.policy")),
    ("behaviors", ("behaviors",)),
    ("tree", ("taskctl.bt", "taskctl.ticklog")),
    ("run", ("taskctl.run",)),
    ("trials", ("taskctl.trials",)),
    ("training", ("taskctl.training",)),
    ("evaluation", ("taskctl.evaluation",)),
    ("commands", ("taskctl.commands", "taskctl.cli")),
)
#: Only these may import a backend package (``hw.pybullet``, ``hw.kinematic``) by name.
BACKEND_IMPORTERS = ("hw.registry",
                     # the benches of the pybullet backend's own contact model: they read its contact
                     # points and geometry, as its tests do
                     "taskctl.evaluation.bench_insertion", "taskctl.evaluation.insertion_trials",
                     "taskctl.evaluation.bench_capture")
BACKENDS = ("hw.pybullet", "hw.kinematic", "hw.mujoco", "hw.franka")
#: Third-party driver stacks only their backend package imports (an optional extra).
DRIVER_IMPORTS = {"franky": "hw.franka", "franky_sim": "hw.franka"}
LAZY_OK = ("taskctl.commands", "taskctl.cli")
#: The network code a behaviour loads a model with (torch), imported when a tree loads a model,
#: so that reading, drawing and checking a task tree (`taskctl tree`) needs no torch.
LAZY_MODELS = {"behaviors.align.decoding": ("taskctl.policy.weights",), "behaviors.detect": ("taskctl.perception.detector",)}


def _within(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def layer_of(module: str) -> int:
    best, rank = -1, -1
    for i, (_name, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            if _within(module, prefix) and len(prefix) > best:
                best, rank = len(prefix), i
    if rank < 0:
        raise AssertionError(f"{module} is in no layer: add it to tests/architecture/test_layers.py")
    return rank


def modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def imports(module: str, path: Path) -> list[tuple[str, int, bool]]:
    """(imported module, line, inside a function) for every project import of ``path``."""
    tree = ast.parse(path.read_text(), str(path))
    in_function: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            for inner in ast.walk(node):
                if isinstance(inner, ast.Import | ast.ImportFrom):
                    in_function.add(id(inner))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = []
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                names = [".".join(base + ([node.module] if node.module else []))]
            else:
                names = [node.module or ""]
            # `from pkg import submodule` imports the submodule
            names = [f"{names[0]}.{a.name}" if f"{names[0]}.{a.name}" in MODULES else names[0]
                     for a in node.names]
        for name in names:
            if name.split(".")[0] in PACKAGES:
                found.append((name, node.lineno, id(node) in in_function))
    return found


MODULES = modules()
TYPE_CHECKING_OK = ()


def test_every_module_has_a_layer() -> None:
    for module in MODULES:
        layer_of(module)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_point_down(module: str) -> None:
    here = layer_of(module)
    bad = []
    for target, line, lazy in imports(module, MODULES[module]):
        there = layer_of(target)
        where = f"{MODULES[module].relative_to(ROOT)}:{line}"
        if there > here:
            bad.append(f"{where} imports {target} ({LAYERS[there][0]}) from layer {LAYERS[here][0]}")
        if lazy and not any(_within(module, p) for p in LAZY_OK) and target not in LAZY_MODELS.get(module, ()):
            bad.append(f"{where} imports {target} inside a function (only taskctl.commands may)")
        if any(_within(target, b) for b in BACKENDS) and not any(_within(module, b) for b in BACKENDS) \
                and module not in BACKEND_IMPORTERS:
            bad.append(f"{where} imports the backend {target} (only hw.registry may)")
    assert not bad, "\n".join(bad)


def _third_party(path: Path) -> list[tuple[str, int]]:
    tree = ast.parse(path.read_text(), str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(a.name.split(".")[0], node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            found.append((node.module.split(".")[0], node.lineno))
    return found


@pytest.mark.parametrize("module", sorted(MODULES))
def test_driver_stacks_stay_in_their_backend(module: str) -> None:
    """franky / franky_sim (the ``franka`` extra) are imported by hw.franka alone."""
    bad = [f"{MODULES[module].relative_to(ROOT)}:{line} imports {name} (only {owner} may)"
           for name, line in _third_party(MODULES[module])
           for owner in [DRIVER_IMPORTS.get(name)] if owner is not None and not _within(module, owner)]
    assert not bad, "\n".join(bad)


def test_the_walker_sees_an_upward_import(tmp_path: Path) -> None:
    """The check itself can fail: a runtime module importing the runner is caught."""
    f = tmp_path / "bad.py"
    f.write_text("def f():\n    from taskctl.run.loop import run_tree\n")
    found = imports("taskctl.motion.bad", f)
    assert found == [("taskctl.run.loop", 2, True)]
    assert layer_of("taskctl.run.loop") > layer_of("taskctl.motion.bad")
