"""Views of a tree: unicode art with statuses (the console, the logs) and Graphviz DOT."""

from __future__ import annotations

import re

import py_trees
from py_trees.common import Status

from taskctl import config
from taskctl.tree import node_info, node_kind

Behaviour = py_trees.behaviour.Behaviour

_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def describe_tree(root: Behaviour, *, show_status: bool = True, colour: bool = False) -> str:
    """The tree as unicode art (py_trees' ``unicode_tree``), with statuses and feedback.

    ``colour=False`` strips the terminal escape codes py_trees adds when stdout is a
    terminal, so the text is the same in a log file, a test and a console.
    """
    text = py_trees.display.unicode_tree(root, show_status=show_status)
    return text if colour else _ANSI.sub("", text)


_DOT_STYLE: dict[str, tuple[str, str]] = {  # kind -> (shape, fill), as py_trees' dot_tree
    "sequence": ("box", "orange"),
    "selector": ("octagon", "cyan"),
    "parallel": ("parallelogram", "gold"),
    "composite": ("box", "orange"),
    "decorator": ("ellipse", "ghostwhite"),
    "leaf": ("ellipse", "gray"),
}
_STATUS_PEN = {Status.SUCCESS: "green4", Status.FAILURE: "red", Status.RUNNING: "blue", Status.INVALID: "black"}


def _dot_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def to_dot(root: Behaviour, *, show_status: bool = False, graph_name: str = "tree") -> str:
    """The tree as Graphviz DOT text (render with ``dot -Tsvg``); no pydot needed."""
    lines = [f"digraph {_dot_str(graph_name)} {{",
             "  graph [fontname=\"helvetica\", rankdir=TB, ordering=out];",
             "  node [fontname=\"helvetica\", style=filled, fontsize=11];"]
    ids: dict[int, str] = {}

    def visit(node: Behaviour) -> None:
        nid = ids.setdefault(id(node), f"n{len(ids)}")
        kind = node_kind(node)
        shape, fill = _DOT_STYLE[kind]
        info = node_info(node)
        label = node.name
        if kind == "leaf" and info is not None and info.type != node.name:
            label += f"\n({info.type})"
        if kind == "decorator" and info is not None:
            args = ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                             for k, v in config.to_dict(info.params).items())
            label += f"\n{info.type}({args})"
        attrs = [f"label={_dot_str(label)}", f"shape={shape}", f"fillcolor={fill}"]
        if show_status:
            attrs += [f"color={_STATUS_PEN[node.status]}", "penwidth=2",
                      f"tooltip={_dot_str(node.status.value + (' -- ' + node.feedback_message if node.feedback_message else ''))}"]
        lines.append(f"  {nid} [{', '.join(attrs)}];")
        for child in node.children:
            visit(child)
            lines.append(f"  {nid} -> {ids[id(child)]};")

    visit(root)
    lines.append("}")
    return "\n".join(lines) + "\n"
