"""The shape a newcomer can read: small modules, few loose ones, no import cycles, one name per idea.

- Every product module (``taskctl/``, ``behaviors/``, ``hw/``) has at most
  :data:`MAX_LINES` lines (``wc -l``), but for the named :data:`TOO_LONG` exceptions; an
  exception whose file is split (or gone) fails until it is removed here.
- ``taskctl/`` holds at most :data:`MAX_LOOSE` modules besides its packages.
- No import cycle among modules: the imports that run when a module loads (at module level;
  not those inside functions, which only the command line has, nor those under
  ``if TYPE_CHECKING:``, which never run) form a graph whose strongly connected components
  are single modules.
- No cycle between the packages ``taskctl``, ``behaviors`` and ``hw`` once the edges into the
  shared core are left out. The core is what every layer may use: ``taskctl`` itself,
  ``taskctl.core`` and ``taskctl.models``, and the runtime libraries behaviours are written
  with (``taskctl.motion``, ``taskctl.perception``, ``taskctl.policy``). Here every project
  import counts, inside functions too.
- No two modules share a file name unless they are the same idea (:data:`SAME_IDEA`).
"""

from __future__ import annotations

import ast
from collections import defaultdict
from collections.abc import Iterable, Mapping
from pathlib import Path

from tests.architecture.test_layers import MODULES, ROOT, imports

MAX_LINES = 500
#: Files over the limit that another change splits, with the reason; remove an entry when it lands.
TOO_LONG: dict[str, str] = {}
MAX_LOOSE = 8
#: The shared core: ``taskctl`` itself (its ``__init__``) and these packages.
CORE = ("taskctl.core", "taskctl.models", "taskctl.motion", "taskctl.perception", "taskctl.policy")
#: File names that several modules share because they are one idea in several places.
SAME_IDEA = {
    "registry.py": "a registry by name: of behaviour types, of hardware backends",
    "metrics.py": "the scores of a stage: trials (success, time, ATS) and detections (IoU, rates)",
    "system.py": "each backend's RobotSystem",
    "devices.py": "each backend's devices (arm, gripper, sensors, camera)",
    "truth.py": "the simulator's ground truth (scoring only): the engines' shared reader, and pybullet's queries",
    "scene.py": "each simulator's scene",
    "world.py": "the cell's world: drawn once, built by each engine",
}


def _lines(path: str) -> int:
    return (ROOT / path).read_bytes().count(b"\n")


def test_every_product_module_is_at_most_500_lines() -> None:
    long = {str(p.relative_to(ROOT)): n for p in MODULES.values()
            if (n := _lines(str(p.relative_to(ROOT)))) > MAX_LINES}
    bad = [f"{f}: {n} lines (at most {MAX_LINES}; split it along a seam)" for f, n in sorted(long.items())
           if f not in TOO_LONG]
    stale = [f"{f}: no longer over {MAX_LINES} lines; remove it from TOO_LONG" for f in TOO_LONG if f not in long]
    assert not bad + stale, "\n".join(bad + stale)


def test_taskctl_has_few_loose_modules() -> None:
    loose = sorted(p.name for p in (ROOT / "taskctl").glob("*.py") if p.name != "__init__.py")
    assert len(loose) <= MAX_LOOSE, f"taskctl/ has {len(loose)} top-level modules: {loose}; put them in a package"


def _owner(target: str) -> str | None:
    """The module ``target`` names (a module, or a name inside one)."""
    while target and target not in MODULES:
        target = target.rpartition(".")[0]
    return target or None


def _type_checking_lines(path: Path) -> set[int]:
    """The lines of the bodies of ``if TYPE_CHECKING:`` blocks in ``path``."""
    out: set[int] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for inner in node.body:
                out.update(range(inner.lineno, (inner.end_lineno or inner.lineno) + 1))
    return out


def graph(*, at_load_only: bool) -> dict[str, set[str]]:
    """Module -> the project modules it imports (``at_load_only``: those run when it loads)."""
    out: dict[str, set[str]] = defaultdict(set)
    for module, path in MODULES.items():
        out[module]
        typing_only = _type_checking_lines(path) if at_load_only else set()
        for target, line, lazy in imports(module, path):
            owner = _owner(target)
            if owner is not None and owner != module and not (at_load_only and (lazy or line in typing_only)):
                out[module].add(owner)
    return out


def components(edges: Mapping[str, Iterable[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components of a directed graph (iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
    nodes = set(edges) | {t for ts in edges.values() for t in ts}
    for root in sorted(nodes):
        if root in index:
            continue
        work = [(root, iter(sorted(edges.get(root, ()))))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(edges.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                comp = []
                while True:
                    top = stack.pop()
                    on_stack.discard(top)
                    comp.append(top)
                    if top == node:
                        break
                out.append(sorted(comp))
    return out


def _cycles(edges: Mapping[str, Iterable[str]]) -> list[list[str]]:
    return [c for c in components(edges) if len(c) > 1 or c[0] in edges.get(c[0], ())]


def test_the_cycle_finder_finds_a_cycle() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set(), "c": {"c"}}) == [["c"]]


def test_no_import_cycle_among_modules() -> None:
    cycles = _cycles(graph(at_load_only=True))
    assert not cycles, "import cycles (module level):\n" + "\n".join(" <-> ".join(c) for c in cycles)


def _package(module: str) -> str:
    if module == "taskctl" or any(module == c or module.startswith(c + ".") for c in CORE):
        return "core"
    return module.split(".")[0]


def test_no_cycle_between_taskctl_behaviors_and_hw() -> None:
    edges: dict[str, set[str]] = defaultdict(set)
    why: dict[tuple[str, str], str] = {}
    for module, targets in graph(at_load_only=False).items():
        for target in targets:
            a, b = _package(module), _package(target)
            if a != b and b != "core":
                edges[a].add(b)
                why.setdefault((a, b), f"{module} imports {target}")
    cycles = _cycles(edges)
    detail = [f"{a} -> {b}: {w}" for (a, b), w in sorted(why.items())]
    assert not cycles, f"package cycles {cycles}:\n" + "\n".join(detail)


def test_no_two_modules_share_a_name_for_two_ideas() -> None:
    """``taskctl/commands/X.py`` is the parser of the verb ``X``, named for it, and not counted."""
    by_name: dict[str, list[str]] = defaultdict(list)
    for module, path in MODULES.items():
        if path.name != "__init__.py" and not module.startswith("taskctl.commands."):
            by_name[path.name].append(str(path.relative_to(ROOT)))
    shared = {n: sorted(fs) for n, fs in by_name.items() if len(fs) > 1 and n not in SAME_IDEA}
    stale = sorted(n for n in SAME_IDEA if len(by_name.get(n, ())) < 2)
    assert not stale, f"SAME_IDEA names no longer shared (remove them): {stale}"
    assert not shared, "modules sharing a name (rename one, or say in SAME_IDEA why they are one idea):\n" + \
        "\n".join(f"{n}: {', '.join(fs)}" for n, fs in sorted(shared.items()))
