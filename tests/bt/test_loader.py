"""The YAML task-file loader: node types, includes, overrides and its one-line errors."""

from __future__ import annotations

import math
import re
import textwrap
from pathlib import Path

import py_trees
import pytest

from behaviors.registry import REGISTRY, load_all
from taskctl.bt.display import describe_tree, to_dot
from taskctl.bt.loader import load_tree, task_file
from taskctl.bt.nodes import Inverter, Retry, node_info
from taskctl.core.clock import SimTimeout
from taskctl.core.errors import ConfigError, TreeError


@pytest.fixture(autouse=True)
def clean_blackboard() -> None:
    py_trees.blackboard.Blackboard.clear()


def write(tmp: Path, name: str, text: str) -> Path:
    p = tmp / name
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(textwrap.dedent(text), encoding="utf-8")
    return p


def tree_error(path: Path, overrides: tuple[str, ...] = ()) -> str:
    with pytest.raises(TreeError) as info:
        load_tree(path, overrides)
    msg = str(info.value)
    assert "\n" not in msg, "a TreeError is one line"
    return msg


def test_every_composite(tmp_path: Path) -> None:
    p = write(tmp_path, "t.yaml", """
        tree:
          sequence: Root
          memory: false
          children:
            - selector: Sel
              children: [Succeed]
            - fallback: Fb
              memory: false
              children: [Fail, Succeed]
            - parallel: All
              policy: success_on_all
              synchronise: false
              children: [Succeed, Succeed]
            - parallel: One
              policy: success_on_one
              children: [Succeed]
            - parallel:
              name: Unnamed
              children: [Succeed]
        """)
    root = load_tree(p)
    assert isinstance(root, py_trees.composites.Sequence) and root.name == "Root" and root.memory is False
    sel, fb, par_all, par_one, unnamed = root.children
    assert isinstance(sel, py_trees.composites.Selector) and sel.memory is True  # default
    assert isinstance(fb, py_trees.composites.Selector) and fb.memory is False and fb.name == "Fb"
    assert isinstance(par_all.policy, py_trees.common.ParallelPolicy.SuccessOnAll)
    assert par_all.policy.synchronise is False
    assert isinstance(par_one.policy, py_trees.common.ParallelPolicy.SuccessOnOne)
    assert unnamed.name == "Unnamed"
    info = node_info(fb)
    assert info is not None and info.type == "fallback" and info.source.endswith("tree/children[1]")


def test_every_decorator(tmp_path: Path) -> None:
    p = write(tmp_path, "t.yaml", """
        tree:
          sequence: Root
          children:
            - timeout: {seconds_ms: 1500}
              child: Succeed
            - retry: {attempts: 3}
              child: Succeed
            - repeat: {num_success: 2}
              child: Succeed
            - oneshot: {policy: on_completion}
              child: Succeed
            - inverter: {}
              child: Fail
            - success_is_failure:
              child: Succeed
            - failure_is_success: {}
              name: Forgive
              child: Fail
            - failure_is_running: {}
              child: Fail
            - running_is_failure: {}
              child: Succeed
            - running_is_success: {}
              child: Succeed
        """)
    d = py_trees.decorators
    kids = load_tree(p).children
    expected = [SimTimeout, Retry, d.Repeat, d.OneShot, Inverter, d.SuccessIsFailure,
                d.FailureIsSuccess, d.FailureIsRunning, d.RunningIsFailure, d.RunningIsSuccess]
    assert [type(k) for k in kids] == expected
    assert math.isclose(kids[0].duration, 1.5)
    assert kids[1].num_failures == 3
    assert kids[2].num_success == 2
    assert kids[3].policy == py_trees.common.OneShotPolicy.ON_COMPLETION
    assert kids[6].name == "Forgive" and kids[1].name == "Retry"
    assert all(len(k.children) == 1 for k in kids)


def test_leaf_params_units_and_defaults(tmp_path: Path) -> None:
    p = write(tmp_path, "t.yaml", """
        tree:
          sequence: S
          children:
            - Wait: {seconds_ms: 250}
            - Wait: {seconds: 2}
              name: Long
            - CheckBlackboard: {key: /a/b, expected: [1, 2]}
        """)
    w, long_wait, check = load_tree(p).children
    assert math.isclose(w.params.seconds, 0.25) and w.name == "Wait"
    assert long_wait.name == "Long" and long_wait.params.seconds == 2.0
    assert check.params.tolerance == 0.0 and check.params.expected == [1, 2]


def test_include_relative_and_renamed(tmp_path: Path) -> None:
    write(tmp_path, "sub/align.yaml", """
        tree:
          selector: Align
          children:
            - include: leaves/one.yaml
        """)
    write(tmp_path, "sub/leaves/one.yaml", "tree: {Wait: {seconds: 1}}\n")
    p = write(tmp_path, "main.yaml", """
        tree:
          sequence: Main
          children:
            - include: sub/align.yaml
            - include: sub/align.yaml
              name: AlignAgain
        """)
    a, b = load_tree(p).children
    assert a.name == "Align" and b.name == "AlignAgain"
    assert isinstance(a.children[0], REGISTRY["Wait"].cls) and a.children[0] is not b.children[0]


def test_include_cycle(tmp_path: Path) -> None:
    write(tmp_path, "a.yaml", "tree: {sequence: A, children: [{include: b.yaml}]}\n")
    write(tmp_path, "b.yaml", "tree: {sequence: B, children: [Succeed, {include: a.yaml}]}\n")
    msg = tree_error(tmp_path / "a.yaml")
    assert msg == f"{tmp_path / 'b.yaml'}:1:42: A/B: include cycle a.yaml -> b.yaml -> a.yaml; remove one include"


def test_include_self_and_missing(tmp_path: Path) -> None:
    p = write(tmp_path, "self.yaml", "tree: {sequence: S, children: [{include: self.yaml}]}\n")
    assert "include cycle self.yaml -> self.yaml" in tree_error(p)
    q = write(tmp_path, "m.yaml", "tree: {sequence: S, children: [Succeed, {include: nope.yaml}]}\n")
    msg = tree_error(q)
    assert msg.startswith(f"{q}:1:42: S: include 'nope.yaml' not found")


def test_unknown_behaviour_names_file_path_and_allowed(tmp_path: Path) -> None:
    p = write(tmp_path, "t.yaml", """
        tree:
          sequence: GearAssembly
          children:
            - Succeed
            - Wait: {seconds: 1}
            - retry: {attempts: 3}
              child:
                Grsp: {force_n: 40}
        """)
    msg = tree_error(p)
    allowed = ", ".join(sorted(load_all()))
    assert msg == (f"{p}:8:7: GearAssembly/Retry: unknown behaviour 'Grsp'; allowed: {allowed}"
                   "; did you mean 'Grasp'?")  # issue 15: the closest name
    assert "Wait" in allowed and "SetBlackboard" in allowed


@pytest.mark.parametrize(
    ("node", "label", "fragment"),
    [
        ("{sequense: X, children: [Succeed]}", "Root", "unknown node type 'sequense'; allowed: sequence, selector, parallel, fallback, timeout, retry"),
        ("{Wait: {secnds: 1}}", "Root/Wait", "secnds: unknown key; allowed keys: seconds"),
        ("{Wait: {seconds: -1}}", "Root/Wait", "seconds: must be >= 0"),
        ("{Wait: {seconds: fast}}", "Root/Wait", "seconds: expected a number"),
        ("{Wait: {}}", "Root/Wait", "missing required key(s): seconds"),
        ("{Wait: 3}", "Root/Wait", "parameters must be a mapping"),
        ("{Wait: {seconds: 1}, chlid: Succeed}", "Root", "unknown key for behaviour 'Wait'; allowed keys: Wait, name"),
        ("{retry: {attempts: 2}}", "Root/Retry", "decorator 'retry' needs exactly one child"),
        ("{retry: {attempts: 0}, child: Succeed}", "Root/Retry", "attempts: must be > 0"),
        ("{timeout: {}, child: Succeed}", "Root/Timeout", "missing required key(s): seconds"),
        ("{inverter: {}, child: [Succeed, Fail]}", "Root/Inverter", "exactly one node, got a list"),
        ("{repeat: {num_success: 0}, child: Succeed}", "Root/Repeat", "num_success must be >= 1 or -1"),
        ("{selector: X, children: []}", "Root/X", "a selector needs a non-empty list of children"),
        ("{sequence: X}", "Root/X", "a sequence needs a non-empty list of children"),
        ("{parallel: P, policy: any, children: [Succeed]}", "Root/P", "policy: 'any' is not allowed; allowed values: 'success_on_all', 'success_on_one'"),
        ("{parallel: P, policy: success_on_one, synchronise: true, children: [Succeed]}", "Root/P", "synchronise applies to policy success_on_all only"),
        ("{sequence: X, name: Y, children: [Succeed]}", "Root", "the name is given twice"),
        ("{Succeed: {}, name: a/b}", "Root", "without '/'"),
        ("{Succeed: {}, Fail: {}}", "Root", "one node has one type, found 'Succeed' and 'Fail'"),
        ("{memory: true}", "Root", "the node has no type key"),
        ("42", "Root", "expected a node"),
        ("{include: 7}", "Root", "expected a file name"),
        ("{Align: {recoveries: -1}}", "Root/Align", "recoveries: must be >= 0, got -1"),
    ],
)
def test_bad_nodes(tmp_path: Path, node: str, label: str, fragment: str) -> None:
    p = write(tmp_path, "t.yaml", f"tree:\n  sequence: Root\n  children:\n    - {node}\n")
    msg = tree_error(p)
    assert re.match(rf"{re.escape(str(p))}:4:\d+: {re.escape(label)}: ", msg), msg  # the node's line, its name path
    assert fragment in msg, msg


def test_bad_files(tmp_path: Path) -> None:
    assert "file not found" in tree_error(tmp_path / "missing.yaml")
    p = write(tmp_path, "bad.yaml", "tree: [unclosed\n")
    assert tree_error(p).startswith(f"{p}: malformed YAML at line")
    q = write(tmp_path, "notree.yaml", "task: x.yaml\n")
    assert "needs the key 'tree'" in tree_error(q)
    r = write(tmp_path, "extra.yaml", "tree: Succeed\ntrees: 1\n")
    assert tree_error(r) == f"{r}:2:1: trees: unknown key; allowed keys: description, tree"


def test_included_file_errors_name_that_file(tmp_path: Path) -> None:
    inc = write(tmp_path, "inc.yaml", "tree: {sequence: I, children: [{Wait: {seconds: x}}]}\n")
    p = write(tmp_path, "main.yaml", "tree: {timeout: {seconds: 1}, child: {include: inc.yaml}}\n")
    assert tree_error(p).startswith(f"{inc}:1:40: Timeout/I/Wait: seconds: expected a number")


def test_overrides_by_node_name(tmp_path: Path) -> None:
    p = write(tmp_path, "t.yaml", """
        tree:
          sequence: Root
          children:
            - {Wait: {seconds_ms: 500}, name: Settle}
            - retry: {attempts: 2}
              child: {Wait: {seconds: 1}}
        """)
    root = load_tree(p, ["Settle.seconds=2.5", "Retry.attempts=5", "Wait.seconds_ms=10", "Root.memory=false"])
    settle, retry = root.children
    assert settle.params.seconds == 2.5  # the _ms spelling in the file was replaced
    assert retry.num_failures == 5 and math.isclose(retry.decorated.params.seconds, 0.01)
    assert root.memory is False
    msg = tree_error(p, ("Setle.seconds=1",))
    assert msg.startswith(f"{p}: --set Setle.seconds=1: no node is named 'Setle'; names: Retry, Root, Settle, Wait")
    assert "no node named 'Settle' has that parameter; allowed: seconds" in tree_error(p, ("Settle.secs=1",))
    with pytest.raises(ConfigError, match="NODE_NAME.key=value"):
        load_tree(p, ["seconds=1"])


def test_an_override_that_two_kinds_of_node_share_is_refused_naming_both(tmp_path: Path) -> None:
    p = write(tmp_path, "t.yaml", """
        tree:
          sequence: Root
          children:
            - timeout: {seconds: 2}
              name: Settle
              child: {Wait: {seconds: 1}, name: Settle}
            - {Wait: {seconds: 1}, name: Settle}
        """)
    msg = tree_error(p, ("Settle.seconds=3",))
    assert msg == (f"{p}: --set Settle.seconds=3: ambiguous, 3 nodes named 'Settle' of different types have that "
                   "parameter: Root/Settle (timeout), Root/Settle/Settle (Wait), Root/Settle (Wait); "
                   "give one of them another name (name: ...)")
    q = write(tmp_path, "q.yaml", """
        tree:
          sequence: Root
          children:
            - timeout: {seconds: 2}
              name: Slow
              child: {Wait: {seconds: 1}, name: Settle}
            - {Wait: {seconds: 1}, name: Settle}
        """)
    first, second = load_tree(q, ["Settle.seconds=3"]).children  # one type: every node of the name
    assert first.decorated.params.seconds == second.params.seconds == 3.0


def test_a_bad_override_value_names_the_set_not_the_files_line(tmp_path: Path) -> None:
    p = write(tmp_path, "t.yaml", """
        tree:
          sequence: Root
          children:
            - {Wait: {seconds: 1}, name: Settle}
            - {Wait: {seconds: x}, name: Broken}
        """)
    assert tree_error(p, ("Settle.seconds=-1",)) == (f"{p}: --set Settle.seconds=-1: Root/Settle: seconds: "
                                                      "must be >= 0, got -1.0")
    assert load_tree(p, ["Broken.seconds_ms=5"]).children[1].params.seconds == 0.005  # the --set replaced it
    assert tree_error(p).startswith(f"{p}:6:15: Root/Broken: seconds: expected a number")  # the file's own value


SHIPPED_TASKS = sorted((Path(__file__).parents[2] / "configs" / "tasks").glob("*.yaml"))


@pytest.mark.parametrize("path", SHIPPED_TASKS, ids=lambda p: p.name)
def test_a_shipped_tree_names_no_two_kinds_of_node_alike(path: Path) -> None:
    """A wrapper never shares its leaf's name, so `--set Align.x` reaches the leaf alone."""
    kinds: dict[str, set[str]] = {}
    for node in load_tree(path).iterate():
        kinds.setdefault(node.name, set()).add(node_info(node).type)
    assert {n: k for n, k in kinds.items() if len(k) > 1} == {}


def test_task_file_from_run_config(tmp_path: Path) -> None:
    task = write(tmp_path, "tasks/t.yaml", "tree: Succeed\n")
    run = write(tmp_path, "run.yaml", "task: tasks/t.yaml\nmax_sim_time: 3\n")
    assert task_file(run) == tmp_path / "tasks/t.yaml"
    assert task_file(task) == task
    bad = write(tmp_path, "bad.yaml", "task: nope.yaml\n")
    with pytest.raises(TreeError, match="'nope.yaml' not found"):
        task_file(bad)
    with pytest.raises(TreeError, match="expected a task file"):
        task_file(write(tmp_path, "x.yaml", "foo: 1\n"))


def test_describe_and_dot(tmp_path: Path) -> None:
    p = write(tmp_path, "t.yaml", """
        tree:
          sequence: Gear "Assembly"
          children:
            - Succeed
            - timeout: {seconds: 2}
              child:
                selector: Align
                children: [Fail, {Wait: {seconds: 1}, name: Spiral}]
        """)
    root = load_tree(p)
    text = describe_tree(root)
    lines = text.splitlines()
    assert lines[0].startswith('{-} Gear "Assembly" [-]')
    assert any("Spiral" in ln and ln.startswith(" " * 12) for ln in lines)
    assert "\x1b" not in text
    dot = to_dot(root)
    assert dot.startswith('digraph "tree" {') and dot.rstrip().endswith("}")
    assert dot.count("->") == 5  # 6 nodes, 5 edges
    assert 'label="Gear \\"Assembly\\""' in dot
    assert "timeout(seconds=2)" in dot and "shape=octagon" in dot
    for node in root.iterate():
        node.setup(clock=lambda: 0.0)
    root.tick_once()
    assert "color=blue" in to_dot(root, show_status=True)  # the RUNNING timeout and Spiral
